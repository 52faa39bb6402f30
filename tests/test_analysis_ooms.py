import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import approx_fprime, minimize

from evidence.analysis import AnalysisInputError
from evidence.analysis.ooms import fit_constrained_l1_logreg, kkt_violation, lambda_path, predict_proba
from evidence.analysis.qualification import planted_logreg


def _objective(theta, A, y, lam):
    """The objective written the naive way (float64 is enough at these margins)."""
    z = theta[0] + A @ theta[1:]
    p = 1 / (1 + np.exp(-z))
    return -np.sum(y * np.log(p) + (1 - y) * np.log(1 - p)) + lam * theta[1:].sum()


def _noisy_problem(seed, n=400, K=10):
    rng = np.random.default_rng(seed)
    A = (rng.random((n, K)) < 0.3).astype(float)
    z = -1.0 + A @ np.r_[2.0, 1.0, 0.5, np.zeros(K - 3)] + rng.normal(0, 0.5, n)
    y = (rng.random(n) < 1 / (1 + np.exp(-z))).astype(int)
    return A, y


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("lam", [0.0, 2.0, 15.0])
def test_kkt_conditions_on_random_problems(seed, lam):
    A, y = _noisy_problem(seed)
    b, beta, info = fit_constrained_l1_logreg(A, y, lam)
    assert b <= 0 and (beta >= 0).all() and info["success"]
    # gradient by finite differences of the naive objective: independent of the fit's own gradient
    theta = np.r_[b, beta]
    g = approx_fprime(theta, _objective, 1e-6, A, y.astype(float), lam)
    tol = 1e-3  # finite-difference accuracy, in summed log-loss per unit weight (n = 400)
    at_zero = beta == 0
    assert (g[1:][at_zero] >= -tol).all()            # beta_j = 0: gradient_j + lam >= 0
    assert np.abs(g[1:][~at_zero]).max(initial=0) < tol  # beta_j > 0: gradient_j + lam = 0
    assert (g[0] <= tol) if b == 0 else abs(g[0]) < tol
    assert info["kkt_violation"] < 1e-5 and info["kkt_violation_per_sample"] < 1e-7


@pytest.mark.parametrize("lam", [0.0, 5.0])
def test_agrees_with_a_plain_scipy_reference_fit(lam):
    A, y = _noisy_problem(7, n=300, K=6)
    b, beta, info = fit_constrained_l1_logreg(A, y, lam)
    ref = minimize(_objective, np.zeros(7), args=(A, y, lam), method="SLSQP",
                   bounds=[(None, 0)] + [(0, None)] * 6, options={"ftol": 1e-12, "maxiter": 1000})
    assert ref.success
    assert info["objective"] <= ref.fun + 1e-7
    np.testing.assert_allclose(np.r_[b, beta], ref.x, atol=2e-3)


@pytest.mark.parametrize("seed", range(3))
def test_planted_sparse_signal_is_recovered(seed):
    pl = planted_logreg(n=3000, K=40, n_true=4, seed=seed)
    b, beta, info = fit_constrained_l1_logreg(pl.A, pl.y, 40.0)
    assert np.array_equal(info["selected"], pl.support)
    assert info["lam_per_sample"] == pytest.approx(40 / 3000)


def test_huge_lambda_selects_nothing_and_leaves_the_intercept_fit():
    A, y = _noisy_problem(1)
    b, beta, info = fit_constrained_l1_logreg(A, y, 1e9)
    assert info["n_selected"] == 0 and (beta == 0).all()
    p = y.mean()
    assert b == pytest.approx(min(0.0, np.log(p / (1 - p))), abs=1e-6)


def test_large_margins_stay_finite_without_overflow():
    # feature 0 separates the classes perfectly: the optimum pushes margins far out
    A, y = _noisy_problem(2, n=500)
    y = A[:, 0].astype(int)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b, beta, info = fit_constrained_l1_logreg(A * 1.0, y, 1.0)
        # a start with margins of +-800 (exp overflows float64 there) must not break the fit either
        far = fit_constrained_l1_logreg(A, y, 1.0, init=(-800.0, np.r_[1600.0, np.zeros(A.shape[1] - 1)]))
    assert np.isfinite(info["objective"]) and beta[0] > 5 and b < -5
    assert info["kkt_violation"] < 1e-4
    assert far[2]["objective"] == pytest.approx(info["objective"], rel=1e-6)


