"""Pinhole camera with LARDv2 intrinsics, attitude conventions and ground-plane mapping.

Conventions
-----------
* World frame: the airport's east-north-up (ENU) frame in metres; the ground is the
  plane ``z = 0`` (see :mod:`evidence.data.runways`).
* Camera frame: OpenCV axes, ``x`` right, ``y`` down, ``z`` forward (optical axis).
* Pixel coordinates are continuous with ``(0, 0)`` at the top-left *corner* of the
  image, so pixel ``(row i, col j)`` has its centre at ``(j + 0.5, i + 0.5)``; the
  principal point is the image centre ``(W/2, H/2)``. This is the convention of the
  LARDv2 labelling tool (normalised coordinate times image size).
* Attitude (LARDv2 / Google Earth conventions, degrees): ``yaw`` = true heading of
  the optical axis, 0 = north, clockwise positive; ``pitch`` = elevation of the
  optical axis, 0 = level, positive nose up (the CSV column stores ``90 + pitch``);
  ``roll`` = rotation about the optical axis, positive = right wing down (the image
  content turns counter-clockwise). Applied intrinsically yaw -> pitch -> roll.

Intrinsics: LARDv2 renders 2448 x 2048 px with a 30 deg horizontal field of view and
square pixels. For another output size the focal length is scaled with the *width*,
so the horizontal field of view stays 30 deg and pixels stay square; the vertical
field of view follows from the aspect ratio (a square output has 30 deg vertically,
i.e. it shows a little more above and below than LARDv2's 25.3 deg - nothing is
cropped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: LARDv2's horizontal field of view, degrees (kept for every output size)
LARD_HFOV_DEG = 30.0


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def lard_intrinsics(width: int, height: int, hfov_deg: float = LARD_HFOV_DEG) -> Intrinsics:
    """LARDv2 intrinsics scaled to ``width`` x ``height`` (horizontal FoV kept, square pixels)."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return Intrinsics(f, f, width / 2.0, height / 2.0, int(width), int(height))


def rotation_world_to_camera(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) rotation ``R`` with ``x_cam = R @ (X_world - C)`` for the attitude convention above.

    Rows of ``R`` are the camera's right, down and forward axes expressed in ENU.
    """
    psi, th, ph = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    # yaw: forward along the heading, left = up x forward
    f = np.array([math.sin(psi), math.cos(psi), 0.0])
    l = np.array([-math.cos(psi), math.sin(psi), 0.0])
    u = np.array([0.0, 0.0, 1.0])
    # pitch about the left axis (positive raises the forward axis)
    f, u = math.cos(th) * f + math.sin(th) * u, -math.sin(th) * f + math.cos(th) * u
    # roll about the forward axis (positive lifts the left side: right wing down)
    l, u = math.cos(ph) * l + math.sin(ph) * u, -math.sin(ph) * l + math.cos(ph) * u
    return np.stack([-l, -u, f])


def attitude_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_world_to_camera`: ``(yaw, pitch, roll)`` in degrees.

    ``yaw`` in [0, 360), ``pitch`` in [-90, 90], ``roll`` in (-180, 180].
    """
    right, fwd = R[0], R[2]
    yaw = math.degrees(math.atan2(fwd[0], fwd[1])) % 360.0
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, fwd[2]))))
    # roll: angle of the camera's left axis above the horizontal left axis
    psi = math.radians(yaw)
    l0 = np.array([-math.cos(psi), math.sin(psi), 0.0])
    th = math.radians(pitch)
    u0 = -math.sin(th) * np.array([math.sin(psi), math.cos(psi), 0.0]) + math.cos(th) * np.array([0, 0, 1.0])
    left = -right
    roll = math.degrees(math.atan2(float(left @ u0), float(left @ l0)))
    return yaw, pitch, roll


@dataclass(frozen=True)
class Pose:
    """Camera position ``position`` (3,) ENU metres and attitude in degrees (conventions above)."""

    position: np.ndarray
    yaw: float
    pitch: float
    roll: float

    @property
    def R(self) -> np.ndarray:
        """(3, 3) world -> camera rotation."""
        return rotation_world_to_camera(self.yaw, self.pitch, self.roll)


def project_points(intr: Intrinsics, pose: Pose, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points ``X`` (n, 3) ENU metres -> (pixel coordinates (n, 2), depth along the optical axis (n,)).

    Points with depth <= 0 are behind the camera; their pixel coordinates are meaningless.
    """
    Xc = (np.asarray(X, dtype=np.float64) - pose.position) @ pose.R.T
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * Xc[:, 0] / z + intr.cx
        v = intr.fy * Xc[:, 1] / z + intr.cy
    return np.stack([u, v], axis=1), z


def look_at(position: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """``(yaw, pitch)`` in degrees that point the optical axis from ``position`` at ``target`` (ENU)."""
    d = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    yaw = math.degrees(math.atan2(d[0], d[1])) % 360.0
    pitch = math.degrees(math.atan2(d[2], math.hypot(d[0], d[1])))
    return yaw, pitch


def pixel_ray_matrix(intr: Intrinsics, pose: Pose) -> np.ndarray:
    """(3, 3) matrix ``M`` with world ray direction ``d = M @ (u, v, 1)`` for pixel coordinates ``(u, v)``.

    ``M = R^T K^{-1}``; ``d`` is not normalised. The ray through ``(u, v)`` meets the
    ground ``z = 0`` at ``C + t d`` with ``t = -C_z / d_z`` when ``d_z < 0``: this is the
    inverse of the ground-plane homography.
    """
    return pose.R.T @ np.linalg.inv(intr.K)
