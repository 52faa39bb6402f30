"""Dictionary controls: PCA VE against closed forms, the random dictionary on planted data, the gain
formula, and per-group VE against a brute-force loop over :func:`evidence.sparse.variance_explained`."""

from __future__ import annotations

import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.dictionary_controls import (gain_over_baseline, grouped_variance_explained, pca_basis,
                                                   pca_variance_explained, random_dictionary_variance_explained,
                                                   residual_energy_ratio, unexplained_fraction)
from evidence.sparse import (KSVD, matching_pursuit, planted_problem, random_dictionary, residual_sq_norms,
                             variance_explained)


def test_data_of_exact_rank_is_fully_explained_from_rank_r_on():
    d, r = 12, 4
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.standard_normal((d, r)))[0]
    offset = rng.normal(size=d) * 5  # a mean far from 0: the centred PCA must remove it
    fit = rng.standard_normal((500, r)) @ basis.T + offset
    ev = rng.standard_normal((200, r)) @ basis.T + offset  # other tokens of the same affine subspace
    for rank in (r, r + 1, d, 50):
        assert pca_variance_explained(fit, ev, rank) == pytest.approx(1.0, abs=1e-10), rank
    assert pca_variance_explained(fit, ev, r - 1) < 0.95
    # without an offset the affine subspace needs one direction more
    assert pca_variance_explained(fit, ev, r, centred=False) < 0.999
    assert pca_variance_explained(fit, ev, r + 1, centred=False) == pytest.approx(1.0, abs=1e-10)
    V, mean = pca_basis(fit, 50)
    assert V.shape == (d, d) and np.allclose(V.T @ V, np.eye(d)) and np.allclose(mean, fit.mean(0))
    assert pca_basis(fit[:3], 50)[0].shape == (d, 2)  # a centred fit of 3 rows spans 2 directions at most


def test_a_planted_spectrum_gives_its_energy_share():
    n, d = 400, 6
    rng = np.random.default_rng(1)
    A = rng.standard_normal((n, d))
    # orthonormal columns spanning zero-mean columns are zero-mean: the centred and uncentred PCA then agree
    U = np.linalg.qr(A - A.mean(0))[0]
    Q = np.linalg.qr(rng.standard_normal((d, d)))[0]
    s = np.array([5.0, 3.0, 2.0, 1.0, 0.5, 0.25])
    Z = (U * s) @ Q.T
    assert np.allclose(Z.mean(0), 0, atol=1e-12)
    for k in range(1, d + 1):
        expected = (s[:k] ** 2).sum() / (s ** 2).sum()  # Eckart-Young: top-k singular values
        assert pca_variance_explained(Z, Z, k) == pytest.approx(expected, abs=1e-10), k
        assert pca_variance_explained(Z, Z, k, centred=False) == pytest.approx(expected, abs=1e-10), k
        # an offset moves the uncentred fit away, not the centred one
        assert pca_variance_explained(Z + 7.0, Z + 7.0, k) == pytest.approx(expected, abs=1e-9), k
    assert pca_variance_explained(Z + 7.0, Z + 7.0, 1, centred=False) < (s[0] ** 2) / (s ** 2).sum() - 0.1


def test_a_random_dictionary_explains_far_less_than_k_svd_on_planted_sparse_data():
    P = planted_problem(4000, 32, 48, 3, noise_std=0.02, seed=4)
    fit, held = P.Z[:3000], P.Z[3000:]
    D = KSVD(n_atoms=48, nnz=3, batch_size=1000, epochs=10, seed=0).fit(fit).dictionary_
    ve_ksvd = variance_explained(held, D, matching_pursuit(held, D, 3))
    oracle = variance_explained(held, P.D, matching_pursuit(held, P.D, 3))
    rand = random_dictionary_variance_explained(held, 48, 3, seed=7)
    assert oracle > 0.95 and ve_ksvd > 0.9
    assert rand < ve_ksvd - 0.3  # measured 0.41 against 0.94
    # on k-sparse data over 48 atoms, a rank-3 subspace explains even less than random atoms
    assert pca_variance_explained(fit, held, 3) < rand
    assert rand == random_dictionary_variance_explained(held, 48, 3, seed=7)  # seeded
    assert rand != random_dictionary_variance_explained(held, 48, 3, seed=8)
    omp = random_dictionary_variance_explained(held, 48, 3, seed=7, coder="omp")
    assert rand < omp < ve_ksvd  # OMP refits the coefficients on the same random atoms
    # the dictionary the docstring names, coded and scored independently
    R = random_dictionary(32, 48, 7)
    assert rand == pytest.approx(variance_explained(held, R, matching_pursuit(held, R, 3)), abs=1e-12)
    assert np.isnan(random_dictionary_variance_explained(np.ones((5, 32)), 48, 3, seed=0))
    with pytest.raises(AnalysisInputError, match="k: expected at most n_atoms=4"):
        random_dictionary_variance_explained(held, 4, 5, seed=0)


