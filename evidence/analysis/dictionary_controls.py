"""Controls for the dictionary's fidelity: what simpler models explain, and where it falls short.

A variance explained (VE) means little alone: a high VE may only say that the tokens lie
near a low-dimensional subspace any linear method finds. These functions give the
numbers a reviewer compares the K-SVD VE with, all on the *same* evaluation tokens and
with the *same* definition as :func:`evidence.sparse.variance_explained`:

``VE = 1 - sum_i ||z_i - r_i||^2 / sum_i ||z_i - mean(Z)||^2``

where ``r_i`` is the model's reconstruction of ``z_i`` and ``mean(Z)`` is the per-feature
mean of the evaluation tokens themselves (so a model that reconstructs every token by
that mean has VE 0). Sums are in float64.

* :func:`pca_variance_explained`: the rank-``r`` PCA subspace fitted on other tokens.
  ``centred=True`` (conventional PCA) reconstructs ``r = m + P (z - m)`` with the fitting
  tokens' mean ``m`` and the projector ``P`` on the top ``r`` principal directions of the
  centred fitting tokens: ``r`` directions plus a free offset. ``centred=False``
  reconstructs ``r = P z`` with the top ``r`` right singular vectors of the uncentred
  fitting tokens: exactly ``r`` directions and no offset, the model class of a dictionary
  whose ``r`` atoms are all used by every token.
* :func:`random_dictionary_variance_explained`: the same sparse coder at the same ``k``
  over a seeded Gaussian dictionary of the same size (what sparsity alone buys).
* :func:`gain_over_baseline`: the share of a baseline's unexplained variance a model explains.
* :func:`grouped_variance_explained`, :func:`unexplained_fraction`,
  :func:`residual_energy_ratio`: VE per group of tokens (domain, token kind, ODD band) and
  the unexplained energy of one set of tokens, from squared residuals already computed.
"""

from __future__ import annotations

import numpy as np

from ..validation import ANALYSIS as check, AnalysisInputError

#: rows per float64 block: memory stays O(block * d) beyond the inputs
_BLOCK = 8192


def _matrix(Z, name: str, d: int | None = None) -> np.ndarray:
    """A finite 2-D float array [n, d] (float32/float64 kept as given; never copied to float64 whole)."""
    Z = np.asarray(Z)
    if Z.ndim != 2 or Z.dtype.kind not in "fiu":
        raise AnalysisInputError(f"{name}: expected a real 2-D array [n, d], got shape {Z.shape}, dtype {Z.dtype}")
    if Z.shape[0] == 0 or Z.shape[1] == 0:
        raise AnalysisInputError(f"{name}: expected a non-empty [n, d] array, got shape {Z.shape}")
    if d is not None and Z.shape[1] != d:
        raise AnalysisInputError(f"{name}: expected {d} columns (the width of the fitting tokens), got {Z.shape[1]}")
    if Z.dtype.kind == "f" and not np.isfinite(Z.sum(dtype=np.float64)):
        where = tuple(int(i) for i in np.argwhere(~np.isfinite(Z))[0])
        raise AnalysisInputError(f"{name}: contains NaN/inf, first at index {where}")
    return Z if Z.dtype.kind == "f" else Z.astype(np.float64)


def _residuals(Z, residual_sq, name: str = "residual_sq") -> tuple[np.ndarray, np.ndarray]:
    Z = _matrix(Z, "Z")
    r = np.asarray(residual_sq, dtype=np.float64)
    if r.shape != (Z.shape[0],):
        raise AnalysisInputError(f"{name}: expected shape [{Z.shape[0]}] (one per row of Z), got {r.shape}")
    if not np.all(np.isfinite(r)) or (r < 0).any():
        raise AnalysisInputError(f"{name}: expected finite, non-negative squared norms")
    return Z, r


def _centred_sum_sq(Z: np.ndarray) -> float:
    """``sum_i ||z_i - mean(Z)||^2`` in float64, two passes (no cancellation against a large mean)."""
    mean = Z.mean(axis=0, dtype=np.float64)
    total = 0.0
    for s in range(0, Z.shape[0], _BLOCK):
        c = Z[s:s + _BLOCK].astype(np.float64) - mean
        total += float(np.einsum("ij,ij->", c, c))
    return total


