"""File-system helpers: atomic writes, hashing, safe relative paths."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from .errors import UserError

_UMASK = os.umask(0)
os.umask(_UMASK)


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    """sha256 hex digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    A crash or exception leaves any previous ``path`` untouched and no partial file.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:  # a read-only, full or special file system: name the path asked for
        raise UserError(f"{path}: cannot write here: {e.strerror or e}") from None
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp's 0600 would make results unreadable to others
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # writers (torch.save, np.save, WeasyPrint) close the file but do not sync it
        fd = os.open(tmp_path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file + rename)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def dumps_json(data: Any) -> str:
    """Canonical, human-readable JSON: sorted keys, 2-space indent, no NaN, trailing newline."""
    return json.dumps(data, indent=2, sort_keys=True, allow_nan=False, ensure_ascii=False) + "\n"


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write ``data`` as canonical JSON atomically; NaN/Infinity are refused."""
    write_text_atomic(path, dumps_json(data))


#: deeper nesting than this is refused: no bundle or run file comes close, and the
#: recursive readers after json.loads (schema checks, rendering) would overflow the stack
MAX_JSON_DEPTH = 64


_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.S)


def json_text_depth(raw: bytes) -> int:
    """Deepest bracket nesting of JSON text (``[1]`` is 1), brackets inside strings ignored.

    Vectorised, so checking a large item costs a fraction of parsing it.
    """
    import numpy as np

    if b"\\" in raw:  # escaped quotes: drop the strings first (slower, rarely needed)
        raw = _JSON_STRING.sub(b'""', raw)
    b = np.frombuffer(raw, dtype=np.uint8)
    opening = (b == ord("[")) | (b == ord("{"))
    closing = (b == ord("]")) | (b == ord("}"))
    quote = b == ord('"')
    pos = np.flatnonzero(opening | closing | quote)  # only these bytes matter
    # parity of the quotes so far (uint8 wraps, parity survives); a closing quote counts as outside
    outside = (np.cumsum(quote[pos].view(np.uint8), dtype=np.uint8) & 1) == 0
    step = opening[pos].astype(np.int64) - closing[pos]
    step[~outside] = 0
    return int(np.cumsum(step).max(initial=0))


def load_json(path: str | Path) -> Any:
    """Read strict UTF-8 JSON (NaN / Infinity, numbers beyond a float and duplicate keys
    rejected); raises UserError naming the file.

    Nesting deeper than :data:`MAX_JSON_DEPTH` levels is refused too.
    """
    from .safeload import read_regular_bytes

    path = Path(path)
    raw = read_regular_bytes(path, "JSON")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise UserError(f"{path}: not UTF-8 text (invalid byte at offset {e.start}); "
                        f"expected a UTF-8 JSON file") from None
    if json_text_depth(raw) > MAX_JSON_DEPTH:
        raise UserError(f"{path}: JSON nested too deeply (expected at most {MAX_JSON_DEPTH} levels)")
    try:
        from .safeload import loads_json_strict

        return loads_json_strict(text)
    except RecursionError:
        raise UserError(f"{path}: JSON nested too deeply (expected at most {MAX_JSON_DEPTH} levels)") from None
    except ValueError as e:
        raise UserError(f"{path}: invalid JSON: {e}") from None


def safe_join(root: str | Path, rel: str) -> Path:
    """``root / rel``, refusing absolute paths and anything that escapes ``root``."""
    root_r = Path(root).resolve()
    if os.path.isabs(rel):
        raise UserError(f"path {rel!r} is absolute; expected a path relative to {root}")
    target = (root_r / rel).resolve()
    if target != root_r and root_r not in target.parents:
        raise UserError(f"path {rel!r} escapes {root}")
    return target


def make_temp_dir(parent: Path, prefix: str) -> Path:
    """A fresh temporary directory under ``parent`` with normal (umask) permissions."""
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, 0o777 & ~_UMASK)
    return tmp


def replace_dir(src: Path, dst: Path) -> None:
    """Move directory ``src`` onto ``dst`` (removing an old ``dst``) as atomically as POSIX allows."""
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old)
    else:
        os.replace(src, dst)
