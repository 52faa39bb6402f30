"""Evidence bundles on disk: assemble, read (validated), verify, update, pack.

Layout (the contract is docs/bundle-format.md)::

    BUNDLE/manifest.json          index of every other file with its sha256
    BUNDLE/items/<id>.json        one evidence item per file
    BUNDLE/figures/...            figures referenced by items
    BUNDLE/trace/catalogue.yaml   the objective catalogue the items were traced to
    BUNDLE/trace/claims.yaml      the claims (assurance argument, default gate checks)
    BUNDLE/dossier.html|pdf       written by ``evidence render``
    BUNDLE/junit.xml              written by ``evidence gate``

Carrying the trace files inside the bundle makes a bundle self-contained: render, gate
and diff on another machine use exactly the argument it was produced against.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Mapping

from ..errors import BundleError, UserError
from ..escape import shown
from ..fsutil import (load_json, make_temp_dir, parse_json_bytes, replace_dir, safe_join, sha256_bytes, sha256_file,
                      write_json_atomic, write_text_atomic)
from ..assurance.trace import Trace, trace_from_texts
from .items import SCHEMA_VERSION, figure_files, schema_errors, validate_item
from .lock import manifest_lock

MANIFEST = "manifest.json"
TRACE_CATALOGUE = "trace/catalogue.yaml"
TRACE_CLAIMS = "trace/claims.yaml"
#: scratch folder of ``evidence render`` inside the bundle (removed when the render ends)
RENDER_TMP_PREFIX = ".render-"
SIGNATURE = "signature.json"
#: files added after the evidence is assembled; neither the bundle id, the evidence
#: manifest nor a signature covers them
DERIVED_FILES = ("dossier.html", "dossier.pdf", "junit.xml", SIGNATURE)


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


def now_iso() -> str:
    """UTC now, ISO-8601 with seconds."""
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat()


def item_filename(item_id: str) -> str:
    return f"items/{item_id}.json"


def write_bundle(dest: Path, items: Iterable[dict], figure_roots: Mapping[str, Path], trace: Trace,
                 config_sha256: str, seed: int | None, force: bool = False,
                 extra: Mapping[str, object] | None = None) -> Path:
    """Assemble a bundle at ``dest`` from validated ``items``.

    ``figure_roots`` maps each item id to the directory its ``figures/...`` paths are
    relative to (a stage's artifact dir). Written to a temporary sibling directory and
    renamed into place, so a crash never leaves a half bundle; refuses to replace an
    existing bundle unless ``force``.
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
        write_text_atomic(tmp / TRACE_CATALOGUE, trace.catalogue_text)
        write_text_atomic(tmp / TRACE_CLAIMS, trace.claims_text)
        files = _hash_tree(tmp)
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


def compute_bundle_id(files: Mapping[str, str]) -> str:
    """The bundle id of evidence files ``files`` (relative path -> sha256): ``ev-`` + 16 hex digits.

    The id is the content's address: it is recomputed from the manifest on every read
    (:func:`verify_bundle`), so two bundles with one id hold the same evidence. The
    derived files (:data:`DERIVED_FILES`) are left out: rendering, gating and signing
    keep the id.
    """
    evidence = sorted((k, v) for k, v in files.items() if k not in DERIVED_FILES)
    return "ev-" + sha256_bytes("".join(f"{k}={v}\n" for k, v in evidence).encode())[:16]


def _walk(root: Path) -> tuple[list[str], list[str]]:
    """(regular files, other entries) under ``root``, relative POSIX paths, sorted; nothing followed.

    "Other" are symlinks (to files or folders, dangling or not), FIFOs, sockets and
    devices, each with its kind: a bundle holds regular files only, and reading a FIFO
    would block. The manifest is left out of the files.
    """
    files, others = [], []
    stack = [(root, "")]
    while stack:
        folder, prefix = stack.pop()
        try:
            entries = list(os.scandir(folder))
        except OSError as e:
            others.append(f"{prefix or '.'} (cannot be listed: {e.strerror or e})")
            continue
        for e in entries:
            rel = prefix + e.name
            mode = e.stat(follow_symlinks=False).st_mode
            if stat.S_ISDIR(mode):
                stack.append((Path(e.path), rel + "/"))
            elif stat.S_ISREG(mode):
                if rel != MANIFEST:
                    files.append(rel)
            else:
                kind = ("a symbolic link" if stat.S_ISLNK(mode) else "a FIFO" if stat.S_ISFIFO(mode)
                        else "a socket" if stat.S_ISSOCK(mode) else "a device or special file")
                others.append(f"{rel} ({kind})")
    return sorted(files), sorted(others)


def _hash_tree(root: Path, hashed: bool = True) -> dict[str, str]:
    """Relative path -> sha256 of every regular file under ``root`` but the manifest (``""`` unless ``hashed``)."""
    files, _ = _walk(root)
    return {rel: sha256_file(root / rel) if hashed else "" for rel in files}


def read_manifest(root: Path) -> dict:
    """Load and schema-validate ``root/manifest.json``."""
    path = Path(root) / MANIFEST
    if path.is_symlink():
        raise BundleError(f"{path}: is a symbolic link; a bundle's manifest is a regular file in it")
    if not path.is_file():
        raise BundleError(f"{root}: not an evidence bundle (no {MANIFEST})")
    try:
        data = load_json(path)
    except UserError as e:
        raise BundleError(str(e)) from None
    problems = schema_errors(data, "manifest")
    if problems:
        raise BundleError(f"{path}: invalid manifest:\n  " + "\n  ".join(problems))
    # the schema's pattern for file names admits no absolute path and no '.' or '..' part;
    # a symlink that leads out is a problem of verify_bundle (it is not a regular file)
    return data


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


_SVG_SIZE = re.compile(rb'<svg\b[^>]*?\swidth="([^"]*)"[^>]*?\sheight="([^"]*)"')
_SVG_LENGTH = re.compile(rb"^\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\s*(pt|px)?\s*$")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: largest figure accepted, in pixels (a 200 dpi copy of an A4 page is ~4 Mpx)
MAX_FIGURE_PIXELS = 64_000_000


def figure_content_problem(path: Path) -> str | None:
    """Why the figure file at ``path`` cannot be shown (empty, not a PNG / SVG, absurd size), or None.

    Only the first bytes are read: a PNG must carry its signature and an IHDR of at
    most :data:`MAX_FIGURE_PIXELS` non-zero pixels; an SVG must hold an ``<svg`` element
    near its start. Without this a zero-byte figure renders as a blank box, silently.
    """
    with open(path, "rb") as f:
        head = f.read(4096)
    if not head:
        return "is empty (zero bytes); expected the figure's image"
    if path.suffix == ".png":
        if not head.startswith(_PNG_MAGIC) or head[12:16] != b"IHDR" or len(head) < 24:
            return "is not a PNG image (no PNG signature and header)"
        w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        if not w or not h or w * h > MAX_FIGURE_PIXELS:
            return f"is a PNG of {w} x {h} px; expected 1 to {MAX_FIGURE_PIXELS / 1e6:g} million pixels"
        return None
    if b"<svg" not in head:
        return "is not an SVG image (no <svg element in its first 4 kB)"
    return None


def _svg_length_pt(raw: bytes) -> float | None:
    """An SVG width / height attribute in pt (``12``, ``12.5px``, ``9pt``), or None when it is not one."""
    m = _SVG_LENGTH.match(raw)
    if m is None:
        return None
    return float(raw.strip().rstrip(b"ptx")) * (1.0 if m.group(2) == b"pt" else 0.75)


def print_copy_mismatch(root: Path, fig: Mapping) -> str | None:
    """Why the PNG copy of SVG figure entry ``fig`` (its ``print``) is not the figure's size, or None.

    The PDF shows the copy in the figure's place: at its ``dpi`` it must be as large as
    the SVG says it is (width and height in pt or px), within 2 % or 4 px (tight
    bounding boxes of the two drawings differ by a pixel or so). A copy of another
    figure is caught this way unless the two are of one size; the signature is what
    binds the files. Entries without a copy, and SVGs that state no size, pass.
    """
    printed = fig.get("print")
    if not isinstance(printed, Mapping) or not str(fig.get("path", "")).endswith(".svg"):
        return None
    head = safe_join(root, fig["path"]).read_bytes()[:4096]
    png = safe_join(root, printed["path"]).read_bytes()[:24]
    m = _SVG_SIZE.search(head)
    if m is None or png[12:16] != b"IHDR":
        return None if m is None else f"{printed['path']} is not a PNG file"
    want = [_svg_length_pt(m.group(1)), _svg_length_pt(m.group(2))]
    if None in want or not all(0 < w < 1e6 for w in want):
        return (f"{fig['path']} gives its size as width={m.group(1).decode('utf-8', 'replace')[:20]!r} "
                f"height={m.group(2).decode('utf-8', 'replace')[:20]!r}; expected lengths such as 120, 90.5pt or 64px")
    got_px = [int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")]
    dpi = float(printed["dpi"])
    for axis, pt, px in zip(("wide", "high"), want, got_px):
        expect = pt * dpi / 72
        if abs(px - expect) > max(4.0, 0.02 * expect):
            return (f"{printed['path']} is {px} px {axis}, which at {dpi:g} dpi is {px * 72 / dpi:.1f} pt, "
                    f"but {fig['path']} is {pt:.1f} pt {axis}: not a copy of the figure")
    return None


def read_bundle_trace(root: Path, manifest: Mapping | None = None) -> Trace:
    """The trace stored in the bundle (``trace/catalogue.yaml`` and ``trace/claims.yaml``).

    With ``manifest``, each file must hash to its entry as it is read (see :func:`read_bundle`).
    """
    root = Path(root)
    texts = []
    for rel in (TRACE_CATALOGUE, TRACE_CLAIMS):
        if not (root / rel).is_file():
            # judging a bundle against another argument than its own would be silent and wrong
            raise BundleError(f"{root / rel}: missing; a bundle carries the catalogue and claims it was traced to")
        raw = _read_listed(root, rel, manifest)
        try:
            texts.append(raw.decode("utf-8"))
        except UnicodeDecodeError as e:
            raise BundleError(f"{root / rel}: not UTF-8 text (invalid byte at offset {e.start})") from None
    return trace_from_texts(texts[0], texts[1], f"{root}/{TRACE_CATALOGUE}", f"{root}/{TRACE_CLAIMS}")


def verify_bundle(root: str | Path, manifest: dict | None = None) -> list[str]:
    """Every problem of the bundle's files against its manifest; empty when the bundle is intact.

    Missing, extra and changed files; anything that is not a regular file (a symlink,
    a FIFO, a device; listed or not); and a ``bundle_id`` that is not the one its
    evidence files give (:func:`compute_bundle_id`). Untrusted names are escaped
    (:func:`evidence.escape.shown`), so a file name cannot forge a line of the report.
    """
    root = Path(root)
    manifest = read_manifest(root) if manifest is None else manifest
    listed: dict[str, str] = manifest["files"]
    files, others = _walk(root)
    present = {rel: sha256_file(root / rel) for rel in files}
    odd = {o.rsplit(" (", 1)[0] for o in others}
    problems = [f"not a regular file: {shown(o)}; a bundle holds regular files only" for o in others]
    for rel in sorted(set(listed) | set(present)):
        if rel not in present:
            if rel not in odd:
                problems.append(f"missing: {shown(rel)}")
        elif rel not in listed:
            left = (" (a render's scratch folder: a render of this bundle is in progress - run this again when "
                    "it has finished - or was killed, and the next render cleans it up)") \
                if rel.startswith(RENDER_TMP_PREFIX) else ""
            problems.append(f"extra: {shown(rel)} (not in the manifest){left}")
        elif present[rel] != listed[rel]:
            problems.append(f"changed: {shown(rel)} (sha256 {present[rel][:12]}..., manifest says {listed[rel][:12]}...)")
    expected = compute_bundle_id(listed)
    if manifest["bundle_id"] != expected:
        problems.append(f"bundle_id: the manifest says {manifest['bundle_id']}, but its evidence files give "
                        f"{expected}; the id is the address of the content, so the manifest was edited "
                        f"after assembly")
    return problems


def foreign_files(root: str | Path) -> list[str]:
    """Files under ``root`` that its manifest does not list (all of them without a readable one).

    Paths relative to ``root``, sorted. The manifest itself and a render's scratch folder
    (``RENDER_TMP_PREFIX``) are the bundle's own and never foreign.
    """
    root = Path(root)
    try:
        listed = set(read_manifest(root)["files"])
    except BundleError:
        listed = set()
    return [rel for rel in _hash_tree(root, hashed=False)
            if rel not in listed and rel != MANIFEST and not rel.startswith(RENDER_TMP_PREFIX)]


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


def add_to_manifest(root: Path, rel_paths: Iterable[str]) -> None:
    """Record (or re-record) the sha256 of files written into the bundle after assembly.

    Under :func:`manifest_lock`, so that concurrent updates of one bundle all land. The
    bundle id is recomputed: it changes only when an evidence file (not one of
    :data:`DERIVED_FILES`) is added or changed.
    """
    root = Path(root)
    with manifest_lock(root):
        manifest = read_manifest(root)
        for rel in rel_paths:
            manifest["files"][rel] = sha256_file(safe_join(root, rel))
        manifest["files"] = dict(sorted(manifest["files"].items()))
        # the id is the content's address: an evidence file added changes it (a derived one does not)
        manifest["bundle_id"] = compute_bundle_id(manifest["files"])
        write_json_atomic(root / MANIFEST, manifest)


def write_recorded(root: str | Path, rel: str, data: bytes) -> None:
    """Write bundle file ``rel`` and record it in the manifest as one step.

    Under :func:`manifest_lock`. If recording fails (a full disk when the manifest is
    rewritten), the previous ``rel`` is put back (or the new one removed), so the bundle
    verifies afterwards as it did before, never with a file its manifest does not match.
    """
    from ..fsutil import write_bytes_atomic

    root = Path(root)
    target = safe_join(root, rel)
    with manifest_lock(root):
        previous = target.read_bytes() if target.is_file() else None
        write_bytes_atomic(target, data)
        try:
            add_to_manifest(root, [rel])
        except BaseException:
            if previous is None:
                target.unlink(missing_ok=True)
            else:
                write_bytes_atomic(target, previous)
            raise
