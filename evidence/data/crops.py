"""BOGO and inverse-BOGO crops, keypoint labels and the L/R/C cue (pure numerics).

Conventions (docs/method.md, Data):

* Coordinates are continuous pixels, origin at the top-left corner of the
  top-left pixel; a crop with integer top-left ``(x0, y0)`` and side ``S``
  covers ``[x0, x0 + S) x [y0, y0 + S)``. A point is *inside* the crop (a
  *visible* keypoint) iff it lies in that half-open square.
* Downscale. ``B`` = bounding box of the 4 corners, clipped to the image
  (corners outside the image cannot be seen in any crop), grown by ``margin``
  output pixels on each side. The whole image is downscaled (area
  interpolation) by ``f = min(1, (S - 1 - 2 margin) / w_B, (S - 1 - 2 margin) / h_B)``;
  the ``- 1`` makes an *integer* placement always exist. The resized size is
  ``floor(W f) x floor(H f)`` (at least 1), so the per-axis factors
  ``fx = W'/W``, ``fy = H'/H`` never exceed ``f``; corners map as ``x' = fx x``.
* Padding. Where the (resized) image is smaller than ``S`` along an axis, the
  crop window must cover the whole image along that axis (the rest is zero
  padding): positions ``x0 in [W' - S, 0]``. Otherwise it lies inside the image:
  ``x0 in [0, W' - S]``.
* BOGO: uniform over the integer positions where the crop lies inside the
  (padded) image and contains ``B`` intersected with the image. When ``B``
  reaches past an image border the crop touches that border; corners outside
  the image are then invisible. Impossible only when the runway's box does not
  meet the image at all.
* Inverse-BOGO: same downscale; uniform over the positions (same range) where
  no corner is inside the crop. ``strict``: the closed crop square must not
  intersect the runway polygon (taken as the convex hull of the 4 corners,
  which is the polygon for a proper quadrilateral). Impossible when no such
  position exists (the runway fills the image); the caller skips and counts.
* Both position sets are computed exactly (interval arithmetic / per-row
  intervals) and sampled uniformly with one integer draw: no rejection loop.
* Cue: after the downscale and the crop, a solid ``patch//2 x patch//2`` block
  at pixel ``(0, 0)``: pure red = L, pure blue = R, pure green = C, nothing
  without a suffix (RGB channel order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: RGB colour of each cue letter
CUE_COLORS: dict[str, tuple[int, int, int]] = {"L": (255, 0, 0), "R": (0, 0, 255), "C": (0, 255, 0)}


@dataclass(frozen=True)
class Geometry:
    """Downscale of one image for one runway.

    ``scale``: the target factor ``f``; ``fx``, ``fy``: the realised per-axis
    factors (resized / original); ``width``, ``height``: resized size in pixels;
    ``orig_width``, ``orig_height``: the original size.
    """

    scale: float
    fx: float
    fy: float
    width: int
    height: int
    orig_width: int
    orig_height: int

    @property
    def downscaled(self) -> bool:
        return self.width != self.orig_width or self.height != self.orig_height


@dataclass(frozen=True)
class CropPlan:
    """A drawn crop: geometry plus the crop's top-left ``(x0, y0)`` in resized pixels."""

    geometry: Geometry
    x0: int
    y0: int
    size: int
    n_positions: int  #: how many positions the crop was drawn from


def _axis_box(lo: float, hi: float, n: int) -> tuple[float, float] | None:
    """Clip ``[lo, hi]`` to ``[0, n]``; None when they do not meet."""
    a, b = max(lo, 0.0), min(hi, float(n))
    return (a, b) if b >= a else None


def plan_geometry(corners: np.ndarray, image_wh: tuple[int, int], size: int, margin: float) -> Geometry | None:
    """The downscale for a runway (see module docstring); None if its box misses the image.

    ``corners``: ``[4, 2]`` original pixels; ``image_wh``: ``(W, H)``; ``size``: ``S``;
    ``margin``: output pixels. Requires ``S - 1 - 2 margin > 0``.
    """
    W, H = int(image_wh[0]), int(image_wh[1])
    room = size - 1 - 2.0 * margin
    if room <= 0:
        raise ValueError(f"crop size {size} leaves no room for a margin of {margin} px")
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    bx = _axis_box(c[:, 0].min(), c[:, 0].max(), W)
    by = _axis_box(c[:, 1].min(), c[:, 1].max(), H)
    if bx is None or by is None:
        return None
    wb, hb = bx[1] - bx[0], by[1] - by[0]
    f = min(1.0, room / wb if wb > 0 else 1.0, room / hb if hb > 0 else 1.0)
    if f >= 1.0:
        return Geometry(1.0, 1.0, 1.0, W, H, W, H)
    w2 = max(1, int(math.floor(W * f)))
    h2 = max(1, int(math.floor(H * f)))
    return Geometry(f, w2 / W, h2 / H, w2, h2, W, H)


