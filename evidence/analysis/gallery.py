"""Geometry and selection for atom galleries (docs/method.md, Galleries).

Pure numerics (arrays in, arrays out; no I/O). Patches are numbered row-major on a
``grid x grid`` patch grid, ``p = row * grid + col``; a patch covers pixels
``[row * P, (row + 1) * P) x [col * P, (col + 1) * P)`` of the crop for patch side ``P``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..validation import ANALYSIS as check, AnalysisInputError


class Window(NamedTuple):
    """A block of patches ``rows [row0, row1) x cols [col0, col1)`` (half-open, patch units)."""

    row0: int
    row1: int
    col0: int
    col1: int


def context_window(grid: int, patch_index: int, radius: int = 1) -> Window:
    """The ``(2 radius + 1)``-patch square centred on ``patch_index``, clipped at the grid border.

    ``grid``: patches per side G; ``patch_index`` in ``0..G*G-1`` (row-major). At a border
    the window is cut, not shifted, so the target patch keeps its place relative to its
    neighbours and the window can be smaller than ``2 radius + 1`` on that side.
    """
    grid = check.integer(grid, "grid", min_value=1)
    radius = check.integer(radius, "radius", min_value=0)
    p = check.integer(patch_index, "patch_index", min_value=0)
    if p >= grid * grid:
        raise AnalysisInputError(f"patch_index: expected 0..{grid * grid - 1} on a {grid}x{grid} grid, got {p}")
    r, c = divmod(p, grid)
    return Window(max(r - radius, 0), min(r + radius + 1, grid), max(c - radius, 0), min(c + radius + 1, grid))


def window_pixels(window: Window, patch_px: int) -> tuple[slice, slice]:
    """Row and column pixel slices of ``window`` in the crop (patch side ``patch_px``)."""
    P = check.integer(patch_px, "patch_px", min_value=1)
    return slice(window.row0 * P, window.row1 * P), slice(window.col0 * P, window.col1 * P)


def target_box(window: Window, grid: int, patch_index: int, patch_px: int) -> tuple[int, int, int, int]:
    """The target patch inside the window's pixels: ``(x0, y0, width, height)``, in px of the window."""
    r, c = divmod(int(patch_index), int(grid))
    if not (window.row0 <= r < window.row1 and window.col0 <= c < window.col1):
        raise AnalysisInputError(f"patch_index: patch {patch_index} is outside the window {tuple(window)}")
    P = int(patch_px)
    return (c - window.col0) * P, (r - window.row0) * P, P, P


def window_offset(window: Window, grid: int, patch_index: int, radius: int = 1) -> tuple[int, int]:
    """Where the (possibly clipped) window sits in the full ``2 radius + 1`` square: (rows, cols) of patches.

    Zero in the interior; positive where the window was cut at the top or left border. Drawing
    the window at this offset keeps the target patch at the centre of every panel.
    """
    r, c = divmod(int(patch_index), int(grid))
    return window.row0 - (r - int(radius)), window.col0 - (c - int(radius))


def upsample_nearest(image, factor: int) -> np.ndarray:
    """``image`` [H, W, ...] repeated ``factor`` times along both axes (nearest neighbour, no blending)."""
    factor = check.integer(factor, "factor", min_value=1)
    a = np.asarray(image)
    if a.ndim < 2:
        raise AnalysisInputError(f"image: expected [H, W, ...], got shape {a.shape}")
    return np.repeat(np.repeat(a, factor, axis=0), factor, axis=1)


def top_atoms_by_score(scores, mask, n: int) -> np.ndarray:
    """Ids of the ``n`` atoms with the highest score among those where ``mask`` is True.

    ``scores`` [K] float (e.g. reliance scores); ``mask`` [K] bool (e.g. the contentful
    atoms). Highest score first, ties by lower id; fewer than ``n`` when fewer qualify.
    """
    s = check.real(scores, "scores", ndim=1, shape_doc="[K]")
    m = np.asarray(mask)
    if m.dtype != bool or m.shape != s.shape:
        raise AnalysisInputError(f"mask: expected a bool mask of shape {s.shape}, got {m.dtype} {m.shape}")
    n = check.integer(n, "n", min_value=0)
    ids = np.flatnonzero(m)
    order = np.lexsort((ids, -s[ids]))  # primary key: score descending; then id ascending
    return ids[order][:n]


