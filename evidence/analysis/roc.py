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

from ..validation import ANALYSIS as check, AnalysisInputError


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
    s = check.real(scores, "scores", ndim=1, shape_doc="[n]")
    y = check.labels(labels, "labels", s.shape[0])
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
                       chunk: int = 100, groups=None) -> AurocInterval:
    """Percentile bootstrap interval of the AUROC, stratified or by clusters.

    Without ``groups``: positives and negatives are resampled with replacement
    separately (each keeps its count). With ``groups`` ([n] ids): whole groups are
    resampled with replacement (a cluster bootstrap), so that samples that are not
    independent (the in- and out-of-scope crops of one image, the renderings of one
    approach in several domains, the frames of one approach) move together; resamples
    that lose a class are drawn again. ``B`` resamples from a numpy Generator seeded
    with ``seed``; the interval is the ``(1 - level) / 2`` and ``(1 + level) / 2``
    quantiles. Resample ``j`` uses the ``j``-th draws of the generator whatever
    ``chunk`` is (a memory knob only). Each resample costs O(n), no sort.
    """
    s, y = _scores_labels(scores, labels)
    B = check.integer(B, "B", min_value=1)
    level = check.fraction(level, "level")
    chunk = check.integer(chunk, "chunk", min_value=1)
    rng = check.generator(seed)
    # a resample's AUROC only needs the weight drawn at each distinct score per class: with
    # the negatives' weights summed below each score it is one dot product, no sort
    values, inverse = np.unique(s, return_inverse=True)
    U = values.size
    if groups is not None:
        g = np.asarray(groups)
        if g.shape != s.shape:
            raise AnalysisInputError(f"groups: expected one id per score ({s.size}), got shape {g.shape}")
        _, gid = np.unique(g, return_inverse=True)
        aucs = _cluster_bootstrap(inverse, y, gid, U, B, rng)
    else:
        u_pos, u_neg = inverse[y], inverse[~y]
        n_pos, n_neg = u_pos.size, u_neg.size
        aucs = np.empty(B)
        for start in range(0, B, chunk):
            b = min(chunk, B - start)
            off = (np.arange(b) * U)[:, None]
            # one row of uniforms per resample (positives' draws, then negatives'): resample j
            # sees the same numbers for any chunk size
            r = rng.random((b, n_pos + n_neg))
            i_pos = np.minimum((r[:, :n_pos] * n_pos).astype(np.int64), n_pos - 1)
            i_neg = np.minimum((r[:, n_pos:] * n_neg).astype(np.int64), n_neg - 1)
            w_pos = np.bincount((u_pos[i_pos] + off).ravel(), minlength=b * U).reshape(b, U)
            w_neg = np.bincount((u_neg[i_neg] + off).ravel(), minlength=b * U).reshape(b, U)
            aucs[start:start + b] = _weighted_auc(w_pos, w_neg)
    lo, hi = np.quantile(aucs, [(1 - level) / 2, (1 + level) / 2])
    return AurocInterval(float(_auc_from_ranks(rankdata(s), y)), float(lo), float(hi), level, B)


def _weighted_auc(w_pos: np.ndarray, w_neg: np.ndarray) -> np.ndarray:
    """AUROC of each row of per-distinct-score weights [b, U] (scores ascending), ties one half."""
    below = np.cumsum(w_neg, axis=1) - w_neg
    return (np.einsum("bu,bu->b", w_pos, below + 0.5 * w_neg)
            / (w_pos.sum(axis=1) * w_neg.sum(axis=1)))


def _cluster_bootstrap(inverse: np.ndarray, y: np.ndarray, gid: np.ndarray, U: int, B: int,
                       rng: np.random.Generator) -> np.ndarray:
    G = int(gid.max()) + 1
    pos_in = np.bincount(gid[y], minlength=G) > 0
    neg_in = np.bincount(gid[~y], minlength=G) > 0
    if G < 2:
        raise AnalysisInputError("groups: a cluster bootstrap needs at least 2 groups")
    aucs = np.empty(B)
    for j in range(B):
        for _ in range(1000):
            counts = np.bincount(rng.integers(0, G, size=G), minlength=G)
            if (counts * pos_in).any() and (counts * neg_in).any():
                break
        else:  # pragma: no cover - needs a group structure where almost no draw holds both classes
            raise AnalysisInputError("groups: resamples keep losing a class; too few groups of each class")
        w = counts[gid].astype(np.float64)
        w_pos = np.bincount(inverse[y], weights=w[y], minlength=U)[None]
        w_neg = np.bincount(inverse[~y], weights=w[~y], minlength=U)[None]
        aucs[j] = _weighted_auc(w_pos, w_neg)[0]
    return aucs


