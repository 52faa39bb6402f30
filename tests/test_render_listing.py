"""The PDF's long listings (fixed-width lines), its tables, and the forked PDF job."""

import os
import signal

import pypdf
import pytest

from conftest import bundle_from, make_item
from evidence.errors import UserError
from evidence.render import render_bundle
from evidence.bundle.store import read_bundle
from evidence.render import render_html
from evidence.render.listing import LISTING_MAX_CHARS, listing_view, matrix_listing
from evidence.render.job import FORK, ChildDied, Job, RemoteTraceback


def test_listing_aligns_columns_and_right_aligns_numbers():
    v = listing_view(["atom", "class", "CV"], [["0", "stylistic", "0.33"], ["117", "contentful", "1 234"],
                                               ["2", "x", "null"]])
    # widths 4, 10, 5 (the widest cell or label), two spaces apart; numbers (and null) right-aligned
    assert v["header"] == "atom  class          CV"
    assert v["lines"] == ["   0  stylistic    0.33", " 117  contentful  1 234", "   2  x            null"]


def test_listing_short_rows_padded_and_refusals():
    short = listing_view(["a", "b"], [["1"]])
    assert (short["header"], short["lines"]) == ("a  b", ["1"])  # trailing blanks dropped
    assert listing_view(["a"], [["x" * (LISTING_MAX_CHARS + 1)]]) is None  # wider than the page
    assert listing_view(["a", "b"], [["x" * 60, "y" * 56]], max_chars=118) is not None  # 60 + 2 + 56 = 118
    assert listing_view(["a", "b"], [["x" * 60, "y" * 57]], max_chars=118) is None
    for odd in ("two\nlines", "a\rb", "a\u2028b", "tab\there", "zero\u200bwidth", "e\u0301", "\u6f22\u5b57",
                "\x0c"):
        assert listing_view(["a"], [[odd]]) is None, repr(odd)  # not one monospace column per character
    assert listing_view(["a"], [["λ = 0.5 ± 0.1"]]) is not None  # Greek and symbols are one column each
    assert listing_view(["a", "b"], [["1", "2", "3"]]) is None  # more cells than columns


def test_listing_wraps_long_labels_when_the_line_would_not_fit():
    cols = ["lambda (summed BCE)", "atoms selected", "KKT violation / n", "threshold_above_far", "name"]
    row = ["0.1", "187", "8.951e-10", "5", "xplane"]
    assert listing_view(cols, [row])["header"] == "  ".join(cols)  # fits: one header line, as before
    v = listing_view(cols, [row], max_chars=50)
    head = v["header"].split("\n")
    # labels wrapped at spaces and after "_", bottom-aligned over their columns
    assert head == [" lambda                  KKT",
                    "(summed     atoms  violation  threshold_",
                    "   BCE)  selected        / n   above_far  name"]
    assert v["lines"] == ["    0.1       187  8.951e-10           5  xplane"]
    width = max(len(x) for x in head + v["lines"])
    assert width <= 50
    # each column's label ends where its cells end (numbers right-aligned under them)
    assert head[-1].index("selected") + len("selected") == v["lines"][0].index("187") + 3
    assert listing_view(cols, [row], max_chars=40) is None  # still too wide: the table stays


def _pdf_tags(path) -> list[str]:
    """The structure types of the PDF's tag tree (/Table, /TR, /TD...), in document order."""
    reader = pypdf.PdfReader(path)
    out = []

    def walk(node):
        node = node.get_object() if hasattr(node, "get_object") else node
        if isinstance(node, list):
            for k in node:
                walk(k)
        elif isinstance(node, dict):
            if "/S" in node:
                out.append(str(node["/S"]))
            if "/K" in node:
                walk(node["/K"])

    walk(reader.trailer["/Root"]["/StructTreeRoot"])
    return out