def scaled_corners(corners: np.ndarray, geom: Geometry) -> np.ndarray:
    """Corners ``[4, 2]`` in resized-image pixels."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    return c * np.array([geom.fx, geom.fy])


def _image_range(n: int, size: int) -> tuple[int, int]:
    """Integer crop positions along one axis allowed by the (padded) image: inclusive."""
    return (0, n - size) if n >= size else (n - size, 0)


def _bogo_axis(b0: float, b1: float, n: int, size: int) -> tuple[int, int] | None:
    """Inclusive integer range of ``x0`` with the crop inside the padded image containing ``[b0,b1]`` ∩ image."""
    lo_img, hi_img = _image_range(n, size)
    if b1 <= 0 or b0 >= n:
        return None
    hi = min(hi_img, int(math.floor(max(b0, 0.0))))
    # right edge: strictly inside the half-open crop, unless it reaches the image border
    lo = max(lo_img, int(math.floor(b1 - size)) + 1) if b1 < n else max(lo_img, n - size)
    return (lo, hi) if lo <= hi else None


def bogo_ranges(corners_s: np.ndarray, geom: Geometry, size: int, margin: float):
    """Inclusive ``((x_lo, x_hi), (y_lo, y_hi))`` of valid BOGO positions, or None.

    ``corners_s``: ``[4, 2]`` corners in resized pixels. The set is a rectangle.
    """
    c = np.asarray(corners_s, dtype=np.float64)
    rx = _bogo_axis(c[:, 0].min() - margin, c[:, 0].max() + margin, geom.width, size)
    ry = _bogo_axis(c[:, 1].min() - margin, c[:, 1].max() + margin, geom.height, size)
    if rx is None or ry is None:
        return None
    return rx, ry


# ----------------------------------------------------------------------------- inverse positions


@dataclass(frozen=True)
class RowIntervals:
    """Valid positions as, per crop row ``y0``, the range ``[xlo, xhi]`` minus ``[flo, fhi]``.

    Arrays over ``y0 = y_start .. y_start + len - 1``. ``flo > fhi`` means nothing
    forbidden in that row. Used for the strict inverse set.
    """

    y_start: int
    xlo: int
    xhi: int
    flo: np.ndarray
    fhi: np.ndarray

    def counts(self) -> np.ndarray:
        width = self.xhi - self.xlo + 1
        a = np.maximum(self.flo, self.xlo)
        b = np.minimum(self.fhi, self.xhi)
        return width - np.maximum(b - a + 1, 0)


def _cells_inverse(corners_s: np.ndarray, geom: Geometry, size: int):
    """Non-strict inverse set as a grid of cells: (xedges, yedges, valid[ny, nx])."""
    (xl, xh), (yl, yh) = _image_range(geom.width, size), _image_range(geom.height, size)
    c = np.floor(np.asarray(corners_s, dtype=np.float64)).astype(np.int64)
    # corner k is inside crop at x0 iff floor(xk) - S + 1 <= x0 <= floor(xk)  (same for y)
    fx = [(int(v) - size + 1, int(v) + 1) for v in c[:, 0]]  # half-open [a, b)
    fy = [(int(v) - size + 1, int(v) + 1) for v in c[:, 1]]
    xs = sorted({xl, xh + 1, *[min(max(a, xl), xh + 1) for ab in fx for a in ab]})
    ys = sorted({yl, yh + 1, *[min(max(a, yl), yh + 1) for ab in fy for a in ab]})
    xe, ye = np.array(xs, dtype=np.int64), np.array(ys, dtype=np.int64)
    valid = np.ones((len(ys) - 1, len(xs) - 1), dtype=bool)
    xc, yc = xe[:-1], ye[:-1]  # every cell lies wholly in or out of each rectangle
    for (ax, bx), (ay, by) in zip(fx, fy):
        inx = (xc >= ax) & (xc < bx)
        iny = (yc >= ay) & (yc < by)
        valid &= ~(iny[:, None] & inx[None, :])
    return xe, ye, valid


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise, monotone chain) of ``[n, 2]`` points; may be degenerate."""
    pts = sorted(map(tuple, np.asarray(points, dtype=np.float64)))
    pts = list(dict.fromkeys(pts))
    if len(pts) <= 2:
        return np.array(pts, dtype=np.float64)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=np.float64)


