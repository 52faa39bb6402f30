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

import gzip
import io
import re
import shutil
import tarfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Mapping

from ..errors import BundleError, UserError
from ..fsutil import load_json, make_temp_dir, replace_dir, safe_join, sha256_bytes, sha256_file, write_json_atomic, write_text_atomic
from ..trace import Trace, trace_from_texts
from .items import SCHEMA_VERSION, figure_files, schema_errors, validate_item
from .lock import manifest_lock

MANIFEST = "manifest.json"
TRACE_CATALOGUE = "trace/catalogue.yaml"
TRACE_CLAIMS = "trace/claims.yaml"
#: scratch folder of ``evidence render`` inside the bundle (removed when the render ends)
RENDER_TMP_PREFIX = ".render-"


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
            "bundle_id": "ev-" + sha256_bytes("".join(f"{k}={v}\n" for k, v in sorted(files.items())).encode())[:16],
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


def _hash_tree(root: Path, hashed: bool = True) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root`` but the manifest (``""`` unless ``hashed``)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.relative_to(root).as_posix() != MANIFEST:
            out[p.relative_to(root).as_posix()] = sha256_file(p) if hashed else ""
    return out


def read_manifest(root: Path) -> dict:
    """Load and schema-validate ``root/manifest.json``."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise BundleError(f"{root}: not an evidence bundle (no {MANIFEST})")
    try:
        data = load_json(path)
    except UserError as e:
        raise BundleError(str(e)) from None
    problems = schema_errors(data, "manifest")
    if problems:
        raise BundleError(f"{path}: invalid manifest:\n  " + "\n  ".join(problems))
    for rel in data["files"]:
        try:
            safe_join(root, rel)
        except UserError as e:
            raise BundleError(f"{path}: files: {e}") from None
    return data


def read_bundle(root: str | Path) -> Bundle:
    """Read and validate a whole bundle (manifest, trace, every item, figure references).

    Errors name the file and the field. Hash mismatches are not checked here
    (``verify_bundle`` does that); a figure that is missing or outside the bundle is.
    """
    root = Path(root)
    manifest = read_manifest(root)
    trace = read_bundle_trace(root)
    items: dict[str, dict] = {}
    item_dir = root / "items"
    paths = sorted(item_dir.glob("*.json")) if item_dir.is_dir() else []
    for path in paths:
        rel = path.relative_to(root).as_posix()
        try:
            item = load_json(path)
        except UserError as e:
            raise BundleError(str(e)) from None
        validate_item(item, source=rel, objectives=trace.objectives, claims=trace.claims)
        if path.stem != item["id"]:
            raise BundleError(f"{rel}: id: file name says {path.stem!r} but the item id is {item['id']!r}")
        for j, fig in enumerate(item["figures"]):
            for field, (frel, _digest) in zip(("path", "print.path"), figure_files(fig)):
                try:
                    fpath = safe_join(root, frel)
                except UserError as e:
                    raise BundleError(f"{rel}: figures[{j}].{field}: {e}") from None
                if not fpath.is_file():
                    raise BundleError(f"{rel}: figures[{j}].{field}: {frel} is missing from the bundle")
            mismatch = print_copy_mismatch(root, fig)
            if mismatch:
                raise BundleError(f"{rel}: figures[{j}].print: {mismatch}")
        items[item["id"]] = item
    return Bundle(root=root, manifest=manifest, items=items, trace=trace)


_SVG_SIZE = re.compile(rb'<svg\b[^>]*?\swidth="([0-9.]+)(pt|px)?"[^>]*?\sheight="([0-9.]+)(pt|px)?"')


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
    to_pt = {b"pt": 1.0, b"px": 0.75, None: 0.75}
    want = [float(m.group(1)) * to_pt[m.group(2)], float(m.group(3)) * to_pt[m.group(4)]]
    got_px = [int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")]
    dpi = float(printed["dpi"])
    for axis, pt, px in zip(("wide", "high"), want, got_px):
        expect = pt * dpi / 72
        if abs(px - expect) > max(4.0, 0.02 * expect):
            return (f"{printed['path']} is {px} px {axis}, which at {dpi:g} dpi is {px * 72 / dpi:.1f} pt, "
                    f"but {fig['path']} is {pt:.1f} pt {axis}: not a copy of the figure")
    return None


def read_bundle_trace(root: Path) -> Trace:
    """The trace stored in the bundle (``trace/catalogue.yaml`` and ``trace/claims.yaml``)."""
    cat, cl = Path(root) / TRACE_CATALOGUE, Path(root) / TRACE_CLAIMS
    for p in (cat, cl):
        if not p.is_file():
            # judging a bundle against another argument than its own would be silent and wrong
            raise BundleError(f"{p}: missing; a bundle carries the catalogue and claims it was traced to")
    from ..config import read_yaml_text

    return trace_from_texts(read_yaml_text(cat, "trace file", BundleError), read_yaml_text(cl, "trace file", BundleError),
                            f"{root}/{TRACE_CATALOGUE}", f"{root}/{TRACE_CLAIMS}")


def verify_bundle(root: str | Path) -> list[str]:
    """Every problem of the bundle's files against its manifest: missing, extra, changed.

    Returns an empty list when the bundle is intact.
    """
    root = Path(root)
    manifest = read_manifest(root)
    listed: dict[str, str] = manifest["files"]
    present = _hash_tree(root)
    problems = []
    for rel in sorted(set(listed) | set(present)):
        if rel not in present:
            problems.append(f"missing: {rel}")
        elif rel not in listed:
            left = (" (a render's scratch folder: a render of this bundle is in progress - run this again when "
                    "it has finished - or was killed, and the next render cleans it up)") \
                if rel.startswith(RENDER_TMP_PREFIX) else ""
            problems.append(f"extra: {rel} (not in the manifest){left}")
        elif present[rel] != listed[rel]:
            problems.append(f"changed: {rel} (sha256 {present[rel][:12]}..., manifest says {listed[rel][:12]}...)")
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


def require_verified(root: str | Path, no_verify: bool = False, action: str = "use"
                     ) -> tuple[Bundle, list[str]]:
    """The bundle at ``root``, refused (``BundleError`` naming the files) unless it verifies.

    With ``no_verify`` a bundle whose files differ from its manifest is still read
    (schema and references are always checked: nothing can be shown without them) and
    the problems are returned, so the caller can record in its output that it worked on
    an unverified bundle. Returns ``(bundle, problems)``; no problems means verified.
    ``action`` names what the caller does, for the message (``render``, ``gate``...).
    """
    problems, bundle = check_bundle(root)
    if not problems:
        assert bundle is not None
        return bundle, []
    if not no_verify:
        raise BundleError(f"{root}: bundle does not verify, refusing to {action} it "
                          f"(pass --no-verify to {action} it anyway; the output then says 'unverified'):\n  "
                          + "\n  ".join(problems))
    return read_bundle(root), problems


def add_to_manifest(root: Path, rel_paths: Iterable[str]) -> None:
    """Record (or re-record) the sha256 of files written into the bundle after assembly.

    Under :func:`manifest_lock`, so that concurrent updates of one bundle all land.
    """
    root = Path(root)
    with manifest_lock(root):
        manifest = read_manifest(root)
        for rel in rel_paths:
            manifest["files"][rel] = sha256_file(safe_join(root, rel))
        manifest["files"] = dict(sorted(manifest["files"].items()))
        write_json_atomic(root / MANIFEST, manifest)


def pack_bundle(root: str | Path, out: str | Path, force: bool = False) -> Path:
    """Write a deterministic ``.tar.gz`` of the bundle (same bundle, same bytes).

    Only the manifest and the files it lists are packed, under a top folder named by
    the bundle id; timestamps, owners and permissions are normalised. The bundle must
    pass every check of ``evidence verify`` first (:func:`check_bundle`: hashes, schema,
    figure references), so a pack never carries a tampered or invalid file.
    """
    root, out = Path(root), Path(out)
    problems, _ = check_bundle(root)
    if problems:
        raise BundleError(f"{root}: bundle does not verify, refusing to pack:\n  " + "\n  ".join(problems))
    if out.exists() and not force:
        raise UserError(f"{out}: exists; pass --force to overwrite")
    manifest = read_manifest(root)
    top = manifest["bundle_id"]
    buf = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=buf, mtime=0, compresslevel=9) as gz:
        with tarfile.open(fileobj=gz, mode="w", format=tarfile.PAX_FORMAT) as tar:
            names = [MANIFEST, *sorted(manifest["files"])]
            dirs = sorted({str(Path(n).parent) for n in names if "/" in n} |
                          {str(p) for n in names for p in Path(n).parents if str(p) != "."})
            for d in [""] + dirs:
                ti = tarfile.TarInfo(f"{top}/{d}".rstrip("/"))
                ti.type, ti.mode, ti.mtime = tarfile.DIRTYPE, 0o755, 0
                tar.addfile(ti)
            for name in names:
                data = (root / name).read_bytes()
                ti = tarfile.TarInfo(f"{top}/{name}")
                ti.size, ti.mode, ti.mtime = len(data), 0o644, 0
                ti.uid = ti.gid = 0
                ti.uname = ti.gname = ""
                tar.addfile(ti, io.BytesIO(data))
    from ..fsutil import write_bytes_atomic

    write_bytes_atomic(out, buf.getvalue())
    return out