def test_kkt_violation_hand_cases():
    # theta = (b, beta_0, beta_1); gradients of the full objective
    assert kkt_violation(np.array([0.0, -2.0, 0.0]), np.array([-1.0, 0.0, 1.0])) == 2.0  # beta_0 at 0, wants up
    assert kkt_violation(np.array([0.0, 3.0, 0.0]), np.array([-1.0, 0.0, 1.0])) == 0.0   # at 0, pushed down: fine
    assert kkt_violation(np.array([0.0, 0.0, -0.5]), np.array([-1.0, 0.0, 1.0])) == 0.5  # interior: must be 0
    assert kkt_violation(np.array([-4.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])) == 0.0   # b = 0, would rise: blocked
    assert kkt_violation(np.array([0.25, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])) == 0.25  # b = 0, lowering b would help


def test_sparse_input_bool_input_and_warm_start_give_the_same_fit():
    A, y = _noisy_problem(3)
    b1, beta1, _ = fit_constrained_l1_logreg(A, y, 3.0)
    b2, beta2, _ = fit_constrained_l1_logreg(sp.csr_matrix(A), y, 3.0)
    b3, beta3, info3 = fit_constrained_l1_logreg(A.astype(bool), y.astype(bool), 3.0, init=(b1, beta1))
    np.testing.assert_allclose(np.r_[b2, beta2], np.r_[b1, beta1], atol=1e-6)
    np.testing.assert_allclose(np.r_[b3, beta3], np.r_[b1, beta1], atol=1e-6)
    assert info3["n_iter"] <= 2  # warm start at the optimum
    np.testing.assert_allclose(predict_proba(A, b1, beta1), 1 / (1 + np.exp(-(b1 + A @ beta1))))


def test_lambda_path_keeps_the_given_order_and_matches_cold_fits():
    A, y = _noisy_problem(4)
    lams = [1.0, 30.0, 0.1, 5.0]
    path = lambda_path(A, y, lams)
    assert [p.lam for p in path] == lams
    for p in path:
        b, beta, _ = fit_constrained_l1_logreg(A, y, p.lam)
        np.testing.assert_allclose(np.r_[p.b, p.beta], np.r_[b, beta], atol=1e-4)
    n_sel = [p.info["n_selected"] for p in sorted(path, key=lambda p: p.lam)]
    assert n_sel == sorted(n_sel, reverse=True)


@pytest.mark.parametrize("A, y, lam, match", [
    (np.ones((3, 2)), [1, 1, 1], 1.0, "both in-scope"),
    (np.array([[0, 1], [1, 0.5], [0, 0]]), [1, 0, 1], 1.0, "binary support"),
    (np.array([[0, 1], [1, np.nan], [0, 0]]), [1, 0, 1], 1.0, "NaN"),
    (np.ones((3, 2)), [1, 0], 1.0, "3 labels"),
    (np.ones((3, 2)), [1, 0, 1], -1.0, "lam"),
    (np.ones((3, 2)), [1, 0, 2], 1.0, "binary labels"),
])
def test_errors(A, y, lam, match):
    with pytest.raises(AnalysisInputError, match=match):
        fit_constrained_l1_logreg(A, y, lam)


# ----------------------------------------------------------------------------- content enrichment


def _brute_force_p(N: int, C: int, n: int, x: int) -> float:
    """P(at least x contentful) over every n-subset of N atoms of which the first C are contentful."""
    from itertools import combinations

    hits = total = 0
    for sub in combinations(range(N), n):
        total += 1
        hits += sum(j < C for j in sub) >= x
    return hits / total


@pytest.mark.parametrize("N", [1, 4, 7, 9])
def test_hypergeometric_p_matches_a_brute_force_enumeration_of_subsets(N):
    from evidence.analysis.enrichment import content_enrichment, hypergeom_sf_at_least

    for C in range(N + 1):
        for n in range(N + 1):
            for x in range(max(0, n - (N - C)), min(n, C) + 1):
                want = _brute_force_p(N, C, n, x)
                assert hypergeom_sf_at_least(x, N, C, n) == pytest.approx(want, abs=1e-12), (N, C, n, x)
                # the same through the masks: x contentful and n - x stylistic atoms selected,
                # two unclassified atoms beside them that must not count
                con = np.r_[np.arange(N) < C, False, False]
                cls = np.r_[np.ones(N, bool), False, False]
                sel = np.zeros(N + 2, bool)
                sel[:x] = True
                sel[C:C + n - x] = True
                sel[N] = True
                e = content_enrichment(sel, con, cls)
                assert (e.n_classified, e.n_contentful, e.n_selected, e.n_selected_contentful) == (N, C, n, x)
                assert e.n_selected_unclassified == 1
                assert e.p_value == pytest.approx(want, abs=1e-12)


