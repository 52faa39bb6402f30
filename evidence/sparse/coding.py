"""Sparse coding against a fixed dictionary: matching pursuit, batch OMP, helpers.

Conventions (shared by the whole :mod:`evidence.sparse` package):

* samples are rows: ``Z`` is ``[n, d]``; the dictionary ``D`` is ``[d, K]`` with
  unit-norm columns (atoms); the reconstruction of row ``i`` is ``D @ x_i``;
* a sparse code is the pair ``(indices [n, k] int64, values [n, k] float)``: row ``i``
  is ``sum_t values[i, t] * D[:, indices[i, t]]``. The indices of a row are distinct;
  a row that needs fewer than ``k`` atoms is padded with unused atom indices and
  value exactly ``0``, so the *support* of a row is ``indices[values != 0]``;
* computation dtype: float64 when both ``Z`` and ``D`` are float64, else float32
  (the paper scale runs in float32; the small triangular solves of OMP always run
  in float64 because they are where round-off hurts);
* rows are processed in fixed chunks of ``chunk_size`` rows counted from the first
  row (one GEMM per chunk; the k coding steps, which touch only their own row, run
  afterwards in worker threads on disjoint row ranges, which changes no result), so a row's
  code depends only on the row, the dictionary and its chunk's position;
  :class:`evidence.sparse.stream.StreamingEncoder` buffers its input into the same
  chunks and therefore reproduces the in-memory codes bit for bit.
"""

from __future__ import annotations

import numpy as np

from ..validation import SPARSE as check, SparseInputError
from . import _kernels
from ._parallel import default_threads, matmul, worker_pool
from ._merge import merge_duplicates
from .backend import resolve_backend, check_device

#: rows per chunk: one GEMM C = Z_chunk @ D per chunk (chunk x K), whose rows are then
#: split across worker threads for the k elementwise steps (numpy releases the GIL)
DEFAULT_CHUNK = 1024
#: fewest rows a worker thread gets (below that, thread hand-off costs more than it saves)
_MIN_ROWS_PER_THREAD = 128
#: rows whose chunk GEMMs run before their coding steps (one C buffer of this many rows)
_BLOCK_ROWS = 8192
#: rows a worker codes at once. For the numpy steps their correlations, the update buffer
#: and G then stay in a core's L2 cache (512 was fastest of 128-4096 at K = 512); the
#: compiled MP kernel works a row at a time and is indifferent to it
_STEP_ROWS = 512

CODERS = ("mp", "omp")


def make_coder(D: np.ndarray, k: int, method: str, dtype, backend: str = "auto", device: str = "cpu"):
    """An encoder of dictionary ``D`` [d, K] at ``k`` non-zeros on the resolved backend.

    ``backend``/``device`` as in :func:`evidence.sparse.backend.resolve_backend`. Returns an
    object with ``encode(Z [n, d], chunk_size, energy=False)`` and ``D``: :class:`_Coder`
    (numpy + numba) or :class:`evidence.sparse.torch_engine.TorchCoder` (torch).
    """
    if resolve_backend(backend, device, method, dtype) == "torch":
        from .torch_engine import TorchCoder

        return TorchCoder(D, k, check_device(device))
    return _Coder(D, k, method, dtype)