def test_pdf_appendix_prints_long_tables_as_listings_and_html_keeps_tables(tmp_path):
    rows = [[i, round(0.001 * i * i, 4), "stylistic" if i % 3 else "contentful"] for i in range(40)]
    wide = [[i, "w" * 70, "v" * 60] for i in range(12)]
    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"],
                       tables=[{"title": "Per-atom listing", "columns": ["atom", "rate", "class"], "rows": rows,
                                "note": "Rates per token of the test split."},
                               {"title": "Too wide to list", "columns": ["i", "w", "v"], "rows": wide}])]
    root = bundle_from(tmp_path, items)
    render_bundle(root)
    html = (root / "dossier.html").read_text()
    assert "<td>39</td>" in html and 'class="listing"' not in html  # the HTML keeps real tables
    text = "\n".join(p.extract_text(extraction_mode="layout") for p in pypdf.PdfReader(root / "dossier.pdf").pages)
    assert "  39  1.521  contentful" in text and "atom   rate  class" in text  # numbers right-aligned
    assert "Rates per token of the test split." in text
    # the wide one stays a table: its 70-character cells wrap, so no row is one line
    assert "wwwwwwwwww" in text and "w" * 70 not in text
    # a listing cut at --max-rows says so, as the table would
    render_bundle(root, force=True, max_rows=30)
    text = "\n".join(p.extract_text() for p in pypdf.PdfReader(root / "dossier.pdf").pages)
    assert "First 30 of 40 rows shown; every row is in items/ksvd.fit.json" in " ".join(text.split())


class _Obj:
    def __init__(self, id, phase, anticipated=False):
        self.id, self.phase, self.anticipated = id, phase, anticipated


def test_matrix_listing_puts_each_mark_under_its_column():
    rows = [{"objective": _Obj("DA-02", "requirements"), "cells": [False, True, False, True], "n": 2},
            {"objective": _Obj("DM-07", "data", anticipated=True), "cells": [False] * 4, "n": 0},
            {"objective": _Obj("DM-08", "data"), "cells": [True, False, False, False], "n": 1}]
    v = matrix_listing([1, 2, 9, 10], rows)
    assert [(l["kind"], l["text"].split()[0]) for l in v["lines"]] == [
        ("phase", "requirements"), ("row", "DA-02"), ("phase", "data"), ("gap", "DM-07*"), ("row", "DM-08")]
    header = v["header"]
    assert header.split() == ["Objective", "E1", "E2", "E9", "E10", "#"]
    # a mark sits under the last character of its column's label, the count under "#"
    ends = [header.index(lab) + len(lab) - 1 for lab in ("E1", "E2", "E9", "E10")]
    for line, row in ((v["lines"][1], rows[0]), (v["lines"][4], rows[2])):
        text = line["text"]
        marks = [i for i, ch in enumerate(text) if ch == "\u25cf"]
        assert marks == [e for e, c in zip(ends, row["cells"]) if c]
        assert text.rstrip()[-1] == str(row["n"]) and len(text.rstrip()) == len(header)
    assert matrix_listing(list(range(1, 40)), [dict(rows[0], cells=[True] * 39)]) is None  # wider than a page
    assert matrix_listing([1], [{"objective": _Obj("DA\t02", "x"), "cells": [True], "n": 1}]) is None


def test_pdf_prints_the_matrix_as_lines_and_html_keeps_its_table(tmp_path):
    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"])]
    root = bundle_from(tmp_path, items)
    render_bundle(root)
    html = (root / "dossier.html").read_text()
    assert '<table class="matrix">' in html and "matrix-listing" not in html
    reader = pypdf.PdfReader(root / "dossier.pdf")
    lines = [line.split() for p in reader.pages for line in p.extract_text(extraction_mode="layout").splitlines()]
    assert ["Objective", "E1", "#"] in lines
    assert ["CM-01", "\u25cf", "1"] in lines and ["DM-07", "0"] in lines  # tagged, and a gap


def _double(x):
    return 2 * x


def _fail(message):
    raise UserError(message)


def _die():
    os.kill(os.getpid(), signal.SIGKILL)


def test_job_returns_value_and_raises_the_childs_error():
    assert Job(_double, 21).result() == 42
    with pytest.raises(UserError, match="bad figure"):
        Job(_fail, "bad figure").result()


