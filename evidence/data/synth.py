"""Procedural four-domain runway approach images in the LARDv2 format.

What it makes
-------------
``generate_dataset`` writes ``DIR/metadata_synth_<split>.csv`` (train, val, test) and
``DIR/images/<split>/<domain>/<uuid>.png``. Approaches go to the real runways of
:mod:`evidence.data.runways`; every runway of the airport is drawn, so parallel
runways lie where they really are. Splits are separated by airport.

Geometry (identical for every domain)
-------------------------------------
* Camera: :func:`evidence.data.camera.lard_intrinsics` (LARDv2's 30 deg horizontal
  FoV kept for the output width, square pixels, principal point at the centre).
* Pose: the LARDv2 default approach ODD (:data:`ODD_BANDS`). A band (far, medium,
  close) is drawn uniformly, then the along-track distance from the threshold,
  the lateral path angle and the vertical path angle uniformly in its ranges;
  they fix the camera position exactly. The attitude is *narrowed* so the runway
  is usually in view: the optical axis is aimed at a point of the centreline
  0..min(L/2, 900) m past the threshold, then perturbed by up to +-8 deg in yaw
  and +-6 deg in pitch, roll is uniform in the band's range. A pose is kept only
  when its yaw (relative to the runway heading) and pitch lie in the band's
  ranges and the four corners of the target runway project inside the image
  (LARD removed images whose runway was not fully visible); otherwise it is
  resampled. The CSV records the true angles.
* Pose streams are keyed by ``(seed, split, index)`` and shared by the four
  domains: image ``i`` of a split shows the same approach in every domain, so the
  domains differ in style *only* (stronger than "same distribution"). Terrain
  layout (texture placement) is keyed the same way.
* Labels: the exactly projected corners (``project_points``), one row per runway
  end of the airport that faces the camera (heading within 90 deg of the
  camera's, as in the LARDv2 labelling tool) and lies entirely in front of it; the
  target end first. ``runway_in_cone`` per row from the ODD with the LARDv2
  labelling margins (:func:`runway_in_cone`).

CSV quantities (LARDv2 units and signs): ``slant_distance`` and
``along_track_distance`` in nautical miles from the landing threshold point
(LTP, midpoint of BL-BR); ``height_above_runway`` in feet; ``lateral_path_angle``
in degrees, negative when the aircraft is left of the extended centreline;
``vertical_path_angle`` in degrees from the point 305 m past the LTP, positive
above the runway plane (the ODD's vertical range -5.2..-1.8 applies to its
negation); ``yaw`` true heading in [0, 360); ``pitch`` = 90 + elevation of the
optical axis; ``roll`` positive right wing down. ``time_to_landing``, ``weather``,
``night`` and ``time`` are left empty (not simulated; LARD leaves missing values
empty). Pixel coordinates: origin at the top-left corner of the top-left pixel.

Splits and naming
-----------------
Airports (59 in the table) are shuffled with the seed and cut by
``split_fractions`` (default 70/15/15 %: 41/9/9 airports), every split getting at
least one, so no airport is shared between splits. ``images_per_domain`` is cut
the same way (each split >= 1 image). Within a split the airports are visited
round robin in a seeded order and each airport's runway ends round robin from a
seeded start. ``scenario`` is ``ICAO_RWY_<n>`` with ``n`` the number of images of
that runway end in that split and domain; ``uuid`` is a deterministic version-4
UUID drawn from the item's seed.

Rendering
---------
Per pixel, the ray through the pixel centre is intersected with the ground plane
(the inverse ground homography, :func:`evidence.data.camera.pixel_ray_matrix`).
The smooth layers - terrain (a tiled, mip-mapped texture sampled trilinearly by
two ``cv2.remap`` calls through a padded mip atlas), the mown airfield strips,
haze (exponential in distance) and the sky (gradient with elevation, an optional
cloud layer at 1500 m) - are shaded on a half-resolution grid and upsampled.
The horizon (anti-aliased line ``d_z = 0``) and every runway - surface, rubber
deposits, edge lines, threshold bars, centreline dashes, aiming-point and
touchdown-zone markings, at both ends - are evaluated per output pixel in each
runway's own frame and anti-aliased by box-filtering over the pixel's ground
footprint (exact integrals of the stripe patterns, separable in x and y).
Designator numbers are not painted. The four domains (:data:`DOMAIN_LOOKS`)
differ only in palette, texture grain, haze, clouds, blur, contrast/saturation,
sensor noise and JPEG compression (arcgis: a cv2 JPEG round trip before the
lossless PNG).
"""

from __future__ import annotations

import csv
import io
import math
import os
import shutil
import sys
import time
import uuid as uuidlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from ..errors import UserError
from ..fsutil import write_json_atomic, write_text_atomic
from .lard import DOMAINS, V2_COLUMNS
from .camera import Intrinsics, Pose, lard_intrinsics, look_at, pixel_ray_matrix, project_points
from .runways import Airport, RunwayEnd, load_airports

#: domain -> LARDv2 ``type`` value
LARD_TYPE: dict[str, str] = {"xplane": "xplane", "ges": "earth_studio", "arcgis": "arcgis", "bingmaps": "bingmaps"}
SPLITS: tuple[str, ...] = ("train", "val", "test")
ORIGINAL_DATASET = "evidence-synth"
#: the LARDv2 header, from the format module the loader reads it with
CSV_COLUMNS: tuple[str, ...] = V2_COLUMNS
NM_M = 1852.0
FT_M = 0.3048
#: vertical path angle reference point, metres past the LTP (LARDv2)
VPA_REF_M = 305.0
#: half width of the mown airfield strip drawn around every runway, metres
STRIP_HALF_WIDTH_M = 75.0


# =========================================================================== ODD


