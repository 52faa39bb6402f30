"""The generator's concept map: what each rendered pixel shows, as the bits of :mod:`evidence.data.concept_maps`.

:func:`evidence.data.synth.render.render_scene` (``concepts=True``) hands a
:class:`ConceptSink` the coverages it computes anyway while painting, so the map costs
a few array operations per image and never changes the image:

* runways (:meth:`ConceptSink.runway`, per output pixel): the box-filtered surface
  coverage of each runway times the share of the pixel below the horizon. The target
  runway's gives ``runway_surface``, the others' ``other_runways``; each marking type
  (:func:`evidence.data.synth.markings._marking_coverages`) and the rubber deposits
  give their bit on every runway (coverage = surface x paint share);
* the airfield strips (:meth:`ConceptSink.strip`) and the cloud layer
  (:meth:`ConceptSink.cloud`) on the half-resolution grid they are shaded on,
  upsampled bilinearly like the layers;
* in :meth:`ConceptSink.finish`: ``sky`` from the horizon's anti-aliased alpha,
  ``horizon`` the band around the line, ``clouds`` the cloud cover times the sky
  alpha (domains that draw clouds only), the corner neighbourhoods of the target
  runway's labels, the ``shared_artifact`` mask. ``airfield_strip`` and ``ground``
  split the rest of the pixel below the horizon: strip = strip cover minus runway
  cover, ground = what neither covers (terrain), so sky + runways + strip + ground
  is the whole pixel.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..concept_geometry import corner_radius_px, disc_block, horizon_distance, horizon_half_width_px
from ..concept_maps import BIT, CORNERS, PIXEL_COVERAGE
from .markings import MARKING_TYPES

_U = np.uint32
_U8 = np.uint8


class ConceptSink:
    """Concept bits of one image, filled by the rendering steps; :meth:`finish` returns (H, W) uint32.

    ``M``: the (3, 3) pixel -> ray matrix (the horizon); ``alpha``: the sky alpha of the
    renderer; ``clouds``: whether the domain draws clouds.
    A bool mask ORs into the bits as one shift with a widening cast (``_or``): contiguous
    full-image operations only, the cheap kind.
    """

    def __init__(self, width: int, height: int, M: np.ndarray, alpha: np.ndarray, clouds: bool,
                 pixel_coverage: float = PIXEL_COVERAGE):
        self.W, self.H = int(width), int(height)
        self.thr = np.float32(pixel_coverage)
        self.M, self.alpha = M, alpha
        self.bits = np.zeros((self.H, self.W), dtype=np.uint32)
        self.runway_any = np.zeros((self.H, self.W), dtype=np.float32)
        h2, w2 = (self.H + 1) // 2, (self.W + 1) // 2
        self.strip_half = np.zeros((h2, w2), dtype=np.float32)
        self.strip_box: list[int] | None = None  # half-res rows / cols [r0, r1, c0, c1] the strips touch
        self.cloud_half = np.zeros((h2, w2), dtype=np.float32) if clouds else None
        self.cloud_rows = 0

    def _or(self, name: str, cond: np.ndarray, block: tuple[slice, slice] = (slice(None), slice(None))) -> None:
        bits = self.bits[block]
        np.bitwise_or(bits, np.left_shift(cond.view(_U8), _U(BIT[name]), dtype=_U), out=bits)

    def strip(self, rows: slice, cols: slice, cover: np.ndarray) -> None:
        """Record a strip's geometric cover (h, w) float32 of the half-res block ``rows, cols``."""
        blk = self.strip_half[rows, cols]
        np.maximum(blk, cover, out=blk)
        r0, r1, c0, c1 = rows.start, rows.stop, cols.start, cols.stop
        b = self.strip_box
        self.strip_box = [r0, r1, c0, c1] if b is None else [min(b[0], r0), max(b[1], r1), min(b[2], c0),
                                                             max(b[3], c1)]

    def cloud(self, s1: int, cover: np.ndarray) -> None:
        """Record the cloud cover (s1, w2) float32 in [0, 1] of the half-res sky rows ``:s1``."""
        if self.cloud_half is not None:
            self.cloud_half[:s1] = cover
            self.cloud_rows = s1

    def runway(self, r0: int, c0: int, idx: tuple[np.ndarray, np.ndarray], rc: np.ndarray, target: bool,
               rubber: np.ndarray, marks: dict[str, np.ndarray]) -> None:
        """Record one runway's painted pixels of a block at (``r0``, ``c0``).

        ``idx``: the block's pixels with some runway cover; ``rc``: their surface cover,
        ``rubber`` and ``marks`` (type -> paint share) at those pixels (1-D float32).
        """
        rows, cols = idx[0] + r0, idx[1] + c0  # distinct pixels: plain fancy indexing is exact
        self.runway_any[rows, cols] = np.maximum(self.runway_any[rows, cols], rc)
        vis = rc * (np.float32(1.0) - self.alpha[rows, cols])
        thr = self.thr
        b = (vis >= thr).astype(_U) << _U(BIT["runway_surface" if target else "other_runways"])
        b |= ((vis * rubber) >= thr).astype(_U) << _U(BIT["rubber"])
        for name in MARKING_TYPES:
            b |= ((vis * marks[name]) >= thr).astype(_U) << _U(BIT[name])
        self.bits[rows, cols] |= b

    def _background(self, W: int, H: int, thr: np.float32) -> None:
        """Sky, horizon band and (before the strips) ground: per pixel only in the rows near the horizon.

        The distance from the horizon is ``a u + b v + c``, so along a row it is extreme at
        the two end pixels and the row's extremes are linear in ``v``: the rows wholly
        above the band (all sky) and wholly below it (all ground) are two runs of rows.
        """
        hw = np.float32(horizon_half_width_px(W))
        d_ends = _row_ends(self.M, W, H)
        if d_ends is None:  # no horizon in the image plane: all ground
            self._or("ground", (np.float32(1.0) - self.alpha) >= thr)
            return
        lo, hi = d_ends
        margin = hw + np.float32(1e-3)  # float32 rounding between the ends and the pixels
        sky_rows, gnd_rows = np.flatnonzero(lo > margin), np.flatnonzero(hi < -margin)
        for rows, name in ((sky_rows, "sky"), (gnd_rows, "ground")):
            if rows.size:  # a run of rows (the extremes are linear in v)
                self.bits[rows[0]:rows[-1] + 1] |= _U(1 << BIT[name])
        mid = np.flatnonzero(~((lo > margin) | (hi < -margin)))
        if mid.size:
            rs = (slice(int(mid[0]), int(mid[-1]) + 1), slice(None))
            d = horizon_distance(self.M, W, H, rs[0])
            a = self.alpha[rs]
            self._or("sky", a >= thr, rs)
            self._or("horizon", np.abs(d) <= hw, rs)
            self._or("ground", (np.float32(1.0) - a) >= thr, rs)

    def finish(self, corners: np.ndarray, artifact: np.ndarray | None = None) -> np.ndarray:
        """The (H, W) uint32 bits, given the target's label corners (4, 2) px (TR, TL, BL, BR)."""
        W, H, thr, bits = self.W, self.H, self.thr, self.bits
        alpha = self.alpha
        self._background(W, H, thr)
        # ground: the share below the horizon that neither a runway nor a strip covers; off the
        # strips' block no runway lies either (each runway lies inside its strip)
        if self.strip_box is not None:
            r0, r1, c0, c1 = self.strip_box
            blk, strip = _upsampled_block(self.strip_half, r0, r1, c0, c1, W, H)
        elif self.runway_any.any():
            blk, strip = (slice(None), slice(None)), np.zeros((H, W), np.float32)
        else:
            blk = None
        if blk is not None:
            rw, bl = self.runway_any[blk], np.float32(1.0) - alpha[blk]
            bits[blk] &= ~_U(1 << BIT["ground"])
            self._or("airfield_strip", (bl * np.maximum(strip - rw, np.float32(0.0))) >= thr, blk)
            self._or("ground", (bl * (np.float32(1.0) - np.maximum(strip, rw))) >= thr, blk)
        if self.cloud_half is not None and self.cloud_rows:
            cblk, cl = _upsampled_block(self.cloud_half, 0, self.cloud_rows, 0, self.cloud_half.shape[1], W, H)
            self._or("clouds", (cl * alpha[cblk]) >= thr, cblk)
        r = corner_radius_px(W)
        for name, c in zip(CORNERS, np.asarray(corners, dtype=np.float64)):
            blk = disc_block(c, r, W, H)
            if blk is not None:
                self._or(name, blk[1], blk[0])
        if artifact is not None:
            self._or("shared_artifact", artifact)
        return self.bits


