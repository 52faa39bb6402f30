"""Concept maps (evidence.data.concept_maps): the format, the generator's bits against independent
geometry, the label-derived maps, the shared artifact option and the data stage's record."""

from __future__ import annotations

import math
import os

import cv2
import numpy as np
import pytest

from evidence.config import config_from_dict
from evidence.data import lard
from evidence.data.camera import lard_intrinsics, pixel_ray_matrix, project_points
from evidence.data.concept_geometry import corner_radius_px, horizon_half_width_px
from evidence.data.concept_maps import (BIT, CONCEPT_FAMILY, CONCEPT_GROUPS, CONCEPTS, PIXEL_COVERAGE,
                                        concept_map_for, concept_names_for, decode_concept_map,
                                        encode_concept_map, label_concept_map, read_legend)
from evidence.data.lard_csv import format_lard_csv
from evidence.data.lard_reader import load_lard
from evidence.data.runways import load_airports
from evidence.data.synth import generate_dataset, plan_dataset, render_item
from evidence.errors import UserError
from evidence.fsutil import load_json
from evidence.runners.base import StageContext
from evidence.runners.data import DataRunner

SIZE = (256, 192)


def _bit(bits, name):
    return (bits >> np.uint32(BIT[name])) & np.uint32(1) == 1


def _specs(n=12, seed=3):
    specs, _ = plan_dataset(n, seed, SIZE)
    return specs


def _scenes(domain="xplane", n=12):
    return [(s, render_item(s, with_mask=False, concepts=True)) for s in _specs(n) if s.domain == domain]


# ---------------------------------------------------------------- format

def test_names_families_groups():
    assert len(CONCEPTS) <= 24 and len(set(CONCEPTS)) == len(CONCEPTS)
    assert set(CONCEPT_FAMILY) == set(CONCEPTS)
    assert CONCEPT_FAMILY["clouds"] == "style" and CONCEPT_FAMILY["shared_artifact"] == "artifact"
    assert CONCEPT_FAMILY["corner_bl"] == "runway" and CONCEPT_FAMILY["sky"] == "background"
    assert CONCEPT_GROUPS["corners"] == ("corner_tr", "corner_tl", "corner_bl", "corner_br")
    assert all(CONCEPT_FAMILY[c] == "runway" for c in CONCEPT_GROUPS["markings"])


@pytest.mark.parametrize("distinct", [5, 2000])  # a palette PNG, and truecolour past 256 values
def test_encode_decode_round_trip(distinct):
    rng = np.random.default_rng(distinct)
    vals = rng.integers(0, 2 ** len(CONCEPTS), size=distinct).astype(np.uint32)
    bits = vals[rng.integers(0, distinct, size=(37, 53))]
    bits[:, :20] = vals[0]  # runs
    data = encode_concept_map(bits)
    assert np.array_equal(decode_concept_map(data, "m.png"), bits)
    # any PNG reader sees RGB = bits 0-7, 8-15, 16-23
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(bgr[..., 2], bits & 255) and np.array_equal(bgr[..., 0], bits >> 16)


def test_bad_maps_are_refused_by_name():
    bits = np.full((8, 10), 1 << BIT["sky"], np.uint32)
    good = encode_concept_map(bits)
    with pytest.raises(UserError, match="m.png.*truncated"):
        decode_concept_map(good[:-12], "m.png")
    with pytest.raises(UserError, match="m.png.*JPEG"):
        decode_concept_map(cv2.imencode(".jpg", np.zeros((8, 10, 3), np.uint8))[1].tobytes(), "m.png")
    with pytest.raises(UserError, match="m.png.*uint16"):
        decode_concept_map(cv2.imencode(".png", np.zeros((8, 10, 3), np.uint16))[1].tobytes(), "m.png")
    with pytest.raises(UserError, match="m.png.*1 channel"):
        decode_concept_map(cv2.imencode(".png", np.zeros((8, 10), np.uint8))[1].tobytes(), "m.png")
    with pytest.raises(UserError, match="m.png.*10 x 8 px; the image is 11 x 8"):
        decode_concept_map(good, "m.png", shape=(8, 11))
    with pytest.raises(UserError, match="m.png.*outside the legend's 3 concepts"):
        decode_concept_map(good, "m.png", n_bits=3)


