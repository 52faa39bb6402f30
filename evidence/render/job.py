"""Run one call in a forked child process while the caller goes on (the PDF beside the HTML).

Laying the PDF out is single threaded and takes most of a render; on Linux the render
forks it off, writes the HTML in the meantime on the other core, and collects the
result. The child inherits everything already imported and loaded (no second start-up),
and it leaves with ``os._exit``: the few hundred MB of layout objects are never walked
by the garbage collector, which in-process costs about half a second per dossier
(benchmarks/render.py). Elsewhere (macOS, Windows, where forking a process that may
hold threads is unsafe or impossible), or when the fork itself fails, the call simply
runs in-process when waited on.
"""

from __future__ import annotations

import gc
import os
import pickle
import signal
import sys
import traceback
from contextlib import contextmanager
from typing import Any, Callable, Iterator

from ..errors import UserError

#: forking is used on Linux only; set EVIDENCE_RENDER_INPROCESS=1 to run in-process anyway
FORK = sys.platform.startswith("linux") and hasattr(os, "fork")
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


def _die_with_parent(parent: int) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (a parent killed outright)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # no prctl: the parent's cancel() still kills us
        pass
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _error_payload(e: BaseException) -> bytes:
    """``e`` and its traceback pickled for the parent; one that does not survive the round trip goes as its text."""
    tb = traceback.format_exc()
    try:
        payload = pickle.dumps((False, e, tb))
        pickle.loads(payload)
        return payload
    except Exception:  # noqa: BLE001 - e.g. an exception whose __init__ wants other arguments
        kind = UserError if isinstance(e, UserError) else RuntimeError
        return pickle.dumps((False, kind(str(e) if kind is UserError else f"{type(e).__name__}: {e}"), tb))


class Job:
    """``fn(*args)`` started now; :meth:`result` waits for it and returns its value or raises its error.

    The error raised in the child (a :class:`~evidence.errors.UserError`, a
    ``KeyboardInterrupt``...) is raised again in the caller, with the child's traceback
    as its cause. A job not waited on is killed by :meth:`cancel` (call it in a
    ``finally``), so that an interrupted render leaves no process behind; a child whose
    parent is killed outright is killed with it.
    """

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self._fn, self._args = fn, args
        self._pid: int | None = None
        self._fd: int | None = None
        if not in_process():
            try:
                self._start()
            except BaseException:  # an interrupt delivered as the fork's bookkeeping ends
                self.cancel()
                raise

    def _start(self) -> None:
        for stream in (sys.stdout, sys.stderr):  # or the child would print the parent's buffer again
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        parent = os.getpid()
        with signals_held():  # no interrupt between the fork and the bookkeeping of its pid
            r, w = os.pipe()
            try:
                pid = os.fork()
            except OSError:  # no memory or processes left for a fork: run in-process instead
                os.close(r)
                os.close(w)
                return
            if pid == 0:
                self._child(r, w, parent)  # never returns
            os.close(w)
            self._pid, self._fd = pid, r

    def _child(self, r: int, w: int, parent: int) -> None:
        code = 0
        try:
            os.close(r)
            _die_with_parent(parent)
            signal.signal(signal.SIGINT, signal.default_int_handler)
            gc.disable()  # nothing is collected before os._exit frees it all at once
            signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)
            try:
                payload = pickle.dumps((True, self._fn(*self._args), ""))
            except BaseException as e:  # noqa: BLE001 - every error goes back to the parent
                payload = _error_payload(e)
            with os.fdopen(w, "wb") as f:
                f.write(payload)
        except BaseException:  # noqa: BLE001
            code = 1
        finally:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except BaseException:  # noqa: BLE001
                    pass
            os._exit(code)

    def result(self) -> Any:
        """The call's return value (waiting for the child); its exception is raised here."""
        if self._pid is None:
            return self._fn(*self._args)
        with os.fdopen(self._fd, "rb") as f:
            self._fd = None
            data = f.read()
        with signals_held():  # the pid is reaped and forgotten together
            _, status = os.waitpid(self._pid, 0)
            self._pid = None
        if not data:
            if os.WIFSIGNALED(status):
                raise ChildDied(f"the PDF layout process was killed by signal {os.WTERMSIG(status)}"
                                + (" (most likely out of memory; render with --no-pdf, or with more memory)"
                                   if os.WTERMSIG(status) == signal.SIGKILL else ""))
            raise ChildDied(f"the PDF layout process ended without a result (exit status {os.WEXITSTATUS(status)})")
        ok, value, tb = pickle.loads(data)  # our own child's bytes, through a pipe only it and we hold
        if ok:
            return value
        if tb:
            value.__cause__ = RemoteTraceback(tb)
        raise value

    def cancel(self) -> None:
        """Kill the child if it still runs (no-op after :meth:`result`)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self._pid is not None:
            with signals_held():
                try:
                    os.kill(self._pid, signal.SIGKILL)
                    os.waitpid(self._pid, 0)
                except (ProcessLookupError, ChildProcessError):
                    pass
                self._pid = None
