"""The torch backend of the sparse engine against the numpy + numba path (the oracle).

On the CPU the torch path forms the same correlations (one torch GEMM per chunk, the same
chunking) and the same MP update (product rounded, then subtracted), so its codes must be
the numpy path's bit for bit. K-SVD's torch update forms the residual in float32 where
the numpy path sums ``Z^T X - D (X^T X - diag)`` in float64: the dictionaries differ by
round-off only (measured min |cos| 0.9999992 between matched atoms after 2 epochs), so
the test asks for min |cos| >= 1 - 1e-5, a hundred times the round-off of one float32
update (~d * eps = 2e-5 relative, squared in 1 - cos) and far below the 1e-2 a single
differently-coded token would move an atom used by ~100 tokens.

On a GPU (skipped without CUDA) the GEMM sums in another order: a correlation moves by
at most ``d * eps * ||z||`` (384 x 6e-8 x ~3 = 7e-5 for planted rows of norm ~3), so the
values must agree within 1e-4 where the supports agree, and the supports must agree on
all but 0.1 % of the rows (a flip needs two correlations within 7e-5 of each other).
"""

from __future__ import annotations

import numpy as np
import pytest

from evidence.sparse import KSVD, SparseInputError, StreamingEncoder, matching_pursuit, planted_problem
from evidence.sparse.backend import resolve_backend
from evidence.sparse.torch_engine import TorchCoder, atom_update

torch = pytest.importorskip("torch")
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device: the GPU comparison needs one")

d, K, k = 64, 96, 6


@pytest.fixture(scope="module")
def planted():
    return planted_problem(3000, d, K, k, noise_std=0.01, seed=3)


def test_torch_mp_on_cpu_equals_numpy_codes_bit_for_bit(planted):
    # 3000 rows: three chunks of 1024 (the last one short) and one block
    a = matching_pursuit(planted.Z, planted.D, k, backend="numpy")
    b = matching_pursuit(planted.Z, planted.D, k, backend="torch", device="cpu")
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert a[1].dtype == b[1].dtype == np.float32 and b[0].dtype == np.int64


def test_torch_mp_recovers_planted_support_and_energy(planted):
    # an independent oracle: on a planted problem with small noise MP finds the planted atoms
    idx, val, en = TorchCoder(planted.D, k, "cpu").encode(planted.Z, energy=True)
    hit = np.mean([set(i[v != 0]) >= set(t) for i, v, t in zip(idx, val, planted.indices)])
    assert hit > 0.9
    # energy = sum of squared step coefficients = ||z||^2 - ||r||^2 (unit atoms)
    X = np.zeros((len(idx), K))
    np.put_along_axis(X, idx, val, axis=1)
    r = planted.Z.astype(np.float64) - X @ planted.D.T.astype(np.float64)
    np.testing.assert_allclose(en, (planted.Z.astype(np.float64) ** 2).sum(1) - (r ** 2).sum(1), rtol=1e-4)


def test_torch_mp_repeats_are_merged_like_numpy():
    # a highly coherent dictionary makes MP pick atoms again; both paths merge them the same way
    rng = np.random.default_rng(0)
    base = rng.standard_normal((8, 1))
    D = base + 0.3 * rng.standard_normal((8, 12))
    D = (D / np.linalg.norm(D, axis=0)).astype(np.float32)
    Z = rng.standard_normal((500, 8)).astype(np.float32)
    a = matching_pursuit(Z, D, 6, backend="numpy")
    b = matching_pursuit(Z, D, 6, backend="torch")
    assert (a[1] == 0).any()  # repeats happened and were padded
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_streaming_encoder_on_torch_equals_numpy(planted):
    def run(backend):
        enc = StreamingEncoder(planted.D, k, 2, store_codes=True, backend=backend, chunk_size=256)
        for s in range(0, 3000, 700):  # batches that straddle the chunks
            z = planted.Z[s:s + 700]
            enc.update(z, domain=np.arange(len(z)) % 2, image=np.arange(s, s + len(z)), patch=0)
        enc.finalize()
        return enc

    a, b = run("numpy"), run("torch")
    assert all(np.array_equal(x, y) for x, y in zip(a.codes(), b.codes()))
    assert np.array_equal(a.counts, b.counts) and np.array_equal(a.top_position, b.top_position)


def test_atom_update_matches_the_rank1_ksvd_step_by_brute_force(planted):
    # oracle: each atom's rank-1 step computed alone from its explicit error matrix E_j
    Z, D = planted.Z[:400], planted.D
    idx, val = matching_pursuit(Z, D, k)
    X = np.zeros((len(Z), K))
    np.put_along_axis(X, idx, val, axis=1)
    used = (X != 0).any(axis=0)
    D_new, v_new = atom_update(Z, idx, val, D, used, "cpu", codes=True)
    R = Z - X @ D.T
    for j in np.flatnonzero(used)[:20]:
        w = X[:, j] != 0
        E = R[w] + np.outer(X[w, j], D[:, j])
        u = E.T @ X[w, j]
        dj = u / np.linalg.norm(u)
        np.testing.assert_allclose(D_new[:, j], dj, atol=2e-5)
        rows, slots = np.nonzero((idx == j) & (val != 0))
        np.testing.assert_allclose(v_new[rows, slots], (E @ dj)[np.searchsorted(np.flatnonzero(w), rows)],
                                   atol=1e-4)
    np.testing.assert_array_equal(D_new[:, ~used], D[:, ~used])  # unused atoms keep their direction


