import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.content_style import cv_split
from evidence.analysis.reliance import (bootstrap_content_share, content_share, content_share_null_mean,
                                        content_share_null_sd, content_share_permutation_test, cumulative_reliance,
                                        flipped_shares, head_norms, mean_abs_per_atom, reconstruct, reliance_scores,
                                        sample_spread)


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


def _assignments(eligible, n_c):
    """Every contentful mask with n_c atoms among the eligible ones (the permutation null's support)."""
    from itertools import combinations

    ids = np.flatnonzero(eligible)
    for pick in combinations(ids, n_c):
        m = np.zeros(eligible.size, bool)
        m[list(pick)] = True
        yield m


def _small_case(seed, K=7, inactive=(), high=False):
    """Scores of K atoms, 3 contentful (at random, or among the highest when ``high``)."""
    rng = np.random.default_rng(seed)
    scores = rng.gamma(0.7, size=K)
    eligible = np.ones(K, bool)
    eligible[list(inactive)] = False
    scores[~eligible] = 0.0  # an inactive atom has E|x| = 0
    contentful = np.zeros(K, bool)
    if high:
        ranked = [j for j in np.argsort(-scores) if eligible[j]]
        contentful[[ranked[0], ranked[1], ranked[3]]] = True
    else:
        contentful[rng.choice(np.flatnonzero(eligible), 3, replace=False)] = True
    return scores, contentful, eligible


@pytest.mark.parametrize("seed,inactive", [(0, ()), (1, (2,)), (2, (0, 5))])
def test_null_mean_and_sd_equal_the_enumeration_of_every_assignment(seed, inactive):
    scores, contentful, eligible = _small_case(seed, inactive=inactive)
    shares = np.array([content_share(scores, m) for m in _assignments(eligible, int(contentful.sum()))])
    assert content_share_null_mean(scores, contentful, eligible) == pytest.approx(shares.mean(), rel=1e-12)
    assert content_share_null_sd(scores, contentful, eligible) == pytest.approx(shares.std(), rel=1e-12)
    # the classifiable set matters: with inactive atoms, n_c / K is not the null mean
    assert content_share_null_mean(scores, contentful, eligible) == pytest.approx(3 / eligible.sum())
    assert content_share_null_mean(scores, contentful) == pytest.approx(3 / scores.size)


def test_null_mean_counts_eligible_atoms_that_score():
    # eligible atoms carry half of the total: the null can only reach that half
    scores = np.array([1.0, 1.0, 2.0])
    assert content_share_null_mean(scores, np.array([True, False, False]), np.array([True, True, False])) == 0.25


@pytest.mark.parametrize("seed,inactive,high", [(3, (), False), (4, (1,), False), (5, (), True), (6, (2,), True)])
def test_permutation_p_value_matches_the_exact_enumeration(seed, inactive, high):
    scores, contentful, eligible = _small_case(seed, inactive=inactive, high=high)
    observed = content_share(scores, contentful)
    shares = np.array([content_share(scores, m) for m in _assignments(eligible, int(contentful.sum()))])
    exact = float((shares >= observed).mean())  # P(share >= observed) under uniform assignment
    n = 20000
    res = content_share_permutation_test(scores, contentful, eligible, n_permutations=n, seed=seed)
    se = np.sqrt(exact * (1 - exact) / n)
    assert abs(res.p_value - (1 + n * exact) / (1 + n)) < 5 * se + 1e-12
    assert res.observed == pytest.approx(observed)
    assert (res.n_eligible, res.n_contentful, res.samples.size) == (eligible.sum(), 3, n)
    # every permuted share is one of the enumerated ones, each about equally often
    values = np.unique(np.round(shares, 12))
    assert np.isin(np.round(res.samples, 12), values).all()


def test_permutation_p_value_at_the_extremes_and_its_seeding():
    scores = np.array([5.0, 4.0, 3.0, 2.0, 1.0])
    top = np.array([True, True, False, False, False])  # the highest share any assignment reaches
    res = content_share_permutation_test(scores, top, n_permutations=5000, seed=1)
    count = int((res.samples >= res.observed - 1e-12).sum())
    assert res.p_value == (1 + count) / 5001
    assert res.p_value == pytest.approx(0.1, abs=0.015)  # 1 of the C(5, 2) = 10 assignments
    # the observed assignment itself, summed in another order, counts as "at least as high"
    assert count > 0
    bottom = content_share_permutation_test(scores, ~top & (scores < 3), n_permutations=500, seed=1)
    assert bottom.p_value == 1.0
    again = content_share_permutation_test(scores, top, n_permutations=5000, seed=1, chunk=7)
    np.testing.assert_array_equal(again.samples, res.samples)
    other = content_share_permutation_test(scores, top, n_permutations=5000, seed=2)
    assert not np.array_equal(other.samples, res.samples)


