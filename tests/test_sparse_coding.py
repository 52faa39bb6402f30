"""Sparse coding (MP, batch OMP) and helpers against independent oracles."""

from __future__ import annotations

import numpy as np
import pytest

from evidence.errors import UserError
from evidence.sparse import (SparseInputError, densify, matching_pursuit, merge_duplicates, omp,
                             random_dictionary, reconstruct, residual_sq_norms, sparse_encode,
                             variance_explained)


def _naive_mp(z, D, k):
    """Textbook MP on the explicit residual (no Gram trick), dense code [K]."""
    r = z.astype(np.float64).copy()
    x = np.zeros(D.shape[1])
    for _ in range(k):
        c = D.T @ r
        j = int(np.argmax(np.abs(c)))
        x[j] += c[j]
        r -= c[j] * D[:, j]
    return x


def _support(row):
    return set(np.flatnonzero(row).tolist())


def test_mp_on_orthonormal_dictionary_is_the_exact_top_k_projection():
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((24, 24)))
    Z = rng.standard_normal((200, 24))
    idx, val = matching_pursuit(Z, Q, 5)
    X = densify(idx, val, 24)
    C = Z @ Q  # exact coefficients in the orthonormal basis
    top = np.argsort(-np.abs(C), axis=1)[:, :5]
    expect = np.zeros_like(C)
    np.put_along_axis(expect, top, np.take_along_axis(C, top, axis=1), axis=1)
    np.testing.assert_allclose(X, expect, atol=1e-12)
    # and the reconstruction is the orthogonal projection onto those 5 atoms
    P = np.stack([Q[:, t] @ Q[:, t].T @ z for t, z in zip(top, Z)])
    np.testing.assert_allclose(reconstruct(Q, idx, val), P, atol=1e-12)


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-10), (np.float32, 2e-4)])
def test_mp_matches_textbook_residual_mp(dtype, tol):
    rng = np.random.default_rng(1)
    D = random_dictionary(20, 50, seed=3).astype(np.float64)
    Z = rng.standard_normal((300, 20))
    idx, val = matching_pursuit(Z.astype(dtype), D.astype(dtype), 6, chunk_size=64)
    assert idx.dtype == np.int64 and val.dtype == dtype and idx.shape == (300, 6)
    X = densify(idx, val, 50)
    ref = np.stack([_naive_mp(z, D, 6) for z in Z])
    if dtype == np.float64:
        np.testing.assert_allclose(X, ref, atol=tol)
    else:  # float32 round-off may flip a near-tie argmax in a few rows
        ok = np.abs(X - ref).max(axis=1) < tol
        assert ok.mean() > 0.97


def test_mp_rows_have_distinct_atoms_and_merged_repeats():
    # two nearly parallel atoms make MP re-select atoms: merge must keep the sum
    rng = np.random.default_rng(2)
    D = random_dictionary(8, 12, seed=5).astype(np.float64)
    D[:, 1] = D[:, 0] + 0.05 * D[:, 1]
    D /= np.linalg.norm(D, axis=0)
    Z = rng.standard_normal((400, 8))
    idx, val = matching_pursuit(Z, D, 6)
    s = np.sort(idx, axis=1)
    assert (s[:, 1:] != s[:, :-1]).all(), "indices of a row must be distinct"
    assert (val == 0).any(), "this dictionary should make MP pick an atom twice"
    X = densify(idx, val, 12)
    ref = np.stack([_naive_mp(z, D, 6) for z in Z])
    np.testing.assert_allclose(X, ref, atol=1e-10)


