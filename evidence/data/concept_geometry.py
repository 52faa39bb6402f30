"""Image-plane geometry of the concept maps: polygon coverage, corner neighbourhoods, the horizon.

The pieces :mod:`evidence.data.concept_maps` (labels of real data) and the generator
(:mod:`evidence.data.synth.concept_bits`) share, so a concept means the same pixels
whichever way its map was made. Pixel ``(row i, col j)`` has its centre at
``(j + 0.5, i + 0.5)`` (:mod:`evidence.data.camera`). No file I/O here.
"""

from __future__ import annotations

import math

import numpy as np

#: corner neighbourhood: pixels whose centre lies within max(CORNER_MIN_PX, CORNER_WIDTH_FRACTION * width)
#: of the projected corner
CORNER_MIN_PX = 2.0
CORNER_WIDTH_FRACTION = 0.02
#: horizon band: pixels whose centre lies within max(HORIZON_MIN_PX, HORIZON_WIDTH_FRACTION * width)
#: of the horizon line (the image of the ground plane's line at infinity)
HORIZON_MIN_PX = 2.0
HORIZON_WIDTH_FRACTION = 0.01
#: sub-samples per pixel side of the polygon coverage of label-derived maps
SUPERSAMPLE = 4


def corner_radius_px(width: int) -> float:
    """Radius (px) of a corner's neighbourhood in an image ``width`` px wide."""
    return max(CORNER_MIN_PX, CORNER_WIDTH_FRACTION * float(width))


def horizon_half_width_px(width: int) -> float:
    """Half width (px) of the horizon band in an image ``width`` px wide."""
    return max(HORIZON_MIN_PX, HORIZON_WIDTH_FRACTION * float(width))


def disc_block(centre: np.ndarray, radius: float, width: int, height: int
               ) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """The pixels whose centre lies within ``radius`` px of ``centre`` (x, y) px, as a block.

    Returns ``((rows, cols), mask)`` with ``mask`` (h, w) bool over the image block
    ``[rows, cols]``, or None when no pixel of the image is that near.
    """
    cx, cy = float(centre[0]), float(centre[1])
    if not (math.isfinite(cx) and math.isfinite(cy)):
        return None
    c0, c1 = max(0, int(math.floor(cx - radius))), min(width, int(math.ceil(cx + radius)) + 1)
    r0, r1 = max(0, int(math.floor(cy - radius))), min(height, int(math.ceil(cy + radius)) + 1)
    if c0 >= c1 or r0 >= r1:
        return None
    u = np.arange(c0, c1, dtype=np.float64)[None, :] + 0.5
    v = np.arange(r0, r1, dtype=np.float64)[:, None] + 0.5
    return (slice(r0, r1), slice(c0, c1)), (u - cx) ** 2 + (v - cy) ** 2 <= radius * radius


def disc_mask(centre: np.ndarray, radius: float, width: int, height: int) -> np.ndarray:
    """(H, W) bool: pixels whose centre lies within ``radius`` px of ``centre`` (x, y) px."""
    out = np.zeros((height, width), dtype=bool)
    blk = disc_block(centre, radius, width, height)
    if blk is not None:
        (rs, cs), m = blk
        out[rs, cs] = m
    return out


def polygon_coverage(poly: np.ndarray, width: int, height: int, ss: int = SUPERSAMPLE) -> np.ndarray:
    """(H, W) float32 share of each pixel inside the polygon ``poly`` (n, 2) px (even-odd rule).

    Estimated on ``ss x ss`` sub-pixel centres per pixel of the polygon's bounding box:
    a multiple of ``1 / ss**2``.
    """
    poly = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((height, width), dtype=np.float32)
    if poly.shape[0] < 3 or not np.isfinite(poly).all():
        return out
    c0, c1 = max(0, int(math.floor(poly[:, 0].min()))), min(width, int(math.ceil(poly[:, 0].max())))
    r0, r1 = max(0, int(math.floor(poly[:, 1].min()))), min(height, int(math.ceil(poly[:, 1].max())))
    if c0 >= c1 or r0 >= r1:
        return out
    x = c0 + (np.arange((c1 - c0) * ss) + 0.5) / ss
    y = r0 + (np.arange((r1 - r0) * ss) + 0.5) / ss
    inside = np.zeros((y.size, x.size), dtype=bool)
    X, Y = x[None, :], y[:, None]
    for k in range(poly.shape[0]):
        (xa, ya), (xb, yb) = poly[k], poly[(k + 1) % poly.shape[0]]
        if ya == yb:
            continue
        # crossing number: the edge straddles the row and the crossing lies right of the point
        straddle = (ya > Y) != (yb > Y)
        xc = xa + (Y - ya) * (xb - xa) / (yb - ya)
        inside ^= straddle & (X < xc)
    cov = inside.reshape(r1 - r0, ss, c1 - c0, ss).mean(axis=(1, 3), dtype=np.float64)
    out[r0:r1, c0:c1] = cov
    return out


def horizon_distance(M: np.ndarray, width: int, height: int, rows: slice = slice(None)) -> np.ndarray | None:
    """(h, W) float32 signed distance (px) of each pixel centre from the horizon, > 0 above it.

    ``M``: (3, 3) pixel -> world ray matrix (:func:`evidence.data.camera.pixel_ray_matrix`);
    the horizon is the line ``d_z = 0`` of the rays; ``rows``: the image rows wanted
    (default all). None when the optical axis is vertical (no horizon line in the image).
    """
    gz = math.hypot(M[2, 0], M[2, 1])
    if gz < 1e-12:
        return None
    f32 = np.float32
    u = (np.arange(width, dtype=np.float32) + 0.5)[None, :]
    v = (np.arange(height, dtype=np.float32) + 0.5)[rows, None]
    # the same expression (and float32 rounding) as the generator's sky alpha
    return f32(M[2, 0] / gz) * u + (f32(M[2, 1] / gz) * v + f32(M[2, 2] / gz))


def sky_alpha_from_distance(d: np.ndarray) -> np.ndarray:
    """(H, W) float32 share of each pixel above the horizon from its signed distance ``d`` (px)."""
    return np.clip(d + np.float32(0.5), 0.0, 1.0)


def side_band(poly: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The two side bands of a runway quadrilateral (TR, TL, BL, BR px), each ``fraction`` of its width.

    Returns the left band (along TL-BL) and the right band (along TR-BR) as (4, 2)
    polygons: the edge and the line through the points ``fraction`` of the way across
    the far (TL-TR) and the near (BL-BR) edge (image-plane ratios: an approximation
    of the ground's under perspective, exact for a runway seen straight down).
    """
    tr, tl, bl, br = (np.asarray(p, dtype=np.float64) for p in np.asarray(poly).reshape(4, 2))
    f = float(fraction)
    left = np.stack([tl, tl + f * (tr - tl), bl + f * (br - bl), bl])
    right = np.stack([tr, br, br + f * (bl - br), tr + f * (tl - tr)])
    return left, right
