"""The reliance runner on a planted codes stage and a head with a known answer."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import stage_context
from planted_codes import CONTENT, K, STYLE, stats_of, write_codes_stage
from evidence.artifacts.dictionary import write_dictionary
from evidence.errors import ArtifactError
from evidence.model import build_model
from evidence.runners.content_style import ContentStyleRunner
from evidence.runners.reliance import RelianceConfig, RelianceRunner
from evidence.assurance.trace import load_trace

DIM = 8
#: the head reads the first four features only: W d_j = the first four entries of d_j
W = np.hstack([np.eye(4), np.zeros((4, 4))])


def _dictionary(content_in_head: float, style_in_head: float, seed=0) -> np.ndarray:
    """Unit atoms [8, K]; a contentful (stylistic) atom has ||W d_j|| = content_in_head (style_in_head)."""
    rng = np.random.default_rng(seed)
    D = np.zeros((DIM, K))
    for j in range(K):
        a, b = rng.normal(size=4), rng.normal(size=4)
        c = content_in_head if j in CONTENT else style_in_head if j in STYLE else rng.uniform()
        D[:4, j] = c * a / np.linalg.norm(a)
        D[4:, j] = np.sqrt(1 - c * c) * b / np.linalg.norm(b)
    return D


@pytest.fixture(scope="module")
def upstream(tmp_path_factory):
    """codes, content_style and training stage dirs (shared); ksvd dirs are made per test."""
    tmp = tmp_path_factory.mktemp("rel")
    codes, _ = write_codes_stage(tmp / "codes")
    ctx = stage_context(tmp, "content_style", {"run": {"stages": ["content_style"]},
                                               "content_style": {"n_bootstrap": 20}},
                        upstream={"codes": tmp / "codes"})
    ContentStyleRunner().run(ctx)
    mc = {"backbone": {"img_size": 32, "patch_size": 8, "embed_dim": DIM, "depth": 1, "num_heads": 2},
          "n_keypoints": 4, "pretrained": None}
    model = build_model(mc, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        model.head.W.copy_(torch.tensor(W, dtype=model.head.W.dtype))
    (tmp / "training").mkdir()
    torch.save({"model": model.state_dict(), "model_config": mc, "epoch": 0, "metrics": {}},
               tmp / "training" / "model.pt")
    return {"codes": tmp / "codes", "content_style": ctx.out_dir, "training": tmp / "training"}, codes


def _run(tmp_path, upstream, D, **section):
    write_dictionary(tmp_path / "ksvd", D, np.array([0]))
    cfg = {"run": {"stages": ["reliance"]}, "reliance": {"n_bootstrap": 50, **section}}
    ctx = stage_context(tmp_path, "reliance", cfg, upstream={**upstream[0], "ksvd": tmp_path / "ksvd"})
    RelianceRunner().run(ctx)
    (item,) = ctx.items
    return ctx, item, {k: v["value"] for k, v in item["metrics"].items()}


def test_share_table_and_ranking_equal_a_direct_computation(tmp_path, upstream):
    D = _dictionary(0.6, 0.5)
    ctx, item, m = _run(tmp_path, upstream, D)
    oracle = stats_of(upstream[1])  # brute force from the dense codes
    mean_abs = oracle.abs_sums.sum(1) / oracle.n_tokens.sum()
    D32 = D.astype(np.float32).astype(np.float64)  # the dictionary is stored as float32
    scores = np.linalg.norm(W @ D32, axis=0) * mean_abs
    content = np.zeros(K, bool)
    content[CONTENT] = True
    share = scores[content].sum() / scores.sum()
    assert m["content_share"] == pytest.approx(share, rel=1e-9)
    assert m["style_share"] == pytest.approx(1 - share, rel=1e-9)
    assert m["content_share_ci_low"] <= share <= m["content_share_ci_high"]
    assert m["content_share_fixed_split_ci_low"] <= share <= m["content_share_fixed_split_ci_high"]
    saved = np.load(ctx.out_dir / "reliance.npz")
    np.testing.assert_allclose(saved["scores"], scores, rtol=1e-9)
    order = np.argsort(-scores, kind="stable")
    cum = np.cumsum(scores[order]) / scores.sum()
    assert m["n_atoms_half"] == int(np.argmax(cum >= 0.5)) + 1
    assert m["n_atoms_90"] == int(np.argmax(cum >= 0.9)) + 1
    assert m["top_atom_share"] == pytest.approx(scores[order[0]] / scores.sum())
    assert (m["n_images"], m["n_tokens"], m["n_resamples"]) == (120, 1800, 50)

    table2, top, _ = item["tables"]
    rows = {r[0]: r for r in table2["rows"]}
    assert rows["contentful"][1:3] == [6, pytest.approx(share)]
    assert rows["stylistic"][1:3] == [6, pytest.approx(1 - share)]
    assert rows["inactive"][1:3] == [2, 0.0]
    assert rows["contentful"][5] == pytest.approx(scores[CONTENT].mean())
    assert [r[1] for r in top["rows"]] == order[:20].tolist()
    assert [r[2] for r in top["rows"]][:3] == ["contentful" if j in CONTENT else "stylistic" for j in order[:3]]
    assert (ctx.out_dir / item["figures"][0]["path"]).is_file()
    assert "120 images (1800 non-cue patch tokens)" in item["summary"]


def _oracle_scores(upstream, D):
    oracle = stats_of(upstream[1])
    mean_abs = oracle.abs_sums.sum(1) / oracle.n_tokens.sum()
    return np.linalg.norm(W @ D.astype(np.float32).astype(np.float64), axis=0) * mean_abs


def test_share_against_chance_one_atom_and_its_distribution(tmp_path, upstream):
    D = _dictionary(0.6, 0.5, seed=3)
    ctx, item, m = _run(tmp_path, upstream, D, n_permutations=999, flip_top_n=4)
    scores = _oracle_scores(upstream, D)
    content = np.isin(np.arange(K), CONTENT)
    share = scores[content].sum() / scores.sum()
    # 6 contentful labels over the 12 active atoms (the 2 inactive ones score 0 and have no class)
    assert m["content_share_null_mean"] == pytest.approx(6 / 12)
    assert (m["n_permutations"], m["n_loo_atoms"]) == (999, 4)
    saved = np.load(ctx.out_dir / "reliance.npz")
    perm = saved["permutation_shares"]
    assert perm.shape == (999,) and perm.mean() == pytest.approx(0.5, abs=0.02)
    assert perm.std() == pytest.approx(m["content_share_null_sd"], rel=0.1)
    assert m["content_share_p"] == (1 + int((perm >= share - 1e-12).sum())) / 1000
    # flipping one of the 4 highest-scoring atoms, by a direct loop
    top4 = np.argsort(-scores, kind="stable")[:4]
    flipped = []
    for j in top4:
        mask = content.copy()
        mask[j] = not mask[j]
        flipped.append(scores[mask].sum() / scores.sum())
    assert saved["flip_atoms"].tolist() == top4.tolist()
    np.testing.assert_allclose(saved["flip_shares"], flipped, rtol=1e-9)
    assert (m["content_share_loo_min"], m["content_share_loo_max"]) == (pytest.approx(min(flipped + [share])),
                                                                          pytest.approx(max(flipped + [share])))
    classes = np.load(upstream[0]["content_style"] / "classes.npz")
    assert m["top_atom"] == top4[0] and m["top_atom_agreement"] == pytest.approx(classes["agreement"][top4[0]])
    tracked = saved["bootstrap_flip_atoms_contentful"]
    assert tracked.shape == (50, 4) and m["top_atom_content_fraction"] == pytest.approx(tracked[:, 0].mean())
    boot = np.sort(saved["bootstrap_shares"])
    mid = (boot[0] + boot[-1]) / 2
    assert m["bootstrap_frac_below_midpoint"] == pytest.approx((boot < mid).mean())
    assert m["bootstrap_largest_gap"] == pytest.approx(np.diff(boot).max())
    loo = item["tables"][2]
    assert [r[1] for r in loo["rows"]] == top4.tolist()
    assert [r[4] for r in loo["rows"]] == pytest.approx(flipped)
    assert [r[7] for r in loo["rows"]] == pytest.approx(tracked.mean(0).tolist())
    assert (ctx.out_dir / "figures" / "reliance_distribution.svg").is_file()
    assert f"at random, the share would be 0.500 on average (sd {m['content_share_null_sd']:.3f}); of 999" in \
        item["summary"]
    assert "the 6 contentful labels placed on 6 of the 12 active atoms" in item["method"]
    assert "/ (1 + 999) over 999 seeded uniform shuffles" in item["method"]
    assert "drawing every domain's images with replacement" in item["method"]  # resample: images, as configured
    _no_verdict(item["summary"])
    # same config, same numbers; the permutation stream has its own seed
    _, _, again = _run(tmp_path / "again", upstream, D, n_permutations=999, flip_top_n=4)
    assert again == m
    o_ctx, _, other = _run(tmp_path / "other", upstream, D, n_permutations=999, flip_top_n=4,
                           permutation_seed_offset=9)
    assert not np.array_equal(np.load(o_ctx.out_dir / "reliance.npz")["permutation_shares"], perm)
    assert other["content_share_ci_low"] == m["content_share_ci_low"]  # the bootstrap stream is untouched


def test_a_head_on_content_atoms_only_is_far_from_chance(tmp_path, upstream):
    _, item, m = _run(tmp_path, upstream, _dictionary(0.8, 0.0), n_permutations=2000, flip_top_n=3)
    # a share of 1 needs all 6 labels on the 6 atoms the head reads: 1 assignment of C(12, 6) = 924
    assert m["content_share_p"] < 0.01
    # the top 3 are contentful and every flip lowers the share of 1: the range still holds the share as classified
    assert m["content_share_loo_max"] == pytest.approx(1.0) and m["content_share_loo_min"] < 0.9
    _, _, m0 = _run(tmp_path / "style", upstream, _dictionary(0.0, 0.9), n_permutations=200)
    assert m0["content_share_p"] == 1.0


def test_permutation_and_flip_settings_are_bounded():
    from evidence.config import config_from_dict
    from evidence.errors import ConfigError

    for key, bad in (("n_permutations", 0), ("n_permutations", 2_000_000), ("flip_top_n", 0)):
        with pytest.raises(ConfigError, match=f"reliance.{key}"):
            config_from_dict({"run": {"stages": ["reliance"]}, "reliance": {key: bad}})


def _no_verdict(summary):
    """The summary states the measurement, never whether it meets a claim (evidence/assurance/verdicts.py does)."""
    import re

    for phrase in ("meet", "CLM-", "asks for", "verdict"):
        assert phrase not in summary, phrase
    assert not re.search(r"\b0\.75(?!\d)", summary)  # the claim's threshold (a measured 0.750 may appear)


def test_head_blind_to_style_atoms_relies_on_content_only(tmp_path, upstream):
    _, item, m = _run(tmp_path, upstream, _dictionary(0.8, 0.0))
    assert m["content_share"] == pytest.approx(1.0)
    assert m["content_share_ci_low"] == pytest.approx(1.0)
    assert "a share 1.000 of its total reliance score on the 6 contentful atoms" in item["summary"]
    _no_verdict(item["summary"])


def test_head_reading_style_atoms_only_is_stated_as_measured(tmp_path, upstream):
    _, item, m = _run(tmp_path, upstream, _dictionary(0.0, 0.9))
    assert m["content_share"] == pytest.approx(0.0, abs=1e-12)
    assert "1.000 on the 6 stylistic atoms" in item["summary"]
    _no_verdict(item["summary"])
    # the verdict is the claims file's, worded by evidence.assurance.verdicts
    from evidence.assurance.verdicts import check_verdicts

    (v,) = [v for v in check_verdicts(load_trace(), {"reliance.split": item["metrics"]})
            if v.check.metric == "reliance.split.content_share"]
    assert v.verdict == "not met" and ">= 0.75 required by CLM-REL" in v.sentence


def test_interval_straddling_the_threshold_is_a_defeater_not_runner_text(tmp_path, upstream):
    # tune the content atoms' head alignment until the share is near 0.75
    lo, hi = 0.05, 0.95
    for _ in range(40):
        c = (lo + hi) / 2
        oracle = stats_of(upstream[1])
        mean_abs = oracle.abs_sums.sum(1) / oracle.n_tokens.sum()
        scores = np.linalg.norm(W @ _dictionary(c, 0.3), axis=0) * mean_abs
        share = scores[CONTENT].sum() / scores.sum()
        lo, hi = (c, hi) if share < 0.75 else (lo, c)
    _, item, m = _run(tmp_path, upstream, _dictionary((lo + hi) / 2, 0.3))
    assert m["content_share_ci_low"] < 0.75 < m["content_share_ci_high"]
    assert f"interval {m['content_share_ci_low']:.3f} to {m['content_share_ci_high']:.3f}" in item["summary"]
    _no_verdict(item["summary"])
    # the dossier says the interval reaches across the claim's threshold, when the check passes
    from evidence.assurance.defeaters import compute_defeaters
    from evidence.assurance.policy import evaluate

    trace = load_trace()
    metrics = {"reliance.split": item["metrics"]}
    d = compute_defeaters(trace, metrics, {}, evaluate(trace.default_checks(), metrics))
    assert ("interval crosses threshold" in [x.kind for x in d if x.claim_id == "CLM-REL"]) == \
        (m["content_share"] >= 0.75)


def test_a_passing_share_that_one_atom_decides_is_a_defeater_not_runner_text(tmp_path, upstream):
    # six contentful atoms share about 0.8 of the score: giving any one of them the other class drops it under 0.75
    lo, hi = 0.05, 0.95
    for _ in range(40):
        c = (lo + hi) / 2
        scores = _oracle_scores(upstream, _dictionary(c, 0.3))
        share = scores[CONTENT].sum() / scores.sum()
        lo, hi = (c, hi) if share < 0.8 else (lo, c)
    _, item, m = _run(tmp_path, upstream, _dictionary((lo + hi) / 2, 0.3))
    assert m["content_share"] == pytest.approx(0.8, abs=1e-3)
    assert m["content_share_loo_min"] < 0.75 < m["content_share"] <= m["content_share_loo_max"]
    _no_verdict(item["summary"])
    from evidence.assurance.defeaters import compute_defeaters
    from evidence.assurance.policy import evaluate

    trace = load_trace()
    metrics = {"reliance.split": item["metrics"]}
    d = compute_defeaters(trace, metrics, {}, evaluate(trace.default_checks(), metrics))
    assert "hangs on one atom" in [x.kind for x in d if x.claim_id == "CLM-REL"]


def test_dictionary_of_another_model_is_refused(tmp_path, upstream):
    D = np.zeros((DIM + 1, K))
    D[0] = 1.0
    with pytest.raises(ArtifactError, match="d = 8 features but the ksvd dictionary atoms have d = 9"):
        _run(tmp_path, upstream, D)
    D = _dictionary(0.5, 0.5)[:, :K - 1]
    with pytest.raises(ArtifactError, match="atom counts disagree"):
        _run(tmp_path / "k", upstream, D)


def test_the_threshold_key_is_gone_and_says_where_thresholds_live():
    from evidence.config import config_from_dict
    from evidence.errors import ConfigError

    assert "share_required" not in RelianceConfig.__dataclass_fields__
    with pytest.raises(ConfigError, match=r"reliance\.share_required: no longer a setting; thresholds live in "
                                          r"claims\.yaml, as a claim's check on reliance\.split\.content_share"):
        config_from_dict({"run": {"stages": ["reliance"]}, "reliance": {"share_required": 0.75}})
