"""Geometry and selection for atom galleries (docs/method.md, Galleries).

Pure numerics (arrays in, arrays out; no I/O). Patches are numbered row-major on a
``grid x grid`` patch grid, ``p = row * grid + col``; a patch covers pixels
``[row * P, (row + 1) * P) x [col * P, (col + 1) * P)`` of the crop for patch side ``P``.
"""

from __future__ import annotations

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