class _Coder:
    """A dictionary prepared for repeated encoding (Gram matrix computed once).

    Rows are taken in blocks of about :data:`_BLOCK_ROWS`. For each block, first the
    correlations of every chunk (one GEMM ``Z_chunk @ D`` per chunk, torch's
    intra-op threads), then the k coding steps on disjoint row ranges in our worker
    threads, a sub-block of :data:`_STEP_ROWS` rows at a time. The two phases never
    overlap, so the two thread pools do not compete for the cores. A row's code
    depends on the chunk boundaries (GEMM blocking) but not on the block size, the
    sub-block size or the number of threads: the steps only touch their own rows.
    """

    def __init__(self, D: np.ndarray, k: int, method: str, dtype, threads: int | None = None,
                 compiled: bool = True) -> None:
        self.dtype = np.dtype(dtype)
        self.D = np.ascontiguousarray(D, dtype=self.dtype)  # [d, K]
        self.d, self.K = self.D.shape
        self.k = k
        self.method = method
        if method == "omp":
            # Gram in float64: its diagonal and symmetry matter for OMP's Cholesky
            D64 = self.D.astype(np.float64)
            self.G64 = matmul(D64.T, D64)
            self.G = np.ascontiguousarray(self.G64, dtype=self.dtype)  # [K, K]
        else:
            # MP only subtracts G rows from correlations of the same precision
            self.G = np.ascontiguousarray(matmul(self.D.T, self.D))
        self.threads = default_threads() if threads is None else max(1, int(threads))
        # the compiled MP kernel (float32; same codes as the numpy steps, ~3x faster per core)
        self._mp_kernel = _kernels.mp_block if compiled and method == "mp" and self.dtype == np.float32 else None

    def encode(self, Z: np.ndarray, chunk_size: int = DEFAULT_CHUNK, *, energy: bool = False):
        """Codes of every row of ``Z`` [n, d] -> (indices [n, k] int64, values [n, k]).

        With ``energy=True`` also returns the squared norm of each row's projection
        on its code, [n] float64: ``sum_t c_t^2`` over the MP steps (an MP step on a
        unit atom lowers ``||r||^2`` by exactly ``c_t^2``), ``||L^-1 D_I^T z||^2`` for
        OMP. Then ``||z||^2 - energy`` is the squared residual without forming it
        (to about ``1e-6 ||z||^2`` in float32).
        """
        import torch

        n = Z.shape[0]
        idx = np.empty((n, self.k), dtype=np.int64)
        val = np.empty((n, self.k), dtype=self.dtype)
        en = np.empty(n, dtype=np.float64) if energy else None
        per = max(1, _BLOCK_ROWS // chunk_size) * chunk_size
        C = np.empty((min(per, n), self.K), dtype=self.dtype)
        Dt = torch.from_numpy(self.D)
        for s in range(0, n, per):
            e = min(n, s + per)
            Ct = torch.from_numpy(C[:e - s])
            for a in range(s, e, chunk_size):
                b = min(e, a + chunk_size)
                # correlations with every atom, [b - a, K]. Through torch, not numpy: mixing
                # OpenBLAS's busy-waiting threads with other threads slowed encoding 1.5-2x
                torch.matmul(torch.from_numpy(np.ascontiguousarray(Z[a:b])), Dt, out=Ct[a - s:b - s])
            self._steps(C[:e - s], idx[s:e], val[s:e], None if en is None else en[s:e])
        return (idx, val, en) if energy else (idx, val)

    def _steps(self, C: np.ndarray, idx: np.ndarray, val: np.ndarray, en: np.ndarray | None) -> None:
        """Coding steps on correlations ``C`` [m, K] (overwritten), results written in place."""
        fn = self._mp_steps if self.method == "mp" else self._omp_steps
        m = C.shape[0]

        def run(lo: int, hi: int) -> None:
            for a in range(lo, hi, _STEP_ROWS):
                b = min(hi, a + _STEP_ROWS)
                i, v, e = fn(C[a:b])
                idx[a:b], val[a:b] = i, v
                if en is not None:
                    en[a:b] = e

        parts = max(1, min(self.threads, m // _MIN_ROWS_PER_THREAD))
        if parts == 1:
            run(0, m)
            return
        bounds = np.linspace(0, m, parts + 1).astype(int)
        # list(): wait for every part and re-raise the first worker exception here
        list(worker_pool(self.threads).map(lambda ab: run(int(ab[0]), int(ab[1])), zip(bounds[:-1], bounds[1:])))

    # ------------------------------------------------------------------ matching pursuit
    def _mp_steps(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MP on correlations ``C = Z @ D`` [m, K] (overwritten) -> (idx, val, energy [m])."""
        if self._mp_kernel is not None:
            idx = np.empty((C.shape[0], self.k), dtype=np.int64)
            val = np.empty((C.shape[0], self.k), dtype=self.dtype)
            self._mp_kernel(C, self.G, self.k, idx, val)
            energy = np.einsum("ij,ij->i", val, val, dtype=np.float64)
            i, v = merge_duplicates(idx, val, self.K)
            return i, v, energy
        # numpy only: its ufuncs run single-threaded in our workers; torch ops here would
        # each start torch's own thread team from both workers at once (2x slower)
        m = C.shape[0]
        A = np.empty_like(C)  # |C|, then (same buffer: fewer bytes in cache) the update v G[j]
        rows = np.arange(m)
        idx = np.empty((self.k, m), dtype=np.int64)  # step-major: each step writes a contiguous row
        val = np.empty((self.k, m), dtype=self.dtype)
        for t in range(self.k):
            np.abs(C, out=A)
            j = A.argmax(axis=1)
            v = C[rows, j]
            idx[t] = j
            val[t] = v
            if t + 1 < self.k:  # the last step's correlations are never read
                # residual r -= v d_j  <=>  correlations c -= v G[j] (D^T d_j = G[:, j], G symmetric);
                # mode="clip" only skips take's buffered bounds check (j is in range), 4x faster
                np.take(self.G, j, axis=0, out=A, mode="clip")
                A *= v[:, None]
                C -= A
        energy = np.einsum("ij,ij->j", val, val, dtype=np.float64)
        i, v = merge_duplicates(idx.T, val.T, self.K)
        return i, v, energy

    # ------------------------------------------------------------------ batch OMP
    def _omp_steps(self, alpha0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batch OMP (Rubinstein, Zibulevsky & Elad 2008) vectorised over the rows.

        Every row adds one atom per step, so the progressive Cholesky factors of the
        selected Gram sub-matrices ``G[I, I]`` all have the same size and are updated
        together. A row stops (remaining slots get value 0) when its residual is
        orthogonal to every atom or the next atom is linearly dependent on the
        selected ones - the same stopping rule as scikit-learn's ``orthogonal_mp_gram``.
        Input: ``alpha0 = Z @ D`` [m, K]. Returns (idx, val, energy [m]), the energy
        ``||y||^2`` with ``L y = D_I^T z``: the squared norm of the projection on the support.
        """
        m, k, K = alpha0.shape[0], self.k, self.K
        alpha = alpha0.copy()  # alpha0 = Z @ D [m, K]; alpha = correlations of the residual
        rows = np.arange(m)
        idx = np.zeros((m, k), dtype=np.int64)
        ok = np.zeros((m, k), dtype=bool)  # slot holds a genuinely selected atom
        done = np.zeros(m, dtype=bool)
        selected = np.zeros((m, K), dtype=bool)
        L = np.zeros((m, k, k), dtype=np.float64)  # lower-triangular factors
        y = np.zeros((m, k), dtype=np.float64)  # L^{-1} alpha0[I]
        gamma = np.zeros((m, k), dtype=np.float64)
        A = np.empty_like(alpha)
        T = np.empty_like(alpha)
        eps = np.finfo(np.float64).eps
        # a correlation below this (relative to the row's largest initial one) means
        # "residual orthogonal to the dictionary": stop rather than divide noise
        scale = np.abs(alpha0).max(axis=1).astype(np.float64)
        tiny = np.maximum(scale * (1e3 * np.finfo(self.dtype).eps), np.finfo(np.float64).tiny)
        for s in range(k):
            np.abs(alpha, out=A)
            A[selected] = -1.0  # never re-select (their correlation is ~0 in exact arithmetic)
            j = A.argmax(axis=1)
            cj = np.abs(alpha[rows, j]).astype(np.float64)
            g = self.G64[idx[:, :s], j[:, None]] * ok[:, :s]  # G[I, j], [m, s]
            # forward substitution L w = g (the new row of L), vectorised over rows
            w = np.zeros((m, s), dtype=np.float64)
            for a in range(s):
                w[:, a] = (g[:, a] - np.einsum("ij,ij->i", L[:, a, :a], w[:, :a])) / L[:, a, a]
            diag2 = self.G64[j, j] - np.einsum("ij,ij->i", w, w)
            good = ~done & (cj > tiny) & (diag2 > 1e3 * eps)
            done |= ~good
            # rows that stopped get an identity row: their slot is decoupled and gets value 0
            L[:, s, :s] = np.where(good[:, None], w, 0.0)
            L[:, s, s] = np.where(good, np.sqrt(np.where(good, diag2, 1.0)), 1.0)
            idx[:, s] = j
            ok[:, s] = good
            selected[rows, j] = True
            b = np.where(good, alpha0[rows, j].astype(np.float64), 0.0)
            y[:, s] = (b - np.einsum("ij,ij->i", L[:, s, :s], y[:, :s])) / L[:, s, s]
            # back substitution L^T gamma = y
            for a in range(s, -1, -1):
                gamma[:, a] = (y[:, a] - np.einsum("ij,ij->i", L[:, a + 1:s + 1, a],
                                                   gamma[:, a + 1:s + 1])) / L[:, a, a]
            if s + 1 < k and not done.all():
                # alpha = alpha0 - G[:, I] gamma  (correlations of the new residual)
                np.copyto(alpha, alpha0)
                for a in range(s + 1):
                    np.take(self.G, idx[:, a], axis=0, out=T)
                    T *= gamma[:, a].astype(self.dtype)[:, None]
                    alpha -= T
        values = np.where(ok, gamma, 0.0).astype(self.dtype)
        return idx, values, np.einsum("ij,ij->i", y, y)


def _prepare(Z, D, k, name: str, chunk_size: int):
    D = check.dictionary(D, "D")
    Z = check.float_matrix(Z, "Z", n_cols=D.shape[0], cols_name="d", allow_empty=True)
    K = D.shape[1]
    k = check.integer(k, "k", min_value=1, max_value=K)
    check.integer(chunk_size, "chunk_size", min_value=1)
    dtype = np.float64 if (Z.dtype == np.float64 and D.dtype == np.float64) else np.float32
    return Z.astype(dtype, copy=False), D, k, dtype


def matching_pursuit(Z, D, k: int, *, chunk_size: int = DEFAULT_CHUNK, backend: str = "auto",
                     device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Matching pursuit codes of the rows of ``Z`` with ``k`` steps.

    Z [n, d] float; D [d, K] unit-norm columns; returns ``(indices [n, k] int64,
    values [n, k])`` (float32, or float64 if Z and D are float64).

    Algorithm: one GEMM ``C = Z @ D`` per chunk, then ``k`` steps of ``j = argmax |c|``,
    ``x_j += c_j``, ``c -= c_j G[j]`` with the Gram matrix ``G = D^T D`` (the residual
    itself is never formed). The same atom may be chosen again (standard MP); repeated
    atoms are merged (coefficients summed) and the freed slots padded with value 0
    (see :func:`merge_duplicates`). On an orthonormal dictionary this is the exact
    projection onto the ``k`` atoms of largest ``|D^T z|``.

    ``backend`` / ``device``: see :mod:`evidence.sparse.backend` (``auto`` on ``cpu`` is
    the numpy + numba path; float32 on a CUDA device runs the torch path there).
    """
    Z, D, k, dtype = _prepare(Z, D, k, "matching_pursuit", chunk_size)
    return make_coder(D, k, "mp", dtype, backend, device).encode(Z, chunk_size)


def omp(Z, D, k: int, *, chunk_size: int = DEFAULT_CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """Orthogonal matching pursuit codes (batch OMP with Gram matrix and progressive Cholesky).

    Z [n, d] float; D [d, K] unit-norm columns; returns ``(indices [n, k] int64,
    values [n, k])``: at most ``k`` atoms per row, the coefficients the least-squares
    fit of the row on its selected atoms. Rows whose residual vanishes earlier (or
    whose next atom is linearly dependent on the chosen ones) are padded with value 0.
    """
    Z, D, k, dtype = _prepare(Z, D, k, "omp", chunk_size)
    return _Coder(D, k, "omp", dtype).encode(Z, chunk_size)


def sparse_encode(Z, D, k: int, coder: str = "mp", *, chunk_size: int = DEFAULT_CHUNK, backend: str = "auto",
                  device: str = "cpu"):
    """:func:`matching_pursuit` (``coder="mp"``, on ``backend``/``device``) or :func:`omp` (numpy)."""
    if check.option(coder, "coder", CODERS) == "mp":
        return matching_pursuit(Z, D, k, chunk_size=chunk_size, backend=backend, device=device)
    return omp(Z, D, k, chunk_size=chunk_size)


def _check_codes(codes, n: int | None, n_atoms: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        indices, values = codes
    except (TypeError, ValueError):
        raise SparseInputError("codes: expected a pair (indices [n, k], values [n, k])") from None
    indices = np.asarray(indices)
    values = np.asarray(values)
    if indices.ndim != 2 or values.shape != indices.shape:
        raise SparseInputError(
            f"codes: expected indices and values of the same shape [n, k], got {indices.shape} and {values.shape}")
    if n is not None and indices.shape[0] != n:
        raise SparseInputError(f"codes: expected {n} rows (one per sample), got {indices.shape[0]}")
    if indices.dtype.kind not in "iu":
        raise SparseInputError(f"codes: indices must be integers, got dtype {indices.dtype}")
    if indices.size and (indices.min() < 0 or indices.max() >= n_atoms):
        raise SparseInputError(f"codes: indices must lie in [0, {n_atoms}), got range "
                               f"[{int(indices.min())}, {int(indices.max())}]")
    return indices, values


def densify(indices, values, n_atoms: int) -> np.ndarray:
    """Dense code matrix ``X`` [n, n_atoms] from sparse codes (indices/values [n, k]).

    Repeated indices within a row (not produced by this package) are summed.
    The dtype is that of ``values`` (float16 storage is widened to float32).
    """
    n_atoms = check.integer(n_atoms, "n_atoms", min_value=1)
    indices, values = _check_codes((indices, values), None, n_atoms)
    dtype = np.float32 if values.dtype in (np.float16,) or values.dtype.kind != "f" else values.dtype
    X = np.zeros((indices.shape[0], n_atoms), dtype=dtype)
    rows = np.repeat(np.arange(indices.shape[0]), indices.shape[1])
    np.add.at(X, (rows, indices.ravel().astype(np.int64)), values.ravel().astype(dtype))
    return X


def reconstruct(D, indices, values, *, chunk_size: int = 8192) -> np.ndarray:
    """Reconstructions ``X D^T`` [n, d] of sparse codes against dictionary ``D`` [d, K]."""
    D = check.float_matrix(D, "D")
    indices, values = _check_codes((indices, values), None, D.shape[1])
    dtype = np.float64 if (D.dtype == np.float64 and values.dtype == np.float64) else np.float32
    Dt = np.ascontiguousarray(D.T, dtype=dtype)  # [K, d]
    n, k = indices.shape
    out = np.zeros((n, D.shape[0]), dtype=dtype)
    for s in range(0, n, chunk_size):
        e = min(n, s + chunk_size)
        for t in range(k):
            out[s:e] += values[s:e, t, None].astype(dtype) * Dt[indices[s:e, t]]
    return out


def residual_sq_norms(Z, D, codes, *, chunk_size: int = 8192) -> np.ndarray:
    """Squared reconstruction error per row, ``||z_i - D x_i||^2`` [n] float64.

    Z [n, d]; D [d, K]; codes = (indices [n, k], values [n, k]). Chunked: memory is
    O(chunk_size * d) beyond the inputs.
    """
    D = check.float_matrix(D, "D")
    Z = check.float_matrix(Z, "Z", n_cols=D.shape[0], cols_name="d", allow_empty=True)
    indices, values = _check_codes(codes, Z.shape[0], D.shape[1])
    out = np.empty(Z.shape[0], dtype=np.float64)
    for s in range(0, Z.shape[0], chunk_size):
        e = min(Z.shape[0], s + chunk_size)
        r = Z[s:e].astype(np.float64) - reconstruct(D.astype(np.float64), indices[s:e],
                                                     values[s:e].astype(np.float64))
        out[s:e] = np.einsum("ij,ij->i", r, r)
    return out


def variance_explained(Z, D, codes, *, chunk_size: int = 8192) -> float:
    """Variance explained ``VE = 1 - ||Z - X D^T||_F^2 / ||Z - mean(Z)||_F^2``.

    Z [n, d]; D [d, K]; codes = (indices [n, k], values [n, k]) or a dense ``X`` [n, K].
    ``mean(Z)`` is the per-feature mean over the rows. Sums are accumulated in
    float64. Raises :class:`SparseInputError` if Z has zero variance (VE undefined).
    """
    D = check.float_matrix(D, "D")
    Z = check.float_matrix(Z, "Z", n_cols=D.shape[0], cols_name="d")
    n = Z.shape[0]
    if isinstance(codes, np.ndarray):
        if codes.shape != (n, D.shape[1]):
            raise SparseInputError(f"codes: a dense code matrix must have shape [n={n}, K={D.shape[1]}], "
                                   f"got {codes.shape}")
        dense = codes
        indices = values = None
    else:
        indices, values = _check_codes(codes, n, D.shape[1])
        dense = None
    mean = Z.mean(axis=0, dtype=np.float64)
    num = 0.0
    den = 0.0
    for s in range(0, n, chunk_size):
        e = min(n, s + chunk_size)
        z = Z[s:e].astype(np.float64)
        if dense is not None:
            rec = dense[s:e].astype(np.float64) @ D.T.astype(np.float64)
        else:
            rec = reconstruct(D.astype(np.float64), indices[s:e], values[s:e].astype(np.float64))
        num += float(np.sum((z - rec) ** 2))
        den += float(np.sum((z - mean) ** 2))
    if not den > 0:
        raise SparseInputError(f"Z: all {n} rows are identical (zero variance); variance explained is undefined")
    return 1.0 - num / den
