"""The dataset writer of the procedural generator: layout, CSV, splits, determinism."""

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from evidence.data.runways import load_airports
from evidence.data.synth import (
    CSV_COLUMNS,
    DOMAINS,
    LARD_TYPE,
    SPLITS,
    assign_airports,
    generate_dataset,
    item_uuid,
    parse_size,
    plan_dataset,
    render_item,
)
from evidence.errors import UserError

N, SEED, SIZE = 4, 3, (96, 80)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    messages = []
    summary = generate_dataset(out, N, SEED, SIZE, progress=messages.append)
    return out, summary, messages


def _read(path):
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.reader(f, delimiter=";")
        header = next(r)
        return header, [dict(zip(header, row)) for row in r]


def test_layout_counts_and_summary(dataset):
    out, summary, messages = dataset
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["images", "concepts", "concept_maps.json", "synth_summary.json"]
        + [f"metadata_synth_{s}.csv" for s in SPLITS])
    total = 0
    for s in SPLITS:
        assert Path(summary["csv"][s]) == out / f"metadata_synth_{s}.csv"
        for d in DOMAINS:
            n = summary["counts"][s][d]
            assert n >= 1
            assert len(list((out / "images" / s / d).glob("*.png"))) == n
            assert len(list((out / "concepts" / s / d).glob("*.png"))) == n  # a concept map per image
            total += n
    assert all(sum(summary["counts"][s][d] for s in SPLITS) == N for d in DOMAINS)
    assert total == N * len(DOMAINS)
    assert messages and messages[-1].startswith("done") and f"{total}/{total}" in messages[-2]


def test_csv_parses_and_matches_in_memory_labels(dataset):
    out, summary, _ = dataset
    specs, _ = plan_dataset(N, SEED, SIZE)
    by_uuid = {item_uuid(s): s for s in specs}
    seen = set()
    for split in SPLITS:
        header, rows = _read(out / f"metadata_synth_{split}.csv")
        assert tuple(header) == CSV_COLUMNS
        assert len(rows) == summary["rows"][split]
        images = {}
        for r in rows:
            images.setdefault(r["uuid"], []).append(r)
        for uid, group in images.items():
            spec = by_uuid[uid]
            seen.add(uid)
            assert spec.split == split
            scene = render_item(spec)
            assert [g["runway"] for g in group] == [row["runway"] for row in scene.rows]
            assert group[0]["runway"] == spec.runway  # target first
            for g, lab in zip(group, scene.rows):
                got = np.array([[float(g[f"x_{c}"]), float(g[f"y_{c}"])] for c in ("TR", "TL", "BL", "BR")])
                np.testing.assert_allclose(got, lab["corners"], atol=5e-4)
                assert g["runway_in_cone"] == lab["runway_in_cone"]
                assert float(g["along_track_distance"]) * 1852 == pytest.approx(
                    abs(lab["geometry"]["along_track_m"]), abs=0.01)
                assert g["type"] == LARD_TYPE[spec.domain]
                assert g["original_dataset"] == "evidence-synth"
                assert g["watermark_height"] == "0"
                assert (g["width"], g["height"]) == (str(SIZE[0]), str(SIZE[1]))
                assert g["airport"] == spec.airport and g["scenario"] == spec.scenario
                assert g["scenario"].startswith(f"{spec.airport}_{spec.runway}_")
                assert g["image"] == f"images/{split}/{spec.domain}/{uid}.png"
            # the image on disk is the rendered one, losslessly
            disk = cv2.imread(str(out / group[0]["image"]), cv2.IMREAD_COLOR)[..., ::-1]
            np.testing.assert_array_equal(disk, scene.image)
    assert seen == set(by_uuid)
    assert {LARD_TYPE[d] for d in DOMAINS} == {"xplane", "earth_studio", "arcgis", "bingmaps"}


