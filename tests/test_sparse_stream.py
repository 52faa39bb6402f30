"""Streaming encoder: exact equality with the in-memory encode and brute-force statistics."""

from __future__ import annotations

import numpy as np
import pytest

from evidence.sparse import (SparseInputError, StreamingEncoder, densify, matching_pursuit, omp,
                             planted_problem)

N, D_, K_, k_ = 3000, 24, 40, 4


@pytest.fixture(scope="module")
def data():
    P = planted_problem(N, D_, K_, k_, noise_std=0.05, seed=3)
    rng = np.random.default_rng(9)
    return P, rng.integers(0, 3, N), np.arange(N) // 5, np.arange(N) % 5


def _stream(enc, Z, dom, img, pat, seed=0):
    """Feed in random batch sizes (1 .. 700, crossing chunk boundaries)."""
    rng = np.random.default_rng(seed)
    s = 0
    while s < len(Z):
        e = min(len(Z), s + int(rng.integers(1, 700)))
        enc.update(Z[s:e], domain=dom[s:e], image=img[s:e], patch=pat[s:e])
        s = e
    return enc.finalize()


def _brute_top(X, t, by_abs=False):
    """Per atom: stream positions of the t largest non-zero coefficients (ties -> earlier)."""
    out = []
    for j in range(X.shape[1]):
        col = np.abs(X[:, j]) if by_abs else X[:, j]
        cand = np.flatnonzero(X[:, j] != 0)
        out.append(cand[np.lexsort((cand, -col[cand].astype(np.float64)))][:t])
    return out


@pytest.mark.parametrize("coder", ["mp", "omp"])
def test_streamed_codes_equal_in_memory_codes_exactly(data, coder):
    P, dom, img, pat = data
    enc = _stream(StreamingEncoder(P.D, k_, ["a", "b", "c"], coder=coder, store_codes=True, chunk_size=128),
                  P.Z, dom, img, pat)
    fn = matching_pursuit if coder == "mp" else omp
    idx, val = fn(P.Z, P.D, k_, chunk_size=128)
    ci, cv = enc.codes()
    assert np.array_equal(ci, idx) and np.array_equal(cv, val)
    assert enc.n_tokens == N


def test_statistics_equal_brute_force(data):
    P, dom, img, pat = data
    enc = _stream(StreamingEncoder(P.D, k_, ["a", "b", "c"], top_k=3), P.Z, dom, img, pat, seed=1)
    X = densify(*matching_pursuit(P.Z, P.D, k_), K_).astype(np.float64)
    assert enc.tokens_per_domain.tolist() == [int((dom == s).sum()) for s in range(3)]
    counts = np.stack([np.count_nonzero(X[dom == s], axis=0) for s in range(3)])
    assert np.array_equal(enc.counts, counts)
    np.testing.assert_allclose(enc.abs_sums, np.stack([np.abs(X[dom == s]).sum(0) for s in range(3)]),
                               rtol=1e-12)
    np.testing.assert_allclose(enc.rates(), counts / enc.tokens_per_domain[:, None])
    np.testing.assert_allclose(enc.mean_abs(), np.abs(X).mean(0), rtol=1e-12)
    for j, pos in enumerate(_brute_top(X, 3)):
        got = enc.top_position[j]
        assert np.array_equal(got[got >= 0], pos)
        np.testing.assert_array_equal(enc.top_values[j, :len(pos)], X[pos, j].astype(np.float32))
        assert np.array_equal(enc.top_image[j, :len(pos)], img[pos])
        assert np.array_equal(enc.top_patch[j, :len(pos)], pat[pos])
        assert np.array_equal(enc.top_domain[j, :len(pos)], dom[pos])
    stats = enc.statistics()
    assert stats["counts"] is enc.counts and int(stats["n_tokens"]) == N


def test_top_by_abs_and_ties_keep_the_earlier_token():
    D = np.eye(4, dtype=np.float32)
    Z = np.array([[1, 0, 0, 0], [-3, 0, 0, 0], [2, 0, 0, 0], [2, 0, 0, 0], [0, 1, 0, 0]], np.float32)
    enc = StreamingEncoder(D, 1, 1, top_k=2, top_by="abs")
    for i in range(5):  # one token per batch
        enc.update(Z[i:i + 1], domain=0, image=10 + i, patch=i)
    enc.finalize()
    assert enc.top_position[0].tolist() == [1, 2]  # |-3|, then the first of the two 2s
    assert enc.top_values[0].tolist() == [3.0, 2.0]
    assert enc.top_image[0].tolist() == [11, 12]
    assert enc.top_position[1].tolist() == [4, -1] and enc.top_position[2].tolist() == [-1, -1]
    enc = StreamingEncoder(D, 1, 1, top_k=2, top_by="value").consume([(Z, 0, np.arange(5), 0)])
    assert enc.top_position[0].tolist() == [2, 3]


