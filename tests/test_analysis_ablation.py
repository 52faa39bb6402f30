"""Ablation numerics against constructed heads whose reliance is known by construction."""

import numpy as np
import pytest

from evidence.analysis._checks import AnalysisInputError
from evidence.analysis.ablation import (CONTENT, EITHER, NEITHER, STYLE, ablation_keypoints, ablation_verdict,
                                        non_cue_patches, variant_accuracy)
from evidence.sparse import matching_pursuit

G, d, K = 3, 8, 8  # 9 patches; a square orthonormal dictionary makes k = K codes exact
N = G * G


def _soft_argmax_head(W):
    """Independent numpy soft-argmax head: tokens [B, N, d] -> keypoints [B, 4, 2] (u = column, v = row)."""
    c = (np.arange(G) + 0.5) / G
    centres = np.stack(np.meshgrid(c, c, indexing="xy"), -1).reshape(N, 2)  # (u, v) row-major

    def head(tokens):
        logits = tokens @ W.T  # [B, N, 4]
        a = np.exp(logits - logits.max(1, keepdims=True))
        a /= a.sum(1, keepdims=True)
        return np.einsum("bnk,nc->bkc", a, centres)

    return head


def _problem(seed=0, B=6):
    rng = np.random.default_rng(seed)
    D, _ = np.linalg.qr(rng.normal(size=(d, K)))  # orthonormal atoms (columns)
    content = np.zeros(K, bool)
    content[:4] = True
    patches = rng.normal(size=(B, N, d)) * 3
    Z = patches[:, non_cue_patches(N)].reshape(-1, d)
    idx, val = matching_pursuit(Z, D, K)
    return D, content, patches, idx, val


def _head_in_span(D, atoms, rng):
    """W [4, d] whose rows lie in the span of the given atoms: W d_j = 0 for every other atom."""
    return rng.normal(size=(4, atoms.sum())) @ D[:, atoms].T * 2


def test_content_only_head_keeps_content_and_loses_style():
    D, content, patches, idx, val = _problem()
    W = _head_in_span(D, content, np.random.default_rng(1))
    head = _soft_argmax_head(W)
    masks = {"all": np.ones(K, bool), "content": content, "style": ~content}
    kp = ablation_keypoints(patches, idx, val, D, masks, head)
    assert list(kp) == ["original", "all", "content", "style"]
    np.testing.assert_allclose(kp["all"], kp["original"], atol=1e-9)  # exact codes: (a) = original
    np.testing.assert_allclose(kp["content"], kp["all"], atol=1e-9)  # (b) = (a): style atoms are invisible
    target = kp["original"]
    visible = np.ones(target.shape[:2], bool)
    acc = variant_accuracy(kp, target, visible, size=24)
    assert acc["content"].mae_px < 1e-6 and acc["style"].mae_px > 1.0  # (c) loses the keypoints
    assert acc["style"].n_keypoints == target.shape[0] * 4
    v = ablation_verdict(acc["all"].mae_px + 1.0, acc["content"].mae_px + 1.0, acc["style"].mae_px + 1.0)
    assert v.outcome == CONTENT and v.closer == CONTENT


def test_style_only_head_is_reported_as_style():
    D, content, patches, idx, val = _problem(seed=2)
    head = _soft_argmax_head(_head_in_span(D, ~content, np.random.default_rng(3)))
    kp = ablation_keypoints(patches, idx, val, D, {"all": np.ones(K, bool), "content": content,
                                                   "style": ~content}, head)
    np.testing.assert_allclose(kp["style"], kp["all"], atol=1e-9)
    acc = variant_accuracy(kp, kp["original"] + 0.01, np.ones((6, 4), bool), size=24)
    v = ablation_verdict(acc["all"].mae_px, acc["content"].mae_px, acc["style"].mae_px)
    assert v.outcome == STYLE and v.closer == STYLE and v.rel_style == pytest.approx(0, abs=1e-6)


def test_cue_token_is_never_ablated():
    D, content, patches, idx, val = _problem(seed=4)
    seen = []

    def head(tokens):
        seen.append(tokens.copy())
        return np.zeros((tokens.shape[0], 4, 2))

    ablation_keypoints(patches, idx, val, D, {"none": np.zeros(K, bool)}, head)
    original, ablated = seen
    np.testing.assert_array_equal(ablated[:, 0], patches[:, 0])  # cue patch passed through
    assert not ablated[:, 1:].any()  # every other token rebuilt from no atoms = 0
    np.testing.assert_array_equal(original, patches)


def test_other_cue_patch_and_visibility():
    D, content, patches, _, _ = _problem(seed=5, B=2)
    keep = non_cue_patches(N, cue_patch=4)
    assert 4 not in keep and keep.size == N - 1
    idx, val = matching_pursuit(patches[:, keep].reshape(-1, d), D, K)
    got = []
    ablation_keypoints(patches, idx, val, D, {"none": np.zeros(K, bool)},
                       lambda t: got.append(t) or np.zeros((2, 4, 2)), cue_patch=4)
    np.testing.assert_array_equal(got[1][:, 4], patches[:, 4])
    # invisible keypoints are not scored: a huge error on one leaves MAE at the others' error
    target = np.zeros((2, 4, 2))
    pred = np.full((2, 4, 2), 0.1)
    pred[0, 0] = 50.0
    vis = np.ones((2, 4), bool)
    vis[0, 0] = False
    acc = variant_accuracy({"x": pred}, target, vis, size=10)["x"]
    assert acc.mae_px == pytest.approx(np.hypot(1, 1)) and acc.n_keypoints == 7


@pytest.mark.parametrize("maes, outcome, closer", [
    ((4.0, 4.2, 9.0), CONTENT, CONTENT),
    ((4.0, 9.0, 4.3), STYLE, STYLE),
    ((4.0, 4.1, 4.3), EITHER, CONTENT),
    ((4.33, 10.4, 7.7), NEITHER, STYLE),  # the prototype numbers: both degrade, style less
    ((4.0, 8.0, 8.0), NEITHER, "tie"),
])
def test_verdict_outcomes(maes, outcome, closer):
    v = ablation_verdict(*maes)
    assert (v.outcome, v.closer) == (outcome, closer)
    assert v.rel_content == pytest.approx(maes[1] / maes[0] - 1)


def test_bad_inputs_name_the_argument():
    D, content, patches, idx, val = _problem()
    head = _soft_argmax_head(np.zeros((4, d)))
    with pytest.raises(AnalysisInputError, match="idx: expected one code row per non-cue token"):
        ablation_keypoints(patches, idx[:-1], val[:-1], D, {"all": np.ones(K, bool)}, head)
    with pytest.raises(AnalysisInputError, match="reserved"):
        ablation_keypoints(patches, idx, val, D, {"original": np.ones(K, bool)}, head)
    with pytest.raises(AnalysisInputError, match="atom_mask"):
        ablation_keypoints(patches, idx, val, D, {"all": np.ones(K - 1, bool)}, head)
    with pytest.raises(AnalysisInputError, match="head: expected keypoints"):
        ablation_keypoints(patches, idx, val, D, {}, lambda t: np.zeros((3, 4)))
    with pytest.raises(AnalysisInputError, match="mae_all > 0"):
        ablation_verdict(0.0, 1.0, 1.0)
