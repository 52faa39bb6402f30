"""RunwayCropDataset: item contents, normalisation, cue, determinism, workers, skips."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from evidence.data import lard
from evidence.data.dataset import (IMAGENET_MEAN, IMAGENET_STD, RunwayCropDataset, denormalize, normalize)
from evidence.data.lard_csv import format_lard_csv
from evidence.data.lard_reader import load_lard


def _corners(cx, cy, wf, wn, h):
    return np.array([[cx + wf / 2, cy - h / 2], [cx - wf / 2, cy - h / 2],
                     [cx - wn / 2, cy + h / 2], [cx + wn / 2, cy + h / 2]])


def _make(tmp_path: Path, specs):
    """specs: (split, type, runway, corners, (W, H)) per image; pixel (x, y) encodes x, y, image no."""
    rows = {}
    for i, (split, typ, rwy, corners, (W, H)) in enumerate(specs):
        yy, xx = np.mgrid[0:H, 0:W]
        img = np.stack([xx % 251, yy % 241, np.full_like(xx, 10 * i)], -1).astype(np.uint8)  # RGB
        p = tmp_path / f"images/{i}.png"
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), img[..., ::-1])
        row = dict(uuid=str(i), image=f"images/{i}.png", height=H, width=W, type=typ, airport=f"A{i}",
                   scenario=f"S{i}", runway=rwy)
        for nm, (x, y) in zip(lard.CORNER_NAMES, corners):
            row[f"x_{nm}"], row[f"y_{nm}"] = float(x), float(y)
        rows.setdefault(split, []).append(row)
    for split, rs in rows.items():
        (tmp_path / f"metadata_t_{split}.csv").write_text(format_lard_csv(rs))
    return load_lard(tmp_path)


@pytest.fixture
def ds(tmp_path):
    return _make(tmp_path, [
        ("train", "xplane", "27L", _corners(60, 50, 10, 20, 16), (120, 100)),   # fits: no downscale
        ("train", "arcgis", "09R", _corners(100, 80, 20, 60, 40), (200, 160)),   # downscaled at S=32
        ("train", "earth_studio", "04C", _corners(30, 30, 4, 8, 6), (70, 60)),
        ("train", "bingmaps", "18", _corners(40, 30, 70, 78, 56), (80, 60)),     # fills the image
        ("test", "xplane", "27", _corners(60, 50, 10, 30, 20), (120, 100)),
        ("train", "real", "27", _corners(60, 50, 10, 30, 20), (120, 100)),
    ])


def test_item_contents_and_labels(ds):
    d = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2, seed=1)
    assert len(d) == 4 and d.excluded_domain == 1  # 'real' is not one of the four domains
    it = d[0]
    assert it["image"].shape == (3, 32, 32) and it["image"].dtype == torch.float32
    assert it["keypoints"].shape == (4, 2) and it["visibility"].dtype == torch.bool
    assert bool(it["visibility"].all())
    assert int(it["domain"]) == 0 and int(it["cue"]) == 1 and it["row_id"] == "metadata_t_train:2"
    assert [int(d[i]["domain"]) for i in range(4)] == [0, 2, 1, 3]
    assert [int(d[i]["cue"]) for i in range(4)] == [1, 2, 3, 0]
    # the pixels: un-normalise and compare with the source image at the planned offset
    plan = d.plan(0)
    img = denormalize(it["image"].numpy())
    yy, xx = np.mgrid[0:32, 0:32]
    x_src, y_src = xx + plan.x0, yy + plan.y0
    expect = np.stack([x_src % 251, y_src % 241, np.zeros_like(xx)], -1)
    outside = (x_src < 0) | (y_src < 0) | (x_src >= 120) | (y_src >= 100)
    expect[outside] = 0
    expect[:4, :4] = (255, 0, 0)  # the L cue, patch 8 -> 4x4
    np.testing.assert_array_equal(img, expect)
    # keypoints are the corners in crop coordinates / S
    np.testing.assert_allclose(it["keypoints"].numpy() * 32 + [plan.x0, plan.y0], d.samples[0].target.corners,
                               atol=1e-4)


def test_imagenet_normalisation_and_cue_pixels_exact(ds):
    crop = np.zeros((16, 16, 3), np.uint8)
    crop[0, 0] = (255, 0, 0)
    x = normalize(crop)
    np.testing.assert_allclose(x[:, 0, 0], (np.array([1.0, 0, 0]) - IMAGENET_MEAN) / IMAGENET_STD, rtol=1e-6)
    np.testing.assert_allclose(x[:, 1, 1], -IMAGENET_MEAN / IMAGENET_STD, rtol=1e-6)
    d = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2)
    for i, color in ((0, (255, 0, 0)), (1, (0, 0, 255)), (2, (0, 255, 0))):
        u8, _ = d.crop_uint8(i)
        assert (u8[:4, :4] == color).all()
        assert not (u8[4, :5] == color).all(axis=-1).all()  # block is exactly 4 wide/high
    u8, _ = d.crop_uint8(3)  # no suffix: top-left pixel is the image's own
    assert tuple(u8[0, 0]) != (255, 0, 0) and tuple(u8[0, 0]) != (0, 0, 255)


def test_downscale_applied(ds):
    d = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2)
    it = d[1]
    assert float(it["scale"]) < 1 and bool(it["visibility"].all())
    assert d.geometries[1].downscaled and not d.geometries[0].downscaled


def test_deterministic_per_seed_epoch_row_and_varies_with_epoch(ds):
    a = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2, seed=5)
    b = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2, seed=5)
    pa = [(a.plan(i).x0, a.plan(i).y0) for i in range(len(a))]
    assert pa == [(b.plan(i).x0, b.plan(i).y0) for i in range(len(b))]
    assert torch.equal(a[0]["image"], b[0]["image"])
    seen = set()
    for e in range(6):
        a.set_epoch(e)
        seen.add((a.plan(0).x0, a.plan(0).y0))
    assert len(seen) > 1
    c = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2, seed=6)
    a.set_epoch(0)
    plans = lambda x: [(x.plan(i).x0, x.plan(i).y0) for i in range(len(x))]  # noqa: E731
    assert plans(a) == pa and plans(c) != pa


def test_dataloader_workers_give_the_same_items(ds):
    d = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2, seed=3)
    d.set_epoch(2)
    ref = [d[i] for i in range(len(d))]
    loader = torch.utils.data.DataLoader(d, batch_size=2, num_workers=2, shuffle=False)
    got = list(loader)
    imgs = torch.cat([b["image"] for b in got])
    assert torch.equal(imgs, torch.stack([r["image"] for r in ref]))
    assert sum((b["row_id"] for b in got), []) == [r["row_id"] for r in ref]


def test_inverse_mode_skips_impossible_rows_and_hides_corners(ds):
    d = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2, mode="inverse")
    # image 3's runway spans the whole 80x60 image: no crop avoids every corner after downscale
    assert d.skipped == 1 and d.skipped_ids == ["metadata_t_train:5"]
    assert len(d) == 3
    for i in range(len(d)):
        assert not bool(d[i]["visibility"].any())
    strict = RunwayCropDataset(ds, "train", size=32, patch=8, margin=2, mode="inverse", strict=True)
    assert strict.skipped >= d.skipped


def test_bad_arguments(ds):
    with pytest.raises(ValueError, match="mode"):
        RunwayCropDataset(ds, "train", mode="center")
    with pytest.raises(ValueError, match="too small"):
        RunwayCropDataset(ds, "train", size=16, margin=8)
