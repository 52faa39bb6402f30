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
    P = pos[rng.integers(0, pos.size, size=(40, pos.size))]
    N = neg[rng.integers(0, neg.size, size=(40, neg.size))]
    brute = [auroc_pairwise(np.r_[p, q], np.r_[np.ones(p.size), np.zeros(q.size)]) for p, q in zip(P, N)]
    assert res.low == pytest.approx(np.quantile(brute, 0.025))
    assert res.high == pytest.approx(np.quantile(brute, 0.975))
    assert res.estimate == pytest.approx(auroc(s, y))
    assert res.low <= res.estimate <= res.high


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
