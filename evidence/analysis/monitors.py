"""Comparison monitors for out-of-model-scope detection (the usual alternatives to the atom monitor).

Pure numerics (arrays in, arrays out; no I/O). Estimator style: ``fit(X)`` on in-scope
training samples only, returns the monitor; ``score(X)`` returns one score per sample
where **higher means more in-scope**, so every monitor plugs into the same AUROC code
(:mod:`evidence.analysis.roc`) with in-scope as the positive class.
"""

from __future__ import annotations

import numbers

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from ..validation import ANALYSIS as check, AnalysisInputError


def _as_samples(X, name: str, d: int | None = None) -> np.ndarray:
    X = check.real(X, name, ndim=2, shape_doc="[n, d]")
    if d is not None and X.shape[1] != d:
        raise AnalysisInputError(f"{name}: the monitor was fitted on d={d} features, got shape {X.shape}")
    return X


def ledoit_wolf_shrinkage(X: np.ndarray) -> float:
    """Ledoit-Wolf shrinkage intensity in [0, 1] toward ``mu I`` (``mu`` = mean variance) for samples ``X`` [n, d].

    Closed form (Ledoit & Wolf 2004, the estimator scikit-learn also uses):
    ``delta = min(1, b^2 / d^2)`` with ``d^2 = ||S - mu I||_F^2`` and
    ``b^2 = min(d^2, (1/n^2) sum_i ||x_i x_i^T - S||_F^2)``, ``S`` the MLE covariance of
    the centred samples. The sum is computed as ``sum_i ||x_i||^4 - n ||S||_F^2`` (O(n d) given S).
    """
    X = _as_samples(X, "X")
    Xc = X - X.mean(0)
    return _ledoit_wolf(Xc, Xc.T @ Xc / X.shape[0])


def _ledoit_wolf(Xc: np.ndarray, S: np.ndarray) -> float:
    """Shrinkage intensity from centred samples ``Xc`` [n, d] and their MLE covariance ``S``."""
    n = Xc.shape[0]
    mu = np.trace(S) / S.shape[0]
    d2 = np.sum((S - mu * np.eye(S.shape[0])) ** 2)
    if d2 <= 0:
        return 0.0  # S is already a multiple of the identity
    sq = np.einsum("ij,ij->i", Xc, Xc)
    b2 = min(d2, (np.sum(sq ** 2) - n * np.sum(S ** 2)) / n ** 2)
    return float(max(0.0, b2 / d2))


class MahalanobisMonitor:
    """Score = minus the squared Mahalanobis distance to the in-scope training distribution.

    ``shrinkage``: ``"ledoit-wolf"`` (default; intensity from :func:`ledoit_wolf_shrinkage`)
    or a fixed number in [0, 1]. The covariance is ``(1 - delta) S + delta mu I`` with
    ``S`` the maximum-likelihood covariance (divided by n) and ``mu = trace(S) / d``;
    shrinkage keeps it invertible when samples are few for the dimension. Fitted
    attributes: ``mean_`` [d], ``covariance_`` [d, d], ``shrinkage_``.
    """

    def __init__(self, shrinkage="ledoit-wolf"):
        if not (shrinkage == "ledoit-wolf" or (isinstance(shrinkage, numbers.Real)
                                                and not isinstance(shrinkage, bool))):
            raise AnalysisInputError(f"shrinkage: expected 'ledoit-wolf' or a number in [0, 1], got {shrinkage!r}")
        if shrinkage != "ledoit-wolf":
            shrinkage = check.fraction(shrinkage, "shrinkage", open_low=False)
        self.shrinkage = shrinkage

    def fit(self, X) -> "MahalanobisMonitor":
        """Fit on in-scope samples ``X`` [n, d] (n >= 2); returns ``self``."""
        X = _as_samples(X, "X")
        if X.shape[0] < 2:
            raise AnalysisInputError(f"X: a covariance needs at least 2 samples, got {X.shape[0]}")
        n, d = X.shape
        self.mean_ = X.mean(0)
        Xc = X - self.mean_
        S = Xc.T @ Xc / n
        delta = _ledoit_wolf(Xc, S) if self.shrinkage == "ledoit-wolf" else self.shrinkage
        mu = np.trace(S) / d
        self.covariance_ = (1 - delta) * S + delta * mu * np.eye(d)
        self.shrinkage_ = float(delta)
        try:
            self._chol = cho_factor(self.covariance_, lower=True)
        except np.linalg.LinAlgError:
            raise AnalysisInputError(
                f"X: the covariance of {n} samples in d={d} is singular with shrinkage {delta:g}; use "
                f"shrinkage='ledoit-wolf' or a value > 0, or more samples") from None
        return self

    def mahalanobis_sq(self, X) -> np.ndarray:
        """Squared Mahalanobis distances [n] of ``X`` [n, d] to the fitted mean."""
        if not hasattr(self, "mean_"):
            raise AnalysisInputError("MahalanobisMonitor: call fit(X) on in-scope samples before scoring")
        Xc = _as_samples(X, "X", self.mean_.shape[0]) - self.mean_
        return np.einsum("ij,ij->i", Xc, cho_solve(self._chol, Xc.T).T)

    def score(self, X) -> np.ndarray:
        """In-scope score [n] = ``-mahalanobis_sq(X)`` (higher = more in-scope)."""
        return -self.mahalanobis_sq(X)


