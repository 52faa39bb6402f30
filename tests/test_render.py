import re

import pypdf
import pytest

from conftest import bundle_from, make_item, svg_figure
from evidence.errors import UserError
from evidence.render import render_bundle
from evidence.render.fetcher import BundleFetcher

EVIL = ('<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" width="50" '
        'height="50"><image href="file:///etc/hostname" width="10" height="10"/>'
        '<image xlink:href="http://example.invalid/x.png" width="10" height="10"/>'
        '<image href="../outside.png" width="10" height="10"/></svg>')


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("render")
    stage = tmp / "stage"
    fig = svg_figure(stage, "ok.svg", "fine", caption="A harmless figure")
    evil = stage / "figures" / "evil.svg"
    evil.write_text(EVIL)
    (tmp / "outside.png").write_bytes(b"not really a png")
    from evidence.bundle.items import figure_entry

    evil_fig = figure_entry(stage, "figures/evil.svg", "SVG that points outside")
    items = [
        make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], objectives=["EXP-03", "HF-01"],
                  title="Dictionary <script>alert('x')</script> fit", figures=[fig, evil_fig],
                  tables=[{"title": "Rows & <b>cols</b>", "columns": ["a"], "rows": [["<img src=x>"]]}]),
        make_item("reliance.split", {"content_share": 0.6}, claims=["CLM-REL"], objectives=["HF-01"]),
    ]
    root = bundle_from(tmp, items, stage)
    report = render_bundle(root)
    return root, report


def test_html_is_self_contained_and_escaped(rendered):
    root, _ = rendered
    html = (root / "dossier.html").read_text()
    assert "<script>" not in html
    assert "Dictionary &lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; fit" in html
    assert "&lt;img src=x&gt;" in html and "Rows &amp; &lt;b&gt;cols&lt;/b&gt;" in html
    assert 'src="data:image/svg+xml;base64,' in html  # figures embedded
    assert '<link rel="stylesheet"' not in html and "<style>" in html
    assert not re.search(r'src="(?!data:)', html)  # nothing fetched from elsewhere


def test_verdicts_in_html(rendered):
    root, report = rendered
    html = (root / "dossier.html").read_text()
    assert report.overall == "fail"  # CLM-REL: 0.6 < 0.75
    assert "reliance.split.content_share = 0.6, required &gt;= 0.75: FAIL" in html


def test_fetcher_refused_outside_resources(rendered):
    _, report = rendered
    refused = " ".join(u for u, _ in report.refused)
    assert "file:///etc/hostname" in refused
    assert "http://example.invalid/x.png" in refused
    assert "outside.png" in refused
    assert all("ok.svg" not in u and "evil.svg" not in u for u, _ in report.refused)


def test_fetcher_unit(tmp_path):
    (tmp_path / "b" / "figures").mkdir(parents=True)
    (tmp_path / "b" / "figures" / "x.svg").write_text("<svg/>")
    (tmp_path / "secret.txt").write_text("s")
    f = BundleFetcher(tmp_path / "b")
    assert f.fetch((tmp_path / "b" / "figures" / "x.svg").as_uri()).read() == b"<svg/>"
    for url in ((tmp_path / "secret.txt").as_uri(), "https://example.org/a.png", "ftp://x/y",
                "file://otherhost/etc/passwd", f"file://{tmp_path}/b/../secret.txt"):
        with pytest.raises(ValueError, match="refused"):
            f.fetch(url)
    assert len(f.refused) == 5


def test_pdf_bookmarks_matrix_and_page_numbers(rendered):
    root, _ = rendered
    reader = pypdf.PdfReader(root / "dossier.pdf")

    def titles(outline):
        for o in outline:
            if isinstance(o, list):
                yield from titles(o)
            else:
                yield o.title

    marks = list(titles(reader.outline))
    for expected in ("Contents", "1 Verdicts", "2 Assurance argument", "3 Traceability matrix",
                     "4 Objectives without evidence", "A Provenance"):
        assert expected in marks
    assert any(m.startswith("CLM-DICT") for m in marks) and any(m.startswith("CLM-OOMS") for m in marks)
    text = "\n".join(p.extract_text() for p in reader.pages)
    assert "Traceability matrix" in text and "EXP-05" in text and "HF-01" in text
    assert f"Page 1 of {len(reader.pages)}" in text
    # the table of contents carries page numbers: "3 Traceability matrix .... N"
    toc = " ".join(reader.pages[1].extract_text(extraction_mode="layout").split())
    m = re.search(r"3 Traceability matrix \.+ (\d+)", toc)
    assert m, toc
    # ...and the number is the page the matrix really starts on
    page = int(m.group(1))
    assert "3 Traceability matrix" in reader.pages[page - 1].extract_text()


def test_render_refuses_to_overwrite(rendered):
    root, _ = rendered
    with pytest.raises(UserError, match="--force"):
        render_bundle(root, pdf=False)
