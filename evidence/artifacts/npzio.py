"""Deterministic ``.npz`` writing and checked reading, shared by the artifact owners."""

from __future__ import annotations

import io
import math
import zipfile
import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import ArtifactError
from ..fsutil import atomic_path
from ..validation import Checks

#: the shared array checks, raising the artifact layer's error
_CHECKS = Checks(ArtifactError)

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


#: The largest array member (its uncompressed ``.npy`` bytes) :func:`read_npz` loads: 8 GiB, an order
#: of magnitude above the arrays a paper-scale run writes. A member is checked against it, and against
#: its archive (see :func:`check_npz_members`), before anything is decompressed or allocated.
MAX_NPZ_MEMBER_BYTES = 8 * 2**30

#: deflate cannot expand more than about 1032:1; a member claiming more than this ratio lies about its size
_DEFLATE_MAX_RATIO = 1032


def _npy_header(fp) -> tuple[tuple[int, ...], np.dtype, int]:
    """``(shape, dtype, header bytes)`` of the ``.npy`` stream ``fp`` (read with numpy's public header readers)."""
    version = np.lib.format.read_magic(fp)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
    else:
        raise ValueError(f".npy format version {version[0]}.{version[1]} (expected 1.0 or 2.0)")
    return tuple(int(n) for n in shape), dtype, fp.tell()


def check_npz_members(path: Path, zf: zipfile.ZipFile, what: str, required: tuple[str, ...]) -> None:
    """Check an ``.npz`` archive's members before any is loaded; ArtifactError names the file and member.

    The members must be exactly ``<key>.npy`` for the ``required`` keys (none missing, none
    extra, none twice), unencrypted, stored or deflated; each member's declared size must fit
    its archive (stored: the bytes it occupies; deflated: at most deflate's 1032:1 expansion)
    and :data:`MAX_NPZ_MEMBER_BYTES`; and its ``.npy`` header (read alone) must give a
    non-object dtype and a shape whose bytes are exactly the member's.
    """
    infos = zf.infolist()
    names = [i.filename for i in infos]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ArtifactError(f"{path}: {what}: member(s) {', '.join(twice)} appear more than once")
    keys = {n[:-4]: i for n, i in zip(names, infos) if n.endswith(".npy")}
    missing = [k for k in required if k not in keys]
    if missing:
        raise ArtifactError(f"{path}: {what}: missing array(s) {', '.join(missing)}; "
                            f"expected {', '.join(required)}")
    extra = [n for n in names if not (n.endswith(".npy") and n[:-4] in required)]
    if extra:
        raise ArtifactError(f"{path}: {what}: unexpected member(s) {', '.join(extra)}; "
                            f"expected only {', '.join(k + '.npy' for k in required)}")
    for key in required:
        info = keys[key]
        where = f"{path}: {what}: member {info.filename}"
        if info.flag_bits & 0x1:
            raise ArtifactError(f"{where}: is encrypted")
        if info.compress_type == zipfile.ZIP_STORED:
            if info.file_size != info.compress_size:
                raise ArtifactError(f"{where}: stored, but declares {info.file_size} bytes uncompressed and "
                                    f"{info.compress_size} stored (a damaged or forged archive)")
        elif info.compress_type == zipfile.ZIP_DEFLATED:
            if info.file_size > _DEFLATE_MAX_RATIO * info.compress_size + 1024:
                raise ArtifactError(f"{where}: declares {info.file_size} bytes from {info.compress_size} "
                                    f"compressed, more than deflate can expand (a damaged or forged archive)")
        else:
            raise ArtifactError(f"{where}: compression method {info.compress_type} (expected stored or deflated)")
        if info.file_size > MAX_NPZ_MEMBER_BYTES:
            raise ArtifactError(f"{where}: declares {info.file_size} bytes, over the limit of "
                                f"{MAX_NPZ_MEMBER_BYTES} bytes (evidence.artifacts.npzio.MAX_NPZ_MEMBER_BYTES)")
        with zf.open(info) as fp:
            try:
                shape, dtype, header = _npy_header(fp)
            except (ValueError, EOFError) as e:
                raise ArtifactError(f"{where}: not a readable .npy header: {e}") from None
        if dtype.hasobject:
            raise ArtifactError(f"{where}: dtype {dtype} holds Python objects (refused: arrays are loaded "
                                f"with allow_pickle=False)")
        nbytes = dtype.itemsize * math.prod(shape)
        if header + nbytes != info.file_size:
            raise ArtifactError(f"{where}: its .npy header says shape {list(shape)} of {dtype} ({nbytes} bytes), "
                                f"but the member holds {info.file_size - header} bytes of data")


def read_npz(path: str | Path, what: str, required: tuple[str, ...], stage: str) -> dict[str, np.ndarray]:
    """The ``required`` arrays of ``path``; ArtifactError when unreadable, a key is missing or extra,
    or a member's size does not add up (:func:`check_npz_members`, before anything is loaded).

    ``what`` names the artifact in messages (e.g. "dictionary pool"), ``stage`` the stage that writes it.
    Arrays are loaded with ``allow_pickle=False``.
    """
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{path}: {what} not found (did the {stage} stage run?)")
    try:
        with zipfile.ZipFile(path) as zf:
            check_npz_members(path, zf, what, required)
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in required}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, NotImplementedError,
            RuntimeError) as e:
        raise ArtifactError(f"{path}: cannot read {what} as .npz (truncated or corrupt?): {e}") from None
    return data


def first_bad_atom(path: Path, name: str, bad: np.ndarray, what: str) -> None:
    """ArtifactError naming the first atom where ``bad`` [K] bool is True, and how many are (nothing if none)."""
    if bad.any():
        j = int(np.argmax(bad))
        raise ArtifactError(f"{path}: {name}: {what}; atom {j} disagrees ({int(bad.sum())} atom(s) in all)")


def check_array(path: Path, name: str, a: np.ndarray, kinds: str, shape: tuple[int | None, ...],
                finite: bool = False) -> None:
    """Check dtype kind (``numpy.dtype.kind`` letters), shape (None = any) and finiteness of one array."""
    _CHECKS.array(a, f"{path}: {name}", kinds, shape, finite)


def check_index(path: Path, name: str, a: np.ndarray, n: int, of: str) -> None:
    """Check that integer array ``a`` indexes a sequence of length ``n`` (``of`` names it)."""
    _CHECKS.index(a, f"{path}: {name}", n, of)


def check_npy_file(path: Path, what: str) -> None:
    """Check a plain ``.npy`` file's header against its size before it is loaded (as for an ``.npz`` member).

    ArtifactError naming the file when the header is unreadable, the dtype holds objects,
    or the shape's bytes are not what the file holds (a forged header would otherwise
    allocate whatever it claims).
    """
    try:
        size = path.stat().st_size
        with open(path, "rb") as fp:
            shape, dtype, header = _npy_header(fp)
    except (OSError, ValueError, EOFError) as e:
        raise ArtifactError(f"{path}: cannot read {what} as .npy (truncated or corrupt?): {e}") from None
    if dtype.hasobject:
        raise ArtifactError(f"{path}: {what}: dtype {dtype} holds Python objects (refused)")
    nbytes = dtype.itemsize * math.prod(shape)
    if header + nbytes != size:
        raise ArtifactError(f"{path}: {what}: its .npy header says shape {list(shape)} of {dtype} ({nbytes} bytes), "
                            f"but the file holds {size - header} bytes of data")
