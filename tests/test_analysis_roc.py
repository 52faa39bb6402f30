import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.qualification import auroc_pairwise
from evidence.analysis.roc import auroc, bootstrap_auroc_ci, detection_rate_at_retention, roc_curve


def _tied(seed, n=300):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, n)
    s = np.round(rng.normal(size=n) + 0.8 * y, 1)  # rounding makes many ties, across classes too
    return s, y


def test_auroc_hand_computed_with_ties():
    # positives 3, 2, 2 vs negatives 2, 1: pairs won 2 + 1 + 1 = 4, tied 0 + 0.5 + 0.5 = 1 -> 5/6
    assert auroc([3, 2, 2, 2, 1], [1, 1, 1, 0, 0]) == pytest.approx(5 / 6)
    assert auroc([1, 1, 1, 1], [1, 0, 1, 0]) == 0.5
    assert auroc([0.1, 0.9], [True, False]) == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_auroc_equals_pairwise_count_and_sklearn(seed):
    s, y = _tied(seed)
    assert auroc(s, y) == pytest.approx(auroc_pairwise(s, y), abs=1e-12)
    sklearn = pytest.importorskip("sklearn.metrics")
    assert auroc(s, y) == pytest.approx(sklearn.roc_auc_score(y, s), abs=1e-12)


def test_roc_curve_matches_sklearn_and_its_area_is_the_auroc():
    s, y = _tied(0)
    fpr, tpr, thr = roc_curve(s, y)
    assert thr[0] == np.inf and fpr[0] == tpr[0] == 0 and fpr[-1] == tpr[-1] == 1
    assert np.all(np.diff(thr) < 0)
    area = np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2)
    assert area == pytest.approx(auroc(s, y), abs=1e-12)
    # threshold semantics: tpr at a threshold = share of positives with score >= threshold
    i = len(thr) // 2
    assert tpr[i] == pytest.approx(np.mean(s[y == 1] >= thr[i]))
    assert fpr[i] == pytest.approx(np.mean(s[y == 0] >= thr[i]))
    sklearn = pytest.importorskip("sklearn.metrics")
    f2, t2, th2 = sklearn.roc_curve(y, s, drop_intermediate=False)
    np.testing.assert_allclose(fpr, f2)
    np.testing.assert_allclose(tpr, t2)
    np.testing.assert_allclose(thr[1:], th2[1:])


@pytest.mark.parametrize("scores, labels, match", [
    ([1, 2, 3], [1, 1, 1], "both classes"),
    ([1, np.nan, 3], [1, 0, 1], "NaN"),
    ([1, 2, 3], [1, 2, 0], "binary"),
    ([1, 2, 3], [1, 0], "3 labels"),
])
def test_auroc_errors(scores, labels, match):
    with pytest.raises(AnalysisInputError, match=match):
        auroc(scores, labels)


def test_bootstrap_auroc_ci_matches_explicit_stratified_resampling():
    s, y = _tied(1, n=120)
    res = bootstrap_auroc_ci(s, y, B=40, seed=5, chunk=40)
    rng = np.random.default_rng(5)
    pos, neg = s[y == 1], s[y == 0]
    # resample j: one row of uniforms, the positives' draws first, then the negatives'
    r = rng.random((40, pos.size + neg.size))
    P = pos[(r[:, :pos.size] * pos.size).astype(int)]
    N = neg[(r[:, pos.size:] * neg.size).astype(int)]
    brute = [auroc_pairwise(np.r_[p, q], np.r_[np.ones(p.size), np.zeros(q.size)]) for p, q in zip(P, N)]
    assert res.low == pytest.approx(np.quantile(brute, 0.025))
    assert res.high == pytest.approx(np.quantile(brute, 0.975))
    assert res.estimate == pytest.approx(auroc(s, y))
    assert res.low <= res.estimate <= res.high


def test_bootstrap_auroc_ci_does_not_depend_on_chunk():
    s, y = _tied(3, n=90)
    a = bootstrap_auroc_ci(s, y, B=37, seed=1, chunk=1)
    b = bootstrap_auroc_ci(s, y, B=37, seed=1, chunk=7)
    c = bootstrap_auroc_ci(s, y, B=37, seed=1, chunk=100)
    assert (a.low, a.high) == (b.low, b.high) == (c.low, c.high)


