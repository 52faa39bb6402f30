"""Evidence bundles on disk: assemble one, and read one back validated.

Layout (the contract is docs/bundle-format.md)::

    BUNDLE/manifest.json          index of every other file with its sha256
    BUNDLE/items/<id>.json        one evidence item per file
    BUNDLE/figures/...            figures referenced by items
    BUNDLE/trace/catalogue.yaml   the objective catalogue the items were traced to
    BUNDLE/trace/claims.yaml      the claims (assurance argument, default gate checks)
    BUNDLE/attachments/...        evidence files no item shows (the seeds' stability inputs)
    BUNDLE/dossier.html|pdf       written by ``evidence render``
    BUNDLE/junit.xml              written by ``evidence gate``

Carrying the trace files inside the bundle makes a bundle self-contained: render, gate
and diff on another machine use exactly the argument it was produced against.

The manifest, the bundle id, verification and updates after assembly are
:mod:`evidence.bundle.manifest`; the checks of the figure files are
:mod:`evidence.bundle.figure_checks`.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

from ..errors import BundleError, UserError
from ..escape import shown
from ..fsutil import (make_temp_dir, parse_json_bytes, replace_dir, safe_join, sha256_bytes, sha256_file,
                      write_json_atomic, write_text_atomic)
from ..assurance.trace import Trace, claims_spec_ref, trace_from_texts
from .figure_checks import figure_content_problem, print_copy_mismatch
from .items import SCHEMA_VERSION, figure_files, validate_item
from .manifest import (MANIFEST, TRACE_CATALOGUE, TRACE_CLAIMS, TRACE_SPEC, compute_bundle_id, foreign_files,
                       hash_tree, now_iso, read_manifest, verify_bundle)


@dataclass
class Bundle:
    """A bundle read from disk and validated."""

    root: Path
    manifest: dict
    items: dict[str, dict]  #: id -> item, in id order
    trace: Trace

    @property
    def metrics(self) -> dict[str, dict]:
        """item id -> metric name -> metric entry."""
        return {i: it.get("metrics", {}) for i, it in self.items.items()}


def item_filename(item_id: str) -> str:
    return f"items/{item_id}.json"


#: the bundle folder of attached evidence files (listed and hashed like every evidence file)
ATTACHMENTS_DIR = "attachments"


def write_bundle(dest: Path, items: Iterable[dict], figure_roots: Mapping[str, Path], trace: Trace,
                 config_sha256: str, seed: int | None, force: bool = False,
                 extra: Mapping[str, object] | None = None,
                 attachments: Mapping[str, Path] | None = None) -> Path:
    """Assemble a bundle at ``dest`` from validated ``items``.

    ``figure_roots`` maps each item id to the directory its ``figures/...`` paths are
    relative to (a stage's artifact dir). ``attachments`` maps bundle paths under
    ``attachments/`` to the files copied there: evidence no item shows, listed in the
    manifest and hashed into the bundle id like the rest. Written to a temporary sibling
    directory and renamed into place, so a crash never leaves a half bundle; refuses to
    replace an existing bundle unless ``force``.
    """
    dest = Path(dest)
    if dest.exists() and any(dest.iterdir()) and not force:
        raise UserError(f"{dest}: a bundle already exists here; pass --force to replace it")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(dest.parent, f".{dest.name}.")
    try:
        objective_ids, claim_ids = set(trace.objectives), set(trace.claims)
        seen: set[str] = set()
        for item in sorted(items, key=lambda it: it["id"]):
            iid = item["id"]
            if iid in seen:
                raise BundleError(f"two evidence items share the id {iid!r}")
            seen.add(iid)
            # claims.yaml alone ties items to claims: the item's list is derived from it here
            item = {**item, "claims": trace.claims_for_item(iid)}
            validate_item(item, source=f"item {iid!r}", objectives=objective_ids, claims=claim_ids)
            for rel, digest in (f for fig in item["figures"] for f in figure_files(fig)):
                src = safe_join(figure_roots[iid], rel)
                if not src.is_file():
                    raise BundleError(f"item {iid!r}: figure {rel} is missing from {figure_roots[iid]}")
                if sha256_file(src) != digest:
                    raise BundleError(f"item {iid!r}: figure {rel} changed after it was recorded")
                target = tmp / rel
                if target.exists() and sha256_file(target) != digest:
                    raise BundleError(f"item {iid!r}: figure path {rel} is used by another item "
                                      f"with different content")
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, target)
            write_json_atomic(tmp / item_filename(iid), item)
        for rel, src in sorted((attachments or {}).items()):
            if not rel.startswith(ATTACHMENTS_DIR + "/") or ".." in rel.split("/"):
                raise BundleError(f"attachment {rel!r}: expected a path under {ATTACHMENTS_DIR}/ without '..'")
            target = safe_join(tmp, rel)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, target)
        write_text_atomic(tmp / TRACE_CATALOGUE, trace.catalogue_text)
        write_text_atomic(tmp / TRACE_CLAIMS, trace.claims_text)
        if trace.spec is not None:
            write_text_atomic(tmp / TRACE_SPEC, trace.spec_text)
        files = hash_tree(tmp)
        manifest = {
            "schema_version": SCHEMA_VERSION,
            "bundle_id": compute_bundle_id(files),
            "created": now_iso(),
            "config_sha256": config_sha256,
            "seed": seed,
            "files": files,
        }
        if extra:
            manifest.update(extra)
        write_json_atomic(tmp / MANIFEST, manifest)
        replace_dir(tmp, dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return dest


def read_listed(root: str | Path, rel: str, manifest: Mapping | None) -> bytes:
    """The bytes of bundle file ``rel``, never through a symlink; with ``manifest`` (the one the
    caller verified the bundle against), they must hash to its entry. BundleError otherwise."""
    return _read_listed(Path(root), rel, manifest)


def _read_listed(root: Path, rel: str, manifest: Mapping | None) -> bytes:
    """The bytes of bundle file ``rel``, never through a symlink; with ``manifest``, they must hash
    to its entry (so what is parsed is exactly what was verified, not a file swapped since)."""
    path = root / rel
    if path.is_symlink():
        raise BundleError(f"{path}: is a symbolic link; a bundle holds regular files only")
    from ..safeload import read_regular_bytes

    raw = read_regular_bytes(path, "bundle", BundleError)
    if manifest is not None and sha256_bytes(raw) != manifest["files"].get(rel):
        raise BundleError(f"{path}: changed after the bundle was verified (its sha256 is not the manifest's); "
                          f"is something writing into the bundle? Run the command again")
    return raw


def read_bundle(root: str | Path, manifest: dict | None = None, verified: bool = False) -> Bundle:
    """Read and validate a whole bundle (manifest, trace, every item, figure references).

    Errors name the file and the field. Hash mismatches with the manifest are checked only
    when ``verified`` (the caller verified the files against ``manifest``, which it passes
    so that the manifest is read once): then each item and trace file must still hash to
    its entry as it is parsed. A figure that is missing or outside the bundle, and any
    symlink in the way, is always an error.
    """
    root = Path(root)
    manifest = read_manifest(root) if manifest is None else manifest
    expect = manifest if verified else None
    trace = read_bundle_trace(root, expect)
    items: dict[str, dict] = {}
    item_dir = root / "items"
    paths = sorted(item_dir.glob("*.json")) if item_dir.is_dir() and not item_dir.is_symlink() else []
    for path in paths:
        rel = path.relative_to(root).as_posix()
        try:
            item = parse_json_bytes(_read_listed(root, rel, expect), str(path), BundleError)
        except UserError as e:
            raise BundleError(str(e)) from None
        validate_item(item, source=rel, objectives=trace.objectives, claims=trace.claims)
        if path.stem != item["id"]:
            raise BundleError(f"{rel}: id: file name says {path.stem!r} but the item id is {item['id']!r}")
        for j, fig in enumerate(item["figures"]):
            for field, (frel, digest) in zip(("path", "print.path"), figure_files(fig)):
                try:
                    fpath = safe_join(root, frel)
                except UserError as e:
                    raise BundleError(f"{rel}: figures[{j}].{field}: {e}") from None
                if not fpath.is_file():
                    raise BundleError(f"{rel}: figures[{j}].{field}: {frel} is missing from the bundle")
                if manifest["files"].get(frel) != digest:
                    # the manifest could have been re-hashed after figures were swapped
                    raise BundleError(f"{rel}: figures[{j}].{field.replace('path', 'sha256')}: the item records "
                                      f"{digest[:12]}... for {frel}, the manifest "
                                      f"{str(manifest['files'].get(frel, 'nothing'))[:12]}...: the item does not "
                                      f"hold the figure it was written with")
                bad = figure_content_problem(fpath)
                if bad:
                    raise BundleError(f"{rel}: figures[{j}].{field}: {frel} {bad}")
            mismatch = print_copy_mismatch(root, fig)
            if mismatch:
                raise BundleError(f"{rel}: figures[{j}].print: {mismatch}")
        items[item["id"]] = item
    return Bundle(root=root, manifest=manifest, items=items, trace=trace)


def read_bundle_trace(root: Path, manifest: Mapping | None = None) -> Trace:
    """The trace stored in the bundle (``trace/catalogue.yaml``, ``trace/claims.yaml`` and, when a
    claim names one, ``trace/atom_spec.yaml``).

    With ``manifest``, each file must hash to its entry as it is read (see :func:`read_bundle`).
    """
    root = Path(root)

    def text(rel: str) -> str:
        raw = _read_listed(root, rel, manifest)
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise BundleError(f"{root / rel}: not UTF-8 text (invalid byte at offset {e.start})") from None

    texts = []
    for rel in (TRACE_CATALOGUE, TRACE_CLAIMS):
        if not (root / rel).is_file():
            # judging a bundle against another argument than its own would be silent and wrong
            raise BundleError(f"{root / rel}: missing; a bundle carries the catalogue and claims it was traced to")
        texts.append(text(rel))
    spec = text(TRACE_SPEC) if (root / TRACE_SPEC).is_file() else None
    if spec is None and claims_spec_ref(texts[1], f"{root}/{TRACE_CLAIMS}"):
        raise BundleError(f"{root / TRACE_SPEC}: missing; the bundle's claims name an atom specification, and a "
                          f"bundle carries the specification it was traced to")
    return trace_from_texts(texts[0], texts[1], f"{root}/{TRACE_CATALOGUE}", f"{root}/{TRACE_CLAIMS}",
                            spec, f"{root}/{TRACE_SPEC}")


def check_bundle_replaceable(dest: Path, force: bool) -> None:
    """Refuse to replace bundle folder ``dest`` holding files its manifest does not list, unless ``force``.

    A previous run's own files (items, figures, the dossier and junit.xml it recorded)
    are replaced freely; anything else was put there by someone and is named.
    """
    foreign = foreign_files(dest) if dest.is_dir() else []
    if foreign and not force:
        names = ", ".join(shown(f) for f in foreign[:10]) + (f" and {len(foreign) - 10} more" if len(foreign) > 10
                                                            else "")
        raise UserError(f"{dest}: holds {len(foreign)} file(s) the bundle does not list: {names}; "
                        f"move them out of the bundle folder (it is replaced by every run) or pass --force "
                        f"to replace it anyway")


def check_bundle(root: str | Path) -> tuple[list[str], Bundle | None]:
    """Everything ``evidence verify`` checks, in one place (verify, pack, gate, render use it).

    Returns ``(problems, None)`` when files differ from the manifest (missing, extra,
    changed; see :func:`verify_bundle`), else ``([], bundle)`` with the bundle read and
    schema-validated by :func:`read_bundle`. An unreadable manifest, an invalid item or
    a figure reference outside the bundle raises :class:`BundleError`.
    """
    problems = verify_bundle(root)
    if problems:
        return problems, None
    return [], read_bundle(root)


