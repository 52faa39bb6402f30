"""Deterministic ``.npz`` writing and checked reading, shared by the artifact owners."""

from __future__ import annotations

import io
import zipfile
import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import ArtifactError
from ..fsutil import atomic_path

#: every member gets this timestamp, so the same arrays give the same bytes
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def artifact_path(where: str | Path, filename: str) -> Path:
    """``where`` itself when it names a ``.npz`` file, else ``where / filename`` (a stage directory,
    which need not exist yet when writing)."""
    p = Path(where)
    return p if p.suffix == ".npz" else p / filename


def write_npz(path: str | Path, arrays: Mapping[str, Any]) -> None:
    """Write ``arrays`` (name -> array-like) as an uncompressed ``.npz``, atomically.

    Unlike ``numpy.savez`` the bytes depend only on the arrays (fixed member
    timestamps, sorted member order), so reruns hash the same. Object arrays are
    refused: readers load with ``allow_pickle=False``.
    """
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name in sorted(arrays):
                a = np.asanyarray(arrays[name])
                if a.dtype.hasobject:
                    raise TypeError(f"{path}: array {name!r} has dtype object; store strings as a unicode array")
                buf = io.BytesIO()
                np.lib.format.write_array(buf, a, allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())


def read_npz(path: str | Path, what: str, required: tuple[str, ...], stage: str) -> dict[str, np.ndarray]:
    """Every array of ``path``; ArtifactError when unreadable or when a ``required`` one is missing.

    ``what`` names the artifact in messages (e.g. "dictionary pool"), ``stage`` the stage that writes it.
    """
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{path}: {what} not found (did the {stage} stage run?)")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as e:
        raise ArtifactError(f"{path}: cannot read {what} as .npz (truncated or corrupt?): {e}") from None
    missing = [k for k in required if k not in data]
    if missing:
        raise ArtifactError(f"{path}: {what}: missing array(s) {', '.join(missing)}; "
                            f"expected {', '.join(required)}")
    return data


def check_array(path: Path, name: str, a: np.ndarray, kinds: str, shape: tuple[int | None, ...],
                finite: bool = False) -> None:
    """Check dtype kind (``numpy.dtype.kind`` letters), shape (None = any) and finiteness of one array."""
    if a.dtype.kind not in kinds:
        names = {"f": "float", "i": "int", "u": "unsigned int", "b": "bool", "U": "string"}
        raise ArtifactError(f"{path}: {name}: expected dtype {'/'.join(names.get(k, k) for k in kinds)}, "
                            f"got {a.dtype}")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ArtifactError(f"{path}: {name}: expected shape {want}, got {list(a.shape)}")
    if finite and a.dtype.kind == "f":
        bad = ~np.isfinite(a)
        if bad.any():
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ArtifactError(f"{path}: {name}: {int(bad.sum())} non-finite value(s), first at {list(first)}")


def check_index(path: Path, name: str, a: np.ndarray, n: int, of: str) -> None:
    """Check that integer array ``a`` indexes a sequence of length ``n`` (``of`` names it)."""
    if a.size and (int(a.min()) < 0 or int(a.max()) >= n):
        raise ArtifactError(f"{path}: {name}: expected indices in [0, {n}) into {of!r}, got range "
                            f"[{int(a.min())}, {int(a.max())}]")
