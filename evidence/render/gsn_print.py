"""The GSN diagrams of :mod:`.gsn_svg` prepared for the PDF: shapes as SVG, text as HTML over them.

Presentation only: no file I/O.
"""

from __future__ import annotations

import re
from xml.sax.saxutils import escape, quoteattr

from .gsn_svg import FONT, LINE, PT_PER_UNIT

#: where the baseline of DejaVu Sans sits below the top of a line box of line-height 1 (em):
#: ascent 0.928 em, descent 0.236 em, so the half-leading is -0.082 em
_BASELINE_EM = 0.846
_SVG_NS = "{http://www.w3.org/2000/svg}"
_TEXT_ELEMENT = re.compile(r"<text\b[^>]*>[^<]*</text>")


def print_overlay(svg: str) -> str:
    """A diagram of this module for the PDF: its shapes as SVG, its text as HTML laid over them.

    ``svg`` is what :func:`overview_svg` or :func:`claim_svg` returns. WeasyPrint lays
    SVG text out one letter at a time (a text layout per character), which made the
    diagrams' few hundred lines cost 0.4 s of the demo dossier; positioned HTML text
    is laid out once per line, is found by a PDF search and tagged like the rest of the
    dossier. Each ``<text>`` (x, y baseline, anchor, weight, colour, link) is placed at
    the same point, in pt (``PT_PER_UNIT``): the consecutive lines of one box (alike in
    all but y, one ``LINE`` apart) as one absolutely positioned element of that line
    height, a lone line as one of its own; the shapes, lines and links stay in the
    SVG. Returns HTML: a ``div.gsn-print`` of the diagram's size holding the text-less
    SVG and the text.
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(svg)
    except ET.ParseError:  # not one of ours after all: drawn as it is (slower, still right)
        return svg
    width, height = (float(root.get(k).removesuffix("pt")) for k in ("width", "height"))
    texts = []

    def collect(parent, href):
        for child in parent:
            if child.tag == _SVG_NS + "text":
                texts.append((child, href))
            else:
                collect(child, child.get("href", href) if child.tag == _SVG_NS + "a" else href)

    collect(root, None)
    # the shapes: the same markup less its <text> elements (never nested in this module's SVG),
    # cut from the string so that everything else stays byte for byte as drawn on screen
    shapes, n = _TEXT_ELEMENT.subn("", svg)
    if n != len(texts):
        return svg
    s = PT_PER_UNIT
    size = FONT * s
    step = LINE * s  # pt between the baselines of a box's lines
    # the lines of one box (same x, anchor, weight, colour and link, one LINE apart) become
    # one element: an absolutely positioned box costs the PDF far more than a line in it
    runs: list[list] = []
    for t, href in texts:
        key = (t.get("x"), t.get("text-anchor"), t.get("font-weight"), t.get("fill"), href)
        y = float(t.get("y"))
        if runs and runs[-1][0] == key and abs(y - runs[-1][1] - LINE * (len(runs[-1][2]))) < 1e-6:
            runs[-1][2].append(t.text or "")
        else:
            runs.append([key, y, [t.text or ""]])
    spans = []
    for (x, anchor, weight, fill, href), y, lines in runs:
        x = float(x)
        # a line box of line-height ``step`` puts its baseline (step - size) / 2 lower than one of 1
        top = y * s - _BASELINE_EM * size - (step - size) / 2 * (len(lines) > 1)
        style = f"top:{top:.2f}pt;"
        if len(lines) > 1:
            style += f"line-height:{step:.3f}pt;"  # 3 places: line i is i steps down, errors add up
        if anchor == "middle":  # a box centred on x, wide enough for any label
            style += f"left:{x * s - 120:.2f}pt;width:240pt;text-align:center;"
        else:
            style += f"left:{x * s:.2f}pt;"
        if weight == "bold":
            style += "font-weight:bold;"
        if fill:
            style += f"color:{fill};"
        text = "\n".join(escape(line) for line in lines)
        tag = f'a href={quoteattr(href)}' if href else "span"
        spans.append(f'<{tag} class="gsn-t" style="{style}">{text}</{tag.split()[0]}>')
    return (f'<div class="gsn-print" style="width:{width:.1f}pt;height:{height:.1f}pt;font-size:{size:.2f}pt">'
            f'{shapes}{"".join(spans)}</div>')