def test_compact_storage_option(data):
    P, dom, img, pat = data
    enc = StreamingEncoder(P.D, k_, 3, store_codes=True, index_dtype="uint16", value_dtype="float16",
                           block_tokens=1000)
    enc.consume({"Z": P.Z[s:s + 256], "domain": dom[s:s + 256], "image": img[s:s + 256],
                 "patch": pat[s:s + 256]} for s in range(0, N, 256))
    ci, cv = enc.codes()
    idx, val = matching_pursuit(P.Z, P.D, k_)
    assert ci.dtype == np.uint16 and cv.dtype == np.float16
    assert np.array_equal(ci.astype(np.int64), idx)
    assert np.array_equal(cv, val.astype(np.float16))
    assert ci.nbytes + cv.nbytes == N * k_ * 4  # k indices + k values, 2 bytes each
    # statistics use the float32 coefficients, not the rounded storage
    X = densify(idx, val, K_)
    assert enc.top_values.max() == X.max()


def test_memory_does_not_grow_without_stored_codes(data):
    P, dom, img, pat = data
    enc = StreamingEncoder(P.D, k_, 3)
    sizes = []
    for rep in range(3):
        enc.update(P.Z, domain=dom, image=img, patch=pat)
        sizes.append(sum(a.nbytes for a in vars(enc).values() if isinstance(a, np.ndarray)))
    assert sizes[0] == sizes[1] == sizes[2] and enc._blocks == []
    with pytest.raises(SparseInputError, match="store_codes=False"):
        enc.finalize().codes()


def test_bad_stream_input_is_refused(data):
    P, dom, img, pat = data
    enc = StreamingEncoder(P.D, k_, ["x", "y"])
    with pytest.raises(SparseInputError, match=r"domain: expected ids in \[0, 2\) \(x, y\), got 2 at row 0"):
        enc.update(P.Z[:3], domain=2, image=0, patch=0)
    with pytest.raises(SparseInputError, match=r"image: expected a scalar or an array of shape \[3\]"):
        enc.update(P.Z[:3], domain=0, image=np.arange(4), patch=0)
    with pytest.raises(SparseInputError, match=r"Z: expected shape \[n, d=24\]"):
        enc.update(P.Z[:3, :5], domain=0, image=0, patch=0)
    bad = P.Z[:3].copy()
    bad[1, 1] = np.nan
    with pytest.raises(SparseInputError, match="non-finite"):
        enc.update(bad, domain=0, image=0, patch=0)
    with pytest.raises(SparseInputError, match="batch 0: expected keys"):
        enc.consume([{"Z": P.Z[:2]}])
    with pytest.raises(SparseInputError, match="uint16 holds at most 65536 atoms"):
        StreamingEncoder(_unit(2, 65537), 1, index_dtype="uint16")
    big = StreamingEncoder(np.eye(3, dtype=np.float32), 1, store_codes=True, value_dtype="float16")
    with pytest.raises(SparseInputError, match="float16 cannot hold"):
        big.update(np.array([[1e6, 0, 0]], np.float32), domain=0, image=0, patch=0)
        big.finalize()
    done = StreamingEncoder(P.D, k_).finalize()
    with pytest.raises(SparseInputError, match="finalized"):
        done.update(P.Z[:1], domain=0, image=0, patch=0)


def _unit(d, K):
    D = np.random.default_rng(0).standard_normal((d, K)).astype(np.float32)
    return D / np.linalg.norm(D, axis=0)


@pytest.mark.parametrize("coder", ["mp", "omp"])
def test_codes_do_not_depend_on_worker_threads_or_stream_batching(data, coder):
    from evidence.sparse.coding import _Coder

    P, dom, img, pat = data
    ref = _Coder(P.D, k_, coder, np.float32, threads=1).encode(P.Z, 1024)
    for threads in (2, 3):
        got = _Coder(P.D, k_, coder, np.float32, threads=threads).encode(P.Z, 1024)
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    # default chunk size (threaded path) through the stream, random batch sizes
    enc = _stream(StreamingEncoder(P.D, k_, 3, coder=coder, store_codes=True), P.Z, dom, img, pat, seed=4)
    ci, cv = enc.codes()
    assert np.array_equal(ci, ref[0]) and np.array_equal(cv, ref[1])
