"""The four domain looks of the generator and the per-image style jitter.

The domains differ only in palette, texture grain, haze, clouds, blur,
contrast/saturation, sensor noise and JPEG compression (:data:`DOMAIN_LOOKS`);
the geometry never depends on the domain. :func:`sample_style` draws the
per-image jitter of one domain (brightness, tint, visibility, blur, JPEG quality,
asphalt tone, grain offset).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
