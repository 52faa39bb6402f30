"""The ablation runner on a tiny pipeline: the original variant is the model's own accuracy, and a head
blind to the non-content atoms gives content-only = all-atoms."""

import numpy as np
import pytest
import torch

from evidence.bundle.items import validate_item
from evidence.data.dataset import stage_crop_dataset
from evidence.model import load_trained
from evidence.runners.ablation import AblationRunner
from evidence.trace import load_trace
from evidence.training.loop import predict
from evidence.training.metrics import keypoint_errors_px, mae_px, median_px

import _tiny_pipeline as tp
from conftest import stage_context


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    return tp.build(tmp_path_factory.mktemp("tiny"))


def _run(tmp_path, dirs, extra=None):
    ctx = stage_context(tmp_path, "ablation", tp.config(extra), upstream=dirs)
    ctx.out_dir.mkdir(parents=True)
    AblationRunner().run(ctx)
    (item,) = ctx.items
    return ctx, item


def test_original_variant_is_the_models_own_accuracy(tmp_path, pipeline, one_thread):
    dirs = pipeline["dirs"]
    ctx, item = _run(tmp_path, dirs, {"ablation": {"batch_size": 2}})
    trace = load_trace()
    validate_item(item, objectives=trace.objectives, claims=trace.claims)
    m = {k: v["value"] for k, v in item["metrics"].items()}
    # oracle: the training stage's own evaluation path over the same crops
    ds = stage_crop_dataset(dirs["data"], "test")
    model, _ = load_trained(dirs["training"] / "model.pt")
    out = predict(model, ds, batch_size=8, amp=False)
    err = keypoint_errors_px(out["pred"], out["target"], out["visible"], ds.size)
    assert m["n_images"] == len(ds) and m["n_tokens"] == len(ds) * 8
    assert m["mae_px_original"] == pytest.approx(mae_px(err), rel=1e-5)
    assert m["median_px_original"] == pytest.approx(median_px(err), rel=1e-5)
    cls = pipeline["classes"]
    assert m["n_atoms_content"] == cls.contentful.sum() and m["n_atoms_style"] == cls.stylistic.sum()
    assert 0 <= m["coef_share_content"] <= 1 and m["coef_share_content"] + m["coef_share_style"] <= 1 + 1e-9
    assert f"{len(ds)} images" in item["summary"]
    for phrase in ("supports", "claim", "tolerance", "at most"):  # the verdict is the claims file's
        assert phrase not in item["summary"], phrase
    saved = np.load(ctx.out_dir / "ablation.npz")
    assert list(saved["variants"]) == ["original", "all", "content", "style"]
    assert saved["keypoints_style"].shape == (len(ds), 4, 2)
    assert (ctx.out_dir / "figures" / "ablation_mae.svg").is_file()


def test_head_blind_to_non_content_atoms(tmp_path, pipeline, one_thread):
    """W orthogonal to every stylistic (and inactive) atom: (b) equals (a) and (c) loses."""
    dirs = dict(pipeline["dirs"])
    D, cls = pipeline["D"].astype(np.float64), pipeline["classes"]
    other = D[:, ~cls.contentful]
    P = np.eye(D.shape[0]) - other @ np.linalg.pinv(other)  # projector onto the complement of their span
    model, _ = load_trained(dirs["training"] / "model.pt")
    W = np.random.default_rng(7).normal(size=(4, D.shape[0])) @ P * 20
    assert np.abs(W @ other).max() < 1e-9
    with torch.no_grad():
        model.head.W.copy_(torch.from_numpy(W))
    dirs["training"] = tmp_path / "constructed"
    dirs["training"].mkdir()
    tp.save_model(dirs["training"], model)
    ctx, item = _run(tmp_path, dirs)
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert m["mae_px_content"] == pytest.approx(m["mae_px_all"], rel=1e-4)
    assert m["median_px_content"] == pytest.approx(m["median_px_all"], rel=1e-4)
    assert abs(m["rel_mae_content"]) < 1e-4
    kp = np.load(ctx.out_dir / "ablation.npz")
    np.testing.assert_allclose(kp["keypoints_content"], kp["keypoints_all"], atol=1e-5)
    # style-only tokens move the keypoints (whether that costs accuracy against these random targets is
    # tested with known targets in test_analysis_ablation.py)
    assert np.abs(kp["keypoints_style"] - kp["keypoints_all"]).max() * 42 > 1.0  # px


def test_mismatched_classes_are_an_error(tmp_path, pipeline):
    from evidence.artifacts.dictionary import write_dictionary
    from evidence.errors import UserError

    dirs = dict(pipeline["dirs"])
    dirs["ksvd"] = tmp_path / "ksvd_other"
    dirs["ksvd"].mkdir()
    D = np.eye(tp.D_MODEL, tp.K + 2, dtype=np.float32)
    write_dictionary(dirs["ksvd"], D, np.array([0]))
    with pytest.raises(UserError, match="classifies 12 atoms but the 'ksvd' dictionary has 14"):
        _run(tmp_path, dirs)


def test_the_tolerance_key_is_gone_and_says_where_thresholds_live():
    from evidence.config import config_from_dict
    from evidence.errors import ConfigError

    with pytest.raises(ConfigError, match=r"ablation\.tolerance: no longer a setting; thresholds live in claims\.yaml"):
        config_from_dict({"run": {"stages": ["ablation"]}, "ablation": {"tolerance": 0.1}})