@dataclass(frozen=True)
class OddBand:
    """One distance band of the LARDv2 default approach ODD (metres, degrees).

    ``alpha_v`` is the ODD's vertical path angle (negative = above the glide
    reference, i.e. minus the CSV ``vertical_path_angle``); ``yaw`` is relative to
    the runway heading; ``pitch`` is the elevation of the optical axis.
    """

    name: str
    distance: tuple[float, float]
    alpha_h: tuple[float, float]
    alpha_v: tuple[float, float]
    yaw: tuple[float, float]
    pitch: tuple[float, float]
    roll: tuple[float, float]


ODD_BANDS: tuple[OddBand, ...] = (
    OddBand("far", (4500.0, 6000.0), (-3.0, 3.0), (-5.2, -1.8), (-24.0, 24.0), (-15.0, 5.0), (-30.0, 30.0)),
    OddBand("medium", (2500.0, 4500.0), (-3.0, 3.0), (-5.2, -1.8), (-24.0, 24.0), (-15.0, 5.0), (-15.0, 15.0)),
    OddBand("close", (280.0, 2500.0), (-3.0, 3.0), (-5.2, -1.8), (-18.5, 18.5), (-15.0, 5.0), (-10.0, 10.0)),
)

#: tolerance margins of the LARDv2 labelling tool: (IN_ODD, IN_EXTENDED_ODD)
ODD_MARGINS = {
    # distance below min / above max, metres
    "distance": ((100.0, 100.0), (300.0, 2000.0)),
    "alpha_h": ((1.0, 1.0), (6.0, 6.0)),
    # ODD vertical angle: the extended ODD allows +10 deg above alpha_v max (shallower)
    "alpha_v": ((0.8, 0.8), (0.8, 10.0)),
    "attitude": ((1.0, 1.0), (15.0, 15.0)),
}