class DifferenceInterval(NamedTuple):
    """AUROC(a) - AUROC(b) on the same samples, with a paired percentile bootstrap interval."""

    estimate: float
    low: float
    high: float
    level: float
    n_resamples: int


def bootstrap_auroc_difference(scores_a, scores_b, labels, B: int = 1000, seed=0, level: float = 0.95,
                               groups=None) -> DifferenceInterval:
    """Paired bootstrap of ``AUROC(scores_a) - AUROC(scores_b)`` on the same samples.

    Both monitors are scored on every resample (the same draws: stratified by class
    without ``groups``, whole groups with them), so the interval is that of the
    difference itself; two marginal intervals that overlap say nothing about it.
    """
    sa, y = _scores_labels(scores_a, labels)
    sb, _ = _scores_labels(scores_b, labels)
    B = check.integer(B, "B", min_value=1)
    level = check.fraction(level, "level")
    rng = check.generator(seed)
    ua = np.unique(sa, return_inverse=True)[1]
    ub = np.unique(sb, return_inverse=True)[1]
    Ua, Ub = int(ua.max()) + 1, int(ub.max()) + 1
    if groups is not None:
        gid = np.unique(np.asarray(groups), return_inverse=True)[1]
        if gid.shape != y.shape:
            raise AnalysisInputError(f"groups: expected one id per score ({y.size}), got shape {gid.shape}")
        G = int(gid.max()) + 1
        if G < 2:
            raise AnalysisInputError("groups: a cluster bootstrap needs at least 2 groups")
        pos_in = np.bincount(gid[y], minlength=G) > 0
        neg_in = np.bincount(gid[~y], minlength=G) > 0
    pos, neg = np.flatnonzero(y), np.flatnonzero(~y)
    diffs = np.empty(B)
    for j in range(B):
        if groups is not None:
            while True:
                counts = np.bincount(rng.integers(0, G, size=G), minlength=G)
                if (counts * pos_in).any() and (counts * neg_in).any():
                    break
            w = counts[gid].astype(np.float64)
        else:
            w = np.zeros(y.size)
            np.add.at(w, pos[rng.integers(0, pos.size, size=pos.size)], 1.0)
            np.add.at(w, neg[rng.integers(0, neg.size, size=neg.size)], 1.0)
        auc = []
        for u, U in ((ua, Ua), (ub, Ub)):
            w_pos = np.bincount(u[y], weights=w[y], minlength=U)[None]
            w_neg = np.bincount(u[~y], weights=w[~y], minlength=U)[None]
            auc.append(_weighted_auc(w_pos, w_neg)[0])
        diffs[j] = auc[0] - auc[1]
    lo, hi = np.quantile(diffs, [(1 - level) / 2, (1 + level) / 2])
    est = _auc_from_ranks(rankdata(sa), y) - _auc_from_ranks(rankdata(sb), y)
    return DifferenceInterval(float(est), float(lo), float(hi), level, B)


def detection_rate_at_retention(scores_in, scores_out, retention: float = 0.95) -> RetentionPoint:
    """Threshold keeping ``retention`` of in-scope samples, and the share of out-of-scope samples it flags.

    A sample is flagged out-of-scope when ``score < threshold``. The threshold is the
    largest one that still keeps at least ``retention`` of the in-scope scores: with the
    in-scope scores sorted ascending, ``threshold = sorted_in[floor((1 - retention) * n_in)]``
    (an order statistic, so it is an observed score and no interpolation is involved).
    Ties at the threshold are kept, so the kept share can exceed ``retention``.
    ``detection_rate`` = share of ``scores_out`` strictly below the threshold.
    """
    s_in = np.sort(check.real(scores_in, "scores_in", ndim=1, shape_doc="[n_in]"))
    s_out = check.real(scores_out, "scores_out", ndim=1, shape_doc="[n_out]")
    retention = check.fraction(retention, "retention")
    # the tiny slack keeps e.g. (1 - 0.95) * 100 from rounding down to 4
    m = min(int(math.floor((1.0 - retention) * s_in.size + 1e-9)), s_in.size - 1)
    thr = float(s_in[m])
    return RetentionPoint(thr, float(np.mean(s_out < thr)))