def test_null_inputs_are_checked():
    with pytest.raises(AnalysisInputError, match="contentful but not eligible"):
        content_share_null_mean(np.ones(3), np.array([True, False, False]), np.array([False, True, True]))
    with pytest.raises(AnalysisInputError, match="eligible: expected a bool mask"):
        content_share_null_sd(np.ones(3), np.array([True, False, False]), np.ones(3))
    with pytest.raises(AnalysisInputError, match="n_permutations"):
        content_share_permutation_test(np.ones(3), np.array([True, False, False]), n_permutations=0)


def test_flipped_shares_equal_a_direct_loop():
    scores, contentful, eligible = _small_case(6, K=9, inactive=(4,))
    res = flipped_shares(scores, contentful, eligible, top_n=5)
    ranked = [j for j in sorted(range(9), key=lambda j: (-scores[j], j)) if eligible[j]][:5]
    assert res.atoms.tolist() == ranked
    for j, part, cls, flipped in zip(*res):
        m = contentful.copy()
        m[j] = not m[j]
        assert flipped == pytest.approx(content_share(scores, m), rel=1e-12)
        assert part == pytest.approx(scores[j] / scores.sum()) and cls == contentful[j]
    assert flipped_shares(scores, contentful, eligible, top_n=100).atoms.size == 8  # the eligible ones


def test_sample_spread_plain_numbers():
    sp = sample_spread([0.47, 0.25, 0.46, 0.45, 0.26, 0.44])
    assert (sp.low, sp.high) == (0.25, 0.47)
    assert sp.midpoint == pytest.approx(0.36) and sp.frac_below_midpoint == pytest.approx(2 / 6)
    assert (sp.gap_low, sp.gap_high) == (0.26, 0.44) and sp.gap == pytest.approx(0.18)
    assert sp.frac_below_gap == pytest.approx(2 / 6)
    one = sample_spread([0.3])
    assert (one.gap, one.frac_below_midpoint, one.frac_below_gap) == (0.0, 0.0, 1.0)


def test_bootstrap_distribution_is_seeded_and_prefix_stable():
    abs_sums, counts, n_p, dom = _images()
    norms = np.linspace(0.5, 2.0, 8)
    a = bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=30, seed=7, chunk=8)
    b = bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=30, seed=7, chunk=30)
    np.testing.assert_array_equal(a.samples, b.samples)  # chunking does not change resample b
    c = bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=12, seed=7)
    np.testing.assert_array_equal(c.samples, a.samples[:12])  # a larger B extends a smaller one
    d = bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=30, seed=8)
    assert not np.array_equal(d.samples, a.samples)
    clusters = np.arange(dom.size) // 3  # three consecutive images, one of each domain, drawn together
    e1 = bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=20, seed=7, clusters=clusters, chunk=6)
    e2 = bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=20, seed=7, clusters=clusters)
    np.testing.assert_array_equal(e1.samples, e2.samples)


def test_bootstrap_tracks_the_class_of_chosen_atoms():
    rng = np.random.default_rng(1)
    dom = np.arange(90) % 3
    n_p = rng.integers(10, 30, 90)
    p = np.full((8, 3), 0.3)
    p[3:5] = [0.22, 0.3, 0.38]  # two atoms of equal CV at the median: they trade classes between resamples
    p[5:] = [0.1, 0.3, 0.6]
    counts = rng.binomial(n_p[:, None], p[:, dom].T)
    abs_sums = counts * rng.uniform(0.5, 1.5, size=counts.shape)
    norms = np.linspace(0.5, 2.0, 8)
    res = bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=25, seed=4, chunk=10,
                                  track=np.array([4, 0, 3]))
    assert res.tracked.shape == (25, 3) and res.tracked.dtype == bool
    assert 0 < res.tracked[:, 0].mean() < 1 and 0 < res.tracked[:, 2].mean() < 1
    # brute force: the same resamples, the split of each
    rng = np.random.default_rng(4)
    members = [np.flatnonzero(dom == s) for s in range(3)]
    for b in range(25):
        idx = np.concatenate([m[rng.integers(0, m.size, size=m.size)] for m in members])
        rates = np.stack([counts[idx][dom[idx] == s].sum(0) / n_p[idx][dom[idx] == s].sum() for s in range(3)], 1)
        assert res.tracked[b].tolist() == cv_split(rates).contentful[[4, 0, 3]].tolist()
    assert bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=5).tracked is None
    fixed = np.array([True] * 4 + [False] * 4)
    held = bootstrap_content_share(abs_sums, n_p, dom, norms, contentful=fixed, B=5, track=np.array([0, 7]))
    assert held.tracked.tolist() == [[True, False]] * 5
    with pytest.raises(AnalysisInputError, match="track"):
        bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=5, track=np.array([8]))