def _wrap180(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _in_range(x: float, lo: float, hi: float, m_lo: float, m_hi: float) -> bool:
    return lo - m_lo <= x <= hi + m_hi


def runway_in_cone(along_track_m: float, lateral_deg: float, alpha_v_deg: float,
                   yaw_rel_deg: float, pitch_deg: float, roll_deg: float) -> str:
    """``IN_ODD`` / ``IN_EXTENDED_ODD`` / ``OUT_OF_ODD`` for one (pose, runway end).

    Arguments: along-track distance from the LTP (m), lateral path angle (deg),
    the ODD vertical path angle ``alpha_v`` (deg, negative above), yaw relative to
    the runway heading, pitch (0 = level) and roll (deg). In-ODD when all six
    lie in the ranges of one band with the LARDv2 margins (``ODD_MARGINS``:
    100 m, 1 deg, 0.8 deg, 1 deg); otherwise extended when they do with the wide
    margins (-300/+2000 m, 6 deg, -0.8/+10 deg, 15 deg).
    """
    yaw_rel = float(_wrap180(yaw_rel_deg))
    for level, label in ((0, "IN_ODD"), (1, "IN_EXTENDED_ODD")):
        for b in ODD_BANDS:
            dm = ODD_MARGINS["distance"][level]
            hm = ODD_MARGINS["alpha_h"][level]
            vm = ODD_MARGINS["alpha_v"][level]
            am = ODD_MARGINS["attitude"][level]
            if (_in_range(along_track_m, *b.distance, *dm) and _in_range(lateral_deg, *b.alpha_h, *hm)
                    and _in_range(alpha_v_deg, *b.alpha_v, *vm) and _in_range(yaw_rel, *b.yaw, *am)
                    and _in_range(pitch_deg, *b.pitch, *am) and _in_range(roll_deg, *b.roll, *am)):
                return label
    return "OUT_OF_ODD"


def approach_geometry(end: RunwayEnd, position: np.ndarray) -> dict[str, float]:
    """Camera position (3,) ENU m relative to a runway end -> LARDv2 approach quantities (SI units).

    Returns ``slant_m`` (3D distance to the LTP), ``along_track_m`` (signed, positive
    before the threshold), ``height_m``, ``lateral_deg`` (negative left of the
    extended centreline), ``vertical_deg`` (angle above the runway plane seen from
    the point 305 m past the LTP; positive above).
    """
    r = np.asarray(position, dtype=np.float64) - end.ltp
    along = -float(r @ end.axis)
    left = float(r @ end.left)
    h = float(r[2])
    lateral = math.degrees(math.atan2(-left, along))
    rv = r - VPA_REF_M * end.axis
    horiz = math.hypot(float(rv @ end.axis), float(rv @ end.left))
    vertical = math.degrees(math.atan2(h, horiz))
    return {"slant_m": float(np.linalg.norm(r)), "along_track_m": along, "height_m": h,
            "lateral_deg": lateral, "vertical_deg": vertical}


def sample_pose(rng: np.random.Generator, end: RunwayEnd, intr: Intrinsics,
                max_tries: int = 1000, margin_px: float = 1.0) -> tuple[Pose, str]:
    """Draw an approach pose to ``end`` from the ODD (see module docstring) -> (pose, band name).

    Raises RuntimeError if no pose puts the four corners inside the image in ``max_tries``.
    """
    for _ in range(max_tries):
        band = ODD_BANDS[int(rng.integers(len(ODD_BANDS)))]
        dist = rng.uniform(*band.distance)
        lam = math.radians(rng.uniform(*band.alpha_h))
        vpa = math.radians(-rng.uniform(*band.alpha_v))
        right = dist * math.tan(lam)
        horiz = math.hypot(dist + VPA_REF_M, right)
        pos = end.ltp - dist * end.axis - right * end.left + np.array([0.0, 0.0, horiz * math.tan(vpa)])
        aim = end.ltp + end.axis * rng.uniform(0.0, min(0.5 * end.length_m, 900.0))
        yaw0, pitch0 = look_at(pos, aim)
        yaw = (yaw0 + rng.uniform(-8.0, 8.0)) % 360.0
        pitch = pitch0 + rng.uniform(-6.0, 6.0)
        roll = rng.uniform(*band.roll)
        yaw_rel = float(_wrap180(yaw - end.heading_deg))
        if not (band.yaw[0] <= yaw_rel <= band.yaw[1] and band.pitch[0] <= pitch <= band.pitch[1]):
            continue
        pose = Pose(pos, yaw, pitch, roll)
        uv, z = project_points(intr, pose, end.corners)
        if np.all(z > 1.0) and np.all(uv >= margin_px) and np.all(uv[:, 0] <= intr.width - margin_px) \
                and np.all(uv[:, 1] <= intr.height - margin_px):
            return pose, band.name
    raise RuntimeError(f"no pose with the runway {end.designator} fully in view after {max_tries} tries")


# =========================================================================== textures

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
class DomainLook:
    """The fixed style of one domain (RGB colours in [0, 1]); per-image jitter is drawn separately."""

    classes: tuple[tuple[float, float, float], ...]  # grass, crop a, crop b, soil, forest, built-up
    parcel_shade: float      # relative brightness spread between fields
    texel_noise: float       # per-texel texture noise amplitude (photo-like grain), 0 = flat
    detail: float            # amplitude of the 0.5 m detail noise near the camera
    strip: tuple[float, float, float]      # airfield grass
    asphalt: tuple[float, float, float]
    paint: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    haze: tuple[float, float, float]
    visibility_m: tuple[float, float]      # range of the haze e-folding distance
    clouds: float
    blur_sigma: tuple[float, float]
    contrast: float
    saturation: float
    jpeg_quality: tuple[int, int] | None
    sensor_noise: float


DOMAIN_LOOKS: dict[str, DomainLook] = {
    # flat-shaded synthetic colours, hard edges, clean air
    "xplane": DomainLook(
        classes=((0.36, 0.55, 0.25), (0.50, 0.62, 0.28), (0.66, 0.62, 0.36), (0.58, 0.48, 0.34),
                 (0.20, 0.38, 0.18), (0.62, 0.60, 0.58)),
        parcel_shade=0.06, texel_noise=0.0, detail=0.0, strip=(0.40, 0.60, 0.28),
        asphalt=(0.30, 0.30, 0.32), paint=(0.95, 0.95, 0.95), sky_horizon=(0.78, 0.86, 0.95),
        sky_zenith=(0.25, 0.45, 0.85), haze=(0.72, 0.80, 0.90), visibility_m=(25000.0, 50000.0),
        clouds=0.0, blur_sigma=(0.0, 0.0), contrast=1.0, saturation=1.1, jpeg_quality=None, sensor_noise=0.0),
    # photo-like textures, haze, soft focus
    "ges": DomainLook(
        classes=((0.42, 0.46, 0.30), (0.48, 0.50, 0.30), (0.62, 0.57, 0.42), (0.55, 0.48, 0.38),
                 (0.22, 0.28, 0.18), (0.55, 0.53, 0.52)),
        parcel_shade=0.14, texel_noise=0.09, detail=0.12, strip=(0.45, 0.50, 0.33),
        asphalt=(0.38, 0.38, 0.38), paint=(0.85, 0.85, 0.83), sky_horizon=(0.82, 0.85, 0.88),
        sky_zenith=(0.45, 0.60, 0.80), haze=(0.74, 0.77, 0.80), visibility_m=(10000.0, 22000.0),
        clouds=0.35, blur_sigma=(0.6, 1.0), contrast=0.95, saturation=0.85, jpeg_quality=None, sensor_noise=0.006),
    # satellite palette, high contrast, compression artefacts
    "arcgis": DomainLook(
        classes=((0.30, 0.36, 0.20), (0.42, 0.45, 0.22), (0.70, 0.64, 0.48), (0.62, 0.50, 0.38),
                 (0.10, 0.18, 0.10), (0.68, 0.66, 0.64)),
        parcel_shade=0.20, texel_noise=0.07, detail=0.08, strip=(0.34, 0.40, 0.22),
        asphalt=(0.22, 0.22, 0.24), paint=(0.92, 0.92, 0.90), sky_horizon=(0.85, 0.88, 0.92),
        sky_zenith=(0.35, 0.52, 0.78), haze=(0.80, 0.83, 0.86), visibility_m=(15000.0, 30000.0),
        clouds=0.0, blur_sigma=(0.0, 0.0), contrast=1.35, saturation=1.2, jpeg_quality=(18, 35), sensor_noise=0.0),
    # another palette, lower contrast, slight blur
    "bingmaps": DomainLook(
        classes=((0.52, 0.50, 0.36), (0.58, 0.56, 0.38), (0.72, 0.64, 0.50), (0.66, 0.56, 0.44),
                 (0.34, 0.38, 0.27), (0.66, 0.64, 0.62)),
        parcel_shade=0.10, texel_noise=0.05, detail=0.06, strip=(0.55, 0.56, 0.40),
        asphalt=(0.46, 0.45, 0.44), paint=(0.86, 0.86, 0.84), sky_horizon=(0.90, 0.89, 0.86),
        sky_zenith=(0.62, 0.70, 0.80), haze=(0.84, 0.82, 0.78), visibility_m=(25000.0, 45000.0),
        clouds=0.0, blur_sigma=(0.5, 0.8), contrast=0.8, saturation=0.9, jpeg_quality=None, sensor_noise=0.0),
}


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


# =========================================================================== rendering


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


@dataclass(frozen=True)
class StyleParams:
    """Per-image style draw of a domain (all in [0, 1] RGB unless noted)."""

    domain: str
    brightness: float
    tint: tuple[float, float, float]
    visibility_m: float
    blur_sigma: float
    jpeg_quality: int | None
    asphalt_tone: float
    grain_offset: tuple[int, int]


def sample_style(rng: np.random.Generator, domain: str) -> StyleParams:
    """Per-image style jitter for ``domain`` (never touches the geometry)."""
    look = DOMAIN_LOOKS[domain]
    tint = tuple(float(t) for t in 1.0 + rng.uniform(-0.04, 0.04, size=3))
    return StyleParams(
        domain=domain,
        brightness=float(rng.uniform(0.88, 1.12)),
        tint=tint,  # type: ignore[arg-type]
        visibility_m=float(rng.uniform(*look.visibility_m)),
        blur_sigma=float(rng.uniform(*look.blur_sigma)),
        jpeg_quality=int(rng.integers(look.jpeg_quality[0], look.jpeg_quality[1] + 1)) if look.jpeg_quality else None,
        asphalt_tone=float(rng.uniform(0.85, 1.15)),
        grain_offset=(int(rng.integers(0, 512)), int(rng.integers(0, 512))),
    )


@dataclass
class Scene:
    """A rendered image with its labels.

    ``image``: (H, W, 3) uint8 RGB. ``rows``: one dict per labelled runway end (target
    first) with keys ``runway``, ``corners`` ((4, 2) float64 TR, TL, BL, BR pixels),
    ``geometry`` (:func:`approach_geometry`), ``runway_in_cone``. ``mask``: (H, W) bool,
    pixels of which some part sees the target runway rectangle (4 x 4 sub-pixel ray
    casting, independent of :func:`project_points`; all False when rendered with
    ``with_mask=False``).
    """

    image: np.ndarray
    rows: list[dict[str, Any]]
    mask: np.ndarray
    pose: Pose
    band: str = ""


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


def label_rows(airport: Airport, target: str, intr: Intrinsics, pose: Pose) -> list[dict[str, Any]]:
    """Label rows for every runway end facing the camera and entirely in front of it (target first).

    Raises ValueError when the target runway itself is (partly) behind the camera.
    """
    order = [target] + sorted(d for d in airport.ends if d != target)
    rows = []
    for d in order:
        end = airport.ends[d]
        if d != target and abs(float(_wrap180(pose.yaw - end.heading_deg))) >= 90.0:
            continue
        uv, z = project_points(intr, pose, end.corners)
        if np.any(z <= 0.0):
            if d == target:
                raise ValueError(f"target runway {target} is behind the camera")
            continue
        g = approach_geometry(end, pose.position)
        cone = runway_in_cone(abs(g["along_track_m"]), g["lateral_deg"], -g["vertical_deg"],
                              pose.yaw - end.heading_deg, pose.pitch, pose.roll)
        rows.append({"runway": d, "corners": uv, "geometry": g, "runway_in_cone": cone})
    return rows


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


def render_scene(airport: Airport, target: str, pose: Pose, intr: Intrinsics, style: StyleParams,
                 texture_seed: int = 0, with_mask: bool = True) -> Scene:
    """Render one approach image of ``airport`` towards runway end ``target``.

    ``pose``: camera pose in the airport's ENU frame; ``intr``: intrinsics (image size);
    ``style``: per-image style (:func:`sample_style`); ``texture_seed``: places the
    terrain tile (rotation, offset) - keep it domain-independent for style-only
    differences; ``with_mask``: also compute the target runway mask (tests; costs time).
    Returns a :class:`Scene` (RGB uint8 image, labels, target mask).

    Terrain, grass strips, haze and sky are smooth and are shaded on a half-resolution
    grid (block centres) and upsampled; the horizon, the runway surfaces and their
    markings are evaluated per output pixel.
    """
    f32 = np.float32
    look = DOMAIN_LOOKS[style.domain]
    H, W = intr.height, intr.width
    M = pixel_ray_matrix(intr, pose).astype(np.float64)
    C = pose.position.astype(np.float64)
    cz = float(C[2])
    haze = np.array(look.haze, np.float32)
    inv_vis = f32(1.0 / style.visibility_m)

    # ---------------------------------------------------------------- half-resolution shading
    h2, w2 = (H + 1) // 2, (W + 1) // 2
    u2 = (2.0 * np.arange(w2, dtype=np.float32) + 1.0)[None, :]
    v2 = (2.0 * np.arange(h2, dtype=np.float32) + 1.0)[:, None]
    m = M.astype(np.float32)
    dz2 = m[2, 0] * u2 + (m[2, 1] * v2 + m[2, 2])
    # shade ground only on rows that see ground and sky only on rows that see sky
    # (one extra row each side feeds the bilinear upsampling)
    rows = np.nonzero((dz2 < 0).any(axis=1))[0]
    g0 = max(0, int(rows.min()) - 1) if rows.size else h2
    rows = np.nonzero((dz2 > 0).any(axis=1))[0]
    s1 = min(h2, int(rows.max()) + 2) if rows.size else 0
    hz = np.array(look.sky_horizon, np.float32)
    ground = np.empty((h2, w2, 3), np.float32)
    ground[:g0] = haze
    sky = np.empty((h2, w2, 3), np.float32)
    sky[s1:] = hz
    trng = np.random.default_rng(texture_seed)
    th = trng.uniform(0, 2 * math.pi)
    ct, st = f32(math.cos(th)), f32(math.sin(th))
    off = trng.uniform(0, _TILE * _TERRAIN_TEXEL_M, size=2).astype(np.float32)
    if g0 < h2:
        g2 = _ground_block(M, C, u2, v2[g0:])
        ge, gn = g2["e"], g2["n"]
        # mip level from the half-res pixel footprint: the ground steps of one pixel in u and v
        # span a parallelogram, very elongated at grazing angles. Use the minor axis plus a
        # third of the anisotropy (log2 scale): sharper than the major axis (which smears the
        # far terrain), with little aliasing left after the half-res shading.
        major2 = np.maximum(g2["eu"] ** 2 + g2["nu"] ** 2, g2["ev"] ** 2 + g2["nv"] ** 2)
        area = np.abs(g2["eu"] * g2["nv"] - g2["ev"] * g2["nu"])
        log_major = f32(0.5) * np.log2(np.maximum(major2, f32(1e-6)))
        log_minor = np.log2(np.maximum(area, f32(1e-6))) - log_major
        log_fp = log_minor + f32(0.35) * (log_major - log_minor) + f32(1.0)  # + 1: half-res pixels
        tu = (ct * ge - st * gn + off[0]) * f32(1.0 / _TERRAIN_TEXEL_M)
        tv = (st * ge + ct * gn + off[1]) * f32(1.0 / _TERRAIN_TEXEL_M)
        gr = _sample_atlas(_domain_atlas(style.domain), tu, tv, log_fp - f32(math.log2(_TERRAIN_TEXEL_M) + 0.5))
        gr *= f32(1.0 / 255.0)
        if look.detail > 0:
            det = _sample_atlas(_detail_atlas(), (ge + off[1]) * f32(1.0 / _DETAIL_TEXEL_M),
                                (gn + off[0]) * f32(1.0 / _DETAIL_TEXEL_M),
                                log_fp - f32(math.log2(_DETAIL_TEXEL_M) + 0.5))
            gr *= (f32(1.0) + f32(look.detail) * det)[..., None]
        strip_col = np.array(look.strip, np.float32)
        for rw in airport.runways:
            L = rw.length_m
            bb = _quad_bbox(intr, pose, _rect_corners(rw.origin, rw.axis, rw.left, -100.0, L + 100.0,
                                                      -STRIP_HALF_WIDTH_M, STRIP_HALF_WIDTH_M), 4)
            if bb is None:
                continue
            r0, r1 = max(bb[0] // 2, g0) - g0, -(-bb[1] // 2) - g0
            if r0 >= r1:
                continue
            sl = (slice(r0, r1), slice(bb[2] // 2, -(-bb[3] // 2)))
            ex, ny = ge[sl] - f32(rw.origin[0]), gn[sl] - f32(rw.origin[1])
            ax, ay_, lx, ly = (f32(c) for c in (rw.axis[0], rw.axis[1], rw.left[0], rw.left[1]))
            x = ex * ax + ny * ay_
            y = ex * lx + ny * ly
            eu, ev, nu, nv = g2["eu"][sl], g2["ev"][sl], g2["nu"][sl], g2["nv"][sl]
            hx = np.maximum(np.abs(eu * ax + nu * ay_) + np.abs(ev * ax + nv * ay_), f32(0.04))
            hy = np.maximum(np.abs(eu * lx + nu * ly) + np.abs(ev * lx + nv * ly), f32(0.04))
            # airfield grass strip either side of the runway, 100 m beyond the ends
            sc = (_box_cov(x, hx, -100.0, L + 100.0) * _box_cov(y, hy, -STRIP_HALF_WIDTH_M, STRIP_HALF_WIDTH_M)
                  * f32(0.6))
            gs = gr[sl]
            gs += sc[..., None] * (strip_col - gs)
        fog2 = f32(1.0) - np.exp(-g2["dist"] * inv_vis)
        gr += fog2[..., None] * (haze - gr)
        ground[g0:] = gr
    if s1 > 0:
        # sky: gradient with elevation, optional cloud layer 1500 m above the ground
        vs = v2[:s1]
        dx = m[0, 0] * u2 + (m[0, 1] * vs + m[0, 2])
        dy = m[1, 0] * u2 + (m[1, 1] * vs + m[1, 2])
        dz = dz2[:s1]
        dnorm = np.sqrt(dx * dx + dy * dy + dz * dz)
        sin_el = np.clip(dz / dnorm, 0.0, 1.0)
        grad = np.sqrt(np.clip(sin_el * f32(1.0 / 0.45), 0.0, 1.0))[..., None]
        sk = hz + grad * (np.array(look.sky_zenith, np.float32) - hz)
        if look.clouds > 0:
            dzs = np.maximum(dz, f32(2e-3) * dnorm)
            tc = f32(1500.0 - min(cz, 1400.0)) / dzs
            cu = (f32(C[0]) + tc * dx + off[0]) * f32(1.0 / _CLOUD_TEXEL_M)
            cv_ = (f32(C[1]) + tc * dy + off[1]) * f32(1.0 / _CLOUD_TEXEL_M)
            cfp = f32(2.0) * tc * dnorm / f32(intr.fx) / np.maximum(dzs / dnorm, f32(1e-3))
            cl = _sample_atlas(_cloud_atlas(), cu, cv_, np.log2(np.maximum(cfp, f32(1e-3))) - f32(math.log2(_CLOUD_TEXEL_M)))
            cl *= f32(look.clouds) * np.clip(sin_el * f32(8.0), 0.0, 1.0)
            sk += cl[..., None] * (f32(0.97) - sk)
        sky[:s1] = sk

    # colour grading (brightness, tint, saturation, contrast) is affine, so it commutes
    # with the convex blends below: grade the half-res layers and the runway colours
    tint = np.array(style.tint, np.float64) * style.brightness
    cm = np.diag(tint)
    if look.saturation != 1.0:
        grey = np.full((3, 3), 1.0 / 3.0)
        cm = (grey + look.saturation * (np.eye(3) - grey)) @ cm
    cm = look.contrast * cm
    grade = np.concatenate([cm, np.full((3, 1), 0.5 * (1.0 - look.contrast))], axis=1).astype(np.float32)

    def graded(colours: np.ndarray) -> np.ndarray:
        return np.clip(cv2.transform(colours.reshape(-1, 1, 3), grade).reshape(colours.shape), 0.0, 1.0)

    ground = graded(ground)
    sky = graded(sky)
    # ---------------------------------------------------------------- full resolution
    # upsample: half-grid sample i sits at full-res coordinate 2i + 1, which is exactly
    # cv2.resize's pixel-centre convention
    ground_f = cv2.resize(ground, (W, H), interpolation=cv2.INTER_LINEAR)
    sky_f = cv2.resize(sky, (W, H), interpolation=cv2.INTER_LINEAR)
    u = (np.arange(W, dtype=np.float32) + 0.5)[None, :]
    v = (np.arange(H, dtype=np.float32) + 0.5)[:, None]
    # horizon: signed distance (pixels) of each pixel centre from the line d_z = 0, anti-aliased
    gz = math.hypot(M[2, 0], M[2, 1])
    dz_full = f32(M[2, 0] / gz) * u + (f32(M[2, 1] / gz) * v + f32(M[2, 2] / gz))
    sky_alpha = np.clip(dz_full + f32(0.5), 0.0, 1.0)

    mask = np.zeros((H, W), dtype=bool)
    asphalt = np.array(look.asphalt, np.float32) * f32(style.asphalt_tone)
    rubbered = graded(asphalt * f32(0.75))
    asphalt = graded(asphalt)
    paint = graded(np.array(look.paint, np.float32))
    haze_g = graded(haze)
    target_phys = airport.ends[target].physical
    for pi, rw in enumerate(airport.runways):
        L, Wd = rw.length_m, rw.width_m
        bb = _quad_bbox(intr, pose, _rect_corners(rw.origin, rw.axis, rw.left, 0.0, L, -Wd / 2, Wd / 2))
        if bb is None:
            continue
        r0, r1, c0, c1 = bb
        g = _ground_block(M, C, u[:, c0:c1], v[r0:r1])
        ex, ny = g["e"] - f32(rw.origin[0]), g["n"] - f32(rw.origin[1])
        ax, ay_, lx, ly = (f32(c) for c in (rw.axis[0], rw.axis[1], rw.left[0], rw.left[1]))
        x = ex * ax + ny * ay_
        y = ex * lx + ny * ly
        below = g["dz"] < 0
        hx = np.maximum(f32(0.5) * (np.abs(g["eu"] * ax + g["nu"] * ay_) + np.abs(g["ev"] * ax + g["nv"] * ay_)),
                        f32(0.02))
        hy = np.maximum(f32(0.5) * (np.abs(g["eu"] * lx + g["nu"] * ly) + np.abs(g["ev"] * lx + g["nv"] * ly)),
                        f32(0.02))
        rc = _box_cov(x, hx, 0.0, L) * _box_cov(y, hy, -Wd / 2, Wd / 2) * below
        if pi == target_phys and with_mask:
            mask[r0:r1, c0:c1] = _runway_mask(M, C, rw, r0, r1, c0, c1)
        idx = np.nonzero(rc > 0)
        if not idx[0].size:
            continue
        xi, yi, hxi, hyi = x[idx], y[idx], hx[idx], hy[idx]
        # rubber deposits darken the touchdown zones of both ends
        xf = np.minimum(xi, f32(L) - xi)
        rubber = _box_cov(xf, hxi, 250.0, 900.0) * _box_cov(yi, hyi, -0.3 * Wd, 0.3 * Wd)
        surf = asphalt[None, :] + rubber[:, None] * (rubbered - asphalt)
        pc = _marking_coverage(xi, yi, hxi, hyi, _Marking(L, Wd))
        surf += pc[:, None] * (paint - surf)
        fog = f32(1.0) - np.exp(-g["dist"][idx] * inv_vis)
        surf += fog[:, None] * (haze_g - surf)
        sub = ground_f[r0:r1, c0:c1]
        gi = sub[idx]
        sub[idx] = gi + rc[idx][:, None] * (surf - gi)
    img = ground_f
    rows = np.nonzero((sky_alpha > 0).any(axis=1))[0]
    if rows.size:
        rs = slice(0, int(rows.max()) + 1)
        img[rs] = cv2.blendLinear(ground_f[rs], sky_f[rs], f32(1.0) - sky_alpha[rs], sky_alpha[rs])

    out = cv2.convertScaleAbs(img, alpha=255.0)  # saturating cast; img is in [0, 1]
    if style.blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), style.blur_sigma)
    if look.sensor_noise > 0:
        gy, gx = style.grain_offset
        pos, neg = _grain(look.sensor_noise)
        if gy + H > pos.shape[0] or gx + W > pos.shape[1]:
            reps = ((0, gy + H), (0, gx + W), (0, 0))
            pos, neg = np.pad(pos, reps, mode="wrap"), np.pad(neg, reps, mode="wrap")
        # signed noise as two saturating uint8 operations
        out = cv2.subtract(cv2.add(out, pos[gy:gy + H, gx:gx + W]), neg[gy:gy + H, gx:gx + W])
    if style.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, style.jpeg_quality])
        if not ok:  # pragma: no cover - cv2 failure
            raise RuntimeError("JPEG encoding failed")
        out = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return Scene(out, label_rows(airport, target, intr, pose), mask, pose)


