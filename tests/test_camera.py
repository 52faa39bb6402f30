"""Pinhole camera, attitude conventions and the ground mapping (evidence.data.camera)."""

import math

import numpy as np
import pytest

from evidence.data.camera import (
    Pose,
    attitude_from_rotation,
    lard_intrinsics,
    look_at,
    pixel_ray_matrix,
    project_points,
    rotation_world_to_camera,
)
from evidence.data.runways import load_airports


def test_lard_intrinsics_keep_30_degree_horizontal_fov():
    full = lard_intrinsics(2448, 2048)
    assert full.fx == pytest.approx(1224 / math.tan(math.radians(15)))
    assert (full.cx, full.cy) == (1224.0, 1024.0)
    small = lard_intrinsics(512, 512)
    # scaled with the width: same focal length per pixel of width
    assert small.fx / 512 == pytest.approx(full.fx / 2448)
    assert small.fx == small.fy
    # a point 15 deg right of the optical axis lands on the right image border
    pose = Pose(np.zeros(3), 0.0, 0.0, 0.0)  # looking north, level
    p = np.array([[math.tan(math.radians(15)) * 100.0, 100.0, 0.0]])
    uv, z = project_points(small, pose, p)
    assert uv[0, 0] == pytest.approx(512.0)
    assert uv[0, 1] == pytest.approx(256.0)
    assert z[0] == pytest.approx(100.0)


def test_rotation_axes_for_simple_attitudes():
    R = rotation_world_to_camera(90.0, 0.0, 0.0)  # heading east
    np.testing.assert_allclose(R[2], [1, 0, 0], atol=1e-12)  # forward = east
    np.testing.assert_allclose(R[0], [0, -1, 0], atol=1e-12)  # right = south
    np.testing.assert_allclose(R[1], [0, 0, -1], atol=1e-12)  # down
    R = rotation_world_to_camera(0.0, 10.0, 0.0)  # nose up 10 deg
    assert R[2][2] == pytest.approx(math.sin(math.radians(10)))


def test_roll_sign_right_wing_down():
    intr = lard_intrinsics(512, 512)
    # a point far away on the horizon, 10 deg to the right of the heading (north)
    a = math.radians(10)
    p = np.array([[1e5 * math.sin(a), 1e5 * math.cos(a), 0.0]])
    level, _ = project_points(intr, Pose(np.zeros(3), 0.0, 0.0, 0.0), p)
    rolled, _ = project_points(intr, Pose(np.zeros(3), 0.0, 0.0, 20.0), p)
    assert level[0, 1] == pytest.approx(256.0)
    # right wing down: the camera's right side goes down, so scenery on the right rises in the image
    assert rolled[0, 1] < level[0, 1] - 10


@pytest.mark.parametrize("seed", range(5))
def test_rotation_is_orthonormal_and_attitude_round_trips(seed):
    rng = np.random.default_rng(seed)
    yaw, pitch, roll = rng.uniform(0, 360), rng.uniform(-80, 80), rng.uniform(-170, 170)
    R = rotation_world_to_camera(yaw, pitch, roll)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    y2, p2, r2 = attitude_from_rotation(R)
    assert y2 == pytest.approx(yaw, abs=1e-9)
    assert p2 == pytest.approx(pitch, abs=1e-9)
    assert r2 == pytest.approx(roll, abs=1e-9)


def test_glide_path_threshold_matches_closed_form_pinhole():
    """Camera straight ahead on a 3 deg glide path: threshold corners at the closed-form pixels."""
    end = load_airports()["ZBAA"].ends["36R"]
    W, H = 640, 480
    intr = lard_intrinsics(W, H)
    f = (W / 2) / math.tan(math.radians(15))
    D = 1500.0  # metres before the threshold
    h = (D + 305.0) * math.tan(math.radians(3.0))
    pos = end.ltp - D * end.axis + np.array([0.0, 0.0, h])
    # level camera aligned with the runway
    uv, z = project_points(intr, Pose(pos, end.heading_deg, 0.0, 0.0), end.corners)
    # closed form for a level camera looking along the runway axis: u = cx + f * right / depth,
    # v = cy + f * down / depth with the corner's coordinates in the runway frame
    for i in (2, 3):  # BL, BR
        r = end.corners[i] - pos
        depth, right, down = r @ end.axis, -(r @ end.left), -r[2]
        assert depth == pytest.approx(D, abs=0.5)
        assert uv[i, 0] == pytest.approx(W / 2 + f * right / depth, abs=1e-6)
        assert uv[i, 1] == pytest.approx(H / 2 + f * down / depth, abs=1e-6)
        np.testing.assert_allclose(z[i], depth, atol=1e-6)
    # the threshold centre (on the axis): exactly on the vertical centre line, f*h/D below the centre
    mid, _ = project_points(intr, Pose(pos, end.heading_deg, 0.0, 0.0), end.ltp[None])
    np.testing.assert_allclose(mid[0], [W / 2, H / 2 + f * h / D], atol=1e-6)
    assert uv[2, 0] < W / 2 < uv[3, 0]
    # pitched down onto the threshold: the threshold centre is at the principal point,
    # the corners at the closed form of a pitched pinhole
    gamma = math.atan2(h, D)
    uv, _ = project_points(intr, Pose(pos, end.heading_deg, -math.degrees(gamma), 0.0), end.corners)
    c, _ = project_points(intr, Pose(pos, end.heading_deg, -math.degrees(gamma), 0.0), end.ltp[None])
    np.testing.assert_allclose(c[0], [W / 2, H / 2], atol=1e-6)
    up = np.array([0.0, 0.0, 1.0])
    fwd = math.cos(gamma) * end.axis - math.sin(gamma) * up
    cam_up = math.sin(gamma) * end.axis + math.cos(gamma) * up
    for i in range(4):
        r = end.corners[i] - pos
        depth = r @ fwd
        assert uv[i, 0] == pytest.approx(W / 2 + f * -(r @ end.left) / depth, abs=1e-6)
        assert uv[i, 1] == pytest.approx(H / 2 + f * -(r @ cam_up) / depth, abs=1e-6)
    # the far end is above the threshold in the image and narrower
    assert uv[0, 1] < uv[3, 1] and uv[1, 1] < uv[2, 1]
    assert uv[0, 0] - uv[1, 0] < uv[3, 0] - uv[2, 0]


def test_look_at_centres_the_target():
    intr = lard_intrinsics(300, 200)
    pos = np.array([10.0, -2000.0, 120.0])
    target = np.array([-40.0, 300.0, 0.0])
    yaw, pitch = look_at(pos, target)
    uv, _ = project_points(intr, Pose(pos, yaw, pitch, 17.0), target[None])
    np.testing.assert_allclose(uv[0], [150.0, 100.0], atol=1e-9)


def test_pixel_ray_matrix_inverts_the_projection_onto_the_ground():
    intr = lard_intrinsics(512, 384)
    pose = Pose(np.array([100.0, -3000.0, 200.0]), 12.0, -4.0, 8.0)
    rng = np.random.default_rng(3)
    ground = np.c_[rng.uniform(-500, 500, 20), rng.uniform(-500, 1500, 20), np.zeros(20)]
    uv, z = project_points(intr, pose, ground)
    assert np.all(z > 0)
    M = pixel_ray_matrix(intr, pose)
    d = np.c_[uv, np.ones(20)] @ M.T
    t = -pose.position[2] / d[:, 2]
    hit = pose.position + t[:, None] * d
    np.testing.assert_allclose(hit, ground, atol=1e-6)
