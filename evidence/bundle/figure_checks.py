"""Checks of a bundle's figure files: that each can be shown, and that a print copy is the figure's size.

Only the first bytes of a file are read. Used when a bundle is read back
(:func:`evidence.bundle.store.read_bundle`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping

from ..fsutil import safe_join

_SVG_SIZE = re.compile(rb'<svg\b[^>]*?\swidth="([^"]*)"[^>]*?\sheight="([^"]*)"')
_SVG_LENGTH = re.compile(rb"^\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\s*(pt|px)?\s*$")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: largest figure accepted, in pixels (a 200 dpi copy of an A4 page is ~4 Mpx)
MAX_FIGURE_PIXELS = 64_000_000


def figure_content_problem(path: Path) -> str | None:
    """Why the figure file at ``path`` cannot be shown (empty, not a PNG / SVG, absurd size), or None.

    Only the first bytes are read: a PNG must carry its signature and an IHDR of at
    most :data:`MAX_FIGURE_PIXELS` non-zero pixels; an SVG must hold an ``<svg`` element
    near its start. Without this a zero-byte figure renders as a blank box, silently.
    """
    with open(path, "rb") as f:
        head = f.read(4096)
    if not head:
        return "is empty (zero bytes); expected the figure's image"
    if path.suffix == ".png":
        if not head.startswith(_PNG_MAGIC) or head[12:16] != b"IHDR" or len(head) < 24:
            return "is not a PNG image (no PNG signature and header)"
        w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        if not w or not h or w * h > MAX_FIGURE_PIXELS:
            return f"is a PNG of {w} x {h} px; expected 1 to {MAX_FIGURE_PIXELS / 1e6:g} million pixels"
        return None
    if b"<svg" not in head:
        return "is not an SVG image (no <svg element in its first 4 kB)"
    return None


def _svg_length_pt(raw: bytes) -> float | None:
    """An SVG width / height attribute in pt (``12``, ``12.5px``, ``9pt``), or None when it is not one."""
    m = _SVG_LENGTH.match(raw)
    if m is None:
        return None
    return float(raw.strip().rstrip(b"ptx")) * (1.0 if m.group(2) == b"pt" else 0.75)


def print_copy_mismatch(root: Path, fig: Mapping) -> str | None:
    """Why the PNG copy of SVG figure entry ``fig`` (its ``print``) is not the figure's size, or None.

    The PDF shows the copy in the figure's place: at its ``dpi`` it must be as large as
    the SVG says it is (width and height in pt or px), within 2 % or 4 px (tight
    bounding boxes of the two drawings differ by a pixel or so). A copy of another
    figure is caught this way unless the two are of one size; the signature is what
    binds the files. Entries without a copy, and SVGs that state no size, pass.
    """
    printed = fig.get("print")
    if not isinstance(printed, Mapping) or not str(fig.get("path", "")).endswith(".svg"):
        return None
    head = safe_join(root, fig["path"]).read_bytes()[:4096]
    png = safe_join(root, printed["path"]).read_bytes()[:24]
    m = _SVG_SIZE.search(head)
    if m is None or png[12:16] != b"IHDR":
        return None if m is None else f"{printed['path']} is not a PNG file"
    want = [_svg_length_pt(m.group(1)), _svg_length_pt(m.group(2))]
    if None in want or not all(0 < w < 1e6 for w in want):
        return (f"{fig['path']} gives its size as width={m.group(1).decode('utf-8', 'replace')[:20]!r} "
                f"height={m.group(2).decode('utf-8', 'replace')[:20]!r}; expected lengths such as 120, 90.5pt or 64px")
    got_px = [int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")]
    dpi = float(printed["dpi"])
    for axis, pt, px in zip(("wide", "high"), want, got_px):
        expect = pt * dpi / 72
        if abs(px - expect) > max(4.0, 0.02 * expect):
            return (f"{printed['path']} is {px} px {axis}, which at {dpi:g} dpi is {px * 72 / dpi:.1f} pt, "
                    f"but {fig['path']} is {pt:.1f} pt {axis}: not a copy of the figure")
    return None
