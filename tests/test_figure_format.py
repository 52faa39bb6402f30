"""How figures are saved (evidence.artifacts.figures.write_figure, the one writer of runners and the
seeds aggregate): SVG with its data
layers rasterized and its text kept as text, an opaque PNG copy of it in the bundle, the same
bytes for the same figure; the PDF draws the SVG itself (vector, its text searchable)."""

import base64
import re
import struct
import subprocess

import numpy as np

import pytest
from PIL import Image

from evidence.bundle.items import figure_entry, validate_item
from evidence.errors import BundleError
from evidence.artifacts.figures import (PRINT_DPI, SVG_RASTER_DPI, print_rendition_path, pyplot, save_figure,
                                       write_figure)


def _figure():
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot(np.arange(300), np.sin(np.arange(300) / 20), marker="o", ms=2, label="curve")
    ax.hist(np.random.default_rng(0).normal(size=500), bins=40)
    ax.set_xlabel("epoch")
    ax.legend()
    return fig


def test_svg_data_layers_are_one_image_and_text_stays_text(tmp_path):
    path = tmp_path / "f.svg"
    write_figure(_figure(), path, "f.svg")
    svg = path.read_text()
    # 300 markers and 40 bars are drawn into embedded PNGs, not one element each
    assert 1 <= svg.count("<image") <= 3
    assert svg.count("<path") < 60 and svg.count("<use") < 30  # ticks and the legend's marker
    # axis label, tick labels and legend are <text>, searchable (not glyph outlines)
    texts = re.findall(r"<text[^>]*>([^<]*)</text>", svg)
    assert "epoch" in texts and "curve" in texts and len(texts) > 8
    # the data image has SVG_RASTER_DPI / 72 pixels per point of its width on the page
    tag = re.search(r"<image[^>]*>", svg).group(0)
    png = base64.b64decode(re.sub(r"\s", "", re.search(r'base64,([^"]+)"', tag).group(1)))
    px_width = struct.unpack(">I", png[16:20])[0]  # the IHDR chunk
    width_pt = float(re.search(r' width="([0-9.]+)"', tag).group(1))
    assert abs(px_width - width_pt * SVG_RASTER_DPI / 72) < 2


def test_same_figure_same_bytes(tmp_path):
    write_figure(_figure(), tmp_path / "a.svg", "f.svg")
    write_figure(_figure(), tmp_path / "b.svg", "f.svg")
    assert (tmp_path / "a.svg").read_bytes() == (tmp_path / "b.svg").read_bytes()
    write_figure(_figure(), tmp_path / "a.png", "f.png")
    write_figure(_figure(), tmp_path / "b.png", "f.png")
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


def test_a_stage_and_the_aggregate_write_the_same_figure_alike(tmp_path, make_context):
    """StageContext.save_figure is the shared writer: same figure and name, same entry and bytes."""
    from evidence.runners import base

    assert base.write_figure is write_figure and base.pyplot is pyplot  # the runners' API is kept
    ctx = make_context("ksvd")
    staged = ctx.save_figure(_figure(), "seeds/f.svg", "cap")
    shared = save_figure(_figure(), tmp_path / "agg", "seeds/f.svg", "cap")
    assert staged == shared and staged["print"]["path"] == "figures/seeds/f.print.png"
    for rel in (staged["path"], staged["print"]["path"]):
        assert (ctx.out_dir / rel).read_bytes() == (tmp_path / "agg" / rel).read_bytes()


def test_svg_figure_gets_an_opaque_print_copy_of_its_size(tmp_path):
    path = tmp_path / "figures" / "f.svg"
    rendition = write_figure(_figure(), path, "f.svg")
    assert rendition == print_rendition_path(path) == tmp_path / "figures" / "f.print.png"
    width_pt = float(re.search(r'<svg[^>]* width="([0-9.]+)pt"', path.read_text()).group(1))
    im = Image.open(rendition)
    assert im.mode == "RGB"
    assert abs(im.width - width_pt * PRINT_DPI / 72) <= 2  # the SVG's size on paper at PRINT_DPI
    # the same drawing: dark ink where the SVG's axes are, a white background
    px = np.asarray(im)
    assert px[0, 0].tolist() == [255, 255, 255] and (px.min(axis=2) < 60).mean() > 0.005


