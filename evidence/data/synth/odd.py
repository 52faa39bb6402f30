"""The approach ODD, approach geometry, pose sampling and runway labels of the generator.

Pose (identical for every domain): the LARDv2 default approach ODD
(:data:`ODD_BANDS`). A band (far, medium, close) is drawn uniformly, then the
along-track distance from the threshold, the lateral path angle and the vertical
path angle uniformly in its ranges; they fix the camera position exactly. The
attitude is *narrowed* so the runway is usually in view: the optical axis is aimed
at a point of the centreline 0..min(L/2, 900) m past the threshold, then perturbed
by up to +-8 deg in yaw and +-6 deg in pitch, roll is uniform in the band's range.
A pose is kept only when its yaw (relative to the runway heading) and pitch lie in
the band's ranges and the four corners of the target runway project inside the
image (LARD removed images whose runway was not fully visible); otherwise it is
resampled. The CSV records the true angles.

Labels (:func:`label_rows`): the exactly projected corners (``project_points``),
one row per runway end of the airport that faces the camera (heading within 90 deg
of the camera's, as in the LARDv2 labelling tool) and lies entirely in front of it;
the target end first. ``runway_in_cone`` per row from the ODD with the LARDv2
labelling margins (:func:`runway_in_cone`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..camera import Intrinsics, Pose, look_at, project_points
from ..runways import Airport, RunwayEnd

#: vertical path angle reference point, metres past the LTP (LARDv2)
VPA_REF_M = 305.0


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