# ----------------------------------------------------------------------------- activation examples


def atom_coefficients(idx, val, atom: int) -> np.ndarray:
    """float64 [n]: atom ``atom``'s coefficient in each of ``n`` sparse codes (0 where it is not used).

    ``idx`` [n, k] atom ids and ``val`` [n, k] coefficients of the codes (one row per
    token). An atom that matching pursuit picked twice for one token counts once, with
    the sum of its coefficients, as in the dense code.
    """
    i = np.asarray(idx)
    if i.ndim != 2 or i.dtype.kind not in "iu":
        raise AnalysisInputError(f"idx: expected an integer array [n, k], got {i.dtype} {i.shape}")
    v = check.real(val, "val", ndim=2, shape_doc="[n, k]", allow_empty=True)
    if v.shape != i.shape:
        raise AnalysisInputError(f"val: expected the shape of idx {i.shape}, got {v.shape}")
    atom = check.integer(atom, "atom", min_value=0)
    return np.where(i == atom, v, 0.0).sum(axis=1)


def quantile_tokens(coefficients, percentiles) -> np.ndarray:
    """Positions of the tokens at the given percentiles of ``|coefficients|`` among the nonzero ones.

    ``coefficients`` [n] float (one atom's coefficient per token, 0 = not active);
    ``percentiles`` [q] in (0, 100]. Nearest-rank definition: with the m nonzero tokens
    ordered by ``|x|`` ascending (ties by position, so the choice is reproducible), the
    token at percentile q is the one of rank ``max(1, ceil(q m / 100))``; 100 is the
    largest. Returns int64 [q] positions into ``coefficients``, -1 everywhere when the atom
    is never active.
    """
    x = check.real(coefficients, "coefficients", ndim=1, shape_doc="[n]", allow_empty=True)
    q = check.real(percentiles, "percentiles", ndim=1, shape_doc="[q]", allow_empty=True)
    if ((q <= 0) | (q > 100)).any():
        raise AnalysisInputError(f"percentiles: expected values in (0, 100], got {q.tolist()}")
    active = np.flatnonzero(x != 0)
    if active.size == 0:
        return np.full(q.size, -1, np.int64)
    order = active[np.lexsort((active, np.abs(x[active])))]  # |x| ascending, then position
    m = order.size
    # the tolerance keeps an exact product (50% of 10 tokens: rank 5) from rounding up to the next rank
    rank = np.maximum(1, np.ceil(q * m / 100.0 - 1e-9).astype(np.int64))
    return order[np.minimum(rank, m) - 1].astype(np.int64)


