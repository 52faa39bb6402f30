"""Rendering and labels of the procedural generator (evidence.data.synth)."""

import math

import cv2
import numpy as np
import pytest

from evidence.data import synth
from evidence.data.camera import Pose, lard_intrinsics, look_at, project_points
from evidence.data.runways import load_airports
from evidence.data.synth import (
    DOMAINS,
    ODD_BANDS,
    approach_geometry,
    plan_dataset,
    render_item,
    render_scene,
    runway_in_cone,
    sample_pose,
    sample_style,
)


@pytest.fixture(scope="module")
def specs():
    # 256 x 192: non-square, small enough to keep the tests fast
    return plan_dataset(6, seed=11, size=(256, 192))[0]


def _mask_extremes(mask):
    rows, cols = np.nonzero(mask)
    # pixel centres
    return cols.min() + 0.5, cols.max() + 0.5, rows.min() + 0.5, rows.max() + 0.5


def test_projected_corners_agree_with_the_rendered_runway_mask(specs):
    checked = 0
    for spec in specs:
        if spec.domain not in ("xplane", "arcgis"):  # the mask is style-independent
            continue
        scene = render_item(spec)
        c = scene.rows[0]["corners"]
        assert scene.mask.sum() > 10
        x0, x1, y0, y1 = _mask_extremes(scene.mask)
        np.testing.assert_allclose([x0, x1, y0, y1], [c[:, 0].min(), c[:, 0].max(), c[:, 1].min(), c[:, 1].max()],
                                   atol=1.5, err_msg=f"{spec.airport} {spec.runway} {spec.split} {spec.index}")
        checked += 1
    assert checked == 12


def test_runway_is_drawn_where_the_mask_says(specs):
    """Inside the (eroded) runway mask the image looks different from the ring around it."""
    for spec in specs[:6]:
        scene = render_item(spec)
        m = scene.mask.astype(np.uint8)
        inner = cv2.erode(m, np.ones((3, 3), np.uint8)).astype(bool)
        ring = cv2.dilate(m, np.ones((7, 7), np.uint8)).astype(bool) & ~cv2.dilate(m, np.ones((3, 3), np.uint8)).astype(bool)
        if inner.sum() < 5:
            continue
        img = scene.image.astype(np.float64)
        diff = np.abs(img[inner].mean(axis=0) - img[ring].mean(axis=0)).max()
        assert diff > 8.0, (spec.airport, spec.runway, diff)


def test_close_pose_mask_and_markings():
    """Planted pose 400 m before ZBAA 36R on a 3 deg path: mask vs corners, paint present."""
    ap = load_airports()["ZBAA"]
    end = ap.ends["36R"]
    intr = lard_intrinsics(512, 512)
    pos = end.ltp - 400 * end.axis + np.array([0, 0, 705 * math.tan(math.radians(3))])
    yaw, pitch = look_at(pos, end.ltp + 300 * end.axis)
    pose = Pose(pos, yaw + 2.0, pitch, 7.0)
    scene = render_scene(ap, "36R", pose, intr, sample_style(np.random.default_rng(0), "xplane"), texture_seed=1)
    uv, _ = project_points(intr, pose, end.corners)
    np.testing.assert_allclose(scene.rows[0]["corners"], uv)
    x0, x1, y0, y1 = _mask_extremes(scene.mask)
    np.testing.assert_allclose([x0, x1, y0, y1], [uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()],
                               atol=1.5)
    # white paint (threshold bars, markings) is present on the runway, not elsewhere in xplane's palette
    img = scene.image.astype(int)
    white = img.min(axis=2) > 200
    assert (white & scene.mask).sum() > 100
    assert (white & ~scene.mask).sum() == 0


def test_target_row_first_and_other_rows_face_the_camera(specs):
    ap_rows = 0
    for spec in specs:
        if spec.domain != "xplane":
            continue
        scene = render_item(spec)
        assert scene.rows[0]["runway"] == spec.runway
        ap = load_airports()[spec.airport]
        for r in scene.rows:
            end = ap.ends[r["runway"]]
            assert abs((scene.pose.yaw - end.heading_deg + 180) % 360 - 180) < 90
            uv, z = project_points(lard_intrinsics(*spec.size), scene.pose, end.corners)
            assert np.all(z > 0)
            np.testing.assert_allclose(r["corners"], uv)
        # the target's corners are inside the image
        c = scene.rows[0]["corners"]
        assert np.all(c >= 0) and np.all(c[:, 0] <= spec.size[0]) and np.all(c[:, 1] <= spec.size[1])
        ap_rows += len(scene.rows)
    assert ap_rows >= 6