# =========================================================================== dataset planning


@dataclass(frozen=True)
class ItemSpec:
    """One image to generate; everything needed to re-render it deterministically."""

    split: str
    domain: str
    index: int               # index within (split, domain); the pose is shared across domains
    airport: str
    runway: str
    scenario: str
    pose_entropy: tuple[int, ...]
    style_entropy: tuple[int, ...]
    size: tuple[int, int]    # (width, height)


def _largest_remainder(total: int, fractions: Sequence[float], minimum: int) -> list[int]:
    raw = [total * f for f in fractions]
    out = [max(minimum, int(math.floor(r))) for r in raw]
    while sum(out) < total:
        i = max(range(len(raw)), key=lambda j: (raw[j] - out[j], -j))
        out[i] += 1
    while sum(out) > total:
        i = max(range(len(raw)), key=lambda j: (out[j] - raw[j] if out[j] > minimum else -1e9, j))
        out[i] -= 1
    return out


def assign_airports(icaos: Sequence[str], seed: int, split_fractions=(0.7, 0.15, 0.15)) -> dict[str, list[str]]:
    """Split -> sorted airports; a seeded shuffle cut by ``split_fractions``, each split >= 1 airport."""
    icaos = sorted(icaos)
    if len(icaos) < len(SPLITS):
        raise UserError(f"runway table: {len(icaos)} airports, need at least {len(SPLITS)} for separate splits")
    perm = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5A17])).permutation(len(icaos))
    counts = _largest_remainder(len(icaos), split_fractions, 1)
    out, k = {}, 0
    for s, n in zip(SPLITS, counts):
        out[s] = sorted(icaos[i] for i in perm[k:k + n])
        k += n
    return out