def domain_histograms(values, domain, n_domains: int, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Histograms of ``values`` per domain on shared bins: ``(counts [S, bins] int64, edges [bins + 1])``.

    ``values`` [n] float (e.g. an atom's nonzero coefficients); ``domain`` [n] int in
    ``0..S-1`` (S = ``n_domains``). The ``bins`` equal-width bins span the range of all
    values (every domain on the same edges, so the rows compare); a value on an inner edge
    falls in the upper bin, the maximum in the last. With no values the edges are [0, 1];
    when all values are equal, the range is that value +- 0.5.
    """
    v = check.real(values, "values", ndim=1, shape_doc="[n]", allow_empty=True)
    d = np.asarray(domain)
    S = check.integer(n_domains, "n_domains", min_value=1)
    bins = check.integer(bins, "bins", min_value=1)
    if d.shape != v.shape or (d.size and d.dtype.kind not in "iu"):
        raise AnalysisInputError(f"domain: expected integer domain indices of shape {v.shape}, got {d.dtype} "
                                 f"{d.shape}")
    check.index(d, "domain", S, "domains")
    if v.size == 0:
        lo, hi = 0.0, 1.0
    else:
        lo, hi = float(v.min()), float(v.max())
        if lo == hi:
            lo, hi = lo - 0.5, hi + 0.5
    edges = np.linspace(lo, hi, bins + 1)
    b = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, bins - 1)
    counts = np.zeros((S, bins), np.int64)
    np.add.at(counts, (d.astype(np.int64), b), 1)
    return counts, edges


# ----------------------------------------------------------------------------- the original image


def patch_box_in_image(grid: int, patch_index: int, patch_px: int, x0: int, y0: int, fx: float,
                       fy: float) -> tuple[float, float, float, float]:
    """Where crop patch ``patch_index`` lies in the original image: ``(x_lo, y_lo, x_hi, y_hi)``, original px.

    The crop is the image downscaled by ``fx``, ``fy`` (resized / original, per axis) and
    cut at ``(x0, y0)`` (resized px; negative where the crop is padded): a crop pixel
    ``(u, v)`` is resized pixel ``(u + x0, v + y0)``, original ``((u + x0) / fx, (v + y0) / fy)``.
    Continuous coordinates (origin at the top-left corner of the top-left pixel); the box
    may reach outside the image where the crop is padded.
    """
    G = check.integer(grid, "grid", min_value=1)
    P = check.integer(patch_px, "patch_px", min_value=1)
    p = check.integer(patch_index, "patch_index", min_value=0)
    if p >= G * G:
        raise AnalysisInputError(f"patch_index: expected 0..{G * G - 1} on a {G}x{G} grid, got {p}")
    for name, f in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(f) and f > 0):
            raise AnalysisInputError(f"{name}: expected a scale factor > 0, got {f}")
    r, c = divmod(p, G)
    return ((x0 + c * P) / fx, (y0 + r * P) / fy, (x0 + (c + 1) * P) / fx, (y0 + (r + 1) * P) / fy)


def image_context(box: tuple[float, float, float, float], radius: float) -> tuple[int, int, int, int]:
    """Integer pixel window ``(x0, y0, x1, y1)`` (half-open) holding ``box`` grown by ``radius`` box sides.

    ``box``: ``(x_lo, y_lo, x_hi, y_hi)`` continuous px (from :func:`patch_box_in_image`);
    ``radius`` >= 0 in units of the box's own width (height): 2 gives a 5 x 5-patch
    window around a patch. Widened to whole pixels outwards; not clipped to the image.
    """
    x_lo, y_lo, x_hi, y_hi = (float(b) for b in box)
    if not (x_hi > x_lo and y_hi > y_lo):
        raise AnalysisInputError(f"box: expected x_lo < x_hi and y_lo < y_hi, got {box}")
    r = float(radius)
    if not (math.isfinite(r) and r >= 0):
        raise AnalysisInputError(f"radius: expected a number >= 0, got {radius}")
    w, h = x_hi - x_lo, y_hi - y_lo
    return (math.floor(x_lo - r * w), math.floor(y_lo - r * h), math.ceil(x_hi + r * w), math.ceil(y_hi + r * h))


def cut_padded(image, window: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The pixels of ``window`` ``(x0, y0, x1, y1)`` of ``image`` [H, W, ...] and where they exist.

    Returns ``(part [y1 - y0, x1 - x0, ...], inside [y1 - y0, x1 - x0] bool)``: outside the
    image the part is 0 and ``inside`` False (the window is not shifted to fit).
    """
    a = np.asarray(image)
    if a.ndim < 2:
        raise AnalysisInputError(f"image: expected [H, W, ...], got shape {a.shape}")
    x0, y0, x1, y1 = (int(v) for v in window)
    if x1 <= x0 or y1 <= y0:
        raise AnalysisInputError(f"window: expected x0 < x1 and y0 < y1, got {window}")
    H, W = a.shape[:2]
    part = np.zeros((y1 - y0, x1 - x0) + a.shape[2:], a.dtype)
    inside = np.zeros((y1 - y0, x1 - x0), bool)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if sx1 > sx0 and sy1 > sy0:
        part[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = a[sy0:sy1, sx0:sx1]
        inside[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = True
    return part, inside
