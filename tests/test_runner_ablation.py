"""The ablation runner on a tiny pipeline: the original variant is the model's own accuracy, a head
blind to the non-content atoms gives content-only = all-atoms, and the random-partition control is seeded
from the run seed and agrees with the head's own forward pass on a random part."""

import numpy as np
import pytest
import torch

from evidence.artifacts.causal_effects import read_causal_effects
from evidence.bundle.items import validate_item
from evidence.data.dataset import stage_crop_dataset
from evidence.model import load_trained
from evidence.runners.ablation import AblationRunner
from evidence.assurance.trace import load_trace
from evidence.training.loop import predict
from evidence.training.metrics import keypoint_errors_px, mae_px, median_px

import _tiny_pipeline as tp
from conftest import stage_context


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    return tp.build(tmp_path_factory.mktemp("tiny"))


def _run(tmp_path, dirs, extra=None, name=None):
    ctx = stage_context(tmp_path, "ablation", tp.config(extra), upstream=dirs, name=name)
    ctx.out_dir.mkdir(parents=True)
    AblationRunner().run(ctx)
    (item,) = [i for i in ctx.items if i["id"] == "ablation.reliance"]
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


_RANDOM_METRICS = ("rel_mae_random_q05", "rel_mae_random_q50", "rel_mae_random_q95",
                   "rel_mae_random_style_size_q05", "rel_mae_random_style_size_q50", "rel_mae_random_style_size_q95",
                   "content_only_percentile", "style_only_percentile")


def _random_part_rel_mae(dirs, mask, mae_all):
    """Oracle: one atom mask through the unbatched path (the head's forward pass on rebuilt tokens)."""
    from evidence.analysis.ablation import ablation_keypoints, variant_accuracy
    from evidence.artifacts.dictionary import read_dictionary
    from evidence.sparse import matching_pursuit

    ds = stage_crop_dataset(dirs["data"], "test")
    model, _ = load_trained(dirs["training"] / "model.pt")
    D = read_dictionary(dirs["ksvd"])
    with torch.no_grad():
        patches = model(torch.stack([ds[i]["image"] for i in range(len(ds))])).patches.numpy()
    idx, val = matching_pursuit(patches[:, 1:].reshape(-1, patches.shape[2]), D, tp.NNZ)

    def head(t):
        with torch.no_grad():
            return model.head(torch.from_numpy(t))[0].numpy()

    kp = ablation_keypoints(patches, idx, val, D, {"part": mask}, head)
    target = np.stack([ds[i]["keypoints"].numpy() for i in range(len(ds))])
    vis = np.stack([ds[i]["visibility"].numpy() for i in range(len(ds))]).astype(bool)
    return variant_accuracy(kp, target, vis, ds.size)["part"].mae_px / mae_all - 1