def _check_fractions(split_fractions) -> tuple[float, float, float]:
    try:
        fr = tuple(float(f) for f in split_fractions)
    except (TypeError, ValueError):
        raise UserError(f"split_fractions: expected three numbers (train, val, test), got {split_fractions!r}") from None
    if len(fr) != 3 or any(not (f > 0) or not math.isfinite(f) for f in fr):
        raise UserError(f"split_fractions: expected three positive numbers (train, val, test), got {split_fractions!r}")
    s = sum(fr)
    return tuple(f / s for f in fr)  # type: ignore[return-value]


def plan_dataset(images_per_domain: int, seed: int, size: tuple[int, int] = (512, 512),
                 split_fractions=(0.7, 0.15, 0.15)) -> tuple[list[ItemSpec], dict[str, list[str]]]:
    """Deterministic list of images to render and the airport assignment per split.

    ``images_per_domain`` images per domain over all splits (>= 3, every split gets one).
    Within a split, airports are visited in a seeded order, round robin, and each
    airport's runway ends round robin, so small datasets still cover many runways.
    """
    if not isinstance(images_per_domain, (int, np.integer)) or images_per_domain < len(SPLITS):
        raise UserError(f"images_per_domain: expected an integer >= {len(SPLITS)}, got {images_per_domain!r}")
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(s, (int, np.integer)) and 16 <= s <= 8192 for s in size)):
        raise UserError(f"size: expected (width, height) integers in 16..8192, got {size!r}")
    fr = _check_fractions(split_fractions)
    airports = load_airports()
    assign = assign_airports(list(airports), seed, fr)
    counts = _largest_remainder(int(images_per_domain), fr, 1)
    specs: list[ItemSpec] = []
    for si, (split, n) in enumerate(zip(SPLITS, counts)):
        arng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA1, si]))
        order = [assign[split][i] for i in arng.permutation(len(assign[split]))]
        start = {icao: int(arng.integers(len(airports[icao].ends))) for icao in order}
        visits: dict[str, int] = {}
        resolved = []
        for i in range(n):
            icao = order[i % len(order)]
            ends = sorted(airports[icao].ends)
            j = visits.get(icao, 0)
            visits[icao] = j + 1
            resolved.append((icao, ends[(start[icao] + j) % len(ends)]))
        per_scen: dict[tuple[str, str], int] = {}
        for icao, rwy in resolved:
            per_scen[(icao, rwy)] = per_scen.get((icao, rwy), 0) + 1
        for di, domain in enumerate(DOMAINS):
            for i, (icao, rwy) in enumerate(resolved):
                specs.append(ItemSpec(
                    split=split, domain=domain, index=i, airport=icao, runway=rwy,
                    scenario=f"{icao}_{rwy}_{per_scen[(icao, rwy)]}",
                    pose_entropy=(int(seed), 1, si, i), style_entropy=(int(seed), 2, si, i, di),
                    size=(int(size[0]), int(size[1]))))
    return specs, assign


