"""File-system helpers: atomic writes, hashing, safe relative paths."""

from __future__ import annotations

import errno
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


#: errno -> what to do about it, for the errors a write meets on a healthy system (the
#: environment, not a bug): the CLI exits 2 with the advice instead of a traceback
WRITE_ERRNOS: dict[int, str] = {
    errno.ENOSPC: "free space and run again",
    errno.EDQUOT: "free space within your disk quota and run again",
    errno.EFBIG: "the file exceeds a file-size limit (ulimit -f, or the file system's); raise it or write elsewhere",
    errno.EROFS: "the file system is read-only; write elsewhere",
    errno.EACCES: "check the permissions, or write elsewhere",
    errno.EPERM: "check the permissions, or write elsewhere",
    errno.ENAMETOOLONG: "use a shorter path",
    errno.EMFILE: "too many open files; raise the limit (ulimit -n) and run again",
}


def os_error_reason(e: OSError) -> str:
    """``e`` as ``"No space left on device (ENOSPC)"``: the reason, then the errno's name."""
    name = errno.errorcode.get(e.errno) if isinstance(e.errno, int) else None
    reason = e.strerror or (os.strerror(e.errno) if isinstance(e.errno, int) else str(e) or type(e).__name__)
    return f"{reason} ({name})" if name else reason


class WriteError(UserError):
    """A file could not be written (full disk, size limit, read-only, permissions...).

    ``path`` is the file asked for (never a temporary copy); nothing was left of the
    attempt. Survives a pickle round trip (the PDF is written in a child process).
    """

    def __init__(self, path: str | Path, reason: str, err: int | None = None, action: str = "cannot write",
                 written: str = "nothing was written") -> None:
        self.path, self.reason, self.errno, self.action, self.written = Path(path), reason, err, action, written
        advice = WRITE_ERRNOS.get(err) if err is not None else None
        super().__init__(f"{path}: {action}: {reason}; {written}" + (f", {advice}" if advice else ""))

    def __reduce__(self):
        return (WriteError, (str(self.path), self.reason, self.errno, self.action, self.written))

    @classmethod
    def from_os_error(cls, path: str | Path, e: OSError, **kw) -> "WriteError":
        """The WriteError of ``path`` for the OSError ``e`` met while writing it."""
        return cls(path, os_error_reason(e), e.errno if isinstance(e.errno, int) else None, **kw)

    def relocated(self, moves: dict[Path, Path]) -> "WriteError":
        """The same error naming ``moves[path]`` (a scratch copy's final place), or itself."""
        dest = moves.get(self.path)
        return self if dest is None else WriteError(dest, self.reason, self.errno, self.action, self.written)


def _is_write_failure(e: OSError, tmp: Path) -> bool:
    """Whether ``e``, raised while ``tmp`` was written, is about writing it (not some other file)."""
    if not isinstance(e.errno, int):
        return False  # an OSError("message") of a library: not an I/O error we can explain
    return e.filename is None or os.fspath(e.filename) == os.fspath(tmp)


def _wrapped_write_failure(exc: BaseException, tmp: Path) -> OSError | None:
    """The OSError of a full disk, a size limit... (:data:`WRITE_ERRNOS`) about ``tmp`` in
    ``exc``'s cause / context chain, or None."""
    seen: set[int] = set()
    cur = exc.__cause__ or exc.__context__
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        if isinstance(cur, OSError) and cur.errno in WRITE_ERRNOS and _is_write_failure(cur, tmp):
            return cur
        cur = cur.__cause__ or cur.__context__
    return None


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    except OSError:  # pragma: no cover - we created it in a folder we could write
        pass