def _lookup_missing():
    return {}["no such key"]


@pytest.mark.skipif(not FORK, reason="the PDF job forks on Linux only; elsewhere it runs in-process")
def test_job_runs_in_a_child_and_reports_its_death(monkeypatch):
    assert Job(os.getpid).result() != os.getpid()
    with pytest.raises(ChildDied, match="signal 9 .most likely out of memory") as died:
        Job(_die).result()
    assert isinstance(died.value, UserError)  # exit 2 with that message, not "a bug"
    with pytest.raises(KeyError) as err:  # a bug in the child: its own traceback comes along
        Job(_lookup_missing).result()
    assert isinstance(err.value.__cause__, RemoteTraceback) and "_lookup_missing" in str(err.value.__cause__)
    monkeypatch.setenv("EVIDENCE_RENDER_INPROCESS", "1")
    assert Job(os.getpid).result() == os.getpid()


@pytest.mark.skipif(not FORK, reason="forks on Linux only")
def test_a_failed_fork_runs_the_job_in_process(monkeypatch):
    def no_fork():
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(os, "fork", no_fork)
    assert Job(os.getpid).result() == os.getpid()


@pytest.mark.skipif(not FORK, reason="forks on Linux only")
def test_cancel_kills_a_running_child():
    import time

    job = Job(time.sleep, 60)
    pid = job.pid
    assert pid is not None and pid != os.getpid()
    job.cancel()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped: gone


def test_print_stylesheet_has_its_variables_written_out(tmp_path):
    from evidence.render import inline_css_variables

    css = ":root { --ink: #111; --line: 1px solid #ccc; }\np { color: var(--ink); border: var( --line ) }"
    assert inline_css_variables(css) == "\np { color: #111; border: 1px solid #ccc }"
    kept = ":root { --ink: #111; }\np { color: var(--ink); background: var(--other) }"
    assert inline_css_variables(kept) == ":root { --ink: #111; }\np { color: #111; background: var(--other) }"
    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"])])
    bundle = read_bundle(root)
    printed, screen = render_html(bundle, embed=False, media="print"), render_html(bundle, embed=True, media="screen")
    assert "var(--" not in printed and ":root" not in printed
    assert "var(--ink)" in screen  # the HTML's stylesheet keeps them


def test_short_body_tables_are_tables_in_the_pdf(tmp_path):
    rows = [["xplane", 1200, 4.113], ["ges", 1200, 4.559]]
    items = [make_item("ablation.reliance", {"mae_px_all": 4.6}, claims=["CLM-REL"],
                       tables=[{"title": "MAE per domain", "columns": ["domain", "images", "MAE px"], "rows": rows}])]
    root = bundle_from(tmp_path, items)
    bundle = read_bundle(root)
    printed = render_html(bundle, embed=False, media="print")
    screen = render_html(bundle, embed=True, media="screen")
    for html in (printed, screen):  # one table, in the PDF as in the HTML
        assert "<caption>MAE per domain</caption>" in html and "<td>xplane</td><td>1200</td><td>4.113</td>" in html
    assert 'class="listing' not in printed.split('id="traceability"')[0]  # no listing in the body
    render_bundle(root)
    reader = pypdf.PdfReader(root / "dossier.pdf")
    page = next(p for p in reader.pages if "MAE per domain" in p.extract_text())
    runs: dict[str, float] = {}  # each text run on the page and where it starts (x, pt)
    page.extract_text(visitor_text=lambda text, cm, tm, font, size: runs.setdefault(text.strip(), tm[4]))
    # a cell each, in columns a third of the 510 pt text width apart (a listing is one run a line)
    x = [runs.get(c) for c in ("xplane", "1200", "4.113")]
    assert None not in x and 150 < x[1] - x[0] < 250 and 150 < x[2] - x[1] < 250, runs
    assert "ges" in runs and "4.559" in runs
    assert {"/Table", "/TR", "/TH", "/TD", "/Caption"} <= set(_pdf_tags(root / "dossier.pdf"))
