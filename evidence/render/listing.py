"""The PDF's fixed-width listings: a table, or the traceability matrix, as lines of text.

WeasyPrint lays out a table cell by cell (about 1 ms a cell); a listing's row is one text
run. :func:`~.context.build_context` gives the PDF a listing for the long tables of the
appendix (more than ``context.LONG_TABLE_ROWS`` rows, up to ``--max-rows``), the file list
and the traceability matrix (:func:`matrix_listing`); every table of the body stays a table. The
templates print a listing as one cell of lines under a header row repeated on every page
(``templates/listing.html``).

Presentation only: no file I/O.
"""

from __future__ import annotations

import re
import unicodedata

#: the widest line (characters) a listing may have: the A4 text width (180 mm) in 7 pt DejaVu Sans
#: Mono (0.602 em per character), less the cell padding and a margin
LISTING_MAX_CHARS = 116
LISTING_GAP = "  "


def _one_cell_each(text: str) -> bool:
    """Whether every character of ``text`` takes exactly one column of a monospace font.

    Not so: control and format characters (line breaks, tabs, zero-width spaces), marks
    that combine with the previous character, and East Asian wide characters (two
    columns, from a fallback font). A table holding any of them stays a table.
    """
    return all(ch.isprintable() and not unicodedata.category(ch).startswith("M")
               and unicodedata.east_asian_width(ch) not in ("W", "F") for ch in text)


def _is_number(cell: str) -> bool:
    try:
        float(cell.replace(" ", ""))  # fmt_value groups thousands with a space
    except ValueError:
        return False
    return True


def listing_view(columns: list[str], rows: list[list[str]], max_chars: int = LISTING_MAX_CHARS) -> dict | None:
    """A table as fixed-width text lines, for the PDF's long listings; None when it does not fit.

    ``columns``: n header labels; ``rows``: formatted cells (strings, as :func:`table_view`
    makes them), at most n per row. Columns are as wide as their widest cell (header
    included) and two spaces apart; a column whose every cell is a number (or ``null``)
    is right-aligned. When that is wider than ``max_chars``, labels wider than their
    column's cells are wrapped (at spaces, and after ``_``, ``/`` and ``-``) over
    several header lines, bottom-aligned, and the columns are as wide as their widest
    cell or label word. Returns ``{"header": str (lines joined by newlines), "lines":
    [str], "truncated": "", "note": ""}`` (the last two for the caller to fill in, as for
    a table), or None when a line would still exceed ``max_chars`` characters or a cell
    holds a character that is not one monospace column wide (:func:`_one_cell_each`;
    the caller keeps the table). A PDF lays out one text run per line instead of one per
    cell, several times faster for listings of hundreds of rows, and the columns stay
    aligned.
    """
    n = len(columns)
    labels = [str(c) for c in columns]
    body = [[str(c) for c in r] + [""] * (n - len(r)) for r in rows]
    if any(len(r) != n for r in body) or not all(_one_cell_each(c) for r in [labels] + body for c in r):
        return None
    data = [max([len(r[j]) for r in body] + [0]) for j in range(n)]
    widths = [max(d, len(lab)) for d, lab in zip(data, labels)]
    header_lines = [labels]
    if _line_width(widths) > max_chars:  # labels over several lines, as narrow as their words allow
        wrapped = [_wrap_label(lab, d) for lab, d in zip(labels, data)]
        widths = [max([d] + [len(x) for x in w]) for d, w in zip(data, wrapped)]
        depth = max(len(w) for w in wrapped)
        header_lines = [[(w[i - (depth - len(w))] if i >= depth - len(w) else "") for w in wrapped]
                        for i in range(depth)]
    if _line_width(widths) > max_chars:
        return None
    numeric = [all(_is_number(r[j]) or r[j] in ("", "null") for r in body) and len(body) > 0 for j in range(n)]

    def line(r: list[str]) -> str:
        return LISTING_GAP.join(c.rjust(w) if num else c.ljust(w)
                                for c, w, num in zip(r, widths, numeric)).rstrip()

    return {"header": "\n".join(line(h) for h in header_lines), "lines": [line(r) for r in body],
            "truncated": "", "note": ""}


def table_listing(view: dict, max_chars: int = LISTING_MAX_CHARS) -> dict | None:
    """:func:`listing_view` of a :func:`table_view` result, with its truncation and note; None as there."""
    listing = listing_view(view["columns"], view["rows"], max_chars)
    if listing:
        listing.update(truncated=view["truncated"], note=view["note"])
    return listing


def _line_width(widths: list[int]) -> int:
    return sum(widths) + len(LISTING_GAP) * (len(widths) - 1)


def _wrap_label(label: str, width: int) -> list[str]:
    """``label`` in lines of at most ``width`` characters, or of its longest piece if that is longer.

    A label breaks at its spaces and, inside a word, after ``_``, ``/`` and ``-`` (which
    stay on the line they end).
    """
    pieces = [(i > 0 and j == 0, p) for i, word in enumerate(label.split())
              for j, p in enumerate(x for x in re.split(r"(?<=[_/-])(?=.)", word) if x)]
    width = max([width] + [len(p) for _, p in pieces])
    lines: list[str] = []
    for spaced, p in pieces:
        joined = (" " if spaced else "") + p
        if lines and len(lines[-1]) + len(joined) <= width:
            lines[-1] += joined
        else:
            lines.append(p)
    return lines or [""]


def matrix_listing(numbers: list[int], rows: list[dict], max_chars: int = LISTING_MAX_CHARS) -> dict | None:
    """The traceability matrix as fixed-width text lines, for the PDF; None when it does not fit.

    ``numbers``: the item column numbers (E1, E2, ...) in column order; ``rows``: the
    matrix rows in phase order, each ``{"objective", "cells": [bool] per column, "n"}``
    as :func:`build_context` makes them. Each objective is one line (its id, a mark
    under each item column it is tagged to, its item count); a line naming the phase
    opens each run of objectives of one phase, in place of a phase column. Returns
    ``{"header": str, "lines": [{"text", "kind"}]}`` (kind ``phase``, ``gap`` for an
    objective without evidence, or ``row``). Why: as a table the matrix is a thousand
    cells, each laid out on its own, about 0.4 s of the demo PDF; as lines it is about fifty.
    """
    label = max([len("Objective")] + [len(r["objective"].id) + 1 for r in rows])  # +1: the "*" of anticipated
    width = max([3] + [len(f"E{n}") for n in numbers])
    count = max([1] + [len(str(r["n"])) for r in rows])

    def line(head: str, cols: list[str], tail: str) -> str:
        return (head.ljust(label) + "  " + " ".join(c.rjust(width) for c in cols) + "  " + tail.rjust(count)).rstrip()

    header = line("Objective", [f"E{n}" for n in numbers], "#")
    if len(header) > max_chars or any(not _one_cell_each(r["objective"].id) for r in rows):
        return None
    lines, phase = [], None
    for r in rows:
        o = r["objective"]
        if o.phase != phase:
            phase = o.phase
            lines.append({"text": str(phase), "kind": "phase"})
        lines.append({"text": line(o.id + ("*" if o.anticipated else ""), ["\u25cf" if c else "" for c in r["cells"]],
                                   str(r["n"])), "kind": "gap" if r["n"] == 0 else "row"})
    return {"header": header, "lines": lines}