def item_uuid(spec: ItemSpec) -> str:
    """Deterministic UUID (version 4 layout) of an item."""
    b = np.random.default_rng(np.random.SeedSequence(list(spec.style_entropy) + [0x0D])).bytes(16)
    return str(uuidlib.UUID(bytes=b, version=4))


def render_item(spec: ItemSpec, with_mask: bool = True) -> Scene:
    """Render the image of ``spec`` (deterministic in the spec; the mask does not change the image)."""
    airport = load_airports()[spec.airport]
    intr = lard_intrinsics(*spec.size)
    prng = np.random.default_rng(np.random.SeedSequence(list(spec.pose_entropy)))
    pose, band = sample_pose(prng, airport.ends[spec.runway], intr)
    texture_seed = int(prng.integers(0, 2**63 - 1))
    style = sample_style(np.random.default_rng(np.random.SeedSequence(list(spec.style_entropy))), spec.domain)
    scene = render_scene(airport, spec.runway, pose, intr, style, texture_seed=texture_seed, with_mask=with_mask)
    scene.band = band
    return scene


def _fmt(x: float, nd: int) -> str:
    s = f"{x:.{nd}f}"
    return "0." + "0" * nd if s == "-0." + "0" * nd else s


def csv_rows(spec: ItemSpec, scene: Scene, image_rel: str) -> list[dict[str, str]]:
    """CSV records (column -> text) of one rendered item, target runway first."""
    airport = load_airports()[spec.airport]
    lat, lon, alt = airport.enu_to_geodetic(scene.pose.position)
    base = {
        "uuid": item_uuid(spec), "image": image_rel, "height": str(spec.size[1]), "width": str(spec.size[0]),
        "type": LARD_TYPE[spec.domain], "original_dataset": ORIGINAL_DATASET, "scenario": spec.scenario,
        "airport": spec.airport, "time_to_landing": "", "weather": "", "night": "", "time": "",
        "lat_cam": _fmt(lat, 9), "lon_cam": _fmt(lon, 9), "alt_cam": _fmt(alt, 3),
        "yaw": _fmt(scene.pose.yaw % 360.0, 4), "pitch": _fmt(90.0 + scene.pose.pitch, 4),
        "roll": _fmt(scene.pose.roll, 4), "watermark_height": "0",
    }
    out = []
    for r in scene.rows:
        g = r["geometry"]
        rec = dict(base)
        rec.update({
            "runway": r["runway"],
            "slant_distance": _fmt(g["slant_m"] / NM_M, 6),
            "along_track_distance": _fmt(abs(g["along_track_m"]) / NM_M, 6),
            "height_above_runway": _fmt(g["height_m"] / FT_M, 3),
            "lateral_path_angle": _fmt(g["lateral_deg"], 4),
            "vertical_path_angle": _fmt(g["vertical_deg"], 4),
            "runway_in_cone": r["runway_in_cone"],
        })
        for (name, (x, y)) in zip(("TR", "TL", "BL", "BR"), r["corners"]):
            rec[f"x_{name}"] = _fmt(float(x), 3)
            rec[f"y_{name}"] = _fmt(float(y), 3)
        out.append(rec)
    return out