def test_png_figure_is_opaque_rgb_with_no_print_copy(tmp_path):
    fig = _figure()
    fig.patch.set_alpha(0.0)  # a transparent background comes out white, not black
    assert write_figure(fig, tmp_path / "f.png", "f.png") is None
    im = Image.open(tmp_path / "f.png")
    assert im.mode == "RGB" and np.asarray(im)[0, 0].tolist() == [255, 255, 255]
    assert not (tmp_path / "f.print.png").exists()


def test_figure_entry_records_the_print_copy_and_the_schema_checks_it(tmp_path):
    fig_dir = tmp_path / "figures"
    write_figure(_figure(), fig_dir / "f.svg", "f.svg")
    entry = figure_entry(tmp_path, "figures/f.svg", "cap", print_path="figures/f.print.png", print_dpi=PRINT_DPI)
    assert entry["print"]["path"] == "figures/f.print.png" and entry["print"]["dpi"] == PRINT_DPI
    assert len(entry["print"]["sha256"]) == 64
    item = {"schema_version": 1, "id": "x.y", "runner": "x", "title": "t", "summary": "", "objectives": [],
            "claims": [], "metrics": {}, "tables": [], "figures": [entry],
            "provenance": {"seed": 0, "config_sha256": "0" * 64, "inputs": {}, "code_version": "t", "software": {},
                           "started": "", "finished": ""}}
    validate_item(item)
    for bad, says in ((dict(entry["print"], path="figures/f.svg"), "print"),
                      (dict(entry["print"], dpi=0), "dpi"), (dict(entry["print"], dpi=1e300), "dpi"),
                      (dict(entry["print"], path="figures/../f.print.png"), "escapes")):
        with pytest.raises(BundleError, match=says):
            validate_item(dict(item, figures=[dict(entry, print=bad)]))
    with pytest.raises(BundleError, match="not written"):
        figure_entry(tmp_path, "figures/f.svg", "cap", print_path="figures/none.png", print_dpi=PRINT_DPI)


