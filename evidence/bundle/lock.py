"""The manifest lock: one read-modify-write of a bundle's ``manifest.json`` at a time.

``render`` (its commit), ``gate`` (junit.xml) and ``sign`` (signature.json) each read
the manifest, add their file and write it back; two of them at once on one bundle would
lose one's entry. The lock is an exclusive ``flock`` on the bundle folder itself, so no
lock file enters the bundle. Where the file system refuses ``flock`` on a folder (NFS
emulates it with record locks, which need a file open for writing), a POSIX record lock
on ``.<bundle>.manifest.lock`` beside the bundle takes its place; where neither can be
had (a read-only parent), the update goes ahead unlocked with a warning. Windows has no
``fcntl``: no lock there.
"""

from __future__ import annotations

import os
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ..errors import BundleError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

#: (bundle, thread) -> [depth, fd]: held locks, so that a thread may take its own lock again
_held: dict[tuple[str, int], list] = {}
_guard = threading.Lock()


def _forget_in_child() -> None:
    """A forked child holds none of its parent's locks: drop the copies (the parent keeps its own)."""
    for _, fd in _held.values():
        try:
            os.close(fd)
        except OSError:
            pass
    _held.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)


def _acquire(root: Path) -> int | None:
    """An fd holding the lock of ``root`` (see the module docstring), or None when none could be had."""
    try:
        fd = os.open(root, os.O_RDONLY)
    except OSError as e:
        raise BundleError(f"{root}: cannot open the bundle folder to lock it: {e.strerror or e}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        return fd
    except OSError:
        os.close(fd)
    side = root.resolve().parent / f".{root.resolve().name}.manifest.lock"
    try:
        fd = os.open(side, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as e:
        print(f"warning: {root}: cannot lock the manifest (flock refused, and {side}: {e.strerror or e}); "
              f"updating it unlocked - do not run render, gate or sign on this bundle at the same time",
              file=sys.stderr)
        return None
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX)
    except OSError as e:
        os.close(fd)
        print(f"warning: {root}: cannot lock the manifest ({side}: {e.strerror or e}); updating it unlocked",
              file=sys.stderr)
        return None
    return fd


@contextmanager
def manifest_lock(root: str | Path) -> Iterator[None]:
    """Hold bundle ``root``'s manifest lock for the block; re-entrant within a thread.

    Waits for another holder (whose block takes milliseconds); released when the block
    ends or the process dies.
    """
    if fcntl is None:  # pragma: no cover - not on the platforms CI runs
        yield
        return
    root = Path(root)
    key = (str(root.resolve()), threading.get_ident())
    with _guard:
        entry = _held.get(key)
        if entry is not None:
            entry[0] += 1
    if entry is None:
        fd = _acquire(root)
        with _guard:
            _held[key] = entry = [1, fd]
    try:
        yield
    finally:
        with _guard:
            entry[0] -= 1
            done = entry[0] == 0
            if done:
                del _held[key]
        if done and entry[1] is not None:
            os.close(entry[1])  # releases the lock