@contextmanager
def atomic_path(path: str | Path, sync: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    A crash or exception leaves any previous ``path`` untouched and no partial file: the
    temporary file is removed whatever happens. An ``OSError`` about the file while it
    is written (by the caller), synced or renamed -- a full disk, a file-size limit, a
    read-only file system -- becomes a :class:`WriteError` naming ``path``. ``sync``:
    fsync the file before the rename (off only for files something fsynced later
    publishes).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:  # a read-only, full or special file system: name the path asked for
        raise WriteError.from_os_error(path, e, action="cannot write here") from None
    tmp_path = Path(tmp)
    try:
        try:
            os.close(fd)
            os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp's 0600 would make results unreadable to others
            yield tmp_path
            if sync:  # writers (torch.save, np.save, WeasyPrint) close the file but do not sync it
                fd = os.open(tmp_path, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            os.replace(tmp_path, path)
        except OSError as e:
            if not _is_write_failure(e, tmp_path) and not (e.filename is not None and
                                                           os.fspath(e.filename) == os.fspath(path)):
                raise
            raise WriteError.from_os_error(path, e) from None
        except Exception as e:
            # a writer wrapping the failed write into its own error (torch.save: a RuntimeError
            # whose context is the OSError): the same user-facing error
            cause = _wrapped_write_failure(e, tmp_path)
            if cause is None:
                raise
            raise WriteError.from_os_error(path, cause) from None
    finally:
        if os.path.lexists(tmp_path):
            _unlink_quietly(tmp_path)


def write_bytes_atomic(path: str | Path, data: bytes, sync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (temp file + rename); see :func:`atomic_path`."""
    with atomic_path(path, sync=sync) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            if sync:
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
    return parse_json_bytes(read_regular_bytes(path, "JSON"), str(path))


def parse_json_bytes(raw: bytes, name: str, error: type[Exception] = UserError) -> Any:
    """Strict JSON of the bytes ``raw`` of file ``name`` (as :func:`load_json`); ``error`` names it."""
    from .safeload import loads_json_strict

    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{name}: not UTF-8 text (invalid byte at offset {e.start}); "
                    f"expected a UTF-8 JSON file") from None
    if json_text_depth(raw) > MAX_JSON_DEPTH:
        raise error(f"{name}: JSON nested too deeply (expected at most {MAX_JSON_DEPTH} levels)")
    try:
        return loads_json_strict(text)
    except RecursionError:
        raise error(f"{name}: JSON nested too deeply (expected at most {MAX_JSON_DEPTH} levels)") from None
    except ValueError as e:
        raise error(f"{name}: invalid JSON: {e}") from None


class DirCache:
    """The resolved form of each directory met during one batch of :func:`safe_join` calls
    (one dataset load: thousands of images in a dozen folders), so each folder's symlinks are
    resolved once instead of once per file. Use one per batch, not for a process's lifetime:
    a folder replaced by a symlink later in the process would not be seen."""

    def __init__(self) -> None:
        self._dirs: dict[str, str] = {}

    def realpath(self, path: str) -> str:
        """``os.path.realpath(path)`` of a directory path, computed once per batch."""
        got = self._dirs.get(path)
        if got is None:
            got = self._dirs[path] = os.path.realpath(path)
        return got

    def resolve(self, path: str | Path) -> str:
        """``os.path.realpath(path)`` of any path, its folder through the cache (the name itself is
        resolved in full when it is a link, ``.`` or ``..``)."""
        p = os.fspath(path)
        parts = p.split(os.sep)
        if not os.path.isabs(p) or "." in parts or ".." in parts or "" in parts[1:]:
            return os.path.realpath(p)  # a link before a ".." changes what ".." means: resolve it all
        head, name = os.path.split(p)
        joined = os.path.join(self.realpath(head), name)
        return os.path.realpath(joined) if os.path.islink(joined) else joined


def safe_join(root: str | Path, rel: str, dirs: DirCache | None = None) -> Path:
    """``root / rel``, refusing absolute paths and anything that escapes ``root``.

    ``dirs``: resolve the folders through this batch's cache (same result: a path's real
    path is its folder's real path plus its name, unless the name itself is a link, ``.``
    or ``..``, which are resolved in full).
    """
    if os.path.isabs(rel):
        raise UserError(f"path {rel!r} is absolute; expected a path relative to {root}")
    if dirs is None:
        root_r = Path(root).resolve()
        target = (root_r / rel).resolve()
    else:
        root_r = Path(dirs.realpath(os.fspath(root)))
        target = Path(dirs.resolve(os.path.join(os.fspath(root_r), rel)))
    if target != root_r and root_r not in target.parents:
        raise UserError(f"path {rel!r} escapes {root}")
    return target


def make_temp_dir(parent: Path, prefix: str) -> Path:
    """A fresh temporary directory under ``parent`` with normal (umask) permissions.

    An ``OSError`` (a full or read-only file system, permissions) becomes a
    :class:`WriteError` naming ``parent``.
    """
    parent = Path(parent)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    except OSError as e:
        raise WriteError.from_os_error(parent, e, action="cannot write here") from None
    try:
        os.chmod(tmp, 0o777 & ~_UMASK)
    except OSError as e:  # pragma: no cover - we just created it
        shutil.rmtree(tmp, ignore_errors=True)
        raise WriteError.from_os_error(parent, e, action="cannot write here") from None
    return tmp


def replace_dir(src: Path, dst: Path) -> None:
    """Move directory ``src`` onto ``dst`` (removing an old ``dst``) as atomically as POSIX allows.

    If the move fails, the old ``dst`` is put back and a :class:`WriteError` naming
    ``dst`` is raised; ``src`` is left for the caller to remove.
    """
    src, dst = Path(src), Path(dst)
    try:
        if not dst.exists():
            os.replace(src, dst)
            return
        old = dst.with_name(f".{dst.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(dst, old)
        try:
            os.replace(src, dst)
        except BaseException:
            os.replace(old, dst)  # the previous version back in place
            raise
    except OSError as e:
        raise WriteError.from_os_error(dst, e, written=f"{dst} is unchanged") from None
    shutil.rmtree(old, ignore_errors=True)  # the new one is in place; a leftover goes next time
