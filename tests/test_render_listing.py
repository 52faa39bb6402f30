"""The PDF's long listings (fixed-width lines) and the forked PDF job."""

import os
import signal

import pypdf
import pytest

from conftest import bundle_from, make_item
from evidence.errors import UserError
from evidence.render import render_bundle
from evidence.render.context import LISTING_MAX_CHARS, listing_view
from evidence.render.job import FORK, ChildDied, Job


def test_listing_aligns_columns_and_right_aligns_numbers():
    v = listing_view(["atom", "class", "CV"], [["0", "stylistic", "0.33"], ["117", "contentful", "1 234"],
                                               ["2", "x", "null"]])
    # widths 4, 10, 5 (the widest cell or label), two spaces apart; numbers (and null) right-aligned
    assert v["header"] == "atom  class          CV"
    assert v["lines"] == ["   0  stylistic    0.33", " 117  contentful  1 234", "   2  x            null"]


def test_listing_short_rows_padded_and_refusals():
    assert listing_view(["a", "b"], [["1"]]) == {"header": "a  b", "lines": ["1"]}  # trailing blanks dropped
    assert listing_view(["a"], [["x" * (LISTING_MAX_CHARS + 1)]]) is None  # wider than the page
    assert listing_view(["a", "b"], [["x" * 60, "y" * 56]], max_chars=118) is not None  # 60 + 2 + 56 = 118
    assert listing_view(["a", "b"], [["x" * 60, "y" * 57]], max_chars=118) is None
    assert listing_view(["a"], [["two\nlines"]]) is None
    assert listing_view(["a", "b"], [["1", "2", "3"]]) is None  # more cells than columns


def test_pdf_appendix_prints_long_tables_as_listings_and_html_keeps_tables(tmp_path):
    rows = [[i, round(0.001 * i * i, 4), "stylistic" if i % 3 else "contentful"] for i in range(40)]
    wide = [[i, "w" * 70, "v" * 60] for i in range(12)]
    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"],
                       tables=[{"title": "Per-atom listing", "columns": ["atom", "rate", "class"], "rows": rows},
                               {"title": "Too wide to list", "columns": ["i", "w", "v"], "rows": wide}])]
    root = bundle_from(tmp_path, items)
    render_bundle(root)
    html = (root / "dossier.html").read_text()
    assert "<td>39</td>" in html and 'class="listing"' not in html  # the HTML keeps real tables
    text = "\n".join(p.extract_text(extraction_mode="layout") for p in pypdf.PdfReader(root / "dossier.pdf").pages)
    listing = listing_view(["atom", "rate", "class"], [[str(a), f"{b:.4g}", c] for a, b, c in rows])
    assert listing["lines"][39] in text  # 39 aligned: "  39  1.521  contentful"
    # the wide one stays a table: its 70-character cells wrap, so no row is one line
    assert "wwwwwwwwww" in text and "w" * 70 not in text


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


@pytest.mark.skipif(not FORK, reason="the PDF job forks on Linux only; elsewhere it runs in-process")
def test_job_runs_in_a_child_and_reports_its_death(monkeypatch):
    assert Job(os.getpid).result() != os.getpid()
    with pytest.raises(ChildDied, match="signal 9"):
        Job(_die).result()
    monkeypatch.setenv("EVIDENCE_RENDER_INPROCESS", "1")
    assert Job(os.getpid).result() == os.getpid()


@pytest.mark.skipif(not FORK, reason="forks on Linux only")
def test_cancel_kills_a_running_child():
    import time

    job = Job(time.sleep, 60)
    pid = job._pid
    job.cancel()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped: gone
