"""Run one call in a forked child process while the caller goes on (the PDF beside the HTML).

Laying the PDF out is single threaded and takes most of a render; on Linux the render
forks it off, writes the HTML in the meantime on the other core, and collects the
result. The child inherits everything already imported and loaded (no second start-up),
and it leaves with ``os._exit``: the few hundred MB of layout objects are never walked
by the garbage collector, which in-process costs about half a second per dossier
(benchmarks/render.py). Elsewhere (macOS, Windows, where forking a process that may
hold threads is unsafe or impossible) the call simply runs in-process when waited on.
"""

from __future__ import annotations

import gc
import os
import pickle
import signal
import sys
import traceback
from typing import Any, Callable

#: forking is used on Linux only; set EVIDENCE_RENDER_INPROCESS=1 to run in-process anyway
FORK = sys.platform.startswith("linux") and hasattr(os, "fork")


def _error_payload(e: BaseException) -> bytes:
    """``e`` pickled for the parent; one that does not survive the round trip goes as its text."""
    try:
        payload = pickle.dumps((False, e))
        pickle.loads(payload)
        return payload
    except Exception:  # noqa: BLE001 - e.g. an exception whose __init__ wants other arguments
        from ..errors import UserError

        kind = UserError if isinstance(e, UserError) else RuntimeError
        return pickle.dumps((False, kind(f"{e}" if kind is UserError else traceback.format_exc())))


class ChildDied(RuntimeError):
    """The child process ended without a result (killed by a signal, out of memory)."""


class Job:
    """``fn(*args)`` started now; :meth:`result` waits for it and returns its value or raises its error.

    The error raised in the child (a :class:`~evidence.errors.UserError`, a
    ``KeyboardInterrupt``...) is raised again in the caller. A job not waited on is
    killed by :meth:`cancel` (call it in a ``finally``), so that an interrupted render
    leaves no process behind.
    """

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self._fn, self._args = fn, args
        self._pid: int | None = None
        self._fd: int | None = None
        if FORK and os.environ.get("EVIDENCE_RENDER_INPROCESS") != "1":
            self._start()

    def _start(self) -> None:
        r, w = os.pipe()
        for stream in (sys.stdout, sys.stderr):  # or the child would print the parent's buffer again
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        pid = os.fork()
        if pid == 0:  # the child: never returns
            code = 0
            try:
                os.close(r)
                signal.signal(signal.SIGINT, signal.default_int_handler)
                gc.disable()  # nothing is collected before os._exit frees it all at once
                try:
                    payload = pickle.dumps((True, self._fn(*self._args)))
                except BaseException as e:  # noqa: BLE001 - every error goes back to the parent
                    payload = _error_payload(e)
                with os.fdopen(w, "wb") as f:
                    f.write(payload)
            except BaseException:  # noqa: BLE001
                code = 1
            finally:
                os._exit(code)
        os.close(w)
        self._pid, self._fd = pid, r

    def result(self) -> Any:
        """The call's return value (waiting for the child); its exception is raised here."""
        if self._pid is None:
            return self._fn(*self._args)
        with os.fdopen(self._fd, "rb") as f:
            self._fd = None
            data = f.read()
        _, status = os.waitpid(self._pid, 0)
        self._pid = None
        if not data:
            why = (f"killed by signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status)
                   else f"exit status {os.WEXITSTATUS(status)}")
            raise ChildDied(f"the PDF layout process ended without a result ({why})")
        ok, value = pickle.loads(data)  # our own child's bytes, through a pipe only it and we hold
        if ok:
            return value
        raise value

    def cancel(self) -> None:
        """Kill the child if it still runs (no-op after :meth:`result`)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self._pid is not None:
            try:
                os.kill(self._pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(self._pid, 0)
            self._pid = None