def test_cluster_bootstrap_matches_explicit_group_resampling():
    """With groups, whole groups are drawn with replacement (brute force over the same draws)."""
    rng0 = np.random.default_rng(4)
    G, per = 15, 4
    groups = np.repeat(np.arange(G), per)
    y = np.tile([1, 0, 1, 0], G)
    s = np.round(rng0.normal(size=G * per) + 0.8 * y + np.repeat(rng0.normal(size=G), per), 1)
    res = bootstrap_auroc_ci(s, y, B=30, seed=9, groups=groups)
    rng = np.random.default_rng(9)
    brute = []
    for _ in range(30):
        pick = rng.integers(0, G, size=G)  # every group holds both classes: no redraws
        idx = np.concatenate([np.flatnonzero(groups == g) for g in pick])
        brute.append(auroc_pairwise(s[idx], y[idx]))
    assert res.low == pytest.approx(np.quantile(brute, 0.025))
    assert res.high == pytest.approx(np.quantile(brute, 0.975))


def test_cluster_bootstrap_is_wider_for_clustered_scores():
    """In-scope scores that share a per-group effect (frames of one approach): treating them
    as independent understates the spread; resampling the groups does not."""
    rng = np.random.default_rng(0)
    G, per = 20, 8
    groups = np.repeat(np.arange(G), per)
    y = np.tile([1, 0], G * per // 2)
    s = 0.5 * y + np.repeat(rng.normal(scale=2.0, size=G), per) * y + 0.3 * rng.normal(size=G * per)
    flat = bootstrap_auroc_ci(s, y, B=400, seed=0)
    clustered = bootstrap_auroc_ci(s, y, B=400, seed=0, groups=groups)
    assert (clustered.high - clustered.low) > 1.5 * (flat.high - flat.low)


def test_bootstrap_auroc_interval_narrows_with_more_samples():
    small = bootstrap_auroc_ci(*_tied(2, n=100), B=300, seed=0)
    large = bootstrap_auroc_ci(*_tied(2, n=2000), B=300, seed=0)
    assert (large.high - large.low) < 0.5 * (small.high - small.low)


def test_detection_rate_at_retention_exact_convention():
    s_in = np.arange(100, dtype=float)  # 0..99
    s_out = np.array([-1.0, 2.0, 4.9, 5.0, 50.0])
    thr, rate = detection_rate_at_retention(s_in, s_out, retention=0.95)
    # floor(0.05 * 100) = 5 -> threshold 5: in-scope 0..4 flagged (5%), 95% kept
    assert thr == 5.0 and np.mean(s_in >= thr) == 0.95
    assert rate == pytest.approx(3 / 5)  # -1, 2 and 4.9 are below 5
    # largest such threshold: any higher one would keep fewer than 95%
    assert np.mean(s_in >= np.nextafter(thr, np.inf)) < 0.95
    thr1, rate1 = detection_rate_at_retention(s_in, s_out, retention=1.0)
    assert thr1 == 0.0 and rate1 == pytest.approx(1 / 5)


@pytest.mark.parametrize("seed", range(3))
def test_detection_rate_keeps_at_least_the_retention(seed):
    rng = np.random.default_rng(seed)
    s_in = np.round(rng.normal(size=rng.integers(20, 200)), 1)
    for r in (0.5, 0.9, 0.95, 0.99):
        thr, _ = detection_rate_at_retention(s_in, rng.normal(size=10), retention=r)
        assert np.mean(s_in >= thr) >= r
        assert np.mean(s_in >= np.nextafter(thr, np.inf)) < r or thr == s_in.max()


def test_paired_difference_interval_can_exclude_zero_when_marginals_overlap():
    """Two monitors scored on the same samples: strongly correlated scores, a small but
    consistent gap. The marginal intervals overlap; the paired difference excludes 0."""
    from evidence.analysis.roc import bootstrap_auroc_difference

    rng = np.random.default_rng(2)
    n = 300
    y = rng.random(n) < 0.5
    base = rng.normal(size=n) + 1.0 * y
    a = base + 0.25 * y + 0.05 * rng.normal(size=n)
    b = base + 0.05 * rng.normal(size=n)
    ca, cb = bootstrap_auroc_ci(a, y, B=300, seed=0), bootstrap_auroc_ci(b, y, B=300, seed=0)
    assert ca.low < cb.high  # the marginal intervals overlap
    d = bootstrap_auroc_difference(a, b, y, B=300, seed=0)
    assert d.estimate == pytest.approx(auroc(a, y) - auroc(b, y))
    assert d.low > 0  # but the paired difference is clearly positive
    same = bootstrap_auroc_difference(a, a, y, B=50, seed=0)
    assert same.low == same.high == same.estimate == 0.0
