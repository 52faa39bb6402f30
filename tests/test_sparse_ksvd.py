"""Batched K-SVD on planted ground truth, determinism, and degenerate inputs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from evidence.errors import UserError
from evidence.sparse import (KSVD, SparseInputError, atom_recovery, matching_pursuit, omp,
                             planted_problem, variance_explained)

D_, K_, k_ = 32, 64, 3


@pytest.fixture(scope="module")
def planted():
    train = planted_problem(8000, D_, K_, k_, noise_std=0.02, seed=0)
    held = planted_problem(2000, D_, K_, k_, noise_std=0.02, seed=100, D=train.D)
    return train, held


@pytest.fixture(scope="module")
def fitted(planted):
    train, _ = planted
    return KSVD(n_atoms=K_, nnz=k_, batch_size=1000, epochs=4, coder="mp", seed=0).fit(train.Z)


def test_recovers_planted_atoms_and_reaches_oracle_ve(planted, fitted):
    train, held = planted
    D = fitted.dictionary_
    assert D.shape == (D_, K_) and D.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(D.astype(np.float64), axis=0), 1.0, atol=1e-6)
    frac, best = atom_recovery(train.D, D, 0.95)
    assert frac >= 0.90, f"recovered {frac:.2%} of planted atoms"
    # oracle: the true dictionary, coded by the same coder (MP at the same k)
    oracle = variance_explained(held.Z, train.D, matching_pursuit(held.Z, train.D, k_))
    ve = fitted.score(held.Z)
    assert ve >= oracle - 0.02, (ve, oracle)
    # and VE is honest: no better than the true generative codes (noise floor)
    assert ve <= variance_explained(held.Z, train.D, (held.indices, held.values)) + 1e-9


def test_history_records_every_batch(fitted):
    h = fitted.history_
    assert len(h) == 4 * 8  # 8000 samples / 1000 per batch, 4 epochs
    assert [r["epoch"] for r in h] == [e for e in range(4) for _ in range(8)]
    assert all(r["n_samples"] == 1000 for r in h)
    assert {"ve", "n_unused", "n_duplicate", "n_reseeded", "seconds"} <= set(h[0])
    # learning happens: late batches explain much more than the first one
    assert np.mean([r["ve"] for r in h[-8:]]) > h[0]["ve"] + 0.1
    assert fitted.n_reseeded_ == sum(r["n_reseeded"] for r in h) == int(fitted.reseed_counts_.sum())


def test_same_seed_same_dictionary_other_seed_differs(planted):
    Z = planted[0].Z[:3000]
    a = KSVD(K_, k_, 1000, 2, seed=5).fit(Z)
    b = KSVD(K_, k_, 1000, 2, seed=5).fit(Z)
    c = KSVD(K_, k_, 1000, 2, seed=6).fit(Z)
    assert np.array_equal(a.dictionary_, b.dictionary_)
    assert [r["ve"] for r in a.history_] == [r["ve"] for r in b.history_]
    assert not np.array_equal(a.dictionary_, c.dictionary_)


def test_after_update_record_does_not_change_the_dictionary(planted):
    Z = planted[0].Z[:3000]
    a = KSVD(K_, k_, 1000, 2, seed=1).fit(Z)
    b = KSVD(K_, k_, 1000, 2, seed=1, record_after=True).fit(Z)
    assert np.array_equal(a.dictionary_, b.dictionary_)
    # the K-SVD step lowers the batch's own error: VE after >= VE before, every batch
    assert all(r["ve_after"] >= r["ve"] - 1e-6 for r in b.history_)
    assert "ve_after" not in a.history_[0]


def test_gauss_seidel_atom_groups_also_recover(planted):
    train, held = planted
    m = KSVD(K_, k_, 1000, 4, seed=0, atom_groups=4).fit(train.Z)
    assert atom_recovery(train.D, m.dictionary_)[0] >= 0.9
    oracle = variance_explained(held.Z, train.D, matching_pursuit(held.Z, train.D, k_))
    assert m.score(held.Z) >= oracle - 0.02


def test_omp_coder_fits_too(planted):
    train, held = planted
    m = KSVD(K_, k_, 1000, 3, coder="omp", seed=0).fit(train.Z[:6000])
    oracle = variance_explained(held.Z, train.D, omp(held.Z, train.D, k_))
    assert m.score(held.Z) >= oracle - 0.03
    idx, val = m.transform(held.Z[:10])
    assert idx.shape == (10, k_) and val.dtype == np.float32


def test_unused_and_duplicate_atoms_are_reseeded():
    # 4 tight clusters of directions cannot keep 16 distinct useful atoms: atoms that
    # end up unused or duplicated are re-seeded from the worst residuals
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((4, 10))
    Z = (centres[rng.integers(0, 4, 600)] * rng.uniform(0.5, 2, (600, 1))
         + 0.05 * rng.standard_normal((600, 10))).astype(np.float32)
    m = KSVD(16, 1, 200, 2, seed=0).fit(Z)
    h = m.history_
    assert sum(r["n_unused"] + r["n_duplicate"] for r in h) > 0
    assert m.n_reseeded_ > 0 and (m.reseed_counts_ > 0).sum() > 0
    assert np.isfinite(m.dictionary_).all()
    np.testing.assert_allclose(np.linalg.norm(m.dictionary_, axis=0), 1.0, atol=1e-5)


def test_degenerate_inputs_work_or_fail_clearly():
    rng = np.random.default_rng(1)
    Z = rng.standard_normal((50, 8)).astype(np.float32)
    # fewer samples than atoms: works, warns, fills with random unit atoms
    with pytest.warns(UserWarning, match="only 50 distinct non-zero rows for n_atoms=64"):
        m = KSVD(64, 2, 32, 1, seed=0).fit(Z)
    assert m.n_random_init_ == 14
    np.testing.assert_allclose(np.linalg.norm(m.dictionary_, axis=0), 1.0, atol=1e-5)
    # duplicate samples and zero rows: distinct init atoms only, finite result
    Zd = np.repeat(Z[:5], 40, axis=0)
    Zd[::7] = 0
    with pytest.warns(UserWarning, match="only 5 distinct"):
        m = KSVD(12, 2, 64, 2, seed=0).fit(Zd)
    assert np.isfinite(m.dictionary_).all()
    assert variance_explained(Zd, m.dictionary_, m.transform(Zd)) > 0.99  # 5 directions, 12 atoms
    # all-zero data: nothing to learn but no crash
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        m = KSVD(4, 1, 10, 1, seed=0).fit(np.zeros((20, 3), np.float32))
    assert np.isfinite(m.dictionary_).all()
    # NaN / bad shapes / bad parameters: clear errors naming the argument
    Zn = Z.copy()
    Zn[3, 2] = np.inf
    with pytest.raises(SparseInputError, match=r"Z: contains 1 non-finite value.*row=3, column=2"):
        KSVD(8, 2, 16, 1).fit(Zn)
    with pytest.raises(UserError, match=r"Z: expected a 2-D array"):
        KSVD(8, 2, 16, 1).fit(Z[0])
    with pytest.raises(ValueError, match=r"nnz: expected an integer <= 8, got 9"):
        KSVD(8, 9, 16, 1).fit(Z)
    with pytest.raises(SparseInputError, match=r"coder: expected one of 'mp', 'omp', got 'ista'"):
        KSVD(8, 2, 16, 1, coder="ista").fit(Z)
    with pytest.raises(SparseInputError, match=r"batch_size: expected an integer >= 1"):
        KSVD(8, 2, 0, 1).fit(Z)
    with pytest.raises(SparseInputError, match="not fitted"):
        KSVD(8, 2).transform(Z)
    fitted = KSVD(8, 2, 16, 1).fit(Z)
    with pytest.raises(SparseInputError, match=r"Z: expected shape \[n, d=8\], got \(3, 5\)"):
        fitted.transform(np.zeros((3, 5)))


def test_params_stored_as_given_and_fit_returns_self():
    m = KSVD(n_atoms=10, nnz=2, batch_size=7, epochs=1, coder="mp", seed=3)
    assert m.get_params()["batch_size"] == 7 and "KSVD(n_atoms=10" in repr(m)
    Z = np.random.default_rng(0).standard_normal((30, 5))
    assert m.fit(Z) is m
    assert m.n_features_in_ == 5 and m.dictionary_.dtype == np.float32


def test_batched_update_equals_the_per_atom_rank_one_step():
    # oracle: for every used atom j, the textbook K-SVD power step on its users w,
    # E = Z_w - D X_w + d_j x_jw, d_j <- E x_jw / ||E x_jw||, all from the same codes
    from evidence.sparse import densify
    from evidence.sparse.coding import _Coder
    from evidence.sparse.ksvd import _row_ss64

    P = planted_problem(3000, D_, K_, k_, noise_std=0.02, seed=7)
    rng = np.random.default_rng(0)
    D0 = P.D + 0.05 * rng.standard_normal(P.D.shape).astype(np.float32)
    D0 /= np.linalg.norm(D0, axis=0)
    m = KSVD(K_, k_, 3000, 1, seed=0)
    counts = np.zeros(K_, dtype=np.int64)
    D1, rec = m._step(P.Z, _row_ss64(P.Z), D0, k_, counts)
    assert rec["n_reseeded"] == 0  # every atom used, none duplicated: nothing replaced
    idx, val = _Coder(D0, k_, "mp", np.float32).encode(P.Z)
    X = densify(idx, val, K_).astype(np.float64)
    Z64, D64 = P.Z.astype(np.float64), D0.astype(np.float64)
    R = Z64 - X @ D64.T
    for j in range(K_):
        w = np.flatnonzero(X[:, j])
        E = R[w] + np.outer(X[w, j], D64[:, j])
        u = E.T @ X[w, j]
        np.testing.assert_allclose(D1[:, j], u / np.linalg.norm(u), atol=2e-5)
    # the recorded batch VE is the exact VE of those codes (before the update)
    assert rec["ve"] == pytest.approx(variance_explained(P.Z, D0, (idx, val)), abs=1e-6)


def test_code_products_equal_dense_products():
    from evidence.sparse import densify
    from evidence.sparse.ksvd import _PRODUCT_ROWS, _code_products

    P = planted_problem(_PRODUCT_ROWS + 900, D_, K_, k_, noise_std=0.02, seed=8)  # two row blocks
    idx, val = matching_pursuit(P.Z, P.D, k_)
    val[::5, -1] = 0  # padding slots contribute nothing
    ZtX, off, colsum = _code_products(idx, val, P.Z, K_)
    X = densify(idx, val, K_).astype(np.float64)
    Z64 = P.Z.astype(np.float64)
    np.testing.assert_allclose(ZtX, X.T @ Z64, rtol=0, atol=1e-4)
    G = X.T @ X
    np.fill_diagonal(G, 0.0)
    np.testing.assert_allclose(off, G, rtol=0, atol=1e-4)
    np.testing.assert_allclose(colsum, Z64.sum(axis=0), rtol=1e-12, atol=1e-9)


def test_reseeding_never_uses_a_zero_residual():
    # tiny batches that the dictionary reconstructs exactly: ||z||^2 - energy is round-off
    # there, and a zero residual must not become a 0/0 atom (found in review: 110 of 200
    # of these fits gave NaN atoms before the fix)
    for seed in range(60):
        rng = np.random.default_rng(seed)
        d = int(rng.integers(2, 6))
        Z = rng.standard_normal((6, d)).astype(np.float32)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # fewer rows than atoms
            m = KSVD(n_atoms=9, nnz=1, batch_size=6, epochs=1, seed=seed).fit(Z)
        assert np.isfinite(m.dictionary_).all(), seed
        np.testing.assert_allclose(np.linalg.norm(m.dictionary_, axis=0), 1.0, atol=1e-5)
