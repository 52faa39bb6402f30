"""The ``data`` runner on the generator (synth) and on a hand-made LARD dataset with planted defects."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from evidence.bundle.items import validate_item
from evidence.config import config_from_dict
from evidence.data import lard
from evidence.data.dataset import load_stage_dataset, stage_crop_dataset, stage_crop_params
from evidence.data.lard_csv import format_lard_csv
from evidence.errors import ConfigError, UserError
from evidence.fsutil import load_json
from evidence.runners.base import StageContext
from evidence.runners.data import DataRunner
from evidence.assurance.trace import load_trace

PROV = {"seed": 0, "config_sha256": "0" * 64, "code_version": "test", "software": {"python": "3"},
        "started": "2026-01-01T00:00:00+00:00", "finished": "2026-01-01T00:00:01+00:00"}
IDS = {"data.composition", "data.split_independence", "data.labels", "data.crops", "data.samples"}


def _run(tmp_path, data_section, config_source=None):
    cfg = config_from_dict({"run": {"stages": ["data"]}, "data": data_section}, source=config_source)
    runner = DataRunner()
    inputs = {k: "sha256:x" for k in runner.input_files(cfg)}
    out = tmp_path / ".data.tmp"
    out.mkdir()
    ctx = StageContext(runner="data", config=cfg, seed=0, out_dir=out, work_dir=tmp_path / "work",
                       upstream_dirs={}, input_hashes=inputs, provenance_base=dict(PROV), quiet=True)
    runner.run(ctx)
    trace = load_trace()
    for it in ctx.items:
        validate_item(it, objectives=trace.objectives, claims=trace.claims)
    # the pipeline commits the stage by renaming its directory: everything must survive that
    final = tmp_path / "data"
    os.replace(out, final)
    return {it["id"]: it for it in ctx.items}, final, runner, cfg


def _m(item, name):
    return item["metrics"][name]["value"]


def test_synth_source(tmp_path):
    items, stage, _, _ = _run(tmp_path, {"source": "synth", "images_per_domain": 3, "synth_size": [96, 64],
                                         "crop_size": 42, "patch": 14, "margin": 4, "samples_per_domain": 2})
    assert set(items) == IDS
    ds = load_stage_dataset(stage)
    assert len(ds.samples) == 12
    comp = items["data.composition"]
    assert _m(comp, "n_images") == 12 and _m(comp, "n_domains") == 4
    assert _m(comp, "n_runways") == sum(len(s.runways) for s in ds.samples)
    rows = comp["tables"][0]["rows"]
    assert sum(r[2] for r in rows) == 12 and len(rows) == 12  # 4 domains x 3 splits
    ind = items["data.split_independence"]
    assert _m(ind, "airports_shared_train_test") == 0 and _m(ind, "scenarios_shared_train_test") == 0
    # the counts, never a verdict: the independence claim's checks judge them (claims.yaml)
    assert ind["summary"].startswith("No airport, scenario or image is shared between train and test.")
    assert not any(w in ind["summary"] for w in ("PASS", "FAIL"))
    assert _m(items["data.labels"], "n_runways") == _m(comp, "n_runways")
    assert _m(items["data.crops"], "bogo_skipped") == 0
    figs = items["data.samples"]["figures"]
    assert [f["path"] for f in figs] == [f"figures/data_samples_{d}.png" for d in lard.DOMAINS]
    assert all((stage / f["path"]).is_file() for f in figs)
    assert _m(items["data.samples"], "n_crops_shown") >= 8
    p = stage_crop_params(stage)
    assert (p["size"], p["patch"], p["margin"]) == (42, 14, 4.0) and p["domains"] == list(lard.DOMAINS)
    crops = stage_crop_dataset(stage, "test", dataset=ds)
    it = crops[0]
    assert it["image"].shape == (3, 42, 42) and bool(it["visibility"].all())


def _img(path, w=200, h=150):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((h, w, 3), 120, np.uint8))


def _row(image, corners, **kw):
    row = dict(uuid="u", image=image, height=150, width=200, type="xplane", airport="LFPO",
               scenario="LFPO_07_1", runway="07")
    for nm, (x, y) in zip(lard.CORNER_NAMES, corners):
        row[f"x_{nm}"], row[f"y_{nm}"] = float(x), float(y)
    row.update(kw)
    return row


GOOD = np.array([[110.0, 60], [95, 60], [80, 110], [125, 110]])


def test_lard_source_with_planted_defects(tmp_path):
    root = tmp_path / "lard"
    for i in range(5):
        _img(root / f"images/{i}.png")
    train = [_row("images/0.png", GOOD, runway="27L"),
             _row("images/1.png", GOOD + [80, 0], type="arcgis", airport="EDDF", scenario="EDDF_1"),  # BR out
             _row("images/2.png", GOOD[[0, 1, 3, 2]], type="bingmaps", airport="EGLL", scenario="EGLL_1")]
    test = [_row("images/3.png", GOOD, airport="LFPO", scenario="LFPO_25_1"),  # LFPO also in train
            _row("images/4.png", [[199, 1], [1, 1], [1, 149], [199, 149]], type="earth_studio",
                 airport="KJFK", scenario="KJFK_1")]  # fills the image: no inverse crop
    (root / "metadata_x_train.csv").write_text(format_lard_csv(train))
    (root / "metadata_x_test.csv").write_text(format_lard_csv(test))
    cfg_file = tmp_path / "cfg.yaml"
    items, stage, runner, cfg = _run(tmp_path, {"source": "lard", "path": "lard", "crop_size": 70,
                                                "patch": 14, "margin": 4}, config_source=cfg_file)
    assert set(runner.input_files(cfg)) == {"csv:metadata_x_test.csv", "csv:metadata_x_train.csv"}
    ind = items["data.split_independence"]
    assert _m(ind, "airports_shared_train_test") == 1 and _m(ind, "scenarios_shared_train_test") == 0
    assert ind["summary"].startswith("Shared between train and test: airports_shared_train_test = 1")
    assert ["train/test", "airports", 1, "LFPO"] in ind["tables"][0]["rows"]
    assert _m(ind, "airports_shared_train_val") is None  # no val split
    lab = items["data.labels"]
    assert _m(lab, "n_runways") == 5 and _m(lab, "runways_partly_outside") == 1
    assert _m(lab, "invalid_geometry") == 1 and _m(lab, "frac_target_all_corners_inside") == pytest.approx(0.8)
    cr = items["data.crops"]
    assert _m(cr, "inverse_skipped") == 1 and _m(cr, "bogo_skipped") == 0
    assert _m(cr, "frac_downscaled") == pytest.approx(0.2)  # only the image-filling runway
    info = load_json(stage / "dataset.json")
    assert info["root_relative"] is False and info["summary"]["n_images"] == 5
    assert len(load_stage_dataset(stage).samples) == 5
    # a dataset edited after validation is refused downstream
    (root / "metadata_x_test.csv").write_text(format_lard_csv(test[:1]))
    with pytest.raises(UserError, match="changed or missing since the data stage"):
        load_stage_dataset(stage)


def test_lard_source_invalid_dataset_is_rejected(tmp_path):
    _img(tmp_path / "lard/images/0.png")
    (tmp_path / "lard/metadata_x_train.csv").write_text(format_lard_csv([_row("images/0.png", GOOD, type="sim")]))
    with pytest.raises(UserError, match="line 2, column 'type': unknown type 'sim'"):
        _run(tmp_path, {"source": "lard", "path": str(tmp_path / "lard")})


def test_config_validation():
    with pytest.raises(ConfigError, match="data.domains\\[1\\]: unknown domain 'satellite'"):
        config_from_dict({"data": {"domains": ["xplane", "satellite"]}})
    with pytest.raises(ConfigError, match="data.path: required when source is 'lard'"):
        config_from_dict({"data": {"source": "lard"}})
    with pytest.raises(ConfigError, match="margin"):
        config_from_dict({"data": {"crop_size": 28, "patch": 14, "margin": 14}})
    cfg = config_from_dict({"data": {"domains": ["xplane", "msfs"], "type_map": {"flight_simulator2": "msfs"}}})
    assert cfg.data.domains == ["xplane", "msfs"]