def test_merge_duplicates_by_hand():
    idx = np.array([[3, 1, 3, 0], [2, 2, 2, 2]])
    val = np.array([[1.0, 2.0, 0.5, 4.0], [1.0, 1.0, 1.0, 1.0]])
    i, v = merge_duplicates(idx, val, 10)
    assert i.tolist() == [[3, 1, 0, 2], [2, 0, 1, 3]]
    assert v.tolist() == [[1.5, 2.0, 4.0, 0.0], [4.0, 0.0, 0.0, 0.0]]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_omp_supports_and_coefficients_agree_with_sklearn(seed):
    from sklearn.linear_model import orthogonal_mp_gram

    rng = np.random.default_rng(seed)
    d, K, k = 20, 45, 6
    D = random_dictionary(d, K, seed=seed + 10).astype(np.float64)
    Z = rng.standard_normal((250, d))
    idx, val = omp(Z, D, k)
    ours = densify(idx, val, K)
    ref = orthogonal_mp_gram(D.T @ D, D.T @ Z.T, n_nonzero_coefs=k).T
    for a, b in zip(ours, ref):
        assert _support(a) == _support(b)
    np.testing.assert_allclose(ours, ref, atol=1e-9)
    # float32 path: same supports up to rare near ties
    idx32, val32 = omp(Z.astype(np.float32), D.astype(np.float32), k)
    o32 = densify(idx32, val32, K)
    agree = np.mean([_support(a) == _support(b) for a, b in zip(o32, ref)])
    assert agree >= 0.97


def test_omp_values_are_least_squares_on_the_support():
    rng = np.random.default_rng(4)
    D = random_dictionary(16, 40, seed=1).astype(np.float64)
    Z = rng.standard_normal((50, 16))
    idx, val = omp(Z, D, 5)
    for z, i, v in zip(Z, idx, val):
        coef, *_ = np.linalg.lstsq(D[:, i], z, rcond=None)
        np.testing.assert_allclose(v, coef, atol=1e-10)


def test_omp_recovers_exactly_sparse_signals_and_stops_early():
    D = random_dictionary(30, 60, seed=2).astype(np.float64)
    rng = np.random.default_rng(5)
    X = np.zeros((40, 60))
    for r in range(40):
        X[r, rng.choice(60, 3, replace=False)] = rng.uniform(1, 2, 3)
    Z = X @ D.T
    idx, val = omp(Z, D, 6)  # more slots than needed: the extra ones must be 0
    np.testing.assert_allclose(densify(idx, val, 60), X, atol=1e-9)
    assert ((val != 0).sum(axis=1) == 3).all()


def test_zero_rows_duplicates_and_tiny_inputs():
    D = random_dictionary(10, 20, seed=0)
    Z = np.zeros((3, 10), dtype=np.float32)
    Z[1] = D[:, 4] * 2.0
    for fn in (matching_pursuit, omp):
        idx, val = fn(Z, D, 4)
        assert not val[0].any(), "zero vector -> zero code"
        X = densify(idx, val, 20)
        np.testing.assert_allclose(X[1, 4], 2.0, rtol=1e-5)
        assert np.count_nonzero(np.abs(X[1]) > 1e-5) == 1
        s = np.sort(idx, axis=1)
        assert (s[:, 1:] != s[:, :-1]).all()
    # empty input is fine and keeps the [0, k] shape
    idx, val = matching_pursuit(np.zeros((0, 10), np.float32), D, 3)
    assert idx.shape == (0, 3) and val.shape == (0, 3)


def test_bad_inputs_raise_clear_errors():
    D = random_dictionary(10, 20, seed=0)
    Z = np.ones((4, 10), dtype=np.float32)
    Zn = Z.copy()
    Zn[2, 7] = np.nan
    with pytest.raises(SparseInputError, match=r"Z: contains 1 non-finite.*row=2, column=7"):
        matching_pursuit(Zn, D, 3)
    with pytest.raises(UserError, match=r"Z: expected shape \[n, d=10\], got \(4, 9\)"):
        omp(Z[:, :9], D, 3)
    with pytest.raises(ValueError, match=r"Z: expected a 2-D array"):
        matching_pursuit(Z[0], D, 3)
    with pytest.raises(SparseInputError, match=r"D: atoms \(columns\) must have unit L2 norm; column 0"):
        matching_pursuit(Z, D * 2, 3)
    with pytest.raises(SparseInputError, match=r"k: expected an integer <= 20, got 21"):
        matching_pursuit(Z, D, 21)
    with pytest.raises(SparseInputError, match=r"k: expected an integer >= 1"):
        omp(Z, D, 0)
    with pytest.raises(SparseInputError, match=r"dtype"):
        matching_pursuit(Z.astype(complex), D, 2)
    with pytest.raises(SparseInputError, match="coder"):
        sparse_encode(Z, D, 2, coder="lasso")


