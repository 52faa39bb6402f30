"""``evidence pack``: a deterministic ``.tar.gz`` of a verified (and, if asked, trusted) bundle."""

from __future__ import annotations

import gzip
import io
import tarfile
from pathlib import Path

from ..errors import BundleError, UserError
from ..fsutil import sha256_bytes, write_bytes_atomic
from ..safeload import loads_json_strict
from .manifest import MANIFEST
from .trust import Trust, open_bundle


def pack_bundle(root: str | Path, out: str | Path, force: bool = False, trust: Trust | None = None) -> Path:
    """Write a deterministic ``.tar.gz`` of the bundle (same bundle, same bytes).

    Only the manifest and the files it lists are packed, under a top folder named by
    the bundle id; timestamps, owners and permissions are normalised. The bundle must
    pass every check of :func:`evidence.bundle.trust.open_bundle` first (files, id,
    signature, the ``trust`` anchors, schema), and every byte packed is hashed again
    against the manifest, so a pack never carries a tampered or invalid file, even
    one changed while it was being packed. There is no ``--no-verify`` here.
    """
    root, out = Path(root), Path(out)
    checked = open_bundle(root, action="pack", trust=trust)
    if out.exists() and not force:
        raise UserError(f"{out}: exists; pass --force to overwrite")
    manifest = checked.bundle.manifest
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
                changed = (loads_json_strict(data) != manifest) if name == MANIFEST else \
                    sha256_bytes(data) != manifest["files"][name]
                if changed:  # the bytes packed are those verified, or nothing is written
                    raise BundleError(f"{root / name}: changed while it was being packed; nothing was written")
                ti = tarfile.TarInfo(f"{top}/{name}")
                ti.size, ti.mode, ti.mtime = len(data), 0o644, 0
                ti.uid = ti.gid = 0
                ti.uname = ti.gname = ""
                tar.addfile(ti, io.BytesIO(data))
    write_bytes_atomic(out, buf.getvalue())
    return out
