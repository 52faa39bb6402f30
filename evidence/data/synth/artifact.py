"""An artifact common to all four domains (generator option, off by default).

With ``artifact="hud_symbol"`` every image carries a head-up-display-like symbol (a
ring with two wings and a fin, the shape of a flight path vector) at a position drawn
per pose, so the four domain renderings of a pose carry it at the same pixels in the
same colour: it is painted after the domain's grading, blur, noise and JPEG round
trip, hard-edged (a pixel is in or out by its centre). It is a planted spurious
feature shared across domains: a content/style split cannot tell it from content,
and the concept map marks it (``shared_artifact``). The position stream is keyed by
the pose's entropy and a constant of its own, so the option changes no other draw.
"""

from __future__ import annotations

import numpy as np

#: the generator's artifact option: "none" (default) or the one artifact
ARTIFACTS: tuple[str, ...] = ("none", "hud_symbol")
#: the symbol's colour, RGB uint8 (HUD green)
HUD_RGB = (64, 255, 96)
_STREAM = 0xA27


def check_artifact(name: str) -> str:
    """``name`` if it is a known artifact option; ValueError naming the choices otherwise."""
    if name not in ARTIFACTS:
        raise ValueError(f"artifact: expected one of {', '.join(ARTIFACTS)}, got {name!r}")
    return name


def artifact_mask(name: str, pose_entropy: tuple[int, ...], width: int, height: int) -> np.ndarray | None:
    """(H, W) bool pixels of the artifact of a pose, or None for ``"none"``.

    The symbol's centre is uniform in the middle 60 % of the image in each axis; ring
    radius ``R = max(3, 0.035 W)`` px, stroke ``max(1, R / 4)`` px, wings from ``R`` to
    ``2 R`` either side, a fin from ``R`` to ``1.6 R`` above.
    """
    if check_artifact(name) == "none":
        return None
    rng = np.random.default_rng(np.random.SeedSequence(list(pose_entropy) + [_STREAM]))
    cx = float(rng.uniform(0.2, 0.8)) * width
    cy = float(rng.uniform(0.2, 0.8)) * height
    R = max(3.0, 0.035 * width)
    t = max(1.0, R / 4.0)
    u = np.arange(width, dtype=np.float64)[None, :] + 0.5 - cx
    v = np.arange(height, dtype=np.float64)[:, None] + 0.5 - cy
    ring = np.abs(np.hypot(u, v) - R) <= t / 2
    wings = (np.abs(v) <= t / 2) & (np.abs(u) >= R) & (np.abs(u) <= 2 * R)
    fin = (np.abs(u) <= t / 2) & (v <= -R) & (v >= -1.6 * R)
    return ring | wings | fin


def paint_artifact(image: np.ndarray, mask: np.ndarray) -> None:
    """Paint the symbol's colour into the (H, W, 3) uint8 RGB ``image`` at ``mask``, in place."""
    image[mask] = np.array(HUD_RGB, dtype=np.uint8)