def test_parallel_runway_rows():
    """Approaching ZBAA 01 from far out shows 36R (parallel, same direction) as a second row, never 19/18L."""
    ap = load_airports()["ZBAA"]
    end = ap.ends["01"]
    intr = lard_intrinsics(512, 512)
    pos = end.ltp - 5000 * end.axis + np.array([0, 0, 5305 * math.tan(math.radians(3))])
    yaw, pitch = look_at(pos, end.ltp + 500 * end.axis)
    rows = synth.label_rows(ap, "01", intr, Pose(pos, yaw, pitch, 0.0))
    assert [r["runway"] for r in rows] == ["01", "36R"]
    # 36R lies to the left of 01 ... or right: decided by the real geometry
    side = float((ap.ends["36R"].ltp - end.ltp) @ end.left)
    x01 = rows[0]["corners"][2:, 0].mean()
    x36 = rows[1]["corners"][2:, 0].mean()
    assert (x36 < x01) == (side > 0)


def test_same_index_same_geometry_in_every_domain(specs):
    by_domain = {d: [s for s in specs if s.domain == d and s.split == "train"][0] for d in DOMAINS}
    scenes = {d: render_item(s) for d, s in by_domain.items()}
    ref = scenes["xplane"]
    for d, sc in scenes.items():
        assert [r["runway"] for r in sc.rows] == [r["runway"] for r in ref.rows]
        for a, b in zip(sc.rows, ref.rows):
            np.testing.assert_array_equal(a["corners"], b["corners"])
        np.testing.assert_array_equal(sc.mask, ref.mask)
    imgs = [scenes[d].image.astype(np.int16) for d in DOMAINS]
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.abs(imgs[i] - imgs[j]).mean() > 5.0


def test_domains_have_distinct_styles(specs):
    """Simple style statistics separate the domains (contrast, blur, compression)."""
    stats = {d: [] for d in DOMAINS}
    for spec in specs:
        img = render_item(spec).image
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float64)
        lap = cv2.Laplacian(g, cv2.CV_64F).var()
        stats[spec.domain].append((g.std(), lap))
    m = {d: np.mean(v, axis=0) for d, v in stats.items()}
    assert m["bingmaps"][0] < m["arcgis"][0]  # lower contrast
    assert m["ges"][1] < m["arcgis"][1]  # soft focus vs sharp + JPEG edges


def test_render_is_deterministic(specs):
    a, b = render_item(specs[1]), render_item(specs[1])
    np.testing.assert_array_equal(a.image, b.image)
    assert a.image.dtype == np.uint8 and a.image.shape == (192, 256, 3)


@pytest.mark.parametrize("seed", range(8))
def test_sampled_pose_is_in_the_odd(seed):
    ap = load_airports()["LFPO"]
    end = ap.ends["24"]
    intr = lard_intrinsics(256, 256)
    pose, band = sample_pose(np.random.default_rng(seed), end, intr)
    b = {o.name: o for o in ODD_BANDS}[band]
    g = approach_geometry(end, pose.position)
    assert b.distance[0] <= g["along_track_m"] <= b.distance[1]
    assert b.alpha_h[0] - 1e-9 <= g["lateral_deg"] <= b.alpha_h[1] + 1e-9
    assert b.alpha_v[0] - 1e-9 <= -g["vertical_deg"] <= b.alpha_v[1] + 1e-9
    assert b.roll[0] <= pose.roll <= b.roll[1] and b.pitch[0] <= pose.pitch <= b.pitch[1]
    yaw_rel = (pose.yaw - end.heading_deg + 180) % 360 - 180
    assert b.yaw[0] <= yaw_rel <= b.yaw[1]
    uv, z = project_points(intr, pose, end.corners)
    assert np.all(z > 0) and np.all((uv >= 0) & (uv <= 256))
    rows = synth.label_rows(ap, "24", intr, pose)
    assert rows[0]["runway_in_cone"] == "IN_ODD"