def test_enrichment_of_a_planted_selection():
    import math

    from evidence.analysis.enrichment import content_enrichment

    # 40 atoms: 30 classified (15 contentful, 15 stylistic), 10 inactive; the selection holds
    # 8 contentful, 2 stylistic and 2 inactive atoms
    cls = np.r_[np.ones(30, bool), np.zeros(10, bool)]
    con = np.r_[np.ones(15, bool), np.zeros(25, bool)]
    sel = np.zeros(40, bool)
    sel[[0, 2, 4, 6, 8, 10, 12, 14, 20, 21, 33, 39]] = True
    e = content_enrichment(sel, con, cls)
    assert (e.n_selected, e.n_selected_contentful, e.n_selected_unclassified) == (10, 8, 2)
    assert e.base_rate == 0.5 and e.fraction == 0.8 and e.enrichment == pytest.approx(1.6)
    closed = sum(math.comb(15, k) * math.comb(15, 10 - k) for k in range(8, 11)) / math.comb(30, 10)
    assert e.p_value == pytest.approx(closed, rel=1e-12)
    # a selection at the base rate is no enrichment; one all stylistic is depleted (p = 1)
    sel2 = np.zeros(40, bool)
    sel2[[0, 1, 2, 20, 21, 22]] = True
    e2 = content_enrichment(sel2, con, cls)
    assert e2.enrichment == pytest.approx(1.0) and 0.5 < e2.p_value < 1
    assert content_enrichment(np.arange(40) >= 15, con, cls).p_value == 1.0


def test_the_monitor_fit_selects_the_planted_contentful_atoms_and_the_test_sees_it():
    import math

    from evidence.analysis.enrichment import content_enrichment

    # the signal is planted on 6 of 20 contentful atoms out of 40 classified: a fit that recovers
    # it is strongly enriched; the unpenalised fit selects nearly everything, near the base rate
    pl = planted_logreg(n=4000, K=40, n_true=6, seed=3)
    con = pl.support.copy()
    con[np.flatnonzero(~pl.support)[:14]] = True
    cls = np.ones(40, bool)
    path = lambda_path(pl.A, pl.y, [40.0, 0.0])
    e = content_enrichment(path[0].info["selected"], con, cls)
    assert np.array_equal(path[0].info["selected"], pl.support)
    assert e.fraction == 1.0 and e.enrichment == pytest.approx(2.0)
    # all 6 drawn from the 20 contentful of 40: C(20, 6) / C(40, 6), about 0.0101
    assert e.p_value == pytest.approx(math.comb(20, 6) / math.comb(40, 6), rel=1e-12)
    e0 = content_enrichment(path[1].info["selected"], con, cls)
    assert e0.n_selected > 20 and abs(e0.enrichment - 1) < 0.5 and e0.p_value > e.p_value


def test_no_atom_selected_is_well_defined():
    from evidence.analysis.enrichment import content_enrichment

    cls = np.r_[np.ones(6, bool), False]
    con = np.r_[np.ones(3, bool), np.zeros(4, bool)]
    e = content_enrichment(np.zeros(7, bool), con, cls)
    assert (e.n_selected, e.fraction, e.enrichment, e.p_value, e.base_rate) == (0, None, None, 1.0, 0.5)
    # only an unclassified atom selected: nothing was drawn from the population either
    e = content_enrichment(np.r_[np.zeros(6, bool), True], con, cls)
    assert (e.n_selected, e.n_selected_unclassified, e.fraction, e.p_value) == (0, 1, None, 1.0)
    # no contentful atom at all: the base rate is 0 and the ratio undefined
    e = content_enrichment(np.r_[True, np.zeros(6, bool)], np.zeros(7, bool), cls)
    assert (e.base_rate, e.fraction, e.enrichment, e.p_value) == (0.0, 0.0, None, 1.0)
    # no classified atom: no base rate
    e = content_enrichment(np.zeros(7, bool), np.zeros(7, bool), np.zeros(7, bool))
    assert (e.base_rate, e.p_value) == (None, 1.0)


@pytest.mark.parametrize("sel, con, cls, match", [
    ([True, False], [True, False], [True], "expected 1 entries"),
    ([True, False], [True, True], [True, False], "atom 1 is contentful but not classified"),
    ([0.5, 0.0], [True, False], [True, True], "boolean mask"),
    ([2, 0], [True, False], [True, True], "0/1"),
])
def test_enrichment_errors(sel, con, cls, match):
    from evidence.analysis.enrichment import content_enrichment

    with pytest.raises(AnalysisInputError, match=match):
        content_enrichment(np.array(sel), np.array(con), np.array(cls))
