"""AUROC, ROC curves, bootstrap intervals and the detection rate at a fixed in-scope retention.

Pure numerics (arrays in, arrays out; no I/O). Convention everywhere: label 1 is the
positive (in-scope) class and a **higher score means more in-scope**.

The AUROC is the Mann-Whitney statistic: the probability that a random positive
scores above a random negative, ties counted one half. It is computed from average
ranks, so ties are handled exactly and the cost is one sort.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.stats import rankdata

from ._checks import AnalysisInputError, as_generator, as_labels, as_real, check_fraction, check_int


class AurocInterval(NamedTuple):
    """Result of :func:`bootstrap_auroc_ci`: the full-sample AUROC and a percentile interval."""

    estimate: float
    low: float
    high: float
    level: float
    n_resamples: int


class RetentionPoint(NamedTuple):
    """Result of :func:`detection_rate_at_retention` (unpacks as ``threshold, rate``)."""

    threshold: float
    detection_rate: float


def _scores_labels(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    s = as_real(scores, "scores", ndim=1, shape_doc="[n]")
    y = as_labels(labels, "labels", s.shape[0])
    n_pos = int(y.sum())
    if n_pos == 0 or n_pos == y.size:
        raise AnalysisInputError(
            f"labels: the AUROC needs both classes, got {n_pos} positive(s) and {y.size - n_pos} negative(s)")
    return s, y


def _auc_from_ranks(ranks: np.ndarray, y: np.ndarray) -> np.ndarray:
    """AUROC per row of ``ranks`` [..., n] (average ranks of the scores), labels ``y`` [..., n]."""
    n_pos = y.sum(-1)
    n_neg = y.shape[-1] - n_pos
    u = (ranks * y).sum(-1) - n_pos * (n_pos + 1) / 2.0
    return u / (n_pos * n_neg)


def auroc(scores, labels) -> float:
    """Area under the ROC curve [0, 1] of ``scores`` [n] for binary ``labels`` [n] (1 = positive).

    Ties between a positive and a negative count one half (average ranks). Raises
    :class:`AnalysisInputError` for NaN scores, non-binary labels or a single class.
    """
    s, y = _scores_labels(scores, labels)
    return float(_auc_from_ranks(rankdata(s), y))


def roc_curve(scores, labels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ROC curve: ``fpr``, ``tpr``, ``thresholds`` (each [m], m = distinct scores + 1).

    A sample is called positive when ``score >= threshold``. ``thresholds`` decrease,
    starting at ``+inf`` (nothing called positive: the point (0, 0)) and ending at the
    lowest score (everything positive: (1, 1)). The trapezoid area under
    (fpr, tpr) equals :func:`auroc`.
    """
    s, y = _scores_labels(scores, labels)
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s) != 0), s.size - 1]  # last index of each distinct score
    tp = np.cumsum(y)[last]
    fp = (last + 1) - tp
    tpr = np.r_[0.0, tp / y.sum()]
    fpr = np.r_[0.0, fp / (y.size - y.sum())]
    return fpr, tpr, np.r_[np.inf, s[last]]


def bootstrap_auroc_ci(scores, labels, B: int = 1000, seed=0, level: float = 0.95,
                       chunk: int = 100) -> AurocInterval:
    """Stratified percentile bootstrap interval of the AUROC.

    Positives and negatives are resampled with replacement separately (each keeps its
    count), ``B`` times, from a numpy Generator seeded with ``seed``; the interval is the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the resampled AUROCs. Each
    resample costs O(n) (no sort); memory O(chunk * n_distinct_scores).
    """
    s, y = _scores_labels(scores, labels)
    B = check_int(B, "B", min_value=1)
    level = check_fraction(level, "level")
    chunk = check_int(chunk, "chunk", min_value=1)
    rng = as_generator(seed)
    # a resample's AUROC only needs how many times each distinct score was drawn per class:
    # with negatives' multiplicities summed below each score, it is one dot product, no sort
    values, inverse = np.unique(s, return_inverse=True)
    U = values.size
    u_pos, u_neg = inverse[y], inverse[~y]
    n_pos, n_neg = u_pos.size, u_neg.size
    aucs = np.empty(B)
    for start in range(0, B, chunk):
        b = min(chunk, B - start)
        off = (np.arange(b) * U)[:, None]
        w_pos = np.bincount((u_pos[rng.integers(0, n_pos, size=(b, n_pos))] + off).ravel(),
                            minlength=b * U).reshape(b, U)
        w_neg = np.bincount((u_neg[rng.integers(0, n_neg, size=(b, n_neg))] + off).ravel(),
                            minlength=b * U).reshape(b, U)
        below = np.cumsum(w_neg, axis=1) - w_neg
        aucs[start:start + b] = np.einsum("bu,bu->b", w_pos, below + 0.5 * w_neg) / (n_pos * n_neg)
    lo, hi = np.quantile(aucs, [(1 - level) / 2, (1 + level) / 2])
    return AurocInterval(float(_auc_from_ranks(rankdata(s), y)), float(lo), float(hi), level, B)


def detection_rate_at_retention(scores_in, scores_out, retention: float = 0.95) -> RetentionPoint:
    """Threshold keeping ``retention`` of in-scope samples, and the share of out-of-scope samples it flags.

    A sample is flagged out-of-scope when ``score < threshold``. The threshold is the
    largest one that still keeps at least ``retention`` of the in-scope scores: with the
    in-scope scores sorted ascending, ``threshold = sorted_in[floor((1 - retention) * n_in)]``
    (an order statistic, so it is an observed score and no interpolation is involved).
    Ties at the threshold are kept, so the kept share can exceed ``retention``.
    ``detection_rate`` = share of ``scores_out`` strictly below the threshold.
    """
    s_in = np.sort(as_real(scores_in, "scores_in", ndim=1, shape_doc="[n_in]"))
    s_out = as_real(scores_out, "scores_out", ndim=1, shape_doc="[n_out]")
    retention = check_fraction(retention, "retention")
    # the tiny slack keeps e.g. (1 - 0.95) * 100 from rounding down to 4
    m = min(int(math.floor((1.0 - retention) * s_in.size + 1e-9)), s_in.size - 1)
    thr = float(s_in[m])
    return RetentionPoint(thr, float(np.mean(s_out < thr)))
