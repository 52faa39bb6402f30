"""The one progress helper: a redrawn bar on a terminal, plain throttled lines in CI logs.

Long work reports ``done/total``, rate and ETA. On a TTY the line is redrawn in place;
anywhere else (CI logs, files, pipes) a line is printed at most every ``every_s``
seconds, plus the first and the last, so logs stay short and readable.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, Iterable, Iterator, TextIO, TypeVar

T = TypeVar("T")


def format_progress(desc: str, done: int, total: int | None, elapsed_s: float, unit: str = "") -> str:
    """``desc 12/40 (3.1 unit/s, ETA 9s)``; ``total`` None gives no ETA."""
    rate = done / max(elapsed_s, 1e-9)
    of = f"/{total}" if total else ""
    eta = f", ETA {(total - done) / rate:.0f}s" if total and rate > 0 and done < total else ""
    u = f" {unit}" if unit else ""
    return f"{desc} {done}{of}{u} ({rate:.1f}{u}/s{eta})".strip()


def throttled(log: Callable[[str], None], every_s: float = 5.0,
              final: Callable[[str], bool] = lambda m: m.startswith("done")) -> Callable[[str], None]:
    """A callback passing on the first message, ``final`` ones and at most one per ``every_s``."""
    last: list[float | None] = [None]

    def cb(msg: str) -> None:
        now = time.monotonic()
        if last[0] is None or now - last[0] >= every_s or final(msg):
            last[0] = now
            log(msg)

    return cb


def line_printer(stream: TextIO | None = None, every_s: float = 5.0) -> Callable[[str], None]:
    """A message callback: redraws one line on a TTY, else prints throttled plain lines."""
    stream = stream if stream is not None else sys.stderr
    if hasattr(stream, "isatty") and stream.isatty():
        width = [0]

        def redraw(msg: str) -> None:
            stream.write("\r" + msg.ljust(width[0]))
            width[0] = max(width[0], len(msg))
            if msg.startswith("done"):
                stream.write("\n")
            stream.flush()

        return redraw
    return throttled(lambda m: (stream.write(m + "\n"), stream.flush()), every_s)


def track(iterable: Iterable[T], total: int | None = None, desc: str = "", every_s: float = 2.0,
          log: Callable[[str], None] | None = None, unit: str = "") -> Iterator[T]:
    """Yield from ``iterable``, reporting count, rate and ETA through ``log`` at most every ``every_s``."""
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    log = log or line_printer(every_s=every_s)
    start = last = time.monotonic()
    n = 0
    for x in iterable:
        yield x
        n += 1
        now = time.monotonic()
        if now - last >= every_s or (total is not None and n == total):
            last = now
            log(format_progress(desc, n, total, now - start, unit))
