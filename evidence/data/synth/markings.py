"""Runway paint of the generator: marking layout and exact box-filtered coverage.

Markings are evaluated in each runway's own frame (x along the runway from its
origin threshold, y to the left of the centreline, metres) and anti-aliased by
box-filtering over the pixel's ground footprint: :func:`_box_cov` and
:func:`_stripes_cov` integrate a bar and a run of stripes exactly, separably in x
and y. Both ends carry the same markings: edge lines, threshold bars, centreline
dashes, aiming-point and touchdown-zone marks, and each end's designator (its number
and L/R/C letter, in segment glyphs, upright for the aircraft approaching that end).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..concept_maps import MARKINGS


def _box_cov(s, h, a, b):
    """Fraction of the interval [s - h, s + h] inside [a, b] (arrays broadcast)."""
    return np.clip((np.minimum(s + h, b) - np.maximum(s - h, a)) / (2.0 * h), 0.0, 1.0)


def _stripes_cov(s, h, start, period, on, n):
    """Fraction of [s - h, s + h] covered by the stripes [start + k*period, start + k*period + on), k < n."""
    if n <= 0:
        return np.zeros_like(s)
    span = n * period

    def integral(t):
        t = np.clip(t - start, 0.0, span)
        k = np.floor(t / period)
        # remainder from the same k (np.mod can disagree with floor at multiples of period)
        return k * on + np.clip(t - k * period, 0.0, on)

    return (integral(s + h) - integral(s - h)) / (2.0 * h)


#: glyph segments as (u0, u1, v0, v1) in metres inside a glyph box of width W and height
#: H with stroke t: u across (0 = the reader's left), v along the runway (0 = the edge
#: nearer the threshold, so the glyph stands upright for the approaching aircraft)
def _segment(seg: str, W: float, H: float, t: float) -> tuple[float, float, float, float]:
    return {
        "a": (0.0, W, H - t, H), "d": (0.0, W, 0.0, t), "g": (0.0, W, H / 2 - t / 2, H / 2 + t / 2),
        # vertical strokes overlap at mid height, so the joint has no anti-aliasing seam
        "b": (W - t, W, H / 2 - t / 2, H), "c": (W - t, W, 0.0, H / 2 + t / 2),
        "e": (0.0, t, 0.0, H / 2 + t / 2), "f": (0.0, t, H / 2 - t / 2, H),
    }[seg]


_GLYPHS = {
    "0": "abcdef", "1": "bc", "2": "abdeg", "3": "abcdg", "4": "bcfg", "5": "acdfg", "6": "acdefg",
    "7": "abc", "8": "abcdefg", "9": "abcdfg", "L": "def", "C": "adef", "R": "abefgc",
}
#: designator glyph box (metres): height along the runway, width across, stroke, gap
_GLYPH_H, _GLYPH_W, _STROKE, _GAP = 18.0, 6.0, 1.5, 2.4
#: distance of the first glyph row from the threshold (past the 6-36 m threshold bars)
_GLYPH_X0 = 48.0


def opposite_designator(designator: str) -> str:
    """``'09L'`` -> ``'27R'``: the designator of the other end of the same strip."""
    num = "".join(ch for ch in designator if ch.isdigit())
    suffix = designator[len(num):]
    other = (int(num) + 17) % 36 + 1 if num else 0
    return f"{other:02d}" + {"L": "R", "R": "L"}.get(suffix, suffix)


def _segment_box(seg: str, x0: float, y_left: float) -> tuple[float, float, float, float]:
    """Runway-frame box (x0, x1, y_lo, y_hi) of one segment of a glyph starting at ``x0``, left edge ``y_left``."""
    u0, u1, v0, v1 = _segment(seg, _GLYPH_W, _GLYPH_H, _STROKE)
    # the reader looks along +x, so their left is +y: u grows towards -y
    return x0 + v0, x0 + v1, y_left - u1, y_left - u0


def _glyph_rows(designator: str) -> list[tuple[float, str]]:
    """(x start, text) of the glyph rows of one end: the letter (if any) first, then the number."""
    num = "".join(ch for ch in designator if ch.isdigit())
    letter = designator[len(num):]
    rows, x = [], _GLYPH_X0
    for text in ([letter] if letter in ("L", "R", "C") else []) + [num]:
        rows.append((x, text))
        x += _GLYPH_H + 6.0
    return rows


def _designator_coverage(xf, yf, hx, hy, designator: str) -> np.ndarray:
    """Paint coverage of one end's designator; ``xf`` from that end's threshold, ``yf`` to its left."""
    cov = np.zeros_like(xf)
    for x0, text in _glyph_rows(designator):
        width = len(text) * _GLYPH_W + (len(text) - 1) * _GAP
        near = (xf + hx > x0) & (xf - hx < x0 + _GLYPH_H) & (np.abs(yf) - hy < width / 2)
        if not near.any():
            continue
        for k, ch in enumerate(text):
            y_left = width / 2 - k * (_GLYPH_W + _GAP)
            for seg in _GLYPHS.get(ch, ""):
                xa, xb, ya, yb = _segment_box(seg, x0, y_left)
                cov = np.maximum(cov, _box_cov(xf, hx, xa, xb) * _box_cov(yf, hy, ya, yb))
    return cov


@dataclass(frozen=True)
class _Marking:
    """Runway-frame marking layout (metres) for a runway of length ``L`` and width ``W``.

    ``ends``: designators of the end at x = 0 and, when known, of the end at x = L
    (the other one is derived).
    """

    L: float
    W: float
    ends: tuple[str, ...] = ()

    @property
    def edge_w(self) -> float:
        return 0.9

    @property
    def bars_per_side(self) -> int:
        return max(2, int((self.W / 2 - 3.0 - 2.7 + 1.8) / 3.6))

    @property
    def aim(self) -> tuple[float, float, float, float]:
        """(x start, length, |y| inner, width) of the aiming-point marks."""
        x0 = 400.0 if self.L >= 2400 else (250.0 if self.L >= 1200 else 150.0)
        return x0, 60.0 if self.L >= 1200 else 45.0, max(6.0, 0.18 * self.W), min(10.0, max(4.0, 0.14 * self.W))

    def tdz(self) -> list[tuple[float, int]]:
        """Touchdown-zone bar groups: (x start, bars per side), clear of the aiming point and mid-runway."""
        x_aim = self.aim[0]
        out = []
        for x0, n in ((150.0, 3), (300.0, 3), (550.0, 2), (700.0, 2), (850.0, 1)):
            if abs(x0 - x_aim) < 70.0 or x0 + 22.5 > self.L / 2 - 50.0:
                continue
            out.append((x0, n))
        return out


#: the marking types of :func:`_marking_coverages`, in the order they are painted: the concept maps' markings
MARKING_TYPES: tuple[str, ...] = MARKINGS


def _marking_coverages(x, y, hx, hy, mk: _Marking) -> dict[str, np.ndarray]:
    """Paint coverage in [0, 1] of each marking type (:data:`MARKING_TYPES`) at runway-frame points.

    ``x, y``: 1-D arrays, metres; ``hx, hy``: half-widths of the pixel footprint along x
    and y. Both ends carry the same markings (the pattern is mirrored about the middle
    of the runway). Within a type, overlapping parts take the maximum.
    """
    L, W = mk.L, mk.W
    ay = np.abs(y)
    xf = np.minimum(x, L - x)  # distance from the nearer threshold
    out = {"edge_lines": _box_cov(ay, hy, W / 2 - mk.edge_w, W / 2)}  # x extent = runway coverage
    # threshold bars: 30 m long from 6 m, 1.8 m bars every 3.6 m from 2.7 m off the centreline
    out["threshold_bars"] = _box_cov(xf, hx, 6.0, 36.0) * _stripes_cov(ay, hy, 2.7, 3.6, 1.8, mk.bars_per_side)
    # centreline: 30 m dashes, 20 m gaps, 0.9 m wide, starting clear of the designators
    clear = _GLYPH_X0 + 2 * (_GLYPH_H + 6.0) + 6.0 if mk.ends else 60.0
    n_dash = max(0, int((L - 2 * clear + 20.0) // 50.0))
    x_start = (L - (n_dash * 50.0 - 20.0)) / 2.0
    out["centreline"] = _stripes_cov(x, hx, x_start, 50.0, 30.0, n_dash) * _box_cov(y, hy, -0.45, 0.45)
    ax0, alen, ain, aw = mk.aim
    out["aiming_point"] = _box_cov(xf, hx, ax0, ax0 + alen) * _box_cov(ay, hy, ain, ain + aw)
    tdz = np.zeros_like(xf)
    for x0, n in mk.tdz():
        outer = ain + aw
        start = outer - (n * 3.3 - 1.5)
        tdz = np.maximum(tdz, _box_cov(xf, hx, x0, x0 + 22.5) * _stripes_cov(ay, hy, start, 3.3, 1.8, n))
    out["touchdown_zone"] = tdz
    des = np.zeros_like(xf)
    if mk.ends:
        first = mk.ends[0]
        second = mk.ends[1] if len(mk.ends) > 1 else opposite_designator(first)
        # each end's designator reads upright for the aircraft approaching it
        des = np.maximum(_designator_coverage(x, y, hx, hy, first), _designator_coverage(L - x, -y, hx, hy, second))
    out["designators"] = des
    return out


def _max_coverage(covs: dict[str, np.ndarray]) -> np.ndarray:
    """The paint coverage of all marking types together: their maximum (exact: the max picks a value)."""
    vals = [covs[k] for k in MARKING_TYPES]
    cov = vals[0]
    for v in vals[1:]:
        cov = np.maximum(cov, v)
    return cov


def _marking_coverage(x, y, hx, hy, mk: _Marking) -> np.ndarray:
    """Paint coverage in [0, 1] of all runway markings at runway-frame points (metres, 1-D arrays).

    The maximum over the types of :func:`_marking_coverages` (``hx, hy``: half-widths of
    the pixel footprint along x and y).
    """
    return _max_coverage(_marking_coverages(x, y, hx, hy, mk))
