"""Batched approximate K-SVD (DB-KSVD style), as described in docs/method.md, K-SVD dictionary.

Problem: ``min ||Z - X D^T||_F^2`` over ``D`` [d, K] with unit-norm columns and codes
``X`` [n, K] with at most ``nnz`` non-zeros per row (samples are rows of ``Z``).

One fit = ``epochs`` passes over a seeded shuffle of ``Z`` split into
``ceil(n / batch_size)`` near-equal minibatches (never a tiny trailing batch). Per
minibatch:

1. sparse-code the batch with the current dictionary (matching pursuit, or OMP);
   the batch VE at this point is recorded in the history *before* the batch touches
   the dictionary, so in the first epoch it is an out-of-sample estimate;
2. update every used atom ``j`` on its users ``w`` with one power iteration of the
   rank-1 K-SVD step: ``E = Z_w - D X_w + d_j x_{j,w}``, ``d_j <- E x_j / ||E x_j||``,
   ``x_{j,w} <- E^T d_j``. All atoms are updated from the same residual
   (Jacobi-style, "batched" over atoms: one GEMM for the whole dictionary instead of
   K sequential updates). ``E x_j = R_w^T x_{j,w} + d_j ||x_j||^2`` with the batch
   residual ``R = Z - X D^T``, so the whole step is ``U = R^T X + D diag(||x_j||^2)``,
   computed as ``Z^T X - D (X^T X - diag(||x_j||^2))`` without forming ``R``; the
   batch's residual norms come from the coder (``||z||^2`` minus the code's energy).
   The batch's codes are discarded after the step (the next batch is coded afresh),
   so with one atom group the code update ``x_{j,w} <- E^T d_j`` only feeds the
   optional after-update VE (``record_after``); it never changes the dictionary.
   ``atom_groups > 1`` splits the atoms into that many groups updated one after the
   other, the residual and codes refreshed in between (Gauss-Seidel; for ablations);
3. re-seed every atom that no sample of the batch used, and one of every pair of
   atoms with ``|cos| > 0.99`` (the less used): it becomes the normalised *residual*
   of one of the worst-reconstructed samples of the batch (distinct samples, largest
   residual first), i.e. the direction the dictionary that coded the batch missed.

Init: ``K`` distinct (``|cos| < 1 - 1e-6``), non-zero, normalised samples drawn in
seeded random order; if ``Z`` has fewer such rows than ``K``, the remaining atoms are
seeded Gaussian random unit vectors (with a warning and ``n_random_init_`` set).

Determinism: all randomness comes from ``numpy.random.default_rng(seed)``; the same
data, parameters and seed give bitwise the same dictionary on the same machine
(BLAS thread count fixed).
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from ..validation import SPARSE as check, Interval, Options, SparseInputError
from ._parallel import default_threads, matmul, worker_pool
from .backend import resolve_backend
from .coding import CODERS, DEFAULT_CHUNK, make_coder, variance_explained
from .torch_engine import atom_update

_DISTINCT_COS = 1.0 - 1e-6
#: two atoms closer than this explain one direction twice; one of them is re-seeded
#: (the "clear dictionary" step of Rubinstein's KSVD-Box uses the same 0.99)
_DUPLICATE_COS = 0.99


class KSVD:
    """Batched approximate K-SVD dictionary learning (scikit-learn style estimator).

    Parameters (stored as given; validated by :meth:`fit`):
        n_atoms: K, number of atoms (dictionary columns).
        nnz: k, non-zeros per code.
        batch_size: samples per minibatch (paper: 8192).
        epochs: passes over the data (paper: 3).
        coder: "mp" (matching pursuit, paper default) or "omp".
        seed: seed of the shuffle, the init and the random fill.
        atom_groups: 1 = update all atoms at once from one residual (default);
            G > 1 = G sequential groups, residual refreshed between groups.
        chunk_size: rows per encoding chunk (memory bound of the coder).
        record_after: also record each batch's VE after its update (``ve_after``);
            costs two extra GEMMs per batch and does not change the dictionary.
        backend: "auto", "numpy" or "torch" (:mod:`evidence.sparse.backend`): with
            "auto", MP coding and the one-group atom update run in torch on a CUDA
            ``device`` and on the numpy + numba path on the CPU. OMP coding and the
            Gauss-Seidel groups (``atom_groups > 1``) always run on the numpy path.
        device: torch device of the torch backend ("cpu", "cuda", "cuda:N").
            ``backend`` and ``device`` say where the fit runs, not what it computes, so
            they are not in :meth:`get_params` (nor in the history written from it).

    Attributes after :meth:`fit`:
        dictionary_: [d, K] float32, unit-norm columns.
        history_: list of dicts, one per minibatch: ``epoch``, ``batch``, ``n_samples``,
            ``ve`` (batch VE before the update), ``n_unused`` (atoms no sample of
            the batch used), ``n_duplicate`` (atoms within |cos| > 0.99 of another),
            ``n_reseeded``, ``seconds``, and with ``record_after`` ``ve_after`` (VE
            after the atom and code update, before re-seeding).
        reseed_counts_: [K] int, how often each atom was re-seeded.
        n_reseeded_: total re-seeds; n_random_init_: atoms initialised at random.
        n_features_in_: d. fit_seconds_: wall time of the fit.
        backend_: the backend that ran ("numpy" or "torch").
    """

    def __init__(self, n_atoms: int = 512, nnz: int = 8, batch_size: int = 8192, epochs: int = 3,
                 coder: str = "mp", seed: int = 0, atom_groups: int = 1,
                 chunk_size: int = DEFAULT_CHUNK, record_after: bool = False, backend: str = "auto",
                 device: str = "cpu") -> None:
        self.n_atoms = n_atoms
        self.nnz = nnz
        self.batch_size = batch_size
        self.epochs = epochs
        self.coder = coder
        self.seed = seed
        self.atom_groups = atom_groups
        self.chunk_size = chunk_size
        self.record_after = record_after
        self.backend = backend
        self.device = device

    def get_params(self) -> dict:
        """Constructor parameters as given (scikit-learn convention)."""
        return {k: getattr(self, k) for k in ("n_atoms", "nnz", "batch_size", "epochs", "coder",
                                              "seed", "atom_groups", "chunk_size",
                                              "record_after")}

    def __repr__(self) -> str:
        return "KSVD(" + ", ".join(f"{k}={v!r}" for k, v in self.get_params().items()) + ")"

    # ------------------------------------------------------------------ validation
    def _check_params(self) -> None:
        K = check.integer(self.n_atoms, "n_atoms", min_value=1)
        check.params({"nnz": Interval(int, 1, K), "batch_size": Interval(int, 1, None),
                      "epochs": Interval(int, 1, None), "seed": Interval(int, 0, None),
                      "atom_groups": Interval(int, 1, K), "chunk_size": Interval(int, 1, None),
                      "coder": Options(CODERS)}, self.get_params())

    def _check_fitted(self) -> None:
        if not hasattr(self, "dictionary_"):
            raise SparseInputError("this KSVD instance is not fitted yet: call fit(Z) first")

    # ------------------------------------------------------------------ fit
    def fit(self, Z, y=None) -> "KSVD":
        """Learn the dictionary from ``Z`` [n, d] (finite floats; float32 internally). Returns self."""
        self._check_params()
        self.backend_ = resolve_backend(self.backend, self.device, self.coder, np.float32)
        Z = check.float_matrix(Z, "Z", dtype=np.float32)
        t0 = time.perf_counter()
        n, d = Z.shape
        K, k = int(self.n_atoms), int(self.nnz)
        rng = np.random.default_rng(int(self.seed))
        D = self._init_dictionary(Z, K, rng)
        zss = _row_ss64(Z)  # ||z_i||^2 once, [n] float64: residual norms follow from the coder
        reseed_counts = np.zeros(K, dtype=np.int64)
        history: list[dict] = []
        n_batches = max(1, -(-n // int(self.batch_size)))
        for epoch in range(int(self.epochs)):
            perm = rng.permutation(n)
            for b, sel in enumerate(np.array_split(perm, n_batches)):
                tb = time.perf_counter()
                # sorted gather: same set of rows, friendlier memory access, order irrelevant
                sel = np.sort(sel)
                D, rec = self._step(Z[sel], zss[sel], D, k, reseed_counts)
                rec.update(epoch=epoch, batch=b, n_samples=int(sel.size),
                           seconds=time.perf_counter() - tb)
                history.append(rec)
        self.dictionary_ = D
        self.history_ = history
        self.reseed_counts_ = reseed_counts
        self.n_reseeded_ = int(reseed_counts.sum())
        self.n_features_in_ = d
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def _init_dictionary(self, Z: np.ndarray, K: int, rng: np.random.Generator) -> np.ndarray:
        n, d = Z.shape
        order = rng.permutation(n)
        chosen: list[np.ndarray] = []
        acc = np.zeros((0, d), dtype=np.float32)
        block = max(2 * K, 256)
        for s in range(0, n, block):
            if acc.shape[0] >= K:
                break
            cand = Z[order[s:s + block]].astype(np.float64)
            norms = np.linalg.norm(cand, axis=1)
            cand = cand[norms > 0] / norms[norms > 0, None]
            if not cand.shape[0]:
                continue
            c_acc = np.abs(matmul(cand, acc.T.astype(np.float64))).max(axis=1) if acc.shape[0] else np.zeros(len(cand))
            c_self = np.abs(matmul(cand, cand.T))
            keep: list[int] = []
            for i in range(cand.shape[0]):
                if acc.shape[0] + len(keep) >= K:
                    break
                if c_acc[i] >= _DISTINCT_COS or (keep and c_self[i, keep].max() >= _DISTINCT_COS):
                    continue
                keep.append(i)
            if keep:
                chosen.append(cand[keep].astype(np.float32))
                acc = np.concatenate([acc, chosen[-1]], axis=0)
        n_random = K - acc.shape[0]
        if n_random > 0:
            warnings.warn(f"KSVD.fit: Z has only {acc.shape[0]} distinct non-zero rows for n_atoms={K}; "
                          f"{n_random} atoms start as random unit vectors", UserWarning, stacklevel=3)
            R = rng.standard_normal((n_random, d))
            R /= np.linalg.norm(R, axis=1, keepdims=True)
            acc = np.concatenate([acc, R.astype(np.float32)], axis=0)
        self.n_random_init_ = int(max(n_random, 0))
        return np.ascontiguousarray(acc.T)  # [d, K]

    def _step(self, Zb: np.ndarray, zss: np.ndarray, D: np.ndarray, k: int, reseed_counts: np.ndarray):
        """One minibatch: code, update used atoms (and their codes), re-seed unused ones.

        Zb [m, d] float32; zss [m] float64 its rows' squared norms; D [d, K].
        """
        m = Zb.shape[0]
        K = D.shape[1]
        backend = resolve_backend(self.backend, self.device, self.coder, np.float32)
        coder = make_coder(D, k, self.coder, np.float32, backend, self.device)
        idx, val, energy = coder.encode(Zb, int(self.chunk_size), energy=True)
        n_groups = int(self.atom_groups)
        on_torch = backend == "torch" and n_groups == 1
        # the updated codes are consumed only by the next group (Gauss-Seidel) or by the
        # after-update VE; with one group and no record they would be computed for nothing
        need_codes = n_groups > 1 or bool(self.record_after)
        # squared residuals ||z - D x||^2 = ||z||^2 - energy (exact for MP and OMP codes),
        # so the residual matrix R = Z - X D^T is formed only where something reads it
        res_ss = np.maximum(zss - energy, 0.0)
        # the code products Z^T X [K, d] and X^T X [K, K] off its diagonal, and the column
        # sums of the batch (compiled, one pass over the codes and rows)
        if on_torch:  # the update forms R itself (torch_engine.atom_update); only the mean is needed here
            colsum = Zb.sum(axis=0, dtype=np.float64)
        else:
            ZtX, off, colsum = _code_products(idx, val, Zb, K)
        mean = colsum / m
        total = float(zss.sum())
        den = total - m * float(mean @ mean)  # ||Zb - mean||_F^2
        if not den > 1e-12 * total:  # identical rows: what is left is round-off, VE undefined
            den = 0.0
        ve = 1.0 - float(res_ss.sum()) / den if den > 0 else float("nan")
        # re-seed candidates: the worst-reconstructed samples of the batch, their residual
        # under the dictionary that coded them (what that dictionary misses)
        worst = np.argsort(-res_ss, kind="stable")[:K]
        Dt = np.ascontiguousarray(D.T)
        seeds = (Zb[worst] - _csr(idx[worst], val[worst], K) @ Dt).astype(np.float64)
        # ranked by their explicit residual: ||z||^2 - energy carries ~1e-7 ||z||^2 of
        # round-off, so a row it calls imperfect may be reconstructed exactly (a zero seed)
        seed_ss = np.einsum("ij,ij->i", seeds, seeds)
        order = np.argsort(-seed_ss, kind="stable")
        seeds = seeds[order[seed_ss[order] > 0]]
        nz = val != 0
        used_counts = np.bincount(idx[nz], minlength=K)
        sq_all = np.bincount(idx.ravel(), weights=(val.astype(np.float64) ** 2).ravel(), minlength=K)
        # codes as a CSR matrix [m, K] (k non-zeros per row): products with it cost m*k*d
        # instead of dense GEMMs' m*K*d; a dense copy only for the Gauss-Seidel groups
        Xs = _csr(idx, val, K) if need_codes and not on_torch else None
        R = Zb - Xs @ Dt if Xs is not None else None  # residual [m, d]
        X = Xs.toarray() if n_groups > 1 else None
        groups = [np.arange(K)] if n_groups == 1 else np.array_split(np.arange(K), n_groups)
        D_new = D.copy()
        new_val = val.copy()
        if on_torch:
            # the same step as batched GEMMs on the device (no CSR products, no float64 GEMM)
            D_new, upd_codes = atom_update(Zb, idx, val, D, used_counts > 0, self.device, codes=need_codes)
            if need_codes:
                new_val = upd_codes
            groups = []
        for g in groups:
            Xg = Xs if n_groups == 1 else X[:, g]
            # U[:, j] = E_j x_j = R_w^T x_{j,w} + d_j ||x_j||^2 for every atom of the group, [d, |g|]
            if n_groups == 1:
                # = Z^T X - D (X^T X - diag ||x_j||^2): from the codes' Gram, without R
                U = ZtX.T - matmul(D.astype(np.float64), off)
            else:
                # ((X^T R)^T, not R^T X: the same product, 2-3x faster through BLAS when dense)
                U = np.asarray(Xg.T @ R).T + D[:, g] * sq_all[g].astype(np.float32)[None, :]
            un = np.sqrt(np.einsum("ij,ij->j", U, U, dtype=np.float64))
            upd = (used_counts[g] > 0) & (un > 0)
            # atoms without users (or a zero update) keep their old direction
            Dg = np.where(upd[None, :], (U / np.where(upd, un, 1.0)[None, :]).astype(np.float32), D[:, g])
            D_new[:, g] = Dg
            if not need_codes:
                continue
            # codes: x_{j,w} <- E^T d_j_new = R_w d_j_new + x_{j,w} (d_j_old . d_j_new),
            # evaluated only at the non-zero entries (gathered from one GEMM)
            P = matmul(R, Dg)  # [m, |g|]
            cos = np.einsum("ij,ij->j", D[:, g], Dg)
            pos = np.full(K, -1, dtype=np.int64)
            pos[g] = np.arange(len(g))
            gi_rows, gi_slot = np.nonzero((pos[idx] >= 0) & nz)
            col = pos[idx[gi_rows, gi_slot]]
            upd_val = P[gi_rows, col] + val[gi_rows, gi_slot] * cos[col]
            if n_groups > 1:
                # Gauss-Seidel: the next group sees the residual after this group's update
                delta = np.zeros((m, len(g)), dtype=np.float32)
                delta[gi_rows, col] = upd_val
                R -= matmul(delta, Dg.T) - matmul(Xg, D[:, g].T)
                X[gi_rows, idx[gi_rows, gi_slot]] = upd_val
            new_val[gi_rows, gi_slot] = upd_val
        D_new /= np.linalg.norm(D_new.astype(np.float64), axis=0).astype(np.float32)[None, :]
        ve_after = None
        if self.record_after:
            # batch VE after the K-SVD step (updated atoms and codes), before re-seeding
            rec_after = _csr(idx, new_val, K) @ np.ascontiguousarray(D_new.T)
            ve_after = 1.0 - float(_row_ss(Zb - rec_after).sum()) / den if den > 0 else float("nan")
        # re-seed atoms nobody used (their update is undefined) and near-duplicates of
        # another atom (|cos| > _DUPLICATE_COS: one direction explained twice)
        i_dup, j_dup = np.nonzero(np.abs(matmul(D_new.T, D_new)) > _DUPLICATE_COS)
        keep = i_dup < j_dup  # each pair once (row-major order, as before), not the diagonal
        i_dup, j_dup = i_dup[keep], j_dup[keep]
        dup = np.zeros(K, dtype=bool)
        for a, b in zip(i_dup, j_dup):
            if not dup[a] and not dup[b]:
                # of the pair, re-seed the less used one (the later index on ties)
                dup[b if used_counts[b] <= used_counts[a] else a] = True
        unused = used_counts == 0
        dead = np.flatnonzero(unused | dup)
        n_reseeded = 0
        if dead.size and seeds.shape[0]:
            new = seeds[: dead.size]
            new /= np.linalg.norm(new, axis=1, keepdims=True)
            tgt = dead[: new.shape[0]]
            D_new[:, tgt] = new.T.astype(np.float32)
            reseed_counts[tgt] += 1
            n_reseeded = int(tgt.size)
        rec = {"ve": ve, "n_unused": int(unused.sum()), "n_duplicate": int(dup.sum()), "n_reseeded": n_reseeded}
        if ve_after is not None:
            rec["ve_after"] = ve_after
        return np.ascontiguousarray(D_new), rec

    # ------------------------------------------------------------------ use
    def transform(self, Z) -> tuple[np.ndarray, np.ndarray]:
        """Codes of ``Z`` [n, d] with the fitted dictionary and the fit's coder at ``nnz``.

        Returns (indices [n, nnz] int64, values [n, nnz] float32).
        """
        self._check_fitted()
        Z = check.float_matrix(Z, "Z", n_cols=self.n_features_in_, dtype=np.float32, allow_empty=True)
        return make_coder(self.dictionary_, int(self.nnz), self.coder, np.float32, self.backend,
                          self.device).encode(Z, int(self.chunk_size))

    def score(self, Z) -> float:
        """Variance explained of ``Z`` [n, d] by :meth:`transform` codes (higher is better)."""
        codes = self.transform(Z)
        return variance_explained(Z, self.dictionary_, codes)


def _csr(idx: np.ndarray, val: np.ndarray, K: int):
    """Sparse codes (indices/values [m, k], distinct indices per row) as a CSR matrix [m, K]."""
    import scipy.sparse

    m, k = idx.shape
    return scipy.sparse.csr_matrix((val.ravel(), idx.ravel(), np.arange(0, m * k + 1, k)), shape=(m, K))


#: rows per block of the code products (fixed, so results do not depend on threads)
_PRODUCT_ROWS = 4096


def _code_products(idx: np.ndarray, val: np.ndarray, Z: np.ndarray, K: int):
    """``(X^T Z [K, d], X^T X - diag [K, K], column sums of Z [d])``, float64, for sparse
    codes X [m, K] (idx/val [m, k]) and Z [m, d].

    ``X^T Z`` is summed in float64: ``Z^T X - D (X^T X - diag)`` cancels large terms
    when the data has a large mean. Fixed row blocks, computed by the compiled kernel
    (GIL-free) in waves of one block per worker and added up in block order: the same
    bits for any number of threads, and memory for ``threads + 1`` partial results only.
    """
    from ._kernels import code_products

    Z = np.ascontiguousarray(Z, dtype=np.float32)
    idx = np.ascontiguousarray(idx)
    val = np.ascontiguousarray(val, dtype=np.float32)
    d = Z.shape[1]

    def block(s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # X^T X entries sum ~m k^2 / K^2 products each (about one): float32 loses nothing
        out = (np.zeros((K, d)), np.zeros((K, K), dtype=np.float32), np.zeros(d))
        e = s + _PRODUCT_ROWS
        code_products(idx[s:e], val[s:e], Z[s:e], *out)
        return out

    starts = list(range(0, Z.shape[0], _PRODUCT_ROWS)) or [0]
    threads = default_threads()
    total = None
    for w in range(0, len(starts), threads):
        wave = starts[w:w + threads]
        parts = list(worker_pool(threads).map(block, wave)) if len(wave) > 1 else [block(wave[0])]
        for part in parts:
            if total is None:
                total = part
            else:
                for acc, p in zip(total, part):
                    acc += p
    ZtX, off, colsum = total
    off = off.astype(np.float64)
    off += off.T
    return ZtX, off, colsum


def _row_ss(R: np.ndarray) -> np.ndarray:
    """Per-row sum of squares, [m] float64.

    Each row's d squares are summed in the input precision (relative error ~d * eps,
    1e-5 at d = 384 in float32, far below what VE is reported to) and returned as
    float64 for the sums over rows, where round-off would add up; 5x faster than a
    float64 einsum.
    """
    return np.einsum("ij,ij->i", R, R).astype(np.float64)


def _row_ss64(Z: np.ndarray, block: int = 16384) -> np.ndarray:
    """Per-row sum of squares in float64, [n] (blocked: no float64 copy of all of Z).

    Float64 because the residual norms ``||z||^2 - energy`` subtract from it: a
    float32 ``||z||^2`` would put its round-off into every residual.
    """
    out = np.empty(Z.shape[0], dtype=np.float64)
    for s in range(0, Z.shape[0], block):
        z = Z[s:s + block].astype(np.float64)
        out[s:s + block] = np.einsum("ij,ij->i", z, z)
    return out
