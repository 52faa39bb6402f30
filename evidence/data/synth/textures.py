"""Textures of the generator: tiled noise, mip atlases and their trilinear sampling.

The terrain tile (farmland parcels, forest and built-up areas), the 0.5 m detail
noise, the cloud layer and the sensor-noise tile are built once from a fixed seed
(:data:`_TEXTURE_SEED`: the textures belong to the generator, not to a run) and
cached. A tiled texture is packed with all its mip levels into one padded atlas
(:func:`_build_atlas`), which :func:`_sample_atlas` samples trilinearly with two
``cv2.remap`` calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from .looks import DOMAIN_LOOKS

_TILE = 1024          # terrain tile, texels
_TERRAIN_TEXEL_M = 4.0
_DETAIL = 512         # detail-noise tile, texels
_DETAIL_TEXEL_M = 0.5
_CLOUD_TEXEL_M = 40.0
_TEXTURE_SEED = 20240611  # fixed: the textures are part of the generator, not of a run


def _periodic_noise(rng: np.random.Generator, n: int, sigma_texels: float) -> np.ndarray:
    """(n, n) float32 periodic Gaussian-filtered white noise, zero mean, unit std."""
    w = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n)
    g = np.exp(-2.0 * (math.pi * sigma_texels) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(w) * g))
    out -= out.mean()
    return (out / (out.std() + 1e-12)).astype(np.float32)


@lru_cache(maxsize=1)
def _terrain_classes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shared terrain layout: (class map (T, T) uint8, per-texel parcel shade (T, T) float32, fine noise)."""
    rng = np.random.default_rng(_TEXTURE_SEED)
    n = _TILE
    low = _periodic_noise(rng, n, 40.0)
    mid = _periodic_noise(rng, n, 10.0)
    fine = _periodic_noise(rng, n, 1.5)
    yy, xx = np.mgrid[0:n, 0:n]
    # farmland parcels: rows of fields with random lengths (a brick-like grid)
    row_h = 24
    row = yy // row_h
    row_off = rng.integers(0, 64, size=n // row_h + 1)
    field_w = 32 + (row % 3) * 12
    col = (xx + row_off[row]) // field_w
    pid = (row * 7919 + col * 104729) % 1000003
    prng = np.random.default_rng(_TEXTURE_SEED + 1)
    lut_cls = prng.choice(np.array([0, 1, 2, 3], dtype=np.uint8), size=1000003, p=[0.3, 0.3, 0.25, 0.15])
    lut_shade = prng.uniform(-1.0, 1.0, size=1000003).astype(np.float32)
    cls = lut_cls[pid]
    shade = lut_shade[pid]
    q = np.quantile(low, [0.18, 0.9])
    cls = np.where(low < q[0], 4, cls)                       # forest
    cls = np.where((low > q[1]) & (mid > -0.2), 5, cls)      # built-up
    shade = np.where(cls >= 4, 0.5 * mid, shade)
    return cls.astype(np.uint8), shade.astype(np.float32), fine


@dataclass(frozen=True)
class _MipAtlas:
    """All mip levels of a tiled texture packed with wrap padding into one image."""

    atlas: np.ndarray            # (Ha, Wa[, C]) uint8 or float32
    size: np.ndarray             # (L,) float32 tile size per level
    ox: np.ndarray               # (L,) float32 x offset of each level's texel (0, 0)
    oy: np.ndarray
    levels: int


def _build_atlas(tile: np.ndarray, min_size: int = 4, pad: int = 2) -> _MipAtlas:
    levels = [tile]
    while levels[-1].shape[0] // 2 >= min_size:
        t = levels[-1]
        levels.append(cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2), interpolation=cv2.INTER_AREA))
    s0 = tile.shape[0]
    W = s0 + 2 * pad + levels[1].shape[0] + 2 * pad if len(levels) > 1 else s0 + 2 * pad
    H = max(s0 + 2 * pad, sum(lv.shape[0] + 2 * pad for lv in levels[1:]))
    atlas = np.zeros((H, W) + tile.shape[2:], dtype=tile.dtype)
    ox, oy, size = [], [], []
    x, y = pad, pad
    for i, lv in enumerate(levels):
        s = lv.shape[0]
        if i == 1:
            x, y = s0 + 3 * pad, pad
        padded = np.pad(lv, ((pad, pad), (pad, pad)) + ((0, 0),) * (lv.ndim - 2), mode="wrap")
        atlas[y - pad:y + s + pad, x - pad:x + s + pad] = padded
        ox.append(x)
        oy.append(y)
        size.append(s)
        if i >= 1:
            y += s + 2 * pad
    return _MipAtlas(atlas, np.array(size, np.float32), np.array(ox, np.float32), np.array(oy, np.float32),
                     len(levels))