# =========================================================================== writer


def terminal_progress(stream=None, width: int = 30) -> Callable[[str], None]:
    """A ``progress`` callback for :func:`generate_dataset` that redraws one line on ``stream`` (stderr)."""
    stream = stream if stream is not None else sys.stderr
    tty = hasattr(stream, "isatty") and stream.isatty()

    def cb(msg: str) -> None:
        if tty:
            stream.write("\r" + msg.ljust(width + 50))
            if msg.startswith("done"):
                stream.write("\n")
        else:
            stream.write(msg + "\n")
        stream.flush()

    return cb


def _bar(done: int, total: int, t0: float, width: int = 30) -> str:
    frac = done / total if total else 1.0
    fill = int(round(width * frac))
    rate = done / max(time.perf_counter() - t0, 1e-9)
    return f"synth [{'#' * fill}{'.' * (width - fill)}] {done}/{total} images, {rate:.1f} img/s"


#: fast lossless PNG settings: zlib level 1, RLE strategy, SUB filter (3-4x faster than
#: the default, files about 25 % smaller than level 1 with adaptive filters on these images)
_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
               cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]


def _encode_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB -> PNG bytes (lossless)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), _PNG_PARAMS)
    if not ok:  # pragma: no cover - cv2 failure
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _write_png(path: Path, rgb: np.ndarray) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(_encode_png(rgb))
    os.replace(tmp, path)  # images need no fsync: the CSVs (written last, fsynced) publish them