def _strict_rows(corners_s: np.ndarray, geom: Geometry, size: int) -> RowIntervals:
    """Strict inverse set: positions whose closed crop square misses the runway hull.

    The closed square at ``p`` meets convex ``P`` iff ``p`` is in the Minkowski sum
    ``F = P + [-S, 0]^2``, itself convex (hull of the corners shifted by the 4
    square vertices). Per integer row ``y0`` the forbidden ``x0`` form one
    interval ``[ceil(a), floor(b)]`` where ``[a, b]`` is ``F``'s slice at ``y = y0``.
    """
    (xl, xh), (yl, yh) = _image_range(geom.width, size), _image_range(geom.height, size)
    c = np.asarray(corners_s, dtype=np.float64)
    shifts = np.array([[0, 0], [-size, 0], [0, -size], [-size, -size]], dtype=np.float64)
    F = _hull((c[:, None, :] + shifts[None, :, :]).reshape(-1, 2))
    ys = np.arange(yl, yh + 1, dtype=np.float64)
    a = np.full(ys.shape, np.inf)
    b = np.full(ys.shape, -np.inf)
    n = len(F)
    for i in range(n):
        p, q = F[i], F[(i + 1) % n]
        y_lo, y_hi = min(p[1], q[1]), max(p[1], q[1])
        on = (ys >= y_lo) & (ys <= y_hi)
        if not on.any():
            continue
        if q[1] == p[1]:
            xa, xb = min(p[0], q[0]), max(p[0], q[0])
            a[on] = np.minimum(a[on], xa)
            b[on] = np.maximum(b[on], xb)
        else:
            t = (ys[on] - p[1]) / (q[1] - p[1])
            x = p[0] + t * (q[0] - p[0])
            a[on] = np.minimum(a[on], x)
            b[on] = np.maximum(b[on], x)
    hit = np.isfinite(a)
    # a tiny tolerance keeps float round-off in the slice from admitting touching squares
    flo = np.where(hit, np.ceil(np.where(hit, a, 0) - 1e-9), 1).astype(np.int64)
    fhi = np.where(hit, np.floor(np.where(hit, b, 0) + 1e-9), 0).astype(np.int64)
    return RowIntervals(y_start=yl, xlo=xl, xhi=xh, flo=flo, fhi=fhi)


def inverse_count(corners_s: np.ndarray, geom: Geometry, size: int, strict: bool = False) -> int:
    """Number of valid inverse-BOGO positions (0 = impossible)."""
    if strict:
        return int(_strict_rows(corners_s, geom, size).counts().sum())
    xe, ye, valid = _cells_inverse(corners_s, geom, size)
    w, h = np.diff(xe), np.diff(ye)
    return int((h[:, None] * w[None, :] * valid).sum())


def _draw_inverse(corners_s, geom, size, strict, rng: np.random.Generator) -> tuple[int, int, int] | None:
    if strict:
        rows = _strict_rows(corners_s, geom, size)
        cnt = rows.counts()
        total = int(cnt.sum())
        if total == 0:
            return None
        u = int(rng.integers(total))
        cum = np.cumsum(cnt)
        r = int(np.searchsorted(cum, u, side="right"))
        k = u - (int(cum[r - 1]) if r else 0)  # k-th valid x in row r
        fa, fb = max(int(rows.flo[r]), rows.xlo), min(int(rows.fhi[r]), rows.xhi)
        left = fa - rows.xlo if fa <= fb else rows.xhi - rows.xlo + 1
        x0 = rows.xlo + k if k < left else fb + 1 + (k - left)
        return x0, rows.y_start + r, total
    xe, ye, valid = _cells_inverse(corners_s, geom, size)
    w, h = np.diff(xe), np.diff(ye)
    weights = (h[:, None] * w[None, :] * valid).ravel()
    total = int(weights.sum())
    if total == 0:
        return None
    u = int(rng.integers(total))
    cum = np.cumsum(weights)
    cell = int(np.searchsorted(cum, u, side="right"))
    k = u - (int(cum[cell - 1]) if cell else 0)
    j, i = divmod(cell, len(w))
    dy, dx = divmod(k, int(w[i]))
    return int(xe[i]) + dx, int(ye[j]) + dy, total


# ----------------------------------------------------------------------------- public planning


