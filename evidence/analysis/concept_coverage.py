"""Which concepts each patch token of a crop shows: patch coverage fractions and presence (pure numerics).

A concept map is a uint32 bit map ``[H, W]`` at the image's resolution (bit ``c`` set:
concept ``c`` covers that pixel). The model's crop is the image resized to
``(width, height)`` with OpenCV's area interpolation (``INTER_AREA``), then the
``size x size`` window at ``(x0, y0)`` of the resized image (zero padding outside it),
cut into ``G x G`` patches of ``P`` px, row-major (patch 0, the cue patch, is never
coded). :func:`patch_coverage` gives the fraction of each patch that each concept
covers after exactly that resampling: the mean over the patch's pixels of the concept's
binary plane resized as the pixels were. Area interpolation is separable, so the
fraction is ``Py @ B_c @ Px.T`` with 1-D weights ``Py`` [G, H], ``Px`` [G, W] taken from
OpenCV itself (:func:`area_weights`); a compiled kernel sums the weights over the
map's runs of equal value, so no bit plane is unpacked. See docs/method.md, "Concept labels".
"""

from __future__ import annotations

import functools

import numpy as np

from ..jit import jit

from ..validation import ANALYSIS as check
from ..validation import AnalysisInputError

#: presence threshold kinds: "area" concepts (surfaces), "thin" ones (markings, corners, bands, the artifact),
#: "region" ones (sky, ground: a token shows them when they fill most of its patch)
PRESENCE_KINDS = ("area", "thin", "region")
_THIN = ("edge_lines", "threshold_bars", "centreline", "aiming_point", "touchdown_zone", "designators", "rubber",
         "corner_tr", "corner_tl", "corner_bl", "corner_br", "horizon", "shared_artifact")
_REGION = ("sky", "ground")


def presence_kind(name: str) -> str:
    """The presence kind of concept ``name``: "thin", "region", else "area" (any other concept)."""
    return "thin" if name in _THIN else "region" if name in _REGION else "area"


def presence_thresholds(names, area: float, thin: float, region: float) -> np.ndarray:
    """float64 [C]: the patch fraction at which each concept of ``names`` counts as present."""
    levels = {"area": area, "thin": thin, "region": region}
    for kind, v in levels.items():
        check.fraction(v, f"presence_{kind}")
    return np.array([levels[presence_kind(str(n))] for n in names], dtype=np.float64)


def presence(fraction, thresholds) -> np.ndarray:
    """bool [T, C]: ``fraction`` [T, C] >= ``thresholds`` [C] (a concept needs some coverage: > 0 as well)."""
    f = check.real(fraction, "fraction", ndim=2, shape_doc="[T, C]", allow_empty=True)
    t = check.real(thresholds, "thresholds", ndim=1, shape_doc="[C]")
    if t.shape[0] != f.shape[1] or (t <= 0).any() or (t > 1).any():
        raise AnalysisInputError(f"thresholds: expected one fraction in (0, 1] per concept ({f.shape[1]}), "
                                 f"got {t.tolist()}")
    return f >= t[None, :]


def _weights(n_src: int, n_dst: int) -> np.ndarray:
    """OpenCV's 1-D area weights, float64 [n_src, n_dst] (not cached: n_src x n_dst can be large)."""
    import cv2

    if n_dst == n_src:
        return np.eye(n_src, dtype=np.float64)  # crops.resize_image leaves the image as it is
    # resizing the identity along one axis gives OpenCV's own 1-D area weights (the resize is separable)
    return cv2.resize(np.eye(n_src, dtype=np.float32), (n_dst, n_src), interpolation=cv2.INTER_AREA).astype(np.float64)


#: a handful of sizes: a generated dataset has one image size and one downscale per size, while every real
#: LARD image can have its own downscale, and each entry of a 2448 px axis holds several MB
_CUM_CACHE_SIZE = 16


@functools.lru_cache(maxsize=_CUM_CACHE_SIZE)
def _area_cum(n_src: int, n_dst: int) -> np.ndarray:
    """Running sums of :func:`_weights` along the resized axis, float64 [n_src, n_dst + 1] (read-only)."""
    cum = np.zeros((n_src, n_dst + 1))
    np.cumsum(_weights(n_src, n_dst), axis=1, out=cum[:, 1:])
    cum.setflags(write=False)
    return cum


def area_weights(n_src: int, n_dst: int) -> np.ndarray:
    """float64 [n_src, n_dst]: weight of source pixel x in resized pixel u (``cv2.INTER_AREA``, n_dst <= n_src)."""
    n_src = check.integer(n_src, "n_src", min_value=1)
    n_dst = check.integer(n_dst, "n_dst", min_value=1, max_value=n_src)
    return _weights(n_src, n_dst)


def patch_weights(n_src: int, n_dst: int, offset: int, size: int, patch: int) -> np.ndarray:
    """float64 [G, n_src]: weight of source pixel x in crop patch column (or row) g, G = size // patch.

    The mean over the patch's ``patch`` crop pixels ``u = offset + g patch ...`` of their
    area weights; crop pixels outside the resized image (padding) add nothing.
    """
    size = check.integer(size, "size", min_value=1)
    patch = check.integer(patch, "patch", min_value=1)
    if size % patch:
        raise AnalysisInputError(f"size: a crop of {size} px is not a whole number of {patch} px patches")
    n_src = check.integer(n_src, "n_src", min_value=1)
    n_dst = check.integer(n_dst, "n_dst", min_value=1, max_value=n_src)
    cum = _area_cum(n_src, n_dst)
    G = size // patch
    lo = np.clip(int(offset) + patch * np.arange(G), 0, n_dst)
    hi = np.clip(int(offset) + patch * np.arange(1, G + 1), 0, n_dst)
    out = (cum[:, hi] - cum[:, lo]).T / patch
    # a difference of running sums leaves rounding noise where the weight is 0; keep the support exact
    out[np.abs(out) < 1e-12] = 0.0
    return out


