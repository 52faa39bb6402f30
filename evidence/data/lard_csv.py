"""LARD metadata CSV text: one file read into rows, and the layout written.

:func:`read_metadata_csv` reads one ``metadata_<source>_<split>.csv`` (or LARD v1 CSV):
UTF-8 (a BOM allowed), ``;`` or ``,`` separated (whichever the header line uses more),
quoted cells holding line breaks or base64 images; it tells LARD v1 from LARDv2 by the
corner columns of the header (:mod:`evidence.data.lard`). A defect is reported with the
file, the line and the column where it is - a duplicate or missing column, a row of the
wrong length, a stray quote that swallowed the following lines - and the file or row is
skipped. :func:`format_lard_csv` writes rows back in the same layout.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from .lard import REQUIRED_COLUMNS, V1_CORNER_COLUMNS, V2_COLUMNS, V2_CORNER_COLUMNS, ProblemCollector


def _detect_version(header: Sequence[str], file: str, col: ProblemCollector) -> str | None:
    hs = set(header)
    missing_req = [c for c in REQUIRED_COLUMNS if c not in hs]
    v2_missing = [c for c in V2_CORNER_COLUMNS if c not in hs]
    v1_missing = [c for c in V1_CORNER_COLUMNS if c not in hs]
    version = "v2" if not v2_missing else ("v1" if not v1_missing else None)
    if missing_req:
        col.add(file, 1, None, f"missing required column(s) {', '.join(missing_req)} "
                               f"(header has: {', '.join(header) or 'nothing'})")
    if version is None:
        # name the set the file most resembles
        want = v1_missing if len(v1_missing) < len(v2_missing) else v2_missing
        kind = "LARD v1" if want is v1_missing else "LARDv2"
        col.add(file, 1, None, f"missing corner column(s) {', '.join(want)} ({kind} corners "
                               f"{', '.join(V1_CORNER_COLUMNS if want is v1_missing else V2_CORNER_COLUMNS)})")
    if missing_req or version is None:
        return None
    return version


def read_metadata_csv(path: Path, col: ProblemCollector):
    """Rows of one CSV as ``[(line, {column: cell})]``, its header and version (``"v1"`` / ``"v2"``).

    ``line``: the 1-based CSV line the row ends on. Defects go to ``col``; when the file
    cannot be used at all the rows are None (and the version ``""``).
    """
    try:
        text = path.read_bytes().decode("utf-8-sig")  # no newline translation: csv does it
    except UnicodeDecodeError as e:
        col.add(path.name, None, None, f"not UTF-8 text: {e}")
        return None, [], ""
    except OSError as e:
        col.add(path.name, None, None, f"cannot read: {e.strerror or e}")
        return None, [], ""
    first = text.split("\n", 1)[0]
    delim = ";" if first.count(";") >= first.count(",") and ";" in first else ","
    # base64 image cells are long; the stdlib default (128 KiB) would reject them
    csv.field_size_limit(max(csv.field_size_limit(), 1 << 30))
    # newline="": the csv module handles \r\n and newlines inside quoted cells itself
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delim)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        col.add(path.name, 1, None, "empty file (expected a header line)")
        return None, [], ""
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        col.add(path.name, 1, None, f"duplicate column(s) {', '.join(dup)}")
        return None, header, ""
    version = _detect_version(header, path.name, col)
    if version is None:
        return None, header, ""
    recs = []
    start = reader.line_num + 1  # first line of the record being read
    try:
        for cells in reader:
            line = reader.line_num
            first, start = start, line + 1
            if not cells or all(not c.strip() for c in cells):
                continue
            if line > first and (len(cells) != len(header) or _swallowed_row(cells, len(header), delim)):
                # a stray quote opened on `first` and ran to a closing (or another stray) quote
                col.add(path.name, first, _multiline_column(cells, header),
                        _unbalanced_quote(first, line))
                continue
            if len(cells) != len(header):
                col.add(path.name, line, None, f"{len(cells)} cells, expected {len(header)} "
                                               f"(separator {delim!r})")
                continue
            recs.append((line, dict(zip(header, cells))))
    except csv.Error as e:
        if reader.line_num > start:  # end of file inside a quoted cell
            col.add(path.name, start, None, _unbalanced_quote(start, reader.line_num) + f" ({e})")
        else:
            col.add(path.name, reader.line_num, None, f"CSV syntax error: {e}")
    return recs, header, version


def _unbalanced_quote(first: int, last: int) -> str:
    return (f"unbalanced quote: a quoted cell opens on this line and runs to line {last}, swallowing "
            f"lines {first}-{last} (in a CSV a '\"' inside a cell is written '\"\"' in a quoted cell)")


def _swallowed_row(cells: Sequence[str], n_columns: int, delim: str) -> bool:
    """True when a cell holds a whole row after a line break (a quoted cell may hold a short line break)."""
    return any(ln.count(delim) >= n_columns - 1 for c in cells for ln in c.splitlines()[1:])


def _multiline_column(cells: Sequence[str], header: Sequence[str]) -> str | None:
    """The column of the first cell holding a line break (where the stray quote opened)."""
    at = next((i for i, c in enumerate(cells) if "\n" in c or "\r" in c), None)
    return header[at] if at is not None and at < len(header) else None


def format_lard_csv(rows: Iterable[Mapping[str, Any]], columns: Sequence[str] = V2_COLUMNS,
                    delimiter: str = ";") -> str:
    """CSV text in the LARD layout: a header of ``columns`` then one line per row.

    Missing cells are written empty; floats with ``repr`` precision (so reading
    back gives the identical float64).
    """
    buf = io.StringIO()
    w = csv.writer(buf, delimiter=delimiter, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow(["" if r.get(c) is None else (repr(float(r[c])) if isinstance(r[c], float) else r[c])
                    for c in columns])
    return buf.getvalue()