def test_variance_explained_closed_form_and_helpers():
    rng = np.random.default_rng(7)
    D = random_dictionary(12, 30, seed=4).astype(np.float64)
    Z = rng.standard_normal((80, 12))
    idx, val = matching_pursuit(Z, D, 4)
    X = densify(idx, val, 30)
    R = Z - X @ D.T
    expect = 1 - (R ** 2).sum() / ((Z - Z.mean(0)) ** 2).sum()
    assert variance_explained(Z, D, (idx, val)) == pytest.approx(expect, rel=1e-12)
    assert variance_explained(Z, D, X) == pytest.approx(expect, rel=1e-12)
    np.testing.assert_allclose(residual_sq_norms(Z, D, (idx, val)), (R ** 2).sum(1), rtol=1e-10)
    # the exact code of a noiseless sparse signal explains everything
    Zs = X @ D.T
    assert variance_explained(Zs, D, (idx, val)) == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(SparseInputError, match="zero variance"):
        variance_explained(np.ones((5, 12)), D, (idx[:5], val[:5]))
    with pytest.raises(SparseInputError, match=r"codes: expected 80 rows"):
        variance_explained(Z, D, (idx[:5], val[:5]))
    with pytest.raises(SparseInputError, match=r"indices must lie in \[0, 30\)"):
        densify(idx + 30, val, 30)


@pytest.mark.parametrize("coder", ["mp", "omp"])
def test_code_energy_gives_the_exact_residual_norms(coder):
    # ||z||^2 - energy must equal the explicitly formed ||z - D x||^2 (K-SVD reads its
    # residual norms this way instead of forming the residual)
    from evidence.sparse.coding import _Coder

    rng = np.random.default_rng(3)
    D = random_dictionary(24, 60, seed=3)
    Z = rng.standard_normal((700, 24)).astype(np.float32)
    Z[5] = 0  # a zero row: no energy, no residual
    idx, val, energy = _Coder(D, 5, coder, np.float32).encode(Z, 256, energy=True)
    plain = _Coder(D, 5, coder, np.float32).encode(Z, 256)
    assert np.array_equal(plain[0], idx) and np.array_equal(plain[1], val)
    exact = residual_sq_norms(Z, D, (idx, val))
    zz = np.einsum("ij,ij->i", Z.astype(np.float64), Z.astype(np.float64))
    np.testing.assert_allclose(zz - energy, exact, rtol=0, atol=2e-5 * zz.max())
    assert energy[5] == 0 and exact[5] == 0


def test_compiled_mp_kernel_gives_bitwise_the_numpy_codes():
    from evidence.sparse.coding import _Coder

    rng = np.random.default_rng(11)
    D = random_dictionary(48, 96, seed=11)
    Z = rng.standard_normal((1500, 48)).astype(np.float32)
    Z[7] = 0
    Z[9] = Z[8]
    # atoms 0 and 1 equal up to sign: |c| ties that must resolve to the smaller index
    D[:, 1] = -D[:, 0]
    fast = _Coder(D, 6, "mp", np.float32).encode(Z, 512, energy=True)
    slow = _Coder(D, 6, "mp", np.float32, compiled=False).encode(Z, 512, energy=True)
    assert _Coder(D, 6, "mp", np.float32)._mp_kernel is not None
    for a, b in zip(fast, slow):
        assert np.array_equal(a, b)
    assert (fast[0] == 0).any() and not (fast[0][fast[1] != 0] == 1).any()
