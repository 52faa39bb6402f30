"""Run one call in a child process while the caller goes on (the PDF beside the HTML).

Laying the PDF out is single threaded and takes most of a render; on Linux the render
starts it in a child forked by :mod:`multiprocessing` (the "fork" context: the child
inherits everything already imported, no second start-up), writes the HTML meanwhile on
the other core and collects the result through a pipe. The child ends with
``os._exit`` (multiprocessing's way for a forked child), so the few hundred MB of
layout objects are never walked by the garbage collector, which in-process costs about
half a second per dossier. Elsewhere (macOS, Windows), with ``EVIDENCE_RENDER_INPROCESS``
set, or when no child can be started, the call simply runs in-process when waited on.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import signal
import sys
import traceback
from contextlib import contextmanager
from typing import Any, Callable, Iterator

from ..errors import UserError

#: forking is used on Linux only; set EVIDENCE_RENDER_INPROCESS=1 to run in-process anyway
FORK = sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def in_process() -> bool:
    """Whether jobs run in-process: not on Linux, or ``EVIDENCE_RENDER_INPROCESS`` set to 1/true/yes."""
    return not FORK or os.environ.get("EVIDENCE_RENDER_INPROCESS", "").strip().lower() in ("1", "true", "yes")


class ChildDied(UserError):
    """The child process ended without a result (killed by a signal, most likely out of memory)."""


class RemoteTraceback(Exception):
    """The child's traceback, attached as ``__cause__`` of the error raised again in the parent."""

    def __init__(self, tb: str) -> None:
        super().__init__(tb)
        self.tb = tb

    def __str__(self) -> str:
        return "\n\n(in the PDF layout process)\n" + self.tb


@contextmanager
def signals_held() -> Iterator[None]:
    """Block SIGINT and SIGTERM in this thread for the block; pending ones arrive after it."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _child(conn, fn: Callable[..., Any], args: tuple) -> None:
    """The child's body: ``fn(*args)``, its value or its error (with the traceback) sent back."""
    gc.disable()  # nothing is collected before the process ends and frees it all at once
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        message = (True, fn(*args), "")
    except BaseException as e:  # noqa: BLE001 - every error goes back to the parent
        message = (False, e, traceback.format_exc())
    try:
        conn.send(message)
    except Exception:  # noqa: BLE001 - an error or value that does not pickle: send its text
        ok, value, tb = message
        kind = UserError if isinstance(value, UserError) else RuntimeError
        conn.send((False, kind(str(value) if kind is UserError else f"{type(value).__name__}: {value}"), tb))
    finally:
        conn.close()


class Job:
    """``fn(*args)`` started now; :meth:`result` waits for it and returns its value or raises its error.

    The error raised in the child (a :class:`~evidence.errors.UserError`, a
    ``KeyboardInterrupt``...) is raised again in the caller, with the child's traceback
    as its cause. A job not waited on is ended by :meth:`cancel` (call it in a
    ``finally``), so that an interrupted render leaves no process behind.
    """

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self._fn, self._args = fn, args
        self._proc = None
        self._conn = None
        if in_process():
            return
        ctx = multiprocessing.get_context("fork")
        for stream in (sys.stdout, sys.stderr):  # or the child would print the parent's buffer again
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        receive, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(send, fn, args), daemon=True, name="evidence-pdf")
        try:
            with signals_held():  # no interrupt between the fork and knowing the child
                proc.start()
        except OSError:  # no memory or processes left for a fork: run in-process instead
            receive.close()
            send.close()
            return
        send.close()
        self._proc, self._conn = proc, receive

    @property
    def pid(self) -> int | None:
        """The child's process id (None: the call runs in-process)."""
        return self._proc.pid if self._proc is not None else None

    def result(self) -> Any:
        """The call's return value (waiting for the child); its exception is raised here."""
        if self._proc is None:
            return self._fn(*self._args)
        try:
            ok, value, tb = self._conn.recv()
        except EOFError:  # the child ended without sending anything
            self._proc.join()
            code = self._proc.exitcode
            self._close()
            if code is not None and code < 0:
                raise ChildDied(f"the PDF layout process was killed by signal {-code}"
                                + (" (most likely out of memory; render with --no-pdf, or with more memory)"
                                   if -code == signal.SIGKILL else "")) from None
            raise ChildDied(f"the PDF layout process ended without a result (exit status {code})") from None
        self._proc.join()
        self._close()
        if ok:
            return value
        if tb:
            value.__cause__ = RemoteTraceback(tb)
        raise value

    def cancel(self) -> None:
        """End the child if it still runs (no-op after :meth:`result`)."""
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join()
            self._close()

    def _close(self) -> None:
        if self._conn is not None:
            self._conn.close()
        if self._proc is not None:
            self._proc.close()
        self._proc = self._conn = None
