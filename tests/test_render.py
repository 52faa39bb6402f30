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
        make_item("ksvd.fit", {"variance_explained": 0.95, "n_heldout_tokens": 100}, claims=["CLM-DICT"],
                  objectives=["EXP-03", "HF-01"],
                  title="Dictionary <script>alert('x')</script> fit", figures=[fig, evil_fig],
                  tables=[{"title": "Rows & <b>cols</b>", "columns": ["a"], "rows": [["<img src=x>"]]},
                          {"title": "Per-epoch history", "columns": ["epoch", "loss"],
                           "rows": [[e, 1.0 / (e + 1)] for e in range(30)]}]),
        make_item("reliance.split", {"content_share": 0.6}, claims=["CLM-REL"], objectives=["HF-01"]),
        make_item("ablation.reliance", {"rel_mae_content": 0.05, "rel_mae_style": 0.5}, objectives=["HF-01"]),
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
    sentence = ("reliance.split.content_share = 0.6, &gt;= 0.75 required by CLM-REL (paper (content share 0.82 "
                "+- 0.05)): NOT met")
    # in the claim's checks table, and beside the item's summary (evidence/assurance/verdicts.py words both)
    assert html.count(sentence) >= 2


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


def test_fetcher_serves_an_svg_with_its_images_not_interpolated(tmp_path):
    """PDF/A: each <image> of a served SVG says image-rendering="optimizeSpeed", once; nothing else changes."""
    import xml.etree.ElementTree as ET

    from evidence.render.figures import print_svg

    svg = ('<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink">'
           '<image title="a > b" image-rendering = \'auto\' width="2" xlink:href="data:image/png;base64,AA=="/>'
           '<g><image width="3" href="x.png"></image><text x="1">image-rendering="auto"</text></g></svg>')
    (tmp_path / "b" / "figures").mkdir(parents=True)
    (tmp_path / "b" / "figures" / "f.svg").write_text(svg)
    served = BundleFetcher(tmp_path / "b").fetch((tmp_path / "b" / "figures" / "f.svg").as_uri()).read()
    assert served == print_svg(svg.encode()) == print_svg(print_svg(svg.encode()))  # the same bytes every time
    root, before = ET.fromstring(served), ET.fromstring(svg)
    images = root.findall(".//{http://www.w3.org/2000/svg}image")
    assert [im.get("image-rendering") for im in images] == ["optimizeSpeed"] * 2
    # every other attribute and all text as they were
    assert [{k: v for k, v in im.attrib.items() if k != "image-rendering"} for im in images] == \
        [{k: v for k, v in im.attrib.items() if k != "image-rendering"}
         for im in before.findall(".//{http://www.w3.org/2000/svg}image")]
    assert "".join(root.itertext()) == "".join(before.itertext()) == 'image-rendering="auto"'
    assert print_svg(b"<svg><rect/></svg>") == b"<svg><rect/></svg>"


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
    for expected in ("Executive summary", "Contents", "1 Assurance argument", "2 Traceability matrix",
                     "3 Objectives without evidence", "A Provenance", "B Long listings", "C Files and hashes"):
        assert expected in marks
    assert any(m.startswith("CLM-DICT") for m in marks) and any(m.startswith("CLM-OOMS") for m in marks)
    text = "\n".join(p.extract_text() for p in reader.pages)
    assert "Traceability matrix" in text and "EXP-05" in text and "HF-01" in text
    assert f"Page 1 of {len(reader.pages)}" in text
    # the executive summary follows the cover, then the table of contents
    assert "Executive summary" in reader.pages[1].extract_text()
    toc_page = next(i for i, p in enumerate(reader.pages) if "Contents" in p.extract_text()[:200])
    assert toc_page in (2, 3, 4)  # the summary takes one to three pages (more with many unevaluated checks)
    # the table of contents carries page numbers: "2 Traceability matrix .... N"
    toc = " ".join(reader.pages[toc_page].extract_text(extraction_mode="layout").split())
    m = re.search(r"2 Traceability matrix \.+ (\d+)", toc)
    assert m, toc
    # ...and the number is the page the matrix really starts on
    page = int(m.group(1))
    assert "2 Traceability matrix" in reader.pages[page - 1].extract_text()


def test_render_refuses_to_overwrite(rendered):
    root, _ = rendered
    with pytest.raises(UserError, match="--force"):
        render_bundle(root, pdf=False)


def test_executive_summary_defeaters_and_appendix(rendered):
    root, _ = rendered
    html = (root / "dossier.html").read_text()
    summary = html[html.index('<section id="summary">'):html.index('<nav class="toc"')]
    # per claim: verdict, headline metric with threshold and margin, sample size, computed defeaters
    assert "CLM-DICT" in summary and "ksvd.\u200bfit.\u200bvariance_explained" in summary
    assert "&gt;= 0.9" in summary and "0.05" in summary and "+50%" in summary  # 0.05 of the 0.1 room
    assert "n_\u200bheldout_\u200btokens" in summary  # the sample size shown
    assert "small sample" in summary and "ksvd.fit: n_heldout_tokens = 100 (minimum 1000)" in summary
    # the defeater is also in the claim's own section, with its GSN diagram
    claim = html[html.index('id="claim-clm-dict"'):html.index('id="claim-clm-cs"')]
    assert "small sample" in claim and '<svg xmlns="http://www.w3.org/2000/svg" class="gsn"' in claim
    assert "G-CLM-DICT" in claim
    # the 30-row table is a long listing: a link in the item, the rows in appendix B
    appendix = html[html.index('<section id="appendix">'):html.index('<section id="files">')]
    item = html[html.index('id="item-ksvd-fit"'):html.index('<section id="traceability"')]
    assert 'href="#appx-item-ksvd-fit-t2"' in item and "<td>29</td>" not in item
    assert 'id="appx-item-ksvd-fit-t2"' in appendix and "<td>29</td>" in appendix
    assert 'href="#item-ksvd-fit"' in appendix