class KNNCosineMonitor:
    """Score = minus the mean cosine distance to the ``k`` nearest in-scope training samples.

    Cosine distance ``1 - cos(x, t)``; neighbours are the ``k`` training samples with the
    largest cosine similarity. Scoring a training sample finds itself among its
    neighbours (distance 0), so score held-out samples. Zero vectors have no direction
    and are an error. ``chunk`` rows are compared at a time (memory O(chunk * n_train)).
    """

    def __init__(self, k: int = 5, chunk: int = 2048):
        self.k = check.integer(k, "k", min_value=1)
        self.chunk = check.integer(chunk, "chunk", min_value=1)

    @staticmethod
    def _unit(X: np.ndarray, name: str) -> np.ndarray:
        norms = np.linalg.norm(X, axis=1)
        if (norms == 0).any():
            raise AnalysisInputError(
                f"{name}: row {int(np.flatnonzero(norms == 0)[0])} is the zero vector; cosine distance is undefined")
        return X / norms[:, None]

    def fit(self, X) -> "KNNCosineMonitor":
        """Store the unit-normalised in-scope samples ``X`` [n, d] (n >= k); returns ``self``."""
        X = _as_samples(X, "X")
        if X.shape[0] < self.k:
            raise AnalysisInputError(f"X: k={self.k} neighbours need at least {self.k} training samples, "
                                     f"got {X.shape[0]}")
        self.train_ = self._unit(X, "X")
        return self

    def score(self, X) -> np.ndarray:
        """In-scope score [n] = ``-mean_{k nearest} (1 - cos)`` (in [-2, 0]; higher = more in-scope)."""
        if not hasattr(self, "train_"):
            raise AnalysisInputError("KNNCosineMonitor: call fit(X) on in-scope samples before scoring")
        U = self._unit(_as_samples(X, "X", self.train_.shape[1]), "X")
        out = np.empty(U.shape[0])
        k = self.k
        for s in range(0, U.shape[0], self.chunk):
            sim = U[s:s + self.chunk] @ self.train_.T
            top = np.partition(sim, sim.shape[1] - k, axis=1)[:, -k:]
            out[s:s + self.chunk] = -np.mean(1.0 - top, axis=1)
        return out


def softargmax_entropy(alpha) -> np.ndarray:
    """Output-side in-scope score [n] = minus the mean entropy (nats) of the soft-argmax weights.

    ``alpha`` [n, N, K]: for each sample, keypoint ``k``'s weights over the ``N`` patches
    (each column sums to 1; all ``N`` patches, as the head uses them). Entropy
    ``H_k = -sum_p alpha log alpha`` (``0 log 0 = 0``), averaged over keypoints; a peaked
    (confident) head has low entropy, so the score is ``-mean_k H_k``: higher = more
    in-scope, between ``-log N`` and 0.
    """
    a = check.real(alpha, "alpha", ndim=3, shape_doc="[n, N, K]")
    if (a < 0).any():
        raise AnalysisInputError("alpha: soft-argmax weights must be >= 0")
    sums = a.sum(1)
    if not np.allclose(sums, 1.0, atol=1e-3):
        i, k = (int(v) for v in np.argwhere(~np.isclose(sums, 1.0, atol=1e-3))[0])
        raise AnalysisInputError(
            f"alpha: weights over patches (axis 1) must sum to 1; sample {i}, keypoint {k} sums to {sums[i, k]:.6g}")
    with np.errstate(divide="ignore", invalid="ignore"):
        plogp = np.where(a > 0, a * np.log(a), 0.0)
    return plogp.sum(1).mean(1)
