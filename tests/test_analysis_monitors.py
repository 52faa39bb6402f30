import numpy as np
import pytest
from scipy import stats

from evidence.analysis import AnalysisInputError
from evidence.analysis.monitors import (KNNCosineMonitor, MahalanobisMonitor, ledoit_wolf_shrinkage,
                                        softargmax_entropy)
from evidence.analysis.roc import auroc


def _cov(d=5, seed=0):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(d, d))
    return L @ L.T + 0.5 * np.eye(d)


def test_mahalanobis_without_shrinkage_is_the_closed_form():
    rng = np.random.default_rng(1)
    X = rng.multivariate_normal(np.arange(4.0), _cov(4), size=200)
    Q = rng.normal(size=(7, 4))
    mon = MahalanobisMonitor(shrinkage=0.0).fit(X)
    m, S = X.mean(0), np.cov(X.T, bias=True)
    ref = np.array([(q - m) @ np.linalg.inv(S) @ (q - m) for q in Q])
    np.testing.assert_allclose(mon.mahalanobis_sq(Q), ref, rtol=1e-9)
    np.testing.assert_allclose(mon.score(Q), -ref, rtol=1e-9)


def test_mahalanobis_auroc_matches_the_f_distribution():
    # in scope N(0, C), out of scope N(0, c^2 C): d^2 is chi2_d and c^2 chi2_d, so the
    # AUROC of -d^2 is P(chi2_d / chi2_d' < c^2) = F_{d,d}(c^2). A monitor that ignored
    # the correlations in C would not reach it.
    rng = np.random.default_rng(2)
    d, c, C = 5, 1.3, _cov(5, seed=3)
    mon = MahalanobisMonitor(shrinkage=0.0).fit(rng.multivariate_normal(np.zeros(d), C, size=20000))
    s_in = mon.score(rng.multivariate_normal(np.zeros(d), C, size=4000))
    s_out = mon.score(rng.multivariate_normal(np.zeros(d), c ** 2 * C, size=4000))
    got = auroc(np.r_[s_in, s_out], np.r_[np.ones(4000), np.zeros(4000)])
    assert got == pytest.approx(stats.f.cdf(c ** 2, d, d), abs=0.02)  # sampling sd ~ 0.006


def test_one_dimensional_gaussians_known_auroc():
    # in N(0, 1), out N(0, s^2): P(|Z1| < s |Z2|) = (2 / pi) arctan(s) (a Cauchy ratio)
    rng = np.random.default_rng(4)
    mon = MahalanobisMonitor().fit(rng.normal(size=(5000, 1)))
    s_in, s_out = mon.score(rng.normal(size=(4000, 1))), mon.score(2.0 * rng.normal(size=(4000, 1)))
    got = auroc(np.r_[s_in, s_out], np.r_[np.ones(4000), np.zeros(4000)])
    assert got == pytest.approx(2 / np.pi * np.arctan(2.0), abs=0.02)


def test_ledoit_wolf_matches_scikit_learn_and_rescues_few_samples():
    rng = np.random.default_rng(5)
    X = rng.multivariate_normal(np.zeros(6), _cov(6), size=15)
    covariance = pytest.importorskip("sklearn.covariance")
    assert ledoit_wolf_shrinkage(X) == pytest.approx(covariance.ledoit_wolf_shrinkage(X), rel=1e-10)
    mon = MahalanobisMonitor().fit(X)
    np.testing.assert_allclose(mon.covariance_, covariance.ledoit_wolf(X)[0], rtol=1e-10)
    # 4 samples in 6 dimensions: singular without shrinkage, fine with it
    with pytest.raises(AnalysisInputError, match="singular"):
        MahalanobisMonitor(shrinkage=0.0).fit(X[:4])
    assert np.isfinite(MahalanobisMonitor().fit(X[:4]).score(X)).all()


def test_knn_cosine_hand_case_and_brute_force():
    train = np.array([[1.0, 0.0], [0.0, 2.0], [-1.0, 0.0]])
    mon = KNNCosineMonitor(k=2).fit(train)
    # (1, 1) is 45 degrees from the first two samples: distance 1 - 1/sqrt2 each
    assert mon.score([[3.0, 3.0]])[0] == pytest.approx(-(1 - 1 / np.sqrt(2)))
    rng = np.random.default_rng(6)
    T, Q = rng.normal(size=(60, 8)), rng.normal(size=(25, 8))
    got = KNNCosineMonitor(k=4, chunk=7).fit(T).score(Q)
    cos = (Q / np.linalg.norm(Q, axis=1, keepdims=True)) @ (T / np.linalg.norm(T, axis=1, keepdims=True)).T
    ref = -np.sort(1 - cos, axis=1)[:, :4].mean(1)
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    with pytest.raises(AnalysisInputError, match="zero vector"):
        mon.score([[0.0, 0.0]])
    with pytest.raises(AnalysisInputError, match="fitted on d=2"):
        mon.score(np.ones((1, 3)))
    with pytest.raises(AnalysisInputError, match="before scoring"):
        KNNCosineMonitor().score(train)


def test_softargmax_entropy_known_values():
    n, N, K = 3, 8, 4
    alpha = np.zeros((n, N, K))
    alpha[0] = 1 / N                      # uniform: entropy log N
    alpha[1, 2, :] = 1                    # one-hot: entropy 0
    alpha[2, :2, :2] = 0.5                # two keypoints split evenly (log 2), two one-hot (0)
    alpha[2, 5, 2:] = 1
    np.testing.assert_allclose(softargmax_entropy(alpha), [-np.log(N), 0.0, -np.log(2) / 2])
    with pytest.raises(AnalysisInputError, match="sum to 1"):
        softargmax_entropy(alpha * 0.5)
