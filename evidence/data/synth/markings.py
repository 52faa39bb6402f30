"""Runway paint of the generator: marking layout and exact box-filtered coverage.

Markings are evaluated in each runway's own frame (x along the runway from its
origin threshold, y to the left of the centreline, metres) and anti-aliased by
box-filtering over the pixel's ground footprint: :func:`_box_cov` and
:func:`_stripes_cov` integrate a bar and a run of stripes exactly, separably in x
and y. Both ends carry the same markings: edge lines, threshold bars, centreline
dashes, aiming-point and touchdown-zone marks (designator numbers are not painted).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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


@dataclass(frozen=True)
class _Marking:
    """Runway-frame marking layout (metres) for a runway of length ``L`` and width ``W``."""

    L: float
    W: float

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


def _marking_coverage(x, y, hx, hy, mk: _Marking) -> np.ndarray:
    """Paint coverage in [0, 1] of runway markings at runway-frame points (metres, 1-D arrays).

    ``hx, hy``: half-widths of the pixel footprint along x and y. Both ends carry the
    same markings (the pattern is mirrored about the middle of the runway).
    """
    L, W = mk.L, mk.W
    ay = np.abs(y)
    xf = np.minimum(x, L - x)  # distance from the nearer threshold
    cov = _box_cov(ay, hy, W / 2 - mk.edge_w, W / 2)  # edge lines (x extent = runway coverage)
    # threshold bars: 30 m long from 6 m, 1.8 m bars every 3.6 m from 2.7 m off the centreline
    bars = _box_cov(xf, hx, 6.0, 36.0) * _stripes_cov(ay, hy, 2.7, 3.6, 1.8, mk.bars_per_side)
    cov = np.maximum(cov, bars)
    # centreline: 30 m dashes, 20 m gaps, 0.9 m wide, from 60 m to L - 60 m
    n_dash = max(0, int((L - 120.0 + 20.0) // 50.0))
    x_start = (L - (n_dash * 50.0 - 20.0)) / 2.0
    cl = _stripes_cov(x, hx, x_start, 50.0, 30.0, n_dash) * _box_cov(y, hy, -0.45, 0.45)
    cov = np.maximum(cov, cl)
    ax0, alen, ain, aw = mk.aim
    aim = _box_cov(xf, hx, ax0, ax0 + alen) * _box_cov(ay, hy, ain, ain + aw)
    cov = np.maximum(cov, aim)
    for x0, n in mk.tdz():
        outer = ain + aw
        start = outer - (n * 3.3 - 1.5)
        cov = np.maximum(cov, _box_cov(xf, hx, x0, x0 + 22.5) * _stripes_cov(ay, hy, start, 3.3, 1.8, n))
    return cov