def test_the_pdf_shows_the_svg_itself_with_its_text_searchable(tmp_path):
    import pypdf

    from conftest import bundle_from, make_item
    from evidence.bundle.store import read_bundle
    from evidence.render import render_bundle

    stage = tmp_path / "stage"
    write_figure(_figure(), stage / "figures" / "f.svg", "f.svg")
    entry = figure_entry(stage, "figures/f.svg", "A curve", print_path="figures/f.print.png", print_dpi=PRINT_DPI)
    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.9}, claims=["CLM-DICT"],
                                            figures=[entry])], figure_dir=stage)
    assert (root / "figures" / "f.print.png").read_bytes() == (stage / "figures" / "f.print.png").read_bytes()
    render_bundle(root)
    html = (root / "dossier.html").read_text()
    srcs = re.findall(r'<img src="([^"]{0,40})', html)
    assert srcs and all(s.startswith("data:image/svg+xml;base64,") for s in srcs)  # the HTML keeps the SVG
    pdf = root / "dossier.pdf"
    reader = pypdf.PdfReader(pdf)
    images = [im.image for p in reader.pages for im in p.images]
    copy = Image.open(stage / "figures" / "f.print.png")
    assert not any(im.size == copy.size for im in images)  # not the raster copy: the SVG is drawn
    # the SVG's text is the PDF's text: its axis label and legend are found by a search
    text = subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True,
                          check=True).stdout
    words = text.split()
    assert "epoch" in words and "curve" in words
    # its data layer is the one image the SVG embeds, at SVG_RASTER_DPI pixels per inch on paper
    svg_png = base64.b64decode(re.sub(r"\s", "", re.search(r'base64,([^"]+)"', (root / "figures" / "f.svg")
                                                            .read_text()).group(1)))
    data_width = struct.unpack(">I", svg_png[16:20])[0]
    listed = subprocess.run(["pdfimages", "-list", str(pdf)], capture_output=True, text=True,
                            check=True).stdout.splitlines()[2:]
    ppi = [(int(r.split()[3]), float(r.split()[12])) for r in listed if r.split()[2] == "image"]
    assert (data_width, SVG_RASTER_DPI) in [(w, round(p)) for w, p in ppi], ppi
    # PDF/A: no image asks the viewer to interpolate, the SVG's own images included
    interpolate = [o.get("/Interpolate") for o in (reader.get_object(i) for i in range(1, 3000)
                                                     if _exists(reader, i)) if hasattr(o, "get")
                   and o.get("/Subtype") == "/Image"]
    assert interpolate and all(v == False for v in interpolate), interpolate  # noqa: E712 (pypdf BooleanObject)
    (root / "figures" / "f.print.png").unlink()
    with pytest.raises(BundleError, match=r"figures\[0\]\.print\.path: figures/f\.print\.png is missing"):
        read_bundle(root)
    (stage / "figures" / "f.print.png").unlink()  # a stage that lost its copy: said, not a crash
    with pytest.raises(BundleError, match=r"figure figures/f\.print\.png is missing from"):
        bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.9}, claims=["CLM-DICT"],
                                         figures=[entry])], figure_dir=stage, name="again")


def _exists(reader, i):
    try:
        reader.get_object(i)
        return True
    except Exception:
        return False


def test_figure_of_another_format_is_refused(tmp_path):
    from evidence.errors import UserError

    with pytest.raises(UserError, match=r"\.svg or \.png, not \.jpg"):
        write_figure(_figure(), tmp_path / "f.jpg", "f.jpg")


def test_a_print_copy_of_another_size_is_refused(tmp_path):
    """The PDF shows the copy in the figure's place: a copy that is not the SVG's size is an error."""
    from conftest import bundle_from, make_item
    from evidence.bundle.store import read_bundle

    stage = tmp_path / "stage"
    write_figure(_figure(), stage / "figures" / "f.svg", "f.svg")
    fig, ax = pyplot().subplots(figsize=(8, 2))  # another drawing, of another shape
    ax.plot([0, 1])
    other = stage / "figures" / "g.svg"
    write_figure(fig, other, "g.svg")
    entry = figure_entry(stage, "figures/f.svg", "A curve", print_path="figures/f.print.png", print_dpi=PRINT_DPI)
    items = [make_item("ksvd.fit", {"variance_explained": 0.9}, claims=["CLM-DICT"], figures=[entry])]
    root = bundle_from(tmp_path, items, figure_dir=stage)
    assert read_bundle(root).items["ksvd.fit"]["figures"][0]["print"]  # its own copy: fine
    wrong = dict(entry, print=dict(entry["print"], path="figures/g.print.png",
                                   sha256=figure_entry(stage, "figures/g.print.png", "")["sha256"]))
    root2 = bundle_from(tmp_path, [dict(items[0], figures=[wrong])], figure_dir=stage, name="wrong")
    with pytest.raises(BundleError, match=r"figures\[0\]\.print: figures/g\.print\.png is \d+ px wide, .* "
                                          r"not a copy of the figure"):
        read_bundle(root2)
    # the same copy at a resolution it was not drawn at is refused too
    root3 = bundle_from(tmp_path, [dict(items[0], figures=[dict(entry, print=dict(entry["print"], dpi=100.0))])],
                        figure_dir=stage, name="dpi")
    with pytest.raises(BundleError, match="not a copy of the figure"):
        read_bundle(root3)