def pca_basis(Z_fit, rank: int, *, centred: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Top principal directions of the fitting tokens.

    Z_fit [n, d]; rank >= 1. Returns ``(V [d, r] float64, mean [d] float64)``: orthonormal
    columns, the eigenvectors of the largest eigenvalues of ``sum_i (z_i - m)(z_i - m)^T``
    (``m`` the mean of ``Z_fit`` when ``centred``, else 0 and ``mean`` is zeros). ``r`` is
    ``min(rank, d, n)`` (``n - 1`` when centred): the subspace never holds more directions
    than the fitting tokens span, so no direction is chosen without data.
    """
    Z = _matrix(Z_fit, "Z_fit")
    rank = check.integer(rank, "rank", min_value=1)
    n, d = Z.shape
    r = int(min(rank, d, n - 1 if centred else n))
    if r < 1:
        raise AnalysisInputError(f"Z_fit: a centred PCA needs at least 2 fitting rows, got {n}")
    mean = Z.mean(axis=0, dtype=np.float64) if centred else np.zeros(d)
    G = np.zeros((d, d))
    for s in range(0, n, _BLOCK):
        c = Z[s:s + _BLOCK].astype(np.float64) - mean
        G += c.T @ c
    w, V = np.linalg.eigh((G + G.T) / 2)
    return np.ascontiguousarray(V[:, ::-1][:, :r]), mean


def pca_residual_sq(Z, V, mean) -> np.ndarray:
    """``||z_i - m - V V^T (z_i - m)||^2`` per row, [n] float64 (Z [n, d], V [d, r], mean [d])."""
    Z = _matrix(Z, "Z")
    V = np.asarray(V, dtype=np.float64)
    mean = np.asarray(mean, dtype=np.float64)
    if V.ndim != 2 or V.shape[0] != Z.shape[1] or mean.shape != (Z.shape[1],):
        raise AnalysisInputError(f"V, mean: expected [d={Z.shape[1]}, r] and [d], got {V.shape} and {mean.shape}")
    out = np.empty(Z.shape[0])
    for s in range(0, Z.shape[0], _BLOCK):
        c = Z[s:s + _BLOCK].astype(np.float64) - mean
        res = c - (c @ V) @ V.T
        out[s:s + _BLOCK] = np.einsum("ij,ij->i", res, res)
    return out


def pca_variance_explained(Z_fit, Z_eval, rank: int, *, centred: bool = True) -> float:
    """VE on ``Z_eval`` [m, d] of the rank-``rank`` PCA of ``Z_fit`` [n, d] (module docstring).

    Dimensionless, at most 1; 1 when ``Z_eval`` lies in the fitted subspace (offset by the
    fitting mean when centred). NaN when ``Z_eval`` has no variance about its own mean.
    """
    V, mean = pca_basis(Z_fit, rank, centred=centred)
    Z = _matrix(Z_eval, "Z_eval", V.shape[0])
    return _ve(_centred_sum_sq(Z), float(pca_residual_sq(Z, V, mean).sum()))


def _ve(total: float, residual: float) -> float:
    return 1.0 - residual / total if total > 0 else float("nan")


def random_dictionary_variance_explained(Z_eval, n_atoms: int, k: int, seed: int, coder: str = "mp") -> float:
    """VE on ``Z_eval`` [m, d] of ``k``-sparse codes over a random unit-norm dictionary [d, n_atoms].

    The dictionary is :func:`evidence.sparse.random_dictionary` (Gaussian columns,
    normalised; seeded by ``seed``), the codes :func:`evidence.sparse.sparse_encode` with
    ``coder`` (``"mp"`` or ``"omp"``) at ``k``, the VE :func:`evidence.sparse.variance_explained`.
    NaN when ``Z_eval`` has no variance about its own mean.
    """
    from ..sparse import SparseInputError, random_dictionary, sparse_encode, variance_explained

    Z = _matrix(Z_eval, "Z_eval")
    n_atoms = check.integer(n_atoms, "n_atoms", min_value=1)
    k = check.integer(k, "k", min_value=1)
    if k > n_atoms:
        raise AnalysisInputError(f"k: expected at most n_atoms={n_atoms}, got {k}")
    D = random_dictionary(Z.shape[1], int(n_atoms), int(seed))
    Z32 = Z.astype(np.float32, copy=False)
    try:
        return variance_explained(Z32, D, sparse_encode(Z32, D, int(k), coder))
    except SparseInputError as e:
        if "zero variance" in str(e):
            return float("nan")
        raise AnalysisInputError(str(e)) from None


def gain_over_baseline(ve: float | None, ve_baseline: float | None, *, tol: float = 1e-9) -> float:
    """``(ve - ve_baseline) / (1 - ve_baseline)``: the share of the baseline's unexplained variance explained.

    1 means the model leaves nothing unexplained; 0 means it does no better than the
    baseline; negative means worse. Undefined (NaN) when either VE is missing or NaN, and
    when the baseline leaves at most ``tol`` of the variance unexplained (``1 - ve_baseline
    <= tol``): there is then nothing left to share, and dividing by a round-off-sized
    remainder would give an arbitrary number.
    """
    if ve is None or ve_baseline is None:
        return float("nan")
    ve, base = float(ve), float(ve_baseline)
    if not (np.isfinite(ve) and np.isfinite(base)):
        return float("nan")
    if ve > 1 + tol or base > 1 + tol:
        raise AnalysisInputError(f"ve, ve_baseline: a variance explained is at most 1, got {ve!r} and {base!r}")
    rest = 1.0 - base
    return (ve - base) / rest if rest > tol else float("nan")


def grouped_variance_explained(Z, residual_sq, groups, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """VE of each group of rows, each about its own mean: ``(ve [G] float64, n [G] int64)``.

    Z [n, d] tokens; residual_sq [n] their squared reconstruction errors ``||z_i - r_i||^2``
    (e.g. :func:`evidence.sparse.residual_sq_norms`); groups [n] ints in ``[0, n_groups)``.
    ``ve[g] = 1 - sum_{i in g} residual_sq[i] / sum_{i in g} ||z_i - mean_g||^2``, the
    definition of :func:`evidence.sparse.variance_explained` applied to the group's rows;
    NaN for a group with fewer than 2 rows or no variance.
    """
    Z, r = _residuals(Z, residual_sq)
    g = np.asarray(groups)
    n_groups = check.integer(n_groups, "n_groups", min_value=1)
    if g.shape != (Z.shape[0],) or g.dtype.kind not in "iu":
        raise AnalysisInputError(f"groups: expected integer group ids of shape [{Z.shape[0]}], got {g.shape} {g.dtype}")
    if g.size and (g.min() < 0 or g.max() >= n_groups):
        raise AnalysisInputError(f"groups: expected ids in [0, {n_groups}), got [{int(g.min())}, {int(g.max())}]")
    g = g.astype(np.int64)
    n = np.bincount(g, minlength=n_groups)
    sums = np.zeros((n_groups, Z.shape[1]))
    for s in range(0, Z.shape[0], _BLOCK):
        gb = g[s:s + _BLOCK]
        onehot = np.zeros((n_groups, gb.size))
        onehot[gb, np.arange(gb.size)] = 1.0
        sums += onehot @ Z[s:s + _BLOCK].astype(np.float64)  # one product instead of a slow np.add.at
    means = sums / np.maximum(n, 1)[:, None]
    total = np.zeros(n_groups)
    for s in range(0, Z.shape[0], _BLOCK):
        c = Z[s:s + _BLOCK].astype(np.float64) - means[g[s:s + _BLOCK]]
        total += np.bincount(g[s:s + _BLOCK], weights=np.einsum("ij,ij->i", c, c), minlength=n_groups)
    resid = np.bincount(g, weights=r, minlength=n_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        ve = np.where((n >= 2) & (total > 0), 1.0 - resid / total, np.nan)
    return ve, n


def unexplained_fraction(Z, residual_sq) -> float:
    """``1 - VE`` of the rows of ``Z`` [n, d] about their own mean, from ``residual_sq`` [n].

    NaN when the rows have no variance.
    """
    Z, r = _residuals(Z, residual_sq)
    total = _centred_sum_sq(Z)
    return float(r.sum()) / total if total > 0 else float("nan")


def residual_energy_ratio(Z, residual_sq) -> float:
    """Mean over rows of ``residual_sq[i] / ||z_i||^2`` (rows with ``z_i = 0`` left out); NaN if none.

    The share of each token's own energy its reconstruction misses, averaged over tokens:
    unlike ``1 - VE`` it does not depend on how spread the set is about its mean.
    """
    Z, r = _residuals(Z, residual_sq)
    zz = np.empty(Z.shape[0])
    for s in range(0, Z.shape[0], _BLOCK):
        c = Z[s:s + _BLOCK].astype(np.float64)
        zz[s:s + _BLOCK] = np.einsum("ij,ij->i", c, c)
    ok = zz > 0
    return float(np.mean(r[ok] / zz[ok])) if ok.any() else float("nan")