# ---------------------------------------------------------------- the generator's bits

def _supersampled_polygon(poly, W, H, ss=8):
    """Share of each pixel inside a convex polygon, by half-plane tests on ss x ss sub-samples."""
    x = (np.arange(W * ss) + 0.5) / ss
    y = (np.arange(H * ss) + 0.5) / ss
    X, Y = np.meshgrid(x, y)
    sgn = []
    for k in range(len(poly)):
        (xa, ya), (xb, yb) = poly[k], poly[(k + 1) % len(poly)]
        sgn.append((xb - xa) * (Y - ya) - (yb - ya) * (X - xa))
    sgn = np.stack(sgn)
    inside = (sgn >= 0).all(0) | (sgn <= 0).all(0)
    return inside.reshape(H, ss, W, ss).mean(axis=(1, 3))


def test_runway_surface_matches_the_projected_polygon():
    checked = 0
    for spec, sc in _scenes():
        W, H = spec.size
        cov = _supersampled_polygon(sc.rows[0]["corners"], W, H)
        surf = _bit(sc.concepts, "runway_surface")
        # the renderer box-filters over the pixel's ground footprint, an axis-aligned box in the
        # runway's frame that grows a pixel cut diagonally by an edge: allow one pixel beyond it
        near = cv2.dilate((cov > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert surf[cov > 0.3].all() and not surf[~near].any(), spec
        checked += int(surf.sum())
    assert checked > 50


def test_corner_neighbourhoods_are_discs_around_the_labels():
    for spec, sc in _scenes()[:3]:
        W, H = spec.size
        r = corner_radius_px(W)
        assert r == max(2.0, 0.02 * W)
        v, u = np.mgrid[0:H, 0:W] + 0.5
        for name, (cx, cy) in zip(("corner_tr", "corner_tl", "corner_bl", "corner_br"), sc.rows[0]["corners"]):
            want = (u - cx) ** 2 + (v - cy) ** 2 <= r * r
            assert np.array_equal(_bit(sc.concepts, name), want), name


def test_sky_and_horizon_follow_the_horizon_line():
    for spec, sc in _scenes():
        W, H = spec.size
        intr = lard_intrinsics(W, H)
        # the horizon through the vanishing points of two horizontal directions, in float64
        big = 1e9
        c = sc.pose.position
        pts = np.array([c + [big * math.sin(a), big * math.cos(a), 0.0] for a in
                        (math.radians(sc.pose.yaw - 10), math.radians(sc.pose.yaw + 10))])
        (p, q), _ = project_points(intr, sc.pose, pts)
        v, u = np.mgrid[0:H, 0:W] + 0.5
        n = np.array([-(q[1] - p[1]), q[0] - p[0]]) / math.hypot(q[0] - p[0], q[1] - p[1])
        d = (u - p[0]) * n[0] + (v - p[1]) * n[1]
        if d[0, W // 2] < d[-1, W // 2]:  # orient: positive towards the top (sky)
            d = -d
        sky = _bit(sc.concepts, "sky")
        assert sky[d > PIXEL_COVERAGE - 0.5 + 1e-2].all() and not sky[d < PIXEL_COVERAGE - 0.5 - 1e-2].any()
        hz = _bit(sc.concepts, "horizon")
        hw = horizon_half_width_px(W)
        assert hz[np.abs(d) < hw - 1e-2].all() and not hz[np.abs(d) > hw + 1e-2].any()
        ground = _bit(sc.concepts, "ground")
        assert not (ground & (d > 0.5)).any() and not (sky & (d < -0.5)).any()


def _runway_frame(spec, sc, rw):
    """Runway-frame (x, y) of every pixel centre and the pixel's ground extent (m), by float64 ray casting."""
    W, H = spec.size
    M = pixel_ray_matrix(lard_intrinsics(W, H), sc.pose)
    v, u = np.mgrid[0:H + 1, 0:W + 1].astype(np.float64)
    d = M @ np.stack([u.ravel() + 0.0, v.ravel() + 0.0, np.ones(u.size)])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[2] < 0, -sc.pose.position[2] / d[2], np.nan)
    e = sc.pose.position[0] + t * d[0] - rw.origin[0]
    nn = sc.pose.position[1] + t * d[1] - rw.origin[1]
    x = (e * rw.axis[0] + nn * rw.axis[1]).reshape(H + 1, W + 1)
    y = (e * rw.left[0] + nn * rw.left[1]).reshape(H + 1, W + 1)
    # pixel corners -> the pixel's extent along x and y; its centre = the mean of its corners (near enough)
    xs = np.stack([x[:-1, :-1], x[1:, :-1], x[:-1, 1:], x[1:, 1:]])
    ys = np.stack([y[:-1, :-1], y[1:, :-1], y[:-1, 1:], y[1:, 1:]])
    return xs.mean(0), ys.mean(0), np.ptp(xs, 0), np.ptp(ys, 0)


def test_each_marking_type_lies_in_its_own_layout():
    airports = load_airports()
    seen = set()
    for spec, sc in _scenes(n=30):
        b = sc.concepts
        runways = _bit(b, "runway_surface") | _bit(b, "other_runways")
        for name in CONCEPT_GROUPS["markings"] + ("rubber",):
            assert not (_bit(b, name) & ~runways).any(), name  # every marking bit lies on a runway
        ap = airports[spec.airport]
        rw = ap.runways[ap.ends[spec.runway].physical]
        x, y, ex, ey = _runway_frame(spec, sc, rw)
        only_target = _bit(b, "runway_surface") & ~_bit(b, "other_runways")
        L, Wd = rw.length_m, rw.width_m
        xf, ay = np.minimum(x, L - x), np.abs(y)
        zones = {  # the documented layout (evidence.data.synth.markings), grown by the pixel's extent
            "threshold_bars": (xf > 6.0 - ex) & (xf < 36.0 + ex),
            "centreline": ay < 0.45 + ey,
            "edge_lines": ay > Wd / 2 - 0.9 - ey,
            "designators": (xf > 48.0 - ex) & (xf < 48.0 + 2 * 24.0 + ex),
            "rubber": (xf > 250.0 - ex) & (xf < 900.0 + ex) & (ay < 0.3 * Wd + ey),
        }
        for name, zone in zones.items():
            m = _bit(b, name) & only_target
            seen |= {name} if m.any() else set()
            assert not (m & ~zone).any(), (spec, name)
    assert {"threshold_bars", "edge_lines", "rubber"} <= seen


def test_the_map_does_not_change_the_image():
    for spec in _specs(6)[:8]:
        a = render_item(spec, with_mask=False)
        b = render_item(spec, with_mask=False, concepts=True)
        assert np.array_equal(a.image, b.image) and a.concepts is None and b.concepts.dtype == np.uint32


def test_clouds_only_in_domains_that_draw_them():
    got = {d: any(_bit(sc.concepts, "clouds").any() for _, sc in _scenes(d, n=16)) for d in lard.DOMAINS}
    assert got == {"xplane": False, "ges": True, "arcgis": False, "bingmaps": False}


# ---------------------------------------------------------------- the shared artifact

def test_artifact_is_identical_in_every_domain_and_marked():
    specs = [s for s in _specs() if s.split == "train" and s.index == 0]
    assert len(specs) == 4
    scenes = [render_item(s, with_mask=False, concepts=True, artifact="hud_symbol") for s in specs]
    m = _bit(scenes[0].concepts, "shared_artifact")
    assert 20 < m.sum() < m.size // 10
    for s, sc in zip(specs, scenes):
        assert np.array_equal(_bit(sc.concepts, "shared_artifact"), m)
        assert np.array_equal(sc.image[m], scenes[0].image[m])
        plain = render_item(s, with_mask=False)
        assert np.array_equal(sc.image[~m], plain.image[~m])  # nothing else changes
    assert not np.array_equal(scenes[0].image[~m], scenes[1].image[~m])  # the domains still differ
    off = render_item(specs[0], with_mask=False, concepts=True, artifact="none")
    assert not _bit(off.concepts, "shared_artifact").any()


# ---------------------------------------------------------------- dataset files and the labels

def test_writer_writes_a_map_per_image_and_the_legend(tmp_path):
    out = tmp_path / "ds"
    generate_dataset(out, 3, seed=2, size=(64, 48), artifact="hud_symbol")
    ds = load_lard(out)
    legend = read_legend(out)
    assert legend.names == CONCEPTS and legend.pixel_coverage == PIXEL_COVERAGE and legend.artifact == "hud_symbol"
    assert concept_names_for(legend) == CONCEPTS
    for s in ds.samples:
        bits = concept_map_for(out, s, legend)
        assert bits.shape == (48, 64) and _bit(bits, "shared_artifact").any()
    assert load_json(out / "synth_summary.json")["synth_artifact"] == "hud_symbol"
    # force clears the maps with the images
    generate_dataset(out, 3, seed=2, size=(64, 48), force=True)
    assert "shared_artifact" not in concept_names_for(read_legend(out))
    assert len(list((out / "concepts").rglob("*.png"))) == len(list((out / "images").rglob("*.png")))
    # a missing or damaged map is refused by its path
    s = load_lard(out).samples[0]
    p = out / "concepts" / s.image.relative_to(out.resolve() / "images")
    p.write_bytes(p.read_bytes()[:30])
    with pytest.raises(UserError, match=str(p.name)):
        concept_map_for(out, s, read_legend(out))
    p.unlink()
    with pytest.raises(UserError, match="concept map missing"):
        concept_map_for(out, s, read_legend(out))


def test_label_map_of_a_hand_made_rectangle():
    rw = lard.Runway("09", np.array([[30.0, 10], [20, 10], [20, 40], [30, 40]]), "x:2", {})
    s = lard.Sample("x:2", lard.Path("i.png"), "xplane", "test", "A", "A_1", 50, 60, (rw,), "x.csv")
    b = label_concept_map(s)
    want = np.zeros((60, 50), bool)
    want[10:40, 20:30] = True
    assert np.array_equal(_bit(b, "runway_surface"), want)
    assert not _bit(b, "sky").any()  # no pose columns: no horizon concepts
    assert concept_names_for(None, with_horizon=False) == ("runway_surface", "edge_lines", "corner_tr",
                                                           "corner_tl", "corner_bl", "corner_br", "other_runways")


def test_label_map_of_a_synthetic_image_agrees_with_its_map(tmp_path):
    out = tmp_path / "ds"
    generate_dataset(out, 3, seed=4, size=(96, 80))
    legend = read_legend(out)
    for s in load_lard(out).samples:
        lab, real = label_concept_map(s), concept_map_for(out, s, legend)
        for name in ("sky", "corner_tl", "corner_br"):
            assert (_bit(lab, name) != _bit(real, name)).mean() < 0.01, name  # CSV rounding at the edges
        diff = _bit(lab, "runway_surface") != _bit(real, "runway_surface")
        assert diff.sum() <= max(3, 0.2 * _bit(real, "runway_surface").sum())


# ---------------------------------------------------------------- the data stage

PROV = {"seed": 0, "config_sha256": "0" * 64, "code_version": "test", "software": {"python": "3"},
        "started": "2026-01-01T00:00:00+00:00", "finished": "2026-01-01T00:00:01+00:00"}


def _run(tmp_path, data_section):
    cfg = config_from_dict({"run": {"stages": ["data"]}, "data": data_section})
    runner = DataRunner()
    out = tmp_path / ".data.tmp"
    out.mkdir(parents=True)
    ctx = StageContext(runner="data", config=cfg, seed=0, out_dir=out, work_dir=tmp_path / "work",
                       upstream_dirs={}, input_hashes={k: "sha256:x" for k in runner.input_files(cfg)},
                       provenance_base=dict(PROV), quiet=True)
    runner.run(ctx)
    return {it["id"]: it for it in ctx.items}, out


def test_data_stage_records_the_concepts(tmp_path):
    from evidence.artifacts.dataset_info import dataset_concepts, read_dataset_info

    items, stage = _run(tmp_path / "s", {"source": "synth", "images_per_domain": 3, "synth_size": [64, 48],
                                         "crop_size": 42, "patch": 14, "margin": 4, "samples_per_domain": 1,
                                         "synth_artifact": "hud_symbol"})
    c = dataset_concepts(read_dataset_info(stage))
    assert c == {"source": "maps", "names": list(CONCEPTS), "pixel_coverage": PIXEL_COVERAGE}
    lab = items["data.labels"]
    assert lab["metrics"]["n_concepts"]["value"] == len(CONCEPTS)
    t = next(t for t in lab["tables"] if t["title"].startswith("Per-pixel concepts"))
    shares = {r[0]: float(r[2]) for r in t["rows"]}
    assert shares["shared_artifact"] > 0 and shares["sky"] > 10 and shares["runway_surface"] > 0
    # a real LARD dataset: concepts from its labels
    root = tmp_path / "lard"
    (root / "images").mkdir(parents=True)
    cv2.imwrite(str(root / "images/0.png"), np.full((150, 200, 3), 120, np.uint8))
    row = dict(uuid="u", image="images/0.png", height=150, width=200, type="xplane", airport="LFPO",
               scenario="LFPO_07_1", runway="07", yaw="10.0", pitch="87.0", roll="0.0")
    for nm, (x, y) in zip(lard.CORNER_NAMES, [[110.0, 60], [95, 60], [80, 110], [125, 110]]):
        row[f"x_{nm}"], row[f"y_{nm}"] = x, y
    (root / "metadata_x_test.csv").write_text(format_lard_csv([row]))
    items, stage = _run(tmp_path / "l", {"source": "lard", "path": str(root), "crop_size": 70, "patch": 14,
                                         "margin": 4})
    c = dataset_concepts(read_dataset_info(stage))
    assert c["source"] == "labels" and "sky" in c["names"] and "threshold_bars" not in c["names"]
    assert items["data.labels"]["metrics"]["n_concepts"]["value"] == len(c["names"])
    assert os.path.isfile(stage / "dataset.json")


def test_a_datasets_legend_and_maps_enter_the_data_stage_key(tmp_path):
    """Adding or changing a LARD dataset's concept maps re-runs the data stage (and so the concepts stage)."""
    out = tmp_path / "ds"
    generate_dataset(out, 3, seed=2, size=(64, 48))
    section = {"source": "lard", "path": str(out), "crop_size": 42, "patch": 14, "margin": 4}
    keys = DataRunner().input_files(config_from_dict({"run": {"stages": ["data"]}, "data": section}))
    assert keys["legend:concept_maps.json"] == out / "concept_maps.json"
    assert not [k for k in keys if k.startswith("concepts:")]  # the maps themselves only with hash_images
    keys = DataRunner().input_files(config_from_dict({"run": {"stages": ["data"]},
                                                      "data": {**section, "hash_images": True}}))
    maps = sorted(k for k in keys if k.startswith("concepts:"))
    assert len(maps) == len([k for k in keys if k.startswith("image:")]) > 0
    assert all((out / k.split(":", 1)[1]).is_file() for k in maps)
    (out / "concept_maps.json").unlink()
    keys = DataRunner().input_files(config_from_dict({"run": {"stages": ["data"]}, "data": section}))
    assert "legend:concept_maps.json" not in keys
