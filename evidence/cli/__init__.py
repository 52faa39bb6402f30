"""The ``evidence`` command line (presentation layer only: parse, call, print, exit code).

Exit codes: 0 success, 1 a check failed (gate, verify), 2 bad input (the message names
the file / field), 3 an unexpected failure (a bug: traceback printed), 130 interrupted
(rerun the same command to resume).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from .. import __version__
from ..errors import UserError

#: command modules, each adding its sub-commands with ``add_commands(subparsers)``, in help order
COMMAND_MODULES = ("evidence.cli.run", "evidence.cli.bundle", "evidence.cli.data", "evidence.cli.training",
                   "evidence.cli.model", "evidence.cli.monitor", "evidence.cli.signing", "evidence.cli.summary",
                   "evidence.cli.seeds", "evidence.cli.diff", "evidence.cli.argument", "evidence.cli.review")


def build_parser() -> argparse.ArgumentParser:
    """The ``evidence`` argument parser with every command module's sub-commands."""
    p = argparse.ArgumentParser(prog="evidence", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"evidence {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``evidence`` console script."""
    from ..escape import TerminalSafeStream

    parser = build_parser()
    args = parser.parse_args(argv)
    # every byte printed from here on is escaped for the terminal (names from a bundle are input)
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = TerminalSafeStream(sys.stdout), TerminalSafeStream(sys.stderr)
    previous = _sigterm_as_interrupt()
    _SIGNALLED["term"] = False
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    except OSError as e:
        if _was_interrupted(e):
            print("interrupted; run the same command again to resume", file=sys.stderr)
            return 130
        if e.filename is not None or _environment_error(e) is not None:
            # a path the user named cannot be read or written (permissions, read-only or full disk,
            # a missing folder), or a library's write failed for want of space: the environment, not a bug
            print(f"error: {_os_error_text(e)}", file=sys.stderr)
            return 2
        return _bug()
    except Exception as e:  # a bug, not bad input: show it, but never exit 1 ("a check failed")
        if _was_interrupted(e):
            # a signal to the process group also kills DataLoader workers, and torch then
            # reports the dead worker instead of the interruption itself
            print("interrupted; run the same command again to resume", file=sys.stderr)
            return 130
        cause = _environment_error(e)
        if cause is not None:  # e.g. a library wrapping the full disk it met into its own error
            print(f"error: {_os_error_text(cause)}", file=sys.stderr)
            return 2
        return _bug()
    finally:
        sys.stdout, sys.stderr = streams
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _environment_error(exc: BaseException) -> OSError | None:
    """The OSError in ``exc``'s chain (itself first) whose errno is a write failure of the
    environment (:data:`~evidence.fsutil.WRITE_ERRNOS`: full disk, quota, size limit,
    read-only, permissions, name too long, too many open files), or None."""
    from ..fsutil import WRITE_ERRNOS

    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        if isinstance(cur, OSError) and cur.errno in WRITE_ERRNOS:
            return cur
        cur = cur.__cause__ or cur.__context__
    return None


def _os_error_text(e: OSError) -> str:
    """``PATH: reason (ERRNO); advice`` for an OSError (a phrase in place of the path when it names none)."""
    import errno

    from ..fsutil import WRITE_ERRNOS, os_error_reason

    if e.filename is not None:
        where = e.filename
    elif e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS):
        where = "a file could not be written"
    else:
        where = "a file operation failed"
    advice = WRITE_ERRNOS.get(e.errno) if isinstance(e.errno, int) else None
    return f"{where}: {os_error_reason(e)}" + (f"; {advice}" if advice else "")


def _bug() -> int:
    import traceback

    traceback.print_exc()
    print("error: unexpected failure (a bug in evidence); please report the traceback above", file=sys.stderr)
    return 3


_SIGNALLED = {"term": False}


def _raise_interrupt(signum, frame):
    _SIGNALLED["term"] = True
    raise KeyboardInterrupt


def _was_interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is the aftermath of an interruption (SIGTERM received, or a
    KeyboardInterrupt / a worker killed by SIGINT or SIGTERM in its cause chain)."""
    if _SIGNALLED["term"]:
        return True
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, KeyboardInterrupt):
            return True
        text = str(seen)
        if "DataLoader worker" in text and ("Terminated" in text or "Interrupt" in text):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def _sigterm_as_interrupt():
    """Make SIGTERM (kill, a CI timeout) stop a command like Ctrl-C; returns the previous handler.

    None when no handler can be installed (not the main thread).
    """
    try:
        return signal.signal(signal.SIGTERM, _raise_interrupt)
    except ValueError:  # signal handlers can only be set from the main thread
        return None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
