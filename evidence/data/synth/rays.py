"""Where the camera's rays meet the ground: the geometry every rendering step shares.

A pixel ``(u, v)`` (continuous, origin at the image's top-left corner) looks along the
ray ``M @ (u, v, 1)`` from the camera centre ``C`` (:func:`evidence.data.camera.pixel_ray_matrix`,
ENU metres). :func:`_ground_block` intersects a block of those rays with the ground plane
``z = 0`` and gives each pixel's ground footprint; :func:`_in_runway_frame` expresses
them in a runway's frame; :func:`_quad_bbox` bounds a ground polygon in the image;
:func:`_runway_mask` casts sub-pixel rays against the runway rectangle. No colour here:
:mod:`evidence.data.synth.render` shades with these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics, Pose, project_points


@dataclass(frozen=True)
class _View:
    """The camera of one image, as every rendering step needs it."""

    intr: Intrinsics
    pose: Pose
    M: np.ndarray  # (3, 3) float64: pixel (u, v, 1) -> ray direction, ENU
    C: np.ndarray  # (3,) float64: camera position, ENU metres


def _pixel_centres(width: int, height: int, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates ``u`` (1, w) and ``v`` (h, 1), float32, of a grid of ``step`` px blocks."""
    if step == 1:
        return (np.arange(width, dtype=np.float32) + 0.5)[None, :], (np.arange(height, dtype=np.float32) + 0.5)[:, None]
    return ((2.0 * np.arange(width, dtype=np.float32) + 1.0)[None, :],
            (2.0 * np.arange(height, dtype=np.float32) + 1.0)[:, None])


def _ground_block(M: np.ndarray, C: np.ndarray, u: np.ndarray, v: np.ndarray, max_dist: float = 80000.0):
    """Ray-ground intersection for pixel coordinates ``u`` (1, w) and ``v`` (h, 1) -> dict of (h, w) float32.

    Keys: ``e, n`` ground point (ENU m), ``dist`` (m along the ray), ``dz`` (ray z,
    un-normalised; >= 0 above the horizon), ``dnorm``, and the footprint Jacobian
    ``eu, ev, nu, nv`` (metres per pixel). Rays above the horizon are clamped to
    ``max_dist`` so every value stays finite.
    """
    f32 = np.float32
    m = [[f32(M[i, j]) for j in range(3)] for i in range(3)]
    dx = m[0][0] * u + (m[0][1] * v + m[0][2])
    dy = m[1][0] * u + (m[1][1] * v + m[1][2])
    dz = m[2][0] * u + (m[2][1] * v + m[2][2])
    dnorm = np.sqrt(dx * dx + dy * dy + dz * dz)
    cz = f32(C[2])
    dz_c = np.minimum(dz, -dnorm * (cz / f32(max_dist)))
    t = -cz / dz_c
    k = t / dz_c  # = -cz / dz_c**2
    return {
        "e": f32(C[0]) + t * dx, "n": f32(C[1]) + t * dy, "dist": t * dnorm, "dz": dz, "dnorm": dnorm,
        "eu": k * (m[0][0] * dz_c - dx * m[2][0]), "ev": k * (m[0][1] * dz_c - dx * m[2][1]),
        "nu": k * (m[1][0] * dz_c - dy * m[2][0]), "nv": k * (m[1][1] * dz_c - dy * m[2][1]),
    }


def _in_runway_frame(rw, e, n, eu, ev, nu, nv) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ground points and pixel footprints of a block in runway ``rw``'s frame (float32 arrays, metres).

    ``e, n``: ground points (ENU); ``eu, ev, nu, nv``: their derivatives per pixel.
    Returns ``x`` (along the runway from its origin), ``y`` (left of the centreline)
    and the footprint's extent along x and y (``|dx/du| + |dx/dv|``, likewise for y).
    """
    f32 = np.float32
    ex, ny = e - f32(rw.origin[0]), n - f32(rw.origin[1])
    ax, ay_, lx, ly = (f32(c) for c in (rw.axis[0], rw.axis[1], rw.left[0], rw.left[1]))
    x = ex * ax + ny * ay_
    y = ex * lx + ny * ly
    sx = np.abs(eu * ax + nu * ay_) + np.abs(ev * ax + nv * ay_)
    sy = np.abs(eu * lx + nu * ly) + np.abs(ev * lx + nv * ly)
    return x, y, sx, sy


def _quad_bbox(intr: Intrinsics, pose: Pose, pts: np.ndarray, pad: int = 2) -> tuple[int, int, int, int] | None:
    """Image bbox (r0, r1, c0, c1) of a ground polygon, whole image if it crosses the camera plane, None if empty."""
    uv, z = project_points(intr, pose, pts)
    if np.any(z <= 1e-3):
        return 0, intr.height, 0, intr.width
    c0 = max(0, int(math.floor(uv[:, 0].min())) - pad)
    c1 = min(intr.width, int(math.ceil(uv[:, 0].max())) + pad)
    r0 = max(0, int(math.floor(uv[:, 1].min())) - pad)
    r1 = min(intr.height, int(math.ceil(uv[:, 1].max())) + pad)
    if c0 >= c1 or r0 >= r1:
        return None
    return r0, r1, c0, c1


def _rect_corners(origin, axis, left, x0, x1, y0, y1) -> np.ndarray:
    return np.array([origin + axis * x + left * y for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))])


def _runway_mask(M: np.ndarray, C: np.ndarray, rw, r0: int, r1: int, c0: int, c1: int, ss: int = 4) -> np.ndarray:
    """(r1-r0, c1-c0) bool: pixels with at least one of ``ss x ss`` sub-pixel rays hitting the runway rectangle.

    Ray casting in float64 at sub-pixel resolution, so the mask reaches the thin, acute
    far corners that plain pixel-centre sampling misses by up to ~2 px.
    """
    u = c0 + (np.arange((c1 - c0) * ss) + 0.5) / ss
    v = r0 + (np.arange((r1 - r0) * ss) + 0.5) / ss
    d = [M[i, 0] * u[None, :] + (M[i, 1] * v[:, None] + M[i, 2]) for i in range(3)]
    below = d[2] < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(below, -C[2] / np.where(below, d[2], -1.0), 0.0)
    ex = C[0] + t * d[0] - rw.origin[0]
    ny = C[1] + t * d[1] - rw.origin[1]
    x = ex * rw.axis[0] + ny * rw.axis[1]
    y = ex * rw.left[0] + ny * rw.left[1]
    inside = below & (x >= 0) & (x <= rw.length_m) & (np.abs(y) <= rw.width_m / 2)
    return inside.reshape(r1 - r0, ss, c1 - c0, ss).any(axis=(1, 3))