def _row_ends(M: np.ndarray, W: int, H: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(lowest, highest) horizon distance (px) of each image row, (H,) float32 each; None without a horizon.

    The expression of :func:`~evidence.data.concept_geometry.horizon_distance` at the
    first and the last pixel column (the same float32 values).
    """
    gz = math.hypot(M[2, 0], M[2, 1])
    if gz < 1e-12:
        return None
    f32 = np.float32
    v = np.arange(H, dtype=np.float32) + f32(0.5)
    rest = f32(M[2, 1] / gz) * v + f32(M[2, 2] / gz)
    d0 = f32(M[2, 0] / gz) * f32(0.5) + rest
    d1 = f32(M[2, 0] / gz) * f32(W - 0.5) + rest
    return np.minimum(d0, d1), np.maximum(d0, d1)


def _upsampled_block(half: np.ndarray, r0: int, r1: int, c0: int, c1: int, W: int, H: int
                     ) -> tuple[tuple[slice, slice], np.ndarray]:
    """The full-res block of half-res rows ``r0:r1``, cols ``c0:c1`` and its bilinear upsampling.

    Equal to ``cv2.resize(half, (W, H))`` on that block: for even sizes only the block and
    one half-res sample around it are resampled (bilinear reads one neighbour each side).
    """
    blk = (slice(2 * r0, min(H, 2 * r1)), slice(2 * c0, min(W, 2 * c1)))
    h2, w2 = half.shape
    if W != 2 * w2 or H != 2 * h2:
        return blk, cv2.resize(half, (W, H), interpolation=cv2.INTER_LINEAR)[blk]
    e0, e1, f0, f1 = max(0, r0 - 1), min(h2, r1 + 1), max(0, c0 - 1), min(w2, c1 + 1)
    up = cv2.resize(half[e0:e1, f0:f1], (2 * (f1 - f0), 2 * (e1 - e0)), interpolation=cv2.INTER_LINEAR)
    return blk, up[2 * (r0 - e0):2 * (r0 - e0) + (blk[0].stop - blk[0].start),
                   2 * (c0 - f0):2 * (c0 - f0) + (blk[1].stop - blk[1].start)]