def test_ksvd_torch_on_cpu_matches_numpy_dictionary():
    P = planted_problem(6000, d, K, k, noise_std=0.01, seed=5)
    kw = dict(n_atoms=K, nnz=k, batch_size=1000, epochs=3, seed=0, record_after=True)
    a = KSVD(**kw).fit(P.Z)
    b = KSVD(**kw, backend="torch", device="cpu").fit(P.Z)
    assert a.backend_ == "numpy" and b.backend_ == "torch"
    cos = np.abs(np.einsum("ij,ij->j", a.dictionary_.astype(np.float64), b.dictionary_.astype(np.float64)))
    assert cos.min() >= 1 - 1e-5
    np.testing.assert_array_equal(a.reseed_counts_, b.reseed_counts_)
    for ha, hb in zip(a.history_, b.history_):
        assert abs(ha["ve"] - hb["ve"]) < 1e-6 and abs(ha["ve_after"] - hb["ve_after"]) < 1e-6
    ia, va = a.transform(P.Z[:1000])
    ib, vb = b.transform(P.Z[:1000])
    assert np.mean([set(x) == set(y) for x, y in zip(ia, ib)]) > 0.999


def test_auto_backend_keeps_the_numpy_path_on_cpu_and_refuses_torch_omp():
    from evidence.sparse import DEFAULT_CHUNK, torch_engine

    assert torch_engine.DEFAULT_CHUNK == DEFAULT_CHUNK  # same default chunks: same codes
    assert resolve_backend("auto", "cpu") == "numpy"
    assert resolve_backend("auto", "cuda:0") == "torch"
    assert resolve_backend("auto", "cuda", "omp") == "numpy"
    assert resolve_backend("auto", "cuda", "mp", np.float64) == "numpy"
    with pytest.raises(SparseInputError, match="float32 matching pursuit only"):
        resolve_backend("torch", "cpu", "omp")
    with pytest.raises(SparseInputError, match="backend: expected one of auto, numpy, torch"):
        KSVD(n_atoms=4, nnz=2, backend="jax").fit(np.eye(8, dtype=np.float32))
    with pytest.raises(SparseInputError, match="device: expected cpu, cuda or cuda:N"):
        matching_pursuit(np.eye(4, dtype=np.float32), np.eye(4, dtype=np.float32), 1, device="auto")


@cuda
def test_torch_mp_on_cuda_matches_numpy_within_round_off():
    P = planted_problem(20_000, 384, 512, 8, noise_std=0.01, seed=1)
    a = matching_pursuit(P.Z, P.D, 8, backend="numpy")
    b = matching_pursuit(P.Z, P.D, 8, device="cuda")  # auto -> torch on CUDA
    same = np.array([set(x) == set(y) for x, y in zip(a[0], b[0])])
    assert same.mean() >= 0.999
    order_a, order_b = np.argsort(a[0][same], 1), np.argsort(b[0][same], 1)
    va = np.take_along_axis(a[1][same], order_a, 1)
    vb = np.take_along_axis(b[1][same], order_b, 1)
    np.testing.assert_allclose(va, vb, atol=1e-4)


@cuda
def test_ksvd_on_cuda_matches_numpy_dictionary():
    P = planted_problem(30_000, 384, 512, 8, noise_std=0.01, seed=2)
    kw = dict(n_atoms=512, nnz=8, batch_size=8192, epochs=3, seed=0)
    a = KSVD(**kw).fit(P.Z)
    b = KSVD(**kw, device="cuda").fit(P.Z)
    assert b.backend_ == "torch"
    cos = np.abs(np.einsum("ij,ij->j", a.dictionary_.astype(np.float64), b.dictionary_.astype(np.float64)))
    assert np.mean(cos > 1 - 1e-4) >= 0.99


def test_ksvd_runner_with_backend_torch_on_cpu_matches_the_default(tmp_path):
    # the config way to force the torch path on the CPU (ksvd.backend: torch), end to end
    from evidence.config import config_from_dict
    from evidence.errors import ConfigError
    from evidence.runners.ksvd import KSVDRunner

    from conftest import stage_context

    P = planted_problem(1500, 24, 32, 3, noise_std=0.02, seed=1)
    n = P.Z.shape[0]
    up = tmp_path / "embeddings"
    up.mkdir()
    np.savez(up / "pool.npz", Z=P.Z, is_cls=np.arange(n) % 5 == 0, image=np.arange(n) // 5,
             patch=np.where(np.arange(n) % 5 == 0, -1, np.arange(n) % 5), domain=(np.arange(n) // 5) % 2,
             domains=np.array(["xplane", "ges"]), row_ids=np.array([f"r{i}" for i in range(n // 5)]))

    def run(name, **over):
        sec = {"n_atoms": 32, "nnz": 3, "batch_size": 500, "epochs": 3, **over}
        cfg = config_from_dict({"run": {"stages": ["ksvd"], "device": "cpu"}, "ksvd": sec})
        ctx = stage_context(tmp_path, "ksvd", cfg, {"embeddings": up}, name=name)
        ctx.out_dir.mkdir(parents=True, exist_ok=True)
        KSVDRunner().run(ctx)
        return np.load(ctx.out_dir / "dictionary.npy")

    a, b = run("numpy"), run("torch", backend="torch")
    assert np.abs(np.einsum("ij,ij->j", a.astype(np.float64), b.astype(np.float64))).min() >= 1 - 1e-5
    with pytest.raises(ConfigError, match="ksvd.backend: torch implements matching pursuit only"):
        config_from_dict({"run": {"stages": ["ksvd"]}, "ksvd": {"backend": "torch", "coder": "omp"}})