def _axis_weights(cum, offset, G, P):
    """[G, n_src] patch weights from running area sums ``cum`` [n_src, n_dst + 1] (as :func:`patch_weights`)."""
    n_src, n1 = cum.shape
    n_dst = n1 - 1
    out = np.zeros((G, n_src))
    for g in range(G):
        lo = min(max(offset + g * P, 0), n_dst)
        hi = min(max(offset + (g + 1) * P, 0), n_dst)
        if hi > lo:
            for x in range(n_src):
                v = (cum[x, hi] - cum[x, lo]) / P
                out[g, x] = v if abs(v) >= 1e-12 else 0.0
    return out


def _coverage_kernel(bits, cum_y, cum_x, y0, x0, G, P, n_concepts, out):
    """Add the coverage of every concept bit to ``out`` [G, G, C]; returns the OR of the map values seen."""
    wy = _axis_weights(cum_y, y0, G, P)
    wx = _axis_weights(cum_x, x0, G, P)
    H = wy.shape[1]
    W = wx.shape[1]
    cx = np.zeros((G, W + 1))
    for g in range(G):
        for x in range(W):
            cx[g, x + 1] = cx[g, x] + wx[g, x]
    glo = np.full(W, G, np.int64)
    ghi = np.full(W, -1, np.int64)
    xlo, xhi = W, 0
    for x in range(W):
        for g in range(G):
            if wx[g, x] > 0:
                glo[x] = min(glo[x], g)
                ghi[x] = max(ghi[x], g)
                xlo = min(xlo, x)
                xhi = max(xhi, x + 1)
    gys = np.empty(G, np.int64)
    setbits = np.empty(32, np.int64)
    seen = np.uint32(0)
    for y in range(H):
        ny = 0
        for g in range(G):
            if wy[g, y] > 0:
                gys[ny] = g
                ny += 1
        if ny == 0:
            continue
        x = xlo
        while x < xhi:
            v = bits[y, x]
            x1 = x + 1
            while x1 < xhi and bits[y, x1] == v:
                x1 += 1
            if v != 0:
                seen |= v
                nb = 0
                b = v
                c = 0
                while b != 0 and c < n_concepts:
                    if b & 1:
                        setbits[nb] = c
                        nb += 1
                    b >>= 1
                    c += 1
                for gx in range(glo[x], ghi[x1 - 1] + 1):
                    s = cx[gx, x1] - cx[gx, x]
                    if s <= 0:
                        continue
                    for i in range(ny):
                        w = s * wy[gys[i], y]
                        for q in range(nb):
                            out[gys[i], gx, setbits[q]] += w
            x = x1
    return seen


_axis_weights = jit(_axis_weights)
_coverage = jit(_coverage_kernel)


def patch_coverage(bits, n_concepts: int, resized_wh: tuple[int, int], x0: int, y0: int, size: int,
                   patch: int) -> np.ndarray:
    """float32 [G*G, C]: fraction of each crop patch (row-major) that each concept covers, in [0, 1].

    ``bits`` uint32 [H, W]: the concept map at image resolution (bit c = concept c);
    ``n_concepts`` C; ``resized_wh`` (width, height) the image was resized to (area
    interpolation, at most the original size); ``(x0, y0)`` the crop's top-left corner in
    resized pixels and ``size`` its side; ``patch`` P, the patch side (G = size // P).
    Raises AnalysisInputError when a bit >= C is set inside the crop's window.
    """
    b = np.asarray(bits)
    if b.dtype != np.uint32 or b.ndim != 2 or b.size == 0:
        raise AnalysisInputError(f"bits: expected a non-empty uint32 concept map [H, W], got {b.dtype} {b.shape}")
    # plain checks: this runs once per crop (thousands per stage), the shared validators cost more than the work
    C, P, S = (int(v) for v in (n_concepts, patch, size))
    if not 1 <= C <= 32:
        raise AnalysisInputError(f"n_concepts: expected 1..32 (bits of a uint32 map), got {n_concepts}")
    if P < 1 or S < P or S % P:
        raise AnalysisInputError(f"size, patch: a crop of {size} px must be a whole number >= 1 of {patch} px patches")
    H, W = b.shape
    w2, h2 = (int(v) for v in resized_wh)
    if not (1 <= w2 <= W and 1 <= h2 <= H):
        raise AnalysisInputError(f"resized_wh: expected a size within the map's {W}x{H} (a downscale), got "
                                 f"{w2}x{h2}")
    G = S // P
    out = np.zeros((G, G, C))
    seen = int(_coverage(np.ascontiguousarray(b), _area_cum(H, h2), _area_cum(W, w2), int(y0),
                         int(x0), G, P, C, out))
    if seen >> C:
        raise AnalysisInputError(f"bits: concept bit {(seen >> C).bit_length() + C - 1} is set but the map has "
                                 f"{C} concepts (bits 0..{C - 1})")
    return np.minimum(out, 1.0).reshape(G * G, C).astype(np.float32)
