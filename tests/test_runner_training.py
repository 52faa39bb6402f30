"""The ``training`` runner end to end on a tiny planted-truth dataset (no data stage needed)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from evidence.config import config_from_dict
from evidence.errors import ConfigError, UserError
from evidence.model import load_trained
from evidence.runners.training import TrainingRunner
from evidence.runners.training_config import effective_backbone_lr_mult
from evidence.training.synthetic import QuadDataset

from conftest import stage_context

S = 32
PROV = {"seed": 0, "config_sha256": "0" * 64, "code_version": "test", "software": {"python": "3"},
        "started": "2026-01-01T00:00:00+00:00", "finished": "2026-01-01T00:00:01+00:00"}
NAMES = ["xplane", "ges"]

pytestmark = pytest.mark.usefixtures("one_thread")



class _QuadRunner(TrainingRunner):
    """The real runner with the data stage replaced by planted quadrilaterals."""

    def datasets(self, ctx):
        return QuadDataset(24, S, seed=10), QuadDataset(12, S, seed=11), NAMES


def _config(**training):
    t = {"epochs": 2, "warmup_epochs": 0.5, "batch_size": 8, "curve_eval_samples": 6}
    t.update(training)
    return config_from_dict({
        "run": {"stages": ["training"], "seed": 0, "device": "cpu"},
        "model": {"img_size": S, "patch_size": 8, "embed_dim": 16, "depth": 1, "num_heads": 2},
        "training": t})


def _ctx(tmp_path, cfg, name="a"):
    return stage_context(tmp_path, "training", cfg, name=name)


def _hand_metrics(model, ds, mean_kp):
    """Independent recomputation: plain loops over samples and keypoints."""
    kp_err, sample_means, base_means = [], [], []
    with torch.no_grad():
        for i in range(len(ds)):
            it = ds[i]
            pred = model(it["image"][None]).keypoints[0].numpy()
            errs, berrs = [], []
            for k in range(4):
                if it["visibility"][k]:
                    t = it["keypoints"][k].numpy()
                    errs.append(float(np.hypot(*(pred[k] - t))) * S)
                    berrs.append(float(np.hypot(*(mean_kp[k] - t))) * S)
            kp_err += errs
            if errs:
                sample_means.append(sum(errs) / len(errs))
                base_means.append(sum(berrs) / len(berrs))
    return np.mean(kp_err), np.median(sample_means), np.median(base_means)


def test_runner_trains_evaluates_and_emits_items(tmp_path):
    ctx = _ctx(tmp_path, _config())
    _QuadRunner().run(ctx)
    ids = [it["id"] for it in ctx.items]
    assert ids == ["training.accuracy", "training.curve", "training.per_domain", "training.model",
                   "training.config"]
    acc = ctx.items[0]
    assert acc["claims"] == [] and set(acc["objectives"]) == {"LM-05", "LM-09"}
    m = {k: v["value"] for k, v in acc["metrics"].items()}

    out = ctx.out_dir
    model, mc = load_trained(out / "model.pt")
    assert mc["backbone"]["embed_dim"] == 16
    ck = torch.load(out / "model.pt", weights_only=True)
    assert ck["epoch"] == 2 and ck["metrics"]["test_mae_px"] == pytest.approx(m["test_mae_px"])

    train = QuadDataset(24, S, seed=10)
    kps = np.stack([train[i]["keypoints"].numpy() for i in range(len(train))])
    mean_kp = kps.mean(axis=0)  # every corner is visible in these quads
    mae, med, base_med = _hand_metrics(model, QuadDataset(12, S, seed=11), mean_kp)
    assert m["test_mae_px"] == pytest.approx(mae, rel=1e-5)
    assert m["test_median_px"] == pytest.approx(med, rel=1e-5)
    assert m["baseline_test_median_px"] == pytest.approx(base_med, rel=1e-5)
    assert m["median_ratio_to_baseline"] == pytest.approx(med / base_med, rel=1e-5)
    # the summary states both sample sizes (12 test and 24 train quads)
    assert "over 12 test crops" in acc["summary"] and "24 crops" in acc["summary"]

    table_i = acc["tables"][0]
    assert table_i["columns"] == ["Model", "Train MAE", "Train median", "Test MAE", "Test median"]
    assert table_i["rows"][0][3] == pytest.approx(mae, rel=1e-5)

    hist = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in hist] == [1, 2] and "curve_mae_px" in hist[0]
    metrics = json.loads((out / "metrics.json").read_text())
    assert [r["domain"] for r in metrics["per_domain"]] == NAMES
    for it in ctx.items:
        for f in it["figures"]:
            assert (out / f["path"]).is_file()
    model_item = next(it for it in ctx.items if it["id"] == "training.model")
    assert model_item["metrics"]["params_head"]["value"] == 4 * 16
    assert (ctx.work_dir / "last.pt").is_file()


def test_same_config_and_seed_give_the_same_checkpoint_bytes(tmp_path):
    a, b = _ctx(tmp_path, _config(), "a"), _ctx(tmp_path, _config(), "b")
    _QuadRunner().run(a)
    _QuadRunner().run(b)
    assert (a.out_dir / "model.pt").read_bytes() == (b.out_dir / "model.pt").read_bytes()


def test_bring_your_own_checkpoint_skips_training(tmp_path):
    first = _ctx(tmp_path, _config(), "first")
    _QuadRunner().run(first)
    ck_path = first.out_dir / "model.pt"
    ctx = _ctx(tmp_path, _config(checkpoint=str(ck_path)), "byo")
    assert TrainingRunner().input_files(ctx.config) == {"trained_checkpoint": ck_path}
    _QuadRunner().run(ctx)
    a = {k: v["value"] for k, v in first.items[0]["metrics"].items()}
    b = {k: v["value"] for k, v in ctx.items[0]["metrics"].items()}
    assert b["test_mae_px"] == pytest.approx(a["test_mae_px"], rel=1e-6)
    assert json.loads((ctx.out_dir / "history.json").read_text()) == []
    assert not (ctx.work_dir / "last.pt").exists()
    assert "training skipped" in ctx.items[0]["summary"]

    # the checkpoint takes 32 px crops with patch 8; crops with patch 4 do not fit it
    bad = config_from_dict({"run": {"stages": ["training"]}, "model": {"img_size": 32, "patch_size": 4},
                            "training": {"checkpoint": str(ck_path)}})
    with pytest.raises(UserError, match="patch 8"):
        _QuadRunner().run(_ctx(tmp_path, bad, "bad"))


def test_model_input_must_match_the_data_crops(tmp_path):
    cfg = config_from_dict({"run": {"stages": ["training"]}, "model": {"img_size": 64, "patch_size": 8}})
    with pytest.raises(UserError, match=r"model\.img_size: 64 differs.*crop size 32"):
        _QuadRunner().run(_ctx(tmp_path, cfg))


def test_config_sections_validate():
    with pytest.raises(ConfigError, match=r"training\.epoch: unknown key.*epochs"):
        config_from_dict({"run": {"stages": ["training"]}, "training": {"epoch": 3}})
    with pytest.raises(ConfigError, match=r"model\.img_size"):
        config_from_dict({"run": {"stages": ["training"]}, "model": {"img_size": 100, "patch_size": 14}})
    cfg = config_from_dict({"model": {"pretrained": "x.pth"}})
    assert effective_backbone_lr_mult(cfg.model, cfg.training) == 0.1
    cfg = config_from_dict({"training": {"backbone_lr_mult": 0.5}})
    assert effective_backbone_lr_mult(cfg.model, cfg.training) == 0.5
    assert effective_backbone_lr_mult(cfg.model, config_from_dict({}).training) == 1.0


class _Quad28Runner(TrainingRunner):
    def datasets(self, ctx):
        return QuadDataset(8, 28, seed=12), QuadDataset(4, 28, seed=13), NAMES


def test_pretrained_backbone_from_local_file(tmp_path):
    from evidence.model import ViTConfig, VisionTransformer

    # DINOv2 layout stored at a 4x4 grid; the crops are 28 px / patch 14 -> interpolated to 2x2
    bb = VisionTransformer(ViTConfig(img_size=56, patch_size=14, embed_dim=64, depth=1, num_heads=1),
                           torch.Generator().manual_seed(4))
    path = tmp_path / "dinov2_tiny.pth"
    torch.save(bb.state_dict(), path)
    cfg = config_from_dict({"run": {"stages": ["training"]},
                            "model": {"img_size": 28, "patch_size": 14, "pretrained": str(path), "num_heads": 1},
                            "training": {"epochs": 1, "warmup_epochs": 0, "batch_size": 4, "curve_eval_samples": 0}})
    assert TrainingRunner().input_files(cfg) == {"pretrained_backbone": path}
    ctx = _ctx(tmp_path, cfg)
    _Quad28Runner().run(ctx)
    _, mc = load_trained(ctx.out_dir / "model.pt")
    assert mc["pretrained"] == str(path) and mc["backbone"]["pos_grid"] == 4
    conf = next(it for it in ctx.items if it["id"] == "training.config")
    assert "backbone x0.1" in conf["summary"]
    model_item = next(it for it in ctx.items if it["id"] == "training.model")
    assert "DINOv2 weights from" in model_item["summary"]