def test_approach_geometry_closed_form():
    end = load_airports()["LFPO"].ends["24"]
    D, right, h = 3000.0, 120.0, 180.0
    pos = end.ltp - D * end.axis - right * end.left + np.array([0, 0, h])
    g = approach_geometry(end, pos)
    assert g["along_track_m"] == pytest.approx(D)
    assert g["height_m"] == pytest.approx(h)
    assert g["slant_m"] == pytest.approx(math.sqrt(D**2 + right**2 + h**2))
    assert g["lateral_deg"] == pytest.approx(math.degrees(math.atan(right / D)))  # right = positive
    assert g["vertical_deg"] == pytest.approx(math.degrees(math.atan(h / math.hypot(D + 305, right))))
    g = approach_geometry(end, end.ltp - D * end.axis + 50 * end.left + np.array([0, 0, h]))
    assert g["lateral_deg"] < 0  # left of the centreline


@pytest.mark.parametrize(
    "args, expected",
    [
        ((5000, 0, -3, 0, -3, 0), "IN_ODD"),
        ((6090, 0, -3, 0, -3, 0), "IN_ODD"),          # within the 100 m margin
        ((6500, 0, -3, 0, -3, 0), "IN_EXTENDED_ODD"),  # within +2000 m
        ((8500, 0, -3, 0, -3, 0), "OUT_OF_ODD"),
        ((200, 0, -3, 0, -3, 0), "IN_ODD"),           # 280 - 100 m margin is 180
        ((0, 0, -3, 0, -3, 0), "IN_EXTENDED_ODD"),    # 280 - 300
        ((3000, 3.9, -3, 0, -3, 0), "IN_ODD"),
        ((3000, 5, -3, 0, -3, 0), "IN_EXTENDED_ODD"),
        ((3000, 12, -3, 0, -3, 0), "OUT_OF_ODD"),
        ((3000, 0, -6.5, 0, -3, 0), "OUT_OF_ODD"),    # too steep: no extension downwards
        ((3000, 0, 4.0, 0, -3, 0), "IN_EXTENDED_ODD"),  # shallow: +10 deg extension
        ((3000, 0, -3, 30, -3, 0), "IN_EXTENDED_ODD"),  # yaw 24 + 15 in medium
        ((1000, 0, -3, 24, -3, 0), "IN_EXTENDED_ODD"),  # yaw 18.5 limit in close
        ((5000, 0, -3, 24.5, -3, 29), "IN_ODD"),
        ((5000, 0, -3, 0, -3, 50), "OUT_OF_ODD"),
        ((3000, 0, -3, 350, -3, 0), "IN_ODD"),        # yaw wraps: 350 = -10
    ],
)
def test_runway_in_cone(args, expected):
    assert runway_in_cone(*args) == expected


def test_stripe_coverage_matches_brute_force_integration():
    rng = np.random.default_rng(0)
    s = rng.uniform(-5, 60, 200)
    h = rng.uniform(0.05, 20, 200)
    got = synth._stripes_cov(s, h, 2.7, 3.6, 1.8, 7)
    fine = np.linspace(-1, 1, 20001)
    for i in range(0, 200, 10):
        t = s[i] + h[i] * fine
        k = np.floor((t - 2.7) / 3.6)
        inside = (k >= 0) & (k < 7) & (np.mod(t - 2.7, 3.6) < 1.8)
        assert got[i] == pytest.approx(inside.mean(), abs=2e-3)
    box = synth._box_cov(s, h, 10.0, 20.0)
    for i in range(0, 200, 10):
        t = s[i] + h[i] * fine
        assert box[i] == pytest.approx(((t >= 10) & (t <= 20)).mean(), abs=2e-3)


def test_mip_atlas_offsets_are_the_closed_form_used_by_the_sampler():
    a = synth._build_atlas(np.zeros((64, 64, 3), np.uint8))
    pad = a.ox[0]
    for lv in range(a.levels):
        scale = 2.0**-lv
        ox = pad if lv == 0 else 64 + 3 * pad
        oy = pad if lv == 0 else pad + 64 * (1 - 2 * scale) + 2 * pad * (lv - 1)
        assert (a.ox[lv], a.oy[lv], a.size[lv]) == (ox, oy, 64 * scale)
    # sampling a tile with a marked texel finds it at level 0 and wraps around
    tile = np.zeros((64, 64), np.float32)
    tile[5, 7] = 1.0
    b = synth._build_atlas(tile)
    uv = np.array([[7.5, 7.5 + 64 * 3]], np.float32)
    vv = np.array([[5.5, 5.5 - 64]], np.float32)
    out = synth._sample_atlas(b, uv, vv, np.zeros_like(uv))
    np.testing.assert_allclose(out, [[1.0, 1.0]], atol=1e-6)
