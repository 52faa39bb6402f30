import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.content_style import cv_split
from evidence.analysis.reliance import (bootstrap_content_share, content_share, cumulative_reliance, head_norms,
                                        mean_abs_per_atom, reconstruct, reliance_scores)


def _tiny():
    s = 1 / np.sqrt(2)
    D = np.array([[1.0, s, 0.0], [0.0, s, 0.0], [0.0, 0.0, 1.0]])  # unit columns e0, (e0+e1)/sqrt2, e2
    W = np.zeros((4, 3))
    W[0, 0], W[1, 1] = 3.0, 4.0  # keypoint 0 reads e0, keypoint 1 reads e1, the head ignores e2
    return W, D


def test_reliance_scores_known_answer():
    W, D = _tiny()
    # ||W d0|| = 3, ||W d1|| = ||(3, 4)/sqrt2|| = 5/sqrt2, ||W d2|| = 0
    np.testing.assert_allclose(head_norms(W, D), [3.0, 5 / np.sqrt(2), 0.0])
    scores = reliance_scores(W, D, [0.5, 2.0, 7.0])
    np.testing.assert_allclose(scores, [1.5, 10 / np.sqrt(2), 0.0])
    assert content_share(scores, np.array([True, False, False])) == pytest.approx(1.5 / (1.5 + 10 / np.sqrt(2)))
    assert content_share(scores, np.array([False, False, True])) == 0.0


def test_reliance_errors():
    W, D = _tiny()
    with pytest.raises(AnalysisInputError, match="disagree on d"):
        reliance_scores(W[:, :2], D, [1, 1, 1])
    with pytest.raises(AnalysisInputError, match="one value per atom"):
        reliance_scores(W, D, [1, 1])
    with pytest.raises(AnalysisInputError, match="undefined"):
        content_share(np.zeros(3), np.array([True, False, False]))
    with pytest.raises(AnalysisInputError, match="bool mask"):
        content_share(np.ones(3), np.array([1, 0, 0]))


def test_cumulative_reliance():
    order, cum = cumulative_reliance([1.0, 4.0, 0.0, 4.0, 1.0])
    assert order.tolist() == [1, 3, 0, 4, 2]  # ties keep the lower atom id first
    np.testing.assert_allclose(cum, [0.4, 0.8, 0.9, 1.0, 1.0])


def test_reconstruct_keeps_only_masked_atoms():
    D = np.eye(4)
    idx = np.array([[0, 2], [1, 3], [2, 2]])
    val = np.array([[1.0, 2.0], [3.0, 4.0], [0.5, 0.25]])
    out = reconstruct(idx, val, D, np.array([True, False, True, False]))
    np.testing.assert_allclose(out, [[1, 0, 2, 0], [0, 0, 0, 0], [0, 0, 0.75, 0]])
    np.testing.assert_allclose(reconstruct(idx, val, D, np.ones(4, bool))[1], [0, 3, 0, 4])
    with pytest.raises(AnalysisInputError, match="atom_mask"):
        reconstruct(idx, val, D, np.ones(3, bool))


def test_ablation_head_that_reads_only_content_atoms():
    rng = np.random.default_rng(0)
    d, K = 8, 6
    D = np.linalg.qr(rng.normal(size=(d, d)))[0][:, :K]  # orthonormal atoms
    content = np.array([True, True, True, False, False, False])
    W = rng.normal(size=(4, K))[:, content] @ D[:, content].T  # rows in the span of the content atoms
    idx = rng.integers(0, K, size=(50, 3))
    val = rng.normal(size=(50, 3))
    logits_all = reconstruct(idx, val, D, np.ones(K, bool)) @ W.T
    np.testing.assert_allclose(reconstruct(idx, val, D, content) @ W.T, logits_all, atol=1e-12)
    np.testing.assert_allclose(reconstruct(idx, val, D, ~content) @ W.T, 0.0, atol=1e-12)
    scores = reliance_scores(W, D, np.ones(K))
    assert content_share(scores, content) == pytest.approx(1.0)


def _images(seed=0, n=90, K=8, S=3):
    rng = np.random.default_rng(seed)
    dom = np.arange(n) % S
    n_p = rng.integers(10, 30, n)
    p = np.full((K, S), 0.3)
    p[4:] = [0.1, 0.3, 0.6]
    counts = rng.binomial(n_p[:, None], p[:, dom].T)
    abs_sums = counts * rng.uniform(0.5, 1.5, size=counts.shape)
    return abs_sums, counts, n_p, dom


def _brute_shares(abs_sums, counts, n_p, dom, norms, B, seed, fixed=None):
    rng = np.random.default_rng(seed)
    S = dom.max() + 1
    members = [np.flatnonzero(dom == s) for s in range(S)]
    out = []
    for _ in range(B):
        idx = np.concatenate([m[rng.integers(0, m.size, size=m.size)] for m in members])
        scores = norms * abs_sums[idx].sum(0) / n_p[idx].sum()
        if fixed is None:
            rates = np.stack([counts[idx][dom[idx] == s].sum(0) / n_p[idx][dom[idx] == s].sum()
                              for s in range(S)], 1)
            mask = cv_split(rates).contentful
        else:
            mask = fixed
        out.append(content_share(scores, mask))
    return np.array(out)


@pytest.mark.parametrize("recompute", [True, False])
def test_bootstrap_content_share_matches_brute_force(recompute):
    abs_sums, counts, n_p, dom = _images()
    norms = np.linspace(0.5, 2.0, 8)
    fixed = np.array([True] * 4 + [False] * 4)
    kw = {"counts": counts} if recompute else {"contentful": fixed}
    res = bootstrap_content_share(abs_sums, n_p, dom, norms, B=25, seed=4, chunk=10, **kw)
    brute = _brute_shares(abs_sums, counts, n_p, dom, norms, 25, 4, None if recompute else fixed)
    np.testing.assert_allclose(res.samples, brute)
    full = norms * abs_sums.sum(0) / n_p.sum()
    assert res.estimate == pytest.approx(content_share(full, fixed))
    assert res.low == pytest.approx(np.quantile(brute, 0.025)) and res.high == pytest.approx(np.quantile(brute, 0.975))
    assert res.recompute_split is recompute


def test_bootstrap_content_share_needs_exactly_one_split_source():
    abs_sums, counts, n_p, dom = _images()
    with pytest.raises(AnalysisInputError, match="exactly one"):
        bootstrap_content_share(abs_sums, n_p, dom, np.ones(8))
    with pytest.raises(AnalysisInputError, match="exactly one"):
        bootstrap_content_share(abs_sums, n_p, dom, np.ones(8), counts=counts, contentful=np.ones(8, bool))


def test_mean_abs_counts_unused_patches_as_zero():
    abs_sums = np.array([[2.0, 0.0], [1.0, 3.0]])  # two images, summed |x| per atom
    np.testing.assert_allclose(mean_abs_per_atom(abs_sums, [4, 6]), [0.3, 0.3])