def plan_crop(corners: np.ndarray, image_wh: tuple[int, int], size: int, margin: float,
              mode: str, rng: np.random.Generator, strict: bool = False) -> CropPlan | None:
    """Draw one crop for a runway; None when impossible (caller skips and counts).

    ``corners``: ``[4, 2]`` original pixels (TR, TL, BL, BR); ``image_wh``: original
    ``(W, H)``; ``mode``: ``"bogo"`` or ``"inverse"``; ``rng`` draws the position.
    """
    geom = plan_geometry(corners, image_wh, size, margin)
    if geom is None:
        return None
    cs = scaled_corners(corners, geom)
    if mode == "bogo":
        r = bogo_ranges(cs, geom, size, margin)
        if r is None:
            return None
        (xl, xh), (yl, yh) = r
        nx, ny = xh - xl + 1, yh - yl + 1
        u = int(rng.integers(nx * ny))
        dy, dx = divmod(u, nx)
        return CropPlan(geom, xl + dx, yl + dy, size, nx * ny)
    if mode == "inverse":
        d = _draw_inverse(cs, geom, size, strict, rng)
        if d is None:
            return None
        return CropPlan(geom, d[0], d[1], size, d[2])
    raise ValueError(f"unknown crop mode {mode!r} (expected 'bogo' or 'inverse')")


def count_positions(corners: np.ndarray, image_wh: tuple[int, int], size: int, margin: float,
                    mode: str, strict: bool = False) -> tuple[Geometry | None, int]:
    """``(geometry, number of valid positions)`` without drawing (0: impossible)."""
    geom = plan_geometry(corners, image_wh, size, margin)
    if geom is None:
        return None, 0
    cs = scaled_corners(corners, geom)
    if mode == "bogo":
        r = bogo_ranges(cs, geom, size, margin)
        if r is None:
            return geom, 0
        (xl, xh), (yl, yh) = r
        return geom, (xh - xl + 1) * (yh - yl + 1)
    if mode == "inverse":
        return geom, inverse_count(cs, geom, size, strict)
    raise ValueError(f"unknown crop mode {mode!r} (expected 'bogo' or 'inverse')")


def crop_possible(corners: np.ndarray, image_wh: tuple[int, int], size: int, margin: float,
                  mode: str, strict: bool = False) -> tuple[Geometry | None, bool]:
    """``(geometry, whether a valid position exists)``; same answer as ``count_positions(...)[1] > 0``.

    Inverse mode first tries an O(1) sufficient test: the crop at an extreme of
    the position range lies wholly beside the runway's bounding box (which
    contains the polygon); only otherwise are the positions counted.
    """
    geom = plan_geometry(corners, image_wh, size, margin)
    if geom is None:
        return None, False
    if mode == "inverse":
        cs = scaled_corners(corners, geom)
        for ax, n in ((0, geom.width), (1, geom.height)):
            lo, hi = _image_range(n, size)
            if cs[:, ax].min() > lo + size or cs[:, ax].max() < hi:
                return geom, True
    return geom, count_positions(corners, image_wh, size, margin, mode, strict)[1] > 0


def resize_image(image: np.ndarray, geom: Geometry) -> np.ndarray:
    """Image ``[H, W, C]`` resized to the geometry (area interpolation; identity when f = 1)."""
    if image.shape[1] == geom.width and image.shape[0] == geom.height:
        return image
    import cv2

    return cv2.resize(image, (geom.width, geom.height), interpolation=cv2.INTER_AREA)


def extract_crop(resized: np.ndarray, x0: int, y0: int, size: int) -> np.ndarray:
    """``[S, S, C]`` window at ``(x0, y0)`` of ``resized``; outside pixels are 0 (padding)."""
    h, w = resized.shape[:2]
    out = np.zeros((size, size) + resized.shape[2:], dtype=resized.dtype)
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + size, w), min(y0 + size, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = resized[sy0:sy1, sx0:sx1]
    return out


def crop_keypoints(corners: np.ndarray, plan: CropPlan) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints ``[4, 2]`` float32 normalised crop coords ``(x, y) / S`` and visibility ``[4]`` bool.

    Visible iff inside the half-open crop, i.e. normalised value in ``[0, 1)``;
    invisible keypoints keep their (out-of-range) normalised coordinates.
    """
    cs = scaled_corners(corners, plan.geometry)
    rel = (cs - np.array([plan.x0, plan.y0], dtype=np.float64)) / plan.size
    vis = np.all((rel >= 0.0) & (rel < 1.0), axis=1)
    return rel.astype(np.float32), vis


def paint_cue(crop: np.ndarray, cue: str, patch: int) -> np.ndarray:
    """Paint the cue block (``patch//2`` square at pixel (0, 0)) in place on an RGB uint8 crop; returns it."""
    color = CUE_COLORS.get(cue)
    if color is not None:
        k = patch // 2
        crop[:k, :k] = np.asarray(color, dtype=crop.dtype)
    return crop


def render_crop(image: np.ndarray, corners: np.ndarray, plan: CropPlan, cue: str, patch: int) -> np.ndarray:
    """Resize + crop + cue: the RGB uint8 ``[S, S, 3]`` model input before normalisation."""
    crop = extract_crop(resize_image(image, plan.geometry), plan.x0, plan.y0, plan.size)
    return paint_cue(crop, cue, patch)
