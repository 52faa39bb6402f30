"""One ``evidence run`` per output folder: the lock file ``OUT/.lock``.

The lock holds JSON ``{"pid", "host", "started"}`` and is created with ``O_CREAT|O_EXCL``,
so of two runs started together exactly one gets it. A lock left by a run that was
killed (same host, its pid no longer alive) is reported and taken over; a lock from
another host cannot be checked from here and is always respected.
"""

from __future__ import annotations

import json
import os
import socket
import sys
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterator

from ..errors import UserError

LOCK_FILE = ".lock"


def _holder_text(holder: dict) -> str:
    return f"pid {holder.get('pid')} on {holder.get('host')}, since {holder.get('started')}"


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (one of another user counts)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _read(path: Path) -> tuple[bytes, dict | None]:
    """The lock's bytes and its JSON (None when it is not a lock this module wrote)."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return b"", {}
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return raw, None
    ok = isinstance(data, dict) and isinstance(data.get("pid"), int) and isinstance(data.get("host"), str)
    return raw, data if ok else None


def acquire(out: Path, log: Callable[[str], None] | None = None) -> dict:
    """Create ``out/.lock`` for this process, or raise :class:`UserError` naming its holder.

    A stale lock (this host, pid not alive) is taken over and reported through ``log``
    (default: stderr). Returns what was written.
    """
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    path = Path(out) / LOCK_FILE
    me = {"pid": os.getpid(), "host": socket.gethostname(),
          "started": datetime.now(timezone.utc).replace(microsecond=0).isoformat()}
    for _ in range(3):  # a lock can vanish or be taken over between two looks
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            raw, holder = _read(path)
            if holder == {}:  # released between the two calls
                continue
            if holder is None:
                raise UserError(f"{path}: another evidence run may be using {out} (its lock file cannot be read: "
                                f"{raw[:60]!r}); if none is, delete {path} and run again") from None
            if holder["host"] != me["host"]:
                raise UserError(f"{out}: in use by another evidence run ({_holder_text(holder)}); "
                                f"wait for it to finish, or if that run is gone, delete {path}") from None
            if pid_alive(holder["pid"]):
                raise UserError(f"{out}: in use by another evidence run ({_holder_text(holder)}); "
                                f"wait for it to finish or choose another --out (if that process is not "
                                f"an evidence run, delete {path})") from None
            if _take_over(path, raw):
                log(f"{out}: taking over the lock of a run that is no longer running ({_holder_text(holder)})")
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(me, f)
            f.flush()
            os.fsync(f.fileno())
        return me
    raise UserError(f"{path}: could not take the lock (other runs keep taking it); try again")


def _take_over(path: Path, stale: bytes) -> bool:
    """Remove the stale lock ``path`` if it still holds ``stale`` (not a newer run's lock)."""
    grave = path.with_name(f"{LOCK_FILE}.stale-{os.getpid()}")
    try:
        os.replace(path, grave)  # atomic: if two runs take over at once, one moves it
    except FileNotFoundError:
        return False
    if grave.read_bytes() != stale:  # a live lock made after we looked: put it back
        try:
            os.link(grave, path)
        except FileExistsError:
            pass
        grave.unlink()
        return False
    grave.unlink()
    return True


def release(out: Path, mine: dict) -> None:
    """Remove ``out/.lock`` if it is still the one :func:`acquire` wrote."""
    path = Path(out) / LOCK_FILE
    _, holder = _read(path)
    if holder and holder.get("pid") == mine["pid"] and holder.get("host") == mine["host"]:
        path.unlink(missing_ok=True)


@contextmanager
def run_lock(out: str | Path, log: Callable[[str], None] | None = None) -> Iterator[dict]:
    """Hold the lock of run folder ``out`` (created if absent) for the block.

    Released when the block ends, by an exception or ``KeyboardInterrupt`` too.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: is a file; a run folder must be a directory (choose another --out)")
    out.mkdir(parents=True, exist_ok=True)
    mine = acquire(out, log)
    try:
        yield mine
    finally:
        release(out, mine)