def test_random_split_control(tmp_path, pipeline, one_thread):
    from evidence.analysis.ablation import random_partitions
    from evidence.runners.ablation import random_split_rng

    dirs, cls = pipeline["dirs"], pipeline["classes"]
    n_c, n_s = int(cls.contentful.sum()), int(cls.stylistic.sum())
    assert n_c != n_s  # the tiny split is 5 + 6: the two controls are separate sets
    ctx, item = _run(tmp_path, dirs, {"ablation": {"n_random_splits": 40}}, name="a")
    validate_item(item, objectives=load_trace().objectives, claims=load_trace().claims)
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert m["n_random_splits"] == 40 and m["n_random_subsets_content"] == m["n_random_subsets_style"] == 40
    assert item["metrics"]["content_only_percentile"]["unit"] == "%"
    saved = np.load(ctx.out_dir / "ablation.npz")
    first, rf, rs = saved["random_first"], saved["random_rel_mae_first"], saved["random_rel_mae_second"]
    # the seed rule: [run seed, stream] through random_partitions over the classed atoms
    expect, _ = random_partitions(cls.active, n_c, 40, random_split_rng(ctx.seed))
    np.testing.assert_array_equal(first, expect)
    assert (first.sum(1) == n_c).all() and not (first & ~cls.active).any()
    assert len({r.tobytes() for r in first}) > 30  # 11 choose 5 = 462 partitions
    # brute force of the emitted numbers from the saved per-partition values
    for name, value, ctrl in (("content_only_percentile", m["rel_mae_content"], rf),
                              ("style_only_percentile", m["rel_mae_style"], rs)):
        assert m[name] == pytest.approx(100 * ((ctrl < value).sum() + 0.5 * (ctrl == value).sum()) / ctrl.size)
    for q, level in (("q05", 0.05), ("q50", 0.5), ("q95", 0.95)):
        assert m[f"rel_mae_random_{q}"] == pytest.approx(np.quantile(rf, level))
        assert m[f"rel_mae_random_style_size_{q}"] == pytest.approx(np.quantile(rs, level))
    # the batched path against the head's forward pass, on two random parts
    assert rf[0] == pytest.approx(_random_part_rel_mae(dirs, first[0], m["mae_px_all"]), abs=1e-5)
    assert rs[3] == pytest.approx(_random_part_rel_mae(dirs, cls.active & ~first[3], m["mae_px_all"]), abs=1e-5)
    assert "40 random partitions of the 11 classed atoms into 5 + 6" in item["summary"]
    assert "[run seed 0, 0x41424c54]" in item["method"]
    for phrase in ("carries more", "carry more", "supports", "claim", "at most", "significant"):
        assert phrase not in item["summary"], phrase
    fig = ctx.out_dir / "figures" / "ablation_random.svg"
    assert fig.is_file()
    # same seed: the same bytes; another run seed: other partitions
    ctx2, item2 = _run(tmp_path, dirs, {"ablation": {"n_random_splits": 40}}, name="b")
    assert (ctx2.out_dir / "figures" / "ablation_random.svg").read_bytes() == fig.read_bytes()
    assert item2["metrics"] == item["metrics"]
    ctx3, _ = _run(tmp_path, dirs, {"run": {"stages": ["ablation"], "seed": 5},
                                    "ablation": {"n_random_splits": 40}}, name="c")
    assert (np.load(ctx3.out_dir / "ablation.npz")["random_first"] != first).any()


def test_no_random_splits(tmp_path, pipeline, one_thread):
    ctx, item = _run(tmp_path, pipeline["dirs"], {"ablation": {"n_random_splits": 0}})
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert m["n_random_splits"] == 0 and m["n_random_subsets_content"] == 0
    assert all(m[name] is None for name in _RANDOM_METRICS)
    assert "ablation.n_random_splits = 0" in item["summary"] and "null" in item["summary"]
    assert not (ctx.out_dir / "figures" / "ablation_random.svg").exists()
    assert np.load(ctx.out_dir / "ablation.npz")["random_first"].shape == (0, tp.K)


@pytest.mark.parametrize("value", [-1, 5001])
def test_n_random_splits_is_bounded(value):
    from evidence.config import config_from_dict
    from evidence.errors import ConfigError

    with pytest.raises(ConfigError, match="ablation.n_random_splits"):
        config_from_dict({"run": {"stages": ["ablation"]}, "ablation": {"n_random_splits": value}})


def _atoms_item(ctx):
    (item,) = [i for i in ctx.items if i["id"] == "ablation.atoms"]
    return item