def test_splits_are_separated_by_airport(dataset):
    out, summary, _ = dataset
    airports = {}
    for split in SPLITS:
        _, rows = _read(out / f"metadata_synth_{split}.csv")
        airports[split] = {r["airport"] for r in rows}
        assert airports[split] <= set(summary["airports"][split])
    assert not airports["train"] & airports["val"]
    assert not airports["train"] & airports["test"]
    assert not airports["val"] & airports["test"]
    a = summary["airports"]
    assert sorted(a["train"] + a["val"] + a["test"]) == sorted(load_airports())
    assert all(len(a[s]) >= 1 for s in SPLITS)


def test_refuses_non_empty_dir_and_force_regenerates_identically(dataset, tmp_path):
    out, _, _ = dataset
    with pytest.raises(UserError, match="not empty"):
        generate_dataset(out, N, SEED, SIZE)
    # a fresh run with force into a copy-free dir: same seed -> byte-identical CSVs
    other = tmp_path / "again"
    other.mkdir()
    (other / "stale.txt").write_text("x")
    (other / "images" / "train" / "xplane").mkdir(parents=True)
    (other / "images" / "train" / "xplane" / "old.png").write_bytes(b"old")
    generate_dataset(other, N, SEED, SIZE, force=True)
    assert (other / "stale.txt").exists()  # force removes only the generator's own outputs
    assert not (other / "images" / "train" / "xplane" / "old.png").exists()
    for name in [f"metadata_synth_{s}.csv" for s in SPLITS] + ["synth_summary.json"]:
        assert (other / name).read_bytes() == (out / name).read_bytes()
    spec = plan_dataset(N, SEED, SIZE)[0][0]
    rel = f"images/{spec.split}/{spec.domain}/{item_uuid(spec)}.png"
    assert (other / rel).read_bytes() == (out / rel).read_bytes()


def test_seed_changes_the_data():
    a, asg_a = plan_dataset(6, 1)
    b, asg_b = plan_dataset(6, 2)
    assert asg_a != asg_b
    assert [s.pose_entropy for s in a] != [s.pose_entropy for s in b]


def test_assign_airports_partition_and_fractions():
    icaos = sorted(load_airports())
    for seed in range(5):
        a = assign_airports(icaos, seed)
        assert sorted(sum(a.values(), [])) == icaos
        assert [len(a[s]) for s in SPLITS] == [41, 9, 9]
    few = assign_airports(["A", "B", "C"], 0, (0.98, 0.01, 0.01))
    assert [len(few[s]) for s in SPLITS] == [1, 1, 1]
    with pytest.raises(UserError):
        assign_airports(["A", "B"], 0)


def test_plan_covers_many_runways_and_shares_poses_across_domains():
    specs, assign = plan_dataset(40, 0)
    train = [s for s in specs if s.split == "train"]
    for d in DOMAINS[1:]:
        ref = [(s.airport, s.runway, s.pose_entropy) for s in train if s.domain == "xplane"]
        assert [(s.airport, s.runway, s.pose_entropy) for s in train if s.domain == d] == ref
    ends = {(s.airport, s.runway) for s in train if s.domain == "xplane"}
    assert len(ends) >= 25  # round robin over airports: 28 images -> 28 distinct airports
    uuids = [item_uuid(s) for s in specs]
    assert len(set(uuids)) == len(uuids)


@pytest.mark.parametrize("bad", [dict(images_per_domain=2), dict(size=(8, 8)), dict(size="512"),
                                 dict(split_fractions=(1, 0, 0)), dict(split_fractions=(1, 2))])
def test_bad_arguments_raise_user_error(bad):
    kw = dict(images_per_domain=6, seed=0, size=(64, 64))
    kw.update(bad)
    with pytest.raises(UserError):
        plan_dataset(**kw)


def test_parse_size():
    assert parse_size("512x384") == (512, 384)
    assert parse_size("64X64") == (64, 64)
    for bad in ("512", "ax3", "0x10", "10x99999"):
        with pytest.raises(UserError, match="--size"):
            parse_size(bad)