def _sample_atlas(a: _MipAtlas, u: np.ndarray, v: np.ndarray, lod: np.ndarray) -> np.ndarray:
    """Trilinear sample of a tiled texture: texel coordinates ``u, v`` at level 0, level of detail ``lod``.

    ``u, v, lod``: (H, W) float32. Returns (H, W[, C]) float32 in the atlas's units.
    The coordinates are wrapped once at level 0; a wrapped level-0 coordinate scaled
    by ``2**-l`` is already inside level ``l``'s tile, and the atlas's wrap padding
    serves the bilinear neighbours across the seam.
    """
    f32 = np.float32
    s0 = f32(a.size[0])
    lod = np.clip(lod, 0.0, a.levels - 1.0)
    l0 = np.floor(lod)
    frac = lod - l0
    if a.atlas.ndim == 3:
        frac = frac[..., None]
    u0 = u - np.floor(u * (1 / s0)) * s0
    v0 = v - np.floor(v * (1 / s0)) * s0
    l0i = l0.astype(np.int32)
    scale_lut = (a.size / a.size[0]).astype(np.float32)
    ox_lut = (a.ox - 0.5).astype(np.float32)  # - 0.5: texel centres
    oy_lut = (a.oy - 0.5).astype(np.float32)
    out = None
    for li, w in ((l0i, None), (np.minimum(l0i + 1, a.levels - 1), frac)):
        scale = scale_lut[li]
        mu = u0 * scale + ox_lut[li]
        mv = v0 * scale + oy_lut[li]
        smp = cv2.remap(a.atlas, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        if out is None:
            out = smp
        else:
            out += w * (smp - out)
    return out


@lru_cache(maxsize=8)
def _domain_atlas(domain: str) -> _MipAtlas:
    """The domain's coloured terrain tile (uint8 RGB) as a mip atlas."""
    look = DOMAIN_LOOKS[domain]
    cls, shade, fine = _terrain_classes()
    pal = np.array(look.classes, dtype=np.float32)
    col = pal[cls] * (1.0 + look.parcel_shade * shade)[..., None]
    if look.texel_noise > 0:
        rng = np.random.default_rng(_TEXTURE_SEED + 7)
        chroma = _periodic_noise(rng, _TILE, 3.0)
        col *= (1.0 + look.texel_noise * fine)[..., None]
        col[..., 0] *= 1.0 + 0.4 * look.texel_noise * chroma
        col[..., 2] *= 1.0 - 0.4 * look.texel_noise * chroma
    return _build_atlas(np.clip(col * 255.0 + 0.5, 0, 255).astype(np.uint8))


@lru_cache(maxsize=1)
def _detail_atlas() -> _MipAtlas:
    """Zero-mean multi-octave noise (float32, single channel), 0.5 m texels."""
    rng = np.random.default_rng(_TEXTURE_SEED + 3)
    n = (0.6 * _periodic_noise(rng, _DETAIL, 0.7) + 0.5 * _periodic_noise(rng, _DETAIL, 3.0)
         + 0.4 * _periodic_noise(rng, _DETAIL, 12.0))
    return _build_atlas((n / n.std()).astype(np.float32))


@lru_cache(maxsize=1)
def _cloud_atlas() -> _MipAtlas:
    """Cloud cover in [0, 1] (float32), 40 m texels."""
    rng = np.random.default_rng(_TEXTURE_SEED + 5)
    n = 0.7 * _periodic_noise(rng, 512, 8.0) + 0.3 * _periodic_noise(rng, 512, 2.0)
    return _build_atlas(np.clip((n - 0.3) * 0.9, 0.0, 1.0).astype(np.float32))


@lru_cache(maxsize=4)
def _grain(sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-noise tile of std ``sigma`` (image units) as (positive part, negative part), (1024, 1024, 3) uint8."""
    n = np.random.default_rng(_TEXTURE_SEED + 9).standard_normal((1024, 1024, 3)) * (sigma * 255.0)
    n = np.rint(n)
    return np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)