def test_the_gain_is_the_share_of_the_baselines_unexplained_variance():
    assert gain_over_baseline(0.986, 0.917) == pytest.approx((0.986 - 0.917) / 0.083)
    assert gain_over_baseline(0.95, 0.90) == pytest.approx(0.5)
    assert gain_over_baseline(1.0, 0.6) == pytest.approx(1.0)
    assert gain_over_baseline(0.6, 0.6) == 0.0
    assert gain_over_baseline(0.5, 0.75) == pytest.approx(-1.0)  # worse than the baseline
    assert gain_over_baseline(-0.5, 0.0) == pytest.approx(-0.5)
    for ve, base in ((1.0, 1.0), (0.9, 1.0), (0.9, 1 - 1e-12), (None, 0.5), (0.5, None), (np.nan, 0.5)):
        assert np.isnan(gain_over_baseline(ve, base)), (ve, base)
    assert gain_over_baseline(0.9, 1 - 1e-6) == pytest.approx((0.9 - (1 - 1e-6)) / 1e-6)  # above tol: defined
    with pytest.raises(AnalysisInputError, match="at most 1"):
        gain_over_baseline(1.5, 0.2)


def test_grouped_ve_equals_a_brute_force_loop_over_the_groups():
    P = planted_problem(900, 10, 20, 2, noise_std=0.1, seed=2)
    rng = np.random.default_rng(3)
    Z = P.Z + rng.normal(size=(1, 10)).astype(np.float32)  # a mean the groups must subtract
    groups = rng.integers(0, 4, size=900)
    groups[groups == 3] = 2  # group 3 left empty
    groups[0] = 4  # group 4: a single row, VE undefined
    codes = matching_pursuit(Z, P.D, 2)
    r = residual_sq_norms(Z, P.D, codes)
    ve, n = grouped_variance_explained(Z, r, groups, 6)
    np.testing.assert_array_equal(n, np.bincount(groups, minlength=6))
    for g in range(6):
        m = groups == g
        if m.sum() < 2:
            assert np.isnan(ve[g]), g
            continue
        brute = variance_explained(Z[m], P.D, (codes[0][m], codes[1][m]))
        assert ve[g] == pytest.approx(brute, abs=1e-10), g
    all_ve = variance_explained(Z, P.D, codes)
    assert unexplained_fraction(Z, r) == pytest.approx(1 - all_ve, abs=1e-10)
    zz = (Z.astype(np.float64) ** 2).sum(1)
    assert residual_energy_ratio(Z, r) == pytest.approx(np.mean(r / zz), rel=1e-12)
    Z0 = Z.copy()
    Z0[5] = 0  # a zero token has no energy ratio and is left out of the mean
    r0 = r.copy()
    r0[5] = 0
    assert residual_energy_ratio(Z0, r0) == pytest.approx(np.mean(np.delete(r / zz, 5)), rel=1e-12)


def test_bad_inputs_name_the_argument():
    Z = np.ones((4, 3))
    with pytest.raises(AnalysisInputError, match="rank: expected an integer >= 1"):
        pca_basis(Z, 0)
    with pytest.raises(AnalysisInputError, match="Z_eval: expected 3 columns"):
        pca_variance_explained(Z, np.ones((4, 2)), 1)
    with pytest.raises(AnalysisInputError, match="Z_fit: a centred PCA needs at least 2"):
        pca_basis(np.ones((1, 3)), 1)
    bad = Z.copy()
    bad[2, 1] = np.nan
    with pytest.raises(AnalysisInputError, match=r"Z_fit: contains NaN/inf, first at index \(2, 1\)"):
        pca_basis(bad, 1)
    with pytest.raises(AnalysisInputError, match=r"residual_sq: expected shape \[4\]"):
        grouped_variance_explained(Z, np.zeros(3), np.zeros(4, int), 1)
    with pytest.raises(AnalysisInputError, match=r"groups: expected ids in \[0, 2\)"):
        grouped_variance_explained(Z, np.zeros(4), np.array([0, 1, 2, 0]), 2)
    with pytest.raises(AnalysisInputError, match="non-negative"):
        unexplained_fraction(Z, -np.ones(4))
