"""A bundle's manifest: the file names it fixes, the bundle id, hashing, verification and updates.

``BUNDLE/manifest.json`` lists every other file of the bundle with its sha256; the
bundle id is the address of the evidence files among them (docs/bundle-format.md).
This module reads and checks the manifest against the files, and records files written
into the bundle after assembly (the dossier, junit.xml, a signature) under the
manifest lock.
"""

from __future__ import annotations

import os
import stat
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Mapping

from ..errors import BundleError, UserError
from ..escape import shown
from ..fsutil import load_json, safe_join, sha256_bytes, sha256_file, write_json_atomic
from .items import schema_errors
from .lock import manifest_lock

MANIFEST = "manifest.json"
TRACE_CATALOGUE = "trace/catalogue.yaml"
TRACE_CLAIMS = "trace/claims.yaml"
#: the atom specification a claim names (only when one does)
TRACE_SPEC = "trace/atom_spec.yaml"
#: scratch folder of ``evidence render`` inside the bundle (removed when the render ends)
RENDER_TMP_PREFIX = ".render-"
SIGNATURE = "signature.json"
#: files added after the evidence is assembled; neither the bundle id, the evidence
#: manifest nor a signature covers them
DERIVED_FILES = ("dossier.html", "dossier.pdf", "junit.xml", SIGNATURE)


def now_iso() -> str:
    """UTC now, ISO-8601 with seconds."""
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat()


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


def hash_tree(root: Path, hashed: bool = True) -> dict[str, str]:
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
    return [rel for rel in hash_tree(root, hashed=False)
            if rel not in listed and rel != MANIFEST and not rel.startswith(RENDER_TMP_PREFIX)]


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
