"""Figures of stages and aggregate bundles: the one writer, shared by every runner
(:meth:`evidence.runners.base.StageContext.save_figure`) and by the aggregate of
retraining seeds (:mod:`evidence.study`), so that the same figure gives the same bytes
wherever it is saved.

:func:`save_figure` writes a matplotlib figure under ``ROOT/figures/`` and returns its
figure entry of an item (its contract: docs/bundle-format.md); :func:`write_figure` is the file writer
beneath it (SVG with rasterized data layers and a PNG copy for the PDF, or an RGB PNG).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from ..errors import UserError
from ..fsutil import atomic_path

#: the folder of a stage (or bundle) that holds its figures; entry paths start with it
FIGURES_DIR = "figures"


def pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (no display is ever needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: resolution (dots per inch) of the data layers that :func:`rasterize_data_layers` turns into images
SVG_RASTER_DPI = 200


def rasterize_data_layers(fig: Any) -> None:
    """Mark the data artists of every axes of ``fig`` (lines, markers, bars, images) as rasterized.

    Saved as SVG, each run of them becomes one embedded PNG (at the savefig dpi) while
    axes, tick labels, titles and legends stay vector. Why: a plot with hundreds of
    markers or bars is thousands of SVG elements, which the PDF renderer draws one by
    one (10 figures as in benchmarks/render.py, a 500-point line, 40 markers and 60
    bars each: 0.9 s of CPU in the PDF, 0.5 s with their data rasterized, 0.3 s with
    their text as text too). Text added with ``ax.text`` / ``annotate`` stays vector.
    """
    for ax in fig.axes:
        for artist in (*ax.lines, *ax.collections, *ax.patches, *ax.images):
            artist.set_rasterized(True)


#: resolution of PNG figures, and of the raster copy of an SVG figure that the PDF shows
PNG_DPI = 110
PRINT_DPI = 200


def print_rendition_path(path: Path) -> Path:
    """Where :func:`write_figure` puts the PDF's raster copy of SVG figure ``path`` (``x.svg`` -> ``x.print.png``)."""
    return path.with_name(path.stem + ".print.png")


def write_figure(fig: Any, path: Path, salt: str) -> Path | None:
    """Save matplotlib ``fig`` at ``path`` (format from the suffix, svg or png), atomically.

    Same figure and ``salt`` (the name under ``figures/``), same bytes. SVG data layers
    are rasterized (:func:`rasterize_data_layers`). A PNG is opaque RGB (on white).

    An SVG figure also gets a raster copy for the PDF, an RGB PNG at :data:`PRINT_DPI`
    dots per inch at :func:`print_rendition_path`, whose path is returned (None for a
    PNG figure). Why: the PDF renderer draws an SVG element by element and lays its text
    out a letter at a time (a dozen plots cost 0.75 s of the demo PDF), while an opaque
    8-bit PNG is drawn as one image. The HTML keeps the SVG.
    """
    import matplotlib

    fmt = path.suffix.lstrip(".")
    if fmt not in ("svg", "png"):
        raise UserError(f"{path.name}: a figure is saved as .svg or .png, not {path.suffix or 'without a suffix'}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "png":
        with atomic_path(path) as tmp:
            _save_rgb_png(fig, tmp, PNG_DPI)
        return None
    rasterize_data_layers(fig)
    # SVG clip-path ids come from svg.hashsalt, a fresh uuid4 when unset: a fixed salt
    # makes the same figure the same bytes (and the same sha256). Text stays <text>
    # (svg.fonttype none) rather than a <use> of a glyph outline per character: searchable
    # in the HTML (DejaVu Sans, matplotlib's font, is the dossier's)
    with matplotlib.rc_context({"svg.hashsalt": f"evidence:{salt}", "svg.fonttype": "none"}):
        with atomic_path(path) as tmp:
            # in an SVG the dpi is that of the rasterized data layers only; no date, so
            # that reruns give identical bytes
            fig.savefig(tmp, format=fmt, bbox_inches="tight", metadata={"Date": None}, dpi=SVG_RASTER_DPI)
    rendition = print_rendition_path(path)
    with atomic_path(rendition) as tmp:
        _save_rgb_png(fig, tmp, PRINT_DPI)
    return rendition


def _save_rgb_png(fig: Any, dest: Path, dpi: float) -> None:
    """``fig`` as an 8-bit RGB PNG at ``dest``, transparent parts on white (no date or software tag)."""
    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight", metadata={"Software": None}, dpi=dpi)
    rgba = Image.open(io.BytesIO(buf.getvalue())).convert("RGBA")
    Image.alpha_composite(Image.new("RGBA", rgba.size, "white"), rgba).convert("RGB").save(dest, format="PNG")


def save_figure(fig: Any, root: Path, filename: str, caption: str) -> dict:
    """Save matplotlib ``fig`` at ``root / figures / filename`` (svg or png), close it, return its entry.

    ``root``: a stage's (or staging bundle's) folder; ``filename``: a relative path under
    ``figures/`` (it salts the SVG ids, so the same figure under the same name is the
    same bytes). The entry is ``{path, caption, sha256, print?}`` with ``path`` =
    ``figures/<filename>`` and ``print`` the PDF's raster copy of an SVG at :data:`PRINT_DPI`.
    """
    from ..bundle.items import figure_entry

    root = Path(root)
    rendition = write_figure(fig, root / FIGURES_DIR / filename, filename)
    pyplot().close(fig)
    return figure_entry(root, f"{FIGURES_DIR}/{filename}", caption,
                        print_path=rendition.relative_to(root).as_posix() if rendition else None, print_dpi=PRINT_DPI)
