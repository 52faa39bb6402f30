"""Planted sparse-dictionary problems: data with a known dictionary and known codes.

Used by the tests and the benchmark as ground truth (atom recovery, oracle VE).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..validation import SPARSE as check


@dataclass
class PlantedProblem:
    """``Z = X D^T + noise``: rows of Z are samples.

    Z: [n, d] float32 samples. D: [d, K] float32 true dictionary (unit columns).
    indices, values: [n, k] true codes (distinct atoms per row, |value| in [0.5, 1.5]).
    noise_std: per-coordinate std of the additive Gaussian noise.
    """

    Z: np.ndarray
    D: np.ndarray
    indices: np.ndarray
    values: np.ndarray
    noise_std: float


def random_dictionary(d: int, K: int, seed: int) -> np.ndarray:
    """Gaussian random dictionary with unit-norm columns, [d, K] float32."""
    rng = np.random.default_rng(seed)
    D = rng.standard_normal((d, K))
    D /= np.linalg.norm(D, axis=0, keepdims=True)
    return D.astype(np.float32)


def planted_problem(n: int, d: int, K: int, k: int, *, noise_std: float = 0.01, seed: int = 0,
                    D: np.ndarray | None = None, chunk: int = 16384) -> PlantedProblem:
    """Draw ``n`` samples, each a ``k``-sparse combination of a random dictionary plus noise.

    Atoms per sample: ``k`` distinct, uniform; coefficient = random sign x U(0.5, 1.5).
    ``D`` [d, K] may be given (unit columns) to share a dictionary between draws
    (e.g. a training and a held-out set). Deterministic for a seed.
    """
    n = check.integer(n, "n", min_value=1)
    k = check.integer(k, "k", min_value=1, max_value=K)
    rng = np.random.default_rng(seed)
    if D is None:
        D = random_dictionary(d, K, int(rng.integers(2**31)))
    D = np.asarray(D, dtype=np.float32)
    Dt = np.ascontiguousarray(D.T)
    Z = np.empty((n, d), dtype=np.float32)
    idx = np.empty((n, k), dtype=np.int64)
    val = np.empty((n, k), dtype=np.float32)
    for s in range(0, n, chunk):
        m = min(chunk, n - s)
        # k distinct atoms per row: the k smallest of K uniforms
        u = rng.random((m, K), dtype=np.float32)
        I = np.argpartition(u, k - 1, axis=1)[:, :k]
        V = (rng.choice([-1.0, 1.0], size=(m, k)) * rng.uniform(0.5, 1.5, size=(m, k))).astype(np.float32)
        Zc = np.zeros((m, d), dtype=np.float32)
        for t in range(k):
            Zc += V[:, t, None] * Dt[I[:, t]]
        Zc += rng.standard_normal((m, d), dtype=np.float32) * np.float32(noise_std)
        Z[s:s + m], idx[s:s + m], val[s:s + m] = Zc, I, V
    return PlantedProblem(Z=Z, D=D, indices=idx, values=val, noise_std=float(noise_std))


def atom_recovery(D_true: np.ndarray, D_found: np.ndarray, threshold: float = 0.95) -> tuple[float, np.ndarray]:
    """Fraction of true atoms matched by some found atom with ``|cos| > threshold``.

    D_true [d, K1], D_found [d, K2], both unit columns. Returns (fraction,
    best |cos| per true atom [K1]). Many true atoms may match the same found atom
    (lenient, the usual K-SVD recovery criterion).
    """
    C = np.abs(D_true.astype(np.float64).T @ D_found.astype(np.float64))
    best = C.max(axis=1)
    return float(np.mean(best > threshold)), best
