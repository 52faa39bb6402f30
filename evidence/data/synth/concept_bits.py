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

import cv2
import numpy as np

from ..concept_geometry import corner_radius_px, disc_block, horizon_half_width_px
from ..concept_maps import BIT, CORNERS, PIXEL_COVERAGE
from .markings import MARKING_TYPES

_U = np.uint32
_U8 = np.uint8


class ConceptSink:
    """Concept bits of one image, filled by the rendering steps; :meth:`finish` returns (H, W) uint32.

    ``dist``: (H, W) float32 signed pixel distance from the horizon (> 0 above);
    ``alpha``: the sky alpha of the renderer; ``clouds``: whether the domain draws clouds.
    The bits are kept as three uint8 planes (bits 0-7, 8-15, 16-23: the map's R, G, B):
    a bool mask ORs into a plane without a widening cast.
    """

    def __init__(self, width: int, height: int, dist: np.ndarray, alpha: np.ndarray, clouds: bool,
                 pixel_coverage: float = PIXEL_COVERAGE):
        self.W, self.H = int(width), int(height)
        self.thr = np.float32(pixel_coverage)
        self.dist, self.alpha = dist, alpha
        self.planes = np.zeros((4, self.H, self.W), dtype=np.uint8)  # the 4th stays 0: a little-endian uint32
        self.runway_any = np.zeros((self.H, self.W), dtype=np.float32)
        h2, w2 = (self.H + 1) // 2, (self.W + 1) // 2
        self.strip_half = np.zeros((h2, w2), dtype=np.float32)
        self.strip_box: list[int] | None = None  # half-res rows / cols [r0, r1, c0, c1] the strips touch
        self.cloud_half = np.zeros((h2, w2), dtype=np.float32) if clouds else None

    def _or(self, name: str, cond: np.ndarray, block: tuple[slice, slice] = (slice(None), slice(None))) -> None:
        i = BIT[name]
        plane = self.planes[i >> 3][block]
        plane |= cond.view(_U8) << _U8(i & 7)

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
        for j in range(3):
            self.planes[j][rows, cols] |= ((b >> _U(8 * j)) & _U(0xFF)).astype(_U8)

    def finish(self, corners: np.ndarray, artifact: np.ndarray | None = None) -> np.ndarray:
        """The (H, W) uint32 bits, given the target's label corners (4, 2) px (TR, TL, BL, BR)."""
        W, H, thr = self.W, self.H, self.thr
        alpha = self.alpha
        self._or("sky", alpha >= thr)
        self._or("horizon", np.abs(self.dist) <= np.float32(horizon_half_width_px(W)))
        below = np.float32(1.0) - alpha
        # ground: the share below the horizon that neither a runway nor a strip covers; off the
        # strips' block no runway lies either (each runway lies inside its strip)
        ground = below >= thr
        if self.strip_box is not None:
            r0, r1, c0, c1 = self.strip_box
            blk = (slice(2 * r0, min(H, 2 * r1)), slice(2 * c0, min(W, 2 * c1)))
            strip = cv2.resize(self.strip_half, (W, H), interpolation=cv2.INTER_LINEAR)[blk]
            rw, bl = self.runway_any[blk], below[blk]
            self._or("airfield_strip", (bl * np.maximum(strip - rw, np.float32(0.0))) >= thr, blk)
            ground[blk] = (bl * (np.float32(1.0) - np.maximum(strip, rw))) >= thr
        elif self.runway_any.any():
            ground = (below * (np.float32(1.0) - self.runway_any)) >= thr
        self._or("ground", ground)
        if self.cloud_half is not None:
            cl = cv2.resize(self.cloud_half, (W, H), interpolation=cv2.INTER_LINEAR)
            self._or("clouds", (cl * alpha) >= thr)
        r = corner_radius_px(W)
        for name, c in zip(CORNERS, np.asarray(corners, dtype=np.float64)):
            blk = disc_block(c, r, W, H)
            if blk is not None:
                self._or(name, blk[1], blk[0])
        if artifact is not None:
            self._or("shared_artifact", artifact)
        return np.ascontiguousarray(np.moveaxis(self.planes, 0, -1)).view("<u4")[..., 0].astype(np.uint32)
