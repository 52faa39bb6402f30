"""The one table printer of the benchmark scripts (a header, a rule, aligned columns)."""

from __future__ import annotations

from typing import Sequence


def print_table(columns: Sequence[str], rows: Sequence[Sequence[str]], note: str = "Timings were measured on a "
                "shared machine (see load averages); treat them as noisy.") -> None:
    """Print ``rows`` (cells as text) under ``columns``, left-aligned, then ``note``."""
    table = [list(columns)] + [list(r) for r in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(columns))]
    for i, r in enumerate(table):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))
        if i == 0:
            print("  ".join("-" * w for w in widths))
    if note:
        print(note)
