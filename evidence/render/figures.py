"""The PDF's copy of an SVG figure: the same drawing and text, its embedded images never interpolated.

The PDF shows figures as the runners wrote them (vector, their axis labels and legends
searchable text), read through :class:`~.fetcher.BundleFetcher`, which passes the bytes
of every SVG it serves through :func:`print_svg`. PDF/A forbids images that ask the
viewer to interpolate, and WeasyPrint asks for an SVG ``<image>`` unless its
``image-rendering`` says otherwise (the data layers a runner rasterizes are such images,
``runners.base.rasterize_data_layers``); they are drawn at their own 200 dpi, so nothing
is lost. Nothing else changes: same elements, same text, same links (a reference outside
the bundle is still refused by the fetcher). Same bytes in, same bytes out.

Presentation only: no file I/O.
"""

from __future__ import annotations

import re

#: what the PDF asks of an SVG's images: no smoothing (WeasyPrint interpolates only "auto")
IMAGE_RENDERING = "optimizeSpeed"
_IMAGE_TAG = re.compile(rb"""<image\b(?:[^>"']|"[^"]*"|'[^']*')*>""")
_RENDERING_ATTR = re.compile(rb"""\simage-rendering\s*=\s*(?:"[^"]*"|'[^']*')""")


def print_svg(data: bytes) -> bytes:
    """SVG document ``data`` with ``image-rendering="optimizeSpeed"`` on each of its ``<image>`` elements.

    An ``image-rendering`` attribute already there is replaced (two would not be XML);
    bytes without an ``<image`` are returned as they are.
    """
    if b"<image" not in data:
        return data
    attr = b' image-rendering="' + IMAGE_RENDERING.encode() + b'"'
    return _IMAGE_TAG.sub(lambda m: b"<image" + attr + _RENDERING_ATTR.sub(b"", m.group(0)[len(b"<image"):]), data)
