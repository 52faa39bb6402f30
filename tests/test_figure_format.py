"""How runners' figures are saved (evidence.runners.base.write_figure): SVG with its data
layers rasterized and its text kept as text, the same bytes for the same figure."""

import base64
import re
import struct

import numpy as np

from evidence.runners.base import SVG_RASTER_DPI, pyplot, write_figure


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
