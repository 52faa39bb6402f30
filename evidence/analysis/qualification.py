"""Planted ground truth for qualifying the analyses, and the measures of how well it is recovered.

Pure numerics (arrays in, arrays out; no I/O). Each generator plants a known answer
(which atoms are domain-invariant, which atoms the head reads, which features drive a
label) so a run can show that the analysis recovers it before its measurements on
the real model are read. The dictionary's own planted problem lives in
:mod:`evidence.sparse.synthetic`. Every generator is seeded and small enough to run
in well under a second.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import expit
from scipy.stats import spearmanr

from ._checks import AnalysisInputError, as_generator, as_labels, as_real, check_int


class PlantedRates(NamedTuple):
    """Result of :func:`planted_cv_rates`: ``rates`` [K, S] and ``content`` [K] bool (planted invariant atoms)."""

    rates: np.ndarray
    content: np.ndarray


class PlantedReliance(NamedTuple):
    """Result of :func:`planted_reliance_problem`.

    W [4, d], D [d, K] (unit columns), mean_abs [K]; true_scores [K] known by
    construction (not computed from W @ D); true_order [K]: atom ids, highest true score first.
    """

    W: np.ndarray
    D: np.ndarray
    mean_abs: np.ndarray
    true_scores: np.ndarray
    true_order: np.ndarray


class PlantedLogreg(NamedTuple):
    """Result of :func:`planted_logreg`: A [n, K] uint8 0/1, y [n] uint8, support [K] bool, b, beta [K]."""

    A: np.ndarray
    y: np.ndarray
    support: np.ndarray
    b: float
    beta: np.ndarray


def planted_cv_rates(K: int, S: int, n_content: int, seed=0, *, rate_range=(0.02, 0.2), noise: float = 0.05,
                     leak: float = 0.1) -> PlantedRates:
    """Activation rates [K, S] with ``n_content`` domain-invariant atoms and the rest domain-specific.

    Invariant atoms (the first ``n_content`` after a seeded shuffle, flagged in
    ``content``) have one base rate on every domain, jittered by a relative ``noise``
    (0 gives exactly equal rates). Each domain-specific atom fires at its base rate on
    one home domain and at ``leak`` times it elsewhere. Base rates are uniform in
    ``rate_range``. Note that the median split labels half of the active atoms
    contentful whatever the truth, so ``n_content = K // 2`` is the case in which a
    perfect recovery is possible.
    """
    K = check_int(K, "K", min_value=2)
    S = check_int(S, "S", min_value=2)
    n_content = check_int(n_content, "n_content", min_value=0)
    if n_content > K:
        raise AnalysisInputError(f"n_content: at most K={K} atoms can be planted, got {n_content}")
    lo, hi = rate_range
    if not 0 < lo <= hi <= 2 / 3:
        # the jitter is clipped to x1.5, so 2/3 keeps every rate <= 1
        raise AnalysisInputError(f"rate_range: expected 0 < low <= high <= 2/3, got {rate_range}")
    if not 0 <= noise <= 0.5 or not 0 <= leak < 1:
        raise AnalysisInputError(f"noise in [0, 0.5] and leak in [0, 1) expected, got {noise}, {leak}")
    rng = as_generator(seed)
    base = rng.uniform(lo, hi, size=K)
    content = np.zeros(K, bool)
    content[rng.permutation(K)[:n_content]] = True
    rates = np.repeat(base[:, None], S, axis=1)
    jitter = np.clip(1 + noise * rng.standard_normal((K, S)), 0.5, 1.5)
    rates[content] *= jitter[content]
    home = rng.integers(0, S, size=K)
    style = ~content
    rates[style] *= leak
    rates[np.flatnonzero(style), home[style]] = base[style]
    return PlantedRates(rates, content)


def sample_counts(rates, n_patches, seed=0) -> np.ndarray:
    """Activation counts [K, S] drawn binomially from ``rates`` [K, S] with ``n_patches`` [S] patches per domain.

    Feeds :func:`evidence.analysis.content_style.activation_rates` so that the split is
    qualified with sampling noise, as on real data.
    """
    r = as_real(rates, "rates", ndim=2, shape_doc="[K, S]")
    n = as_real(n_patches, "n_patches", ndim=1, shape_doc="[S]", dtype=np.int64)
    if n.shape[0] != r.shape[1]:
        raise AnalysisInputError(f"n_patches: expected one count per domain ({r.shape[1]}), got {n.shape[0]}")
    return as_generator(seed).binomial(n[None, :], r)


def precision_recall(pred, true) -> tuple[float, float]:
    """Precision and recall of a predicted mask ``pred`` [K] against ``true`` [K] (both bool).

    Precision is NaN when nothing is predicted, recall NaN when nothing is true.
    """
    p = as_labels(pred, "pred")
    t = as_labels(true, "true", p.shape[0])
    tp = float((p & t).sum())
    precision = tp / p.sum() if p.any() else float("nan")
    recall = tp / t.sum() if t.any() else float("nan")
    return float(precision), float(recall)


def planted_reliance_problem(d: int, K: int, seed=0, *, head_scale: float = 2.0) -> PlantedReliance:
    """A head and dictionary whose reliance scores are known by construction.

    ``W`` [4, d] has orthogonal rows of norm ``head_scale``; atom ``j`` is
    ``c_j u_j + sqrt(1 - c_j^2) v_j`` with ``u_j`` a unit vector in the row space of ``W``
    and ``v_j`` a unit vector orthogonal to it, so ``||W d_j|| = head_scale * c_j``
    exactly. With ``c_j`` and ``mean_abs_j`` drawn at random the true score is
    ``head_scale * c_j * mean_abs_j``. Needs ``d > 4``.
    """
    d = check_int(d, "d", min_value=5)
    K = check_int(K, "K", min_value=2)
    rng = as_generator(seed)
    Q = np.linalg.qr(rng.standard_normal((d, d)))[0]
    rows, rest = Q[:, :4], Q[:, 4:]  # row space of W, and its orthogonal complement
    W = head_scale * rows.T
    u = rows @ rng.standard_normal((4, K))
    v = rest @ rng.standard_normal((d - 4, K))
    u /= np.linalg.norm(u, axis=0)
    v /= np.linalg.norm(v, axis=0)
    c = rng.uniform(0.05, 1.0, size=K)
    D = c * u + np.sqrt(1 - c ** 2) * v
    mean_abs = rng.uniform(0.01, 1.0, size=K)
    true = head_scale * c * mean_abs
    return PlantedReliance(W, D, mean_abs, true, np.argsort(-true, kind="stable"))


def spearman(a, b) -> float:
    """Spearman rank correlation of ``a`` [n] and ``b`` [n] (average ranks for ties)."""
    x = as_real(a, "a", ndim=1, shape_doc="[n]")
    y = as_real(b, "b", ndim=1, shape_doc="[n]")
    if x.shape != y.shape or x.size < 2:
        raise AnalysisInputError(f"a and b: expected two arrays of the same length >= 2, got {x.shape}, {y.shape}")
    return float(spearmanr(x, y).statistic)


def planted_logreg(n: int, K: int, n_true: int, seed=0, *, p_active: float = 0.15,
                   strength: float = 2.5) -> PlantedLogreg:
    """A sparse sign-constrained logistic problem with a known support.

    Binary features ``A`` [n, K] fire independently with probability ``p_active``; the
    ``n_true`` atoms of ``support`` (seeded choice) have weight ``strength`` and the
    rest 0; the intercept ``b <= 0`` is set so that about half of the labels are 1;
    ``y ~ Bernoulli(sigmoid(b + A beta))``.
    """
    n = check_int(n, "n", min_value=2)
    K = check_int(K, "K", min_value=1)
    n_true = check_int(n_true, "n_true", min_value=1)
    if n_true > K:
        raise AnalysisInputError(f"n_true: at most K={K} relevant features, got {n_true}")
    rng = as_generator(seed)
    support = np.zeros(K, bool)
    support[rng.permutation(K)[:n_true]] = True
    beta = np.where(support, strength, 0.0)
    A = (rng.random((n, K)) < p_active).astype(np.uint8)
    b = -strength * n_true * p_active  # centres the logit, so the classes come out about balanced
    y = (rng.random(n) < expit(b + A @ beta)).astype(np.uint8)
    return PlantedLogreg(A, y, support, float(b), beta)


def auroc_pairwise(scores, labels) -> float:
    """AUROC by counting every (positive, negative) pair, ties one half: an O(n_pos * n_neg) oracle.

    Independent of :func:`evidence.analysis.roc.auroc` (no ranks, no sorting); meant for
    qualification on a few thousand samples at most.
    """
    s = as_real(scores, "scores", ndim=1, shape_doc="[n]")
    y = as_labels(labels, "labels", s.shape[0])
    pos, neg = s[y], s[~y]
    if pos.size == 0 or neg.size == 0:
        raise AnalysisInputError("labels: the AUROC needs both classes")
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)
