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
from evidence.trace import load_trace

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

    table2, top = item["tables"]
    rows = {r[0]: r for r in table2["rows"]}
    assert rows["contentful"][1:3] == [6, pytest.approx(share)]
    assert rows["stylistic"][1:3] == [6, pytest.approx(1 - share)]
    assert rows["inactive"][1:3] == [2, 0.0]
    assert rows["contentful"][5] == pytest.approx(scores[CONTENT].mean())
    assert [r[1] for r in top["rows"]] == order[:20].tolist()
    assert [r[2] for r in top["rows"]][:3] == ["contentful" if j in CONTENT else "stylistic" for j in order[:3]]
    assert (ctx.out_dir / item["figures"][0]["path"]).is_file()
    assert "120 images (1800 non-cue patch tokens)" in item["summary"]


def _no_verdict(summary):
    """The summary states the measurement, never whether it meets a claim (evidence/verdicts.py does)."""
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
    # the verdict is the claims file's, worded by evidence.verdicts
    from evidence.verdicts import check_verdicts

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
    from evidence.defeaters import compute_defeaters
    from evidence.policy import evaluate

    trace = load_trace()
    metrics = {"reliance.split": item["metrics"]}
    d = compute_defeaters(trace, metrics, {}, evaluate(trace.default_checks(), metrics))
    assert ("interval crosses threshold" in [x.kind for x in d if x.claim_id == "CLM-REL"]) == \
        (m["content_share"] >= 0.75)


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