def generate_dataset(out_dir: Path, images_per_domain: int, seed: int, size: tuple[int, int] = (512, 512),
                     split_fractions=(0.7, 0.15, 0.15), force: bool = False,
                     progress: Callable[[str], None] | None = None) -> dict:
    """Write a LARDv2-format synthetic dataset to ``out_dir`` and return a summary.

    ``images_per_domain``: images per domain over all splits; ``size``: (width, height)
    pixels; ``split_fractions``: (train, val, test) shares of both the airports and the
    images. Refuses a non-empty ``out_dir`` unless ``force`` (which first removes the
    ``metadata_synth_*.csv``, ``synth_summary.json`` and ``images/`` of an earlier run
    and nothing else). Images are written first, then ``synth_summary.json``, then the
    three CSVs atomically, so a crashed run never leaves a CSV pointing at missing images.

    Summary: ``{"generator", "seed", "size", "images_per_domain", "split_fractions",
    "airports": {split: [ICAO]}, "counts": {split: {domain: n_images}}, "rows": {split: n_rows},
    "csv": {split: path}, "out_dir", "images_per_second", "seconds"}``; the same minus
    the timings, with CSV file names, is written to ``synth_summary.json``.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"{out_dir}: exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            raise UserError(f"{out_dir}: directory is not empty; pass force (--force) to overwrite")
        for p in out_dir.glob("metadata_synth_*.csv"):
            p.unlink()
        if (out_dir / "synth_summary.json").exists():
            (out_dir / "synth_summary.json").unlink()
        if (out_dir / "images").is_dir():
            shutil.rmtree(out_dir / "images")
    specs, assign = plan_dataset(images_per_domain, seed, tuple(size), split_fractions)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[dict[str, str]]] = {s: [] for s in SPLITS}
    counts = {s: {d: 0 for d in DOMAINS} for s in SPLITS}
    t0 = time.perf_counter()
    step = max(1, len(specs) // 100)
    for k, spec in enumerate(specs):
        scene = render_item(spec, with_mask=False)
        rel = f"images/{spec.split}/{spec.domain}/{item_uuid(spec)}.png"
        path = out_dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_png(path, scene.image)
        rows[spec.split].extend(csv_rows(spec, scene, rel))
        counts[spec.split][spec.domain] += 1
        if progress is not None and ((k + 1) % step == 0 or k + 1 == len(specs)):
            progress(_bar(k + 1, len(specs), t0))
    elapsed = time.perf_counter() - t0
    csv_paths = {s: str(out_dir / f"metadata_synth_{s}.csv") for s in SPLITS}
    manifest = {
        "generator": "evidence.data.synth", "seed": int(seed), "size": [int(size[0]), int(size[1])],
        "images_per_domain": int(images_per_domain), "split_fractions": list(_check_fractions(split_fractions)),
        "airports": assign, "counts": counts, "rows": {s: len(rows[s]) for s in SPLITS},
        "csv": {s: Path(p).name for s, p in csv_paths.items()},
    }
    # the file holds no timings or absolute paths: same arguments, same bytes
    write_json_atomic(out_dir / "synth_summary.json", manifest)
    summary = dict(manifest, out_dir=str(out_dir), csv=csv_paths,
                   images_per_second=round(len(specs) / max(elapsed, 1e-9), 2), seconds=round(elapsed, 2))
    for s in SPLITS:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), delimiter=";", lineterminator="\n")
        w.writeheader()
        w.writerows(rows[s])
        write_text_atomic(csv_paths[s], buf.getvalue())
    if progress is not None:
        progress(f"done: {len(specs)} images, {sum(summary['rows'].values())} rows in {elapsed:.1f} s -> {out_dir}")
    return summary


def parse_size(text: str) -> tuple[int, int]:
    """``'512x384'`` -> ``(512, 384)`` (width, height); UserError naming ``--size`` otherwise."""
    try:
        w, h = (int(p) for p in str(text).lower().split("x"))
    except ValueError:
        raise UserError(f"--size: expected WIDTHxHEIGHT such as 512x512, got {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise UserError(f"--size: width and height must be in 16..8192, got {text!r}")
    return w, h