def test_per_atom_effects_against_the_forward_pass(tmp_path, pipeline, one_thread):
    """Top atoms by the reliance score, seeded control atoms, and each removal effect against brute force."""
    from evidence.analysis.reliance import reliance_scores
    from evidence.artifacts.codes import read_atom_stats
    from evidence.runners.reliance_inputs import head_weights

    dirs, cls = pipeline["dirs"], pipeline["classes"]
    extra = {"ablation": {"n_random_splits": 0, "n_causal_atoms": 3, "n_bootstrap": 50}}
    ctx, _ = _run(tmp_path, dirs, extra, name="a")
    item = _atoms_item(ctx)
    validate_item(item, objectives=load_trace().objectives, claims=load_trace().claims)
    m = {k: v["value"] for k, v in item["metrics"].items()}
    saved = np.load(ctx.out_dir / "ablation_atoms.npz")
    owned = read_causal_effects(ctx.out_dir)  # the owner's reader gives the same arrays
    np.testing.assert_array_equal(owned.atoms, saved["atoms"])
    np.testing.assert_array_equal(owned.removal_effect, saved["removal_effect"])
    # oracle of the selection: the reliance score from the head, the dictionary and the codes statistics
    D = pipeline["D"].astype(np.float64)
    scores = reliance_scores(head_weights(dirs["training"]), D, read_atom_stats(dirs["codes"]).mean_abs())
    np.testing.assert_allclose(saved["scores"], scores)
    atoms, rnd = saved["atoms"], saved["random"]
    np.testing.assert_array_equal(atoms[:3], np.argsort(-scores, kind="stable")[:3])
    assert rnd.tolist() == [False] * 3 + [True] * 3
    assert cls.active[atoms[3:]].all() and not np.isin(atoms[3:], atoms[:3]).any()
    assert m["n_causal_atoms"] == 3 and m["n_random_atoms"] == 3 and m["top_atom"] == atoms[0]
    # brute force: the head's own forward pass on tokens rebuilt without the atom
    mae_all = _random_part_rel_mae(dirs, np.ones(tp.K, bool), 1.0) + 1.0
    for v in (0, 4):
        keep = np.ones(tp.K, bool)
        keep[atoms[v]] = False
        brute = (_random_part_rel_mae(dirs, keep, 1.0) + 1.0) - mae_all
        assert saved["removal_effect"][v] == pytest.approx(brute, abs=1e-5)
    assert m["effect_top_atom_px"] == pytest.approx(saved["removal_effect"][0])
    assert m["effect_median_random_px"] == pytest.approx(np.median(saved["removal_effect"][3:]))
    from scipy.stats import spearmanr

    assert m["effect_spearman_with_score"] == pytest.approx(spearmanr(scores[atoms], saved["removal_effect"]).statistic)
    pos = np.maximum(saved["removal_effect"], 0)
    assert m["effect_content_share"] == pytest.approx(pos[cls.contentful[atoms]].sum() / pos.sum())
    assert m["score_content_share_measured"] == pytest.approx(scores[atoms][cls.contentful[atoms]].sum() /
                                                              scores[atoms].sum())
    lo, hi = saved["removal_ci"][0]
    assert m["effect_top_atom_ci_low"] == lo and lo <= hi and saved["removal_samples"].shape == (50, 6)
    assert (ctx.out_dir / "figures" / "ablation_atoms.svg").is_file()
    assert f"[run seed {ctx.seed}, 0x43415553]" in item["method"]
    for phrase in ("supports", "claim", "valid proxy", "at most"):
        assert phrase not in item["summary"], phrase
    # same seed, same numbers; n_causal_atoms 0: no item
    ctx2, _ = _run(tmp_path, dirs, extra, name="b")
    assert _atoms_item(ctx2)["metrics"] == item["metrics"]
    ctx3, _ = _run(tmp_path, dirs, {"ablation": {"n_random_splits": 0, "n_causal_atoms": 0}}, name="c")
    assert [i["id"] for i in ctx3.items] == ["ablation.reliance"]
    assert not (ctx3.out_dir / "ablation_atoms.npz").exists()


@pytest.mark.parametrize("key, value", [("n_causal_atoms", -1), ("n_bootstrap", 0), ("resample", "atoms")])
def test_per_atom_settings_are_checked(key, value):
    from evidence.config import config_from_dict
    from evidence.errors import ConfigError

    with pytest.raises(ConfigError, match=f"ablation.{key}"):
        config_from_dict({"run": {"stages": ["ablation"]}, "ablation": {key: value}})
