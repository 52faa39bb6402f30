"""Per-atom causal effects on the keypoint head: remove one atom, or scrub it, and measure the error change.

Pure numerics (arrays in, arrays out; no I/O). The reliance score ``||W d_j|| E|x_j|``
(:mod:`evidence.analysis.reliance`) is a proxy for how much the head depends on atom j;
this module measures the dependence directly, atom by atom, on sparse reconstructions of
the non-cue patch tokens (the cue patch is never touched, as in
:mod:`evidence.analysis.ablation`):

* **removal**: atom j's coefficient set to 0 in every code (a one-atom-less mask through
  :func:`evidence.analysis.ablation.linear_head_keypoints`);
* **activation scrubbing**: atom j's coefficient in every non-cue token of an image of
  domain s replaced by a constant, its mean coefficient over another domain
  (:func:`domain_mean_coefficients`, :func:`scrub_reference_domains`), through
  :func:`replaced_atom_keypoints`.

The effect of a variant is the change in mean keypoint error over visible keypoints,
``MAE(variant) - MAE(all-atom reconstruction)`` in crop px, overall and per corner, with a
bootstrap percentile interval from resampling weights (:func:`causal_effects`). How well
the score ranks the effects is a Spearman rank correlation (:func:`spearman`); the share of
the positive effects that falls on contentful atoms is :func:`positive_share`.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
import scipy.sparse as sp

from ..validation import ANALYSIS as check, AnalysisInputError
from .ablation import MAX_LOGITS_PER_CALL, check_code_rows, check_head_inputs
from .pooling import CUE_PATCH


class CausalEffects(NamedTuple):
    """Result of :func:`causal_effects`; all effects in crop px, ``MAE(variant) - MAE(reference)``.

    effect [V]: over every visible keypoint; ci [V, 2]: its percentile interval (low, high) at
    ``level`` over the resamples (NaN without resamples); per_corner [V, n_kp]: over the visible
    keypoints of one corner (NaN for a corner never visible); per_corner_ci [V, n_kp, 2];
    samples [R, V]: the overall effect in every resample; level: the interval's level.
    """

    effect: np.ndarray
    ci: np.ndarray
    per_corner: np.ndarray
    per_corner_ci: np.ndarray
    samples: np.ndarray
    level: float


def top_atoms(scores, n: int) -> np.ndarray:
    """The ``n`` atoms [min(n, K)] int64 with the highest ``scores`` [K], highest first (ties: lower id first)."""
    s = check.real(scores, "scores", ndim=1, shape_doc="[K]")
    n = check.integer(n, "n", min_value=0)
    return np.argsort(-s, kind="stable")[:n].astype(np.int64)


def control_atoms(pool, exclude, n: int, seed) -> np.ndarray:
    """``min(n, available)`` atoms drawn uniformly without replacement from ``pool & ~exclude``, ascending.

    ``pool`` / ``exclude`` [K] bool; ``seed``: int >= 0 or numpy Generator. The control of
    the top-scored atoms: atoms of the same pool that were not selected by score.
    """
    pool, exclude = np.asarray(pool), np.asarray(exclude)
    if pool.dtype != bool or exclude.dtype != bool or pool.ndim != 1 or pool.shape != exclude.shape:
        raise AnalysisInputError(f"pool / exclude: expected bool masks [K] of one shape, got {pool.dtype} "
                                 f"{pool.shape} and {exclude.dtype} {exclude.shape}")
    n = check.integer(n, "n", min_value=0)
    avail = np.flatnonzero(pool & ~exclude)
    rng = check.generator(seed)
    return np.sort(rng.choice(avail, size=min(n, avail.size), replace=False)).astype(np.int64)


def removal_masks(n_atoms: int, atoms) -> np.ndarray:
    """Atom masks [V, K] bool for :func:`~evidence.analysis.ablation.linear_head_keypoints`: row v keeps all but ``atoms[v]``."""
    K = check.integer(n_atoms, "n_atoms", min_value=1)
    a = _atom_ids(atoms, K)
    masks = np.ones((a.size, K), bool)
    masks[np.arange(a.size), a] = False
    return masks


def domain_mean_coefficients(idx, val, token_domain, n_atoms: int, n_domains: int) -> tuple[np.ndarray, np.ndarray]:
    """Signed mean coefficient and activation rate of every atom per domain, ``([K, S], [K, S])`` float64.

    ``idx`` / ``val`` [T, k]: sparse codes of T tokens (an atom picked twice in one row is
    summed, as a reconstruction sums it); ``token_domain`` [T] int in 0..S-1. mean[j, s] =
    sum of x_j over the tokens of domain s / their number (tokens not using j count as 0);
    rate[j, s] = share of those tokens whose code uses j with a non-zero coefficient. NaN
    for a domain without tokens.
    """
    idx, val, dom = np.asarray(idx), np.asarray(val, dtype=np.float64), np.asarray(token_domain)
    K = check.integer(n_atoms, "n_atoms", min_value=1)
    S = check.integer(n_domains, "n_domains", min_value=1)
    if idx.ndim != 2 or idx.shape != val.shape or dom.shape != (idx.shape[0],):
        raise AnalysisInputError(f"idx / val [T, k] and token_domain [T]: shapes {idx.shape}, {val.shape}, "
                                 f"{dom.shape} disagree")
    _atom_ids(idx.ravel(), K)
    if dom.dtype.kind not in "iu" or (dom.size and (dom.min() < 0 or dom.max() >= S)):
        raise AnalysisInputError(f"token_domain: expected integer domain indices in 0..{S - 1}")
    T, k = idx.shape
    # copies: sum_duplicates sorts in place, and ravel() of the caller's arrays would be views
    codes = sp.csr_matrix((val.ravel().copy(), idx.ravel().copy(), np.arange(0, T * k + 1, k)), shape=(T, K))
    codes.sum_duplicates()
    by_dom = sp.csr_matrix((np.ones(T), (dom, np.arange(T))), shape=(S, T))
    sums = np.asarray((by_dom @ codes).todense()).T  # [K, S]
    used = codes.copy()
    used.data = (used.data != 0).astype(np.float64)
    hits = np.asarray((by_dom @ used).todense()).T
    n = np.bincount(dom, minlength=S).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / n, hits / n


def scrub_reference_domains(rates) -> np.ndarray:
    """Reference domain [K, S] int64 of each atom's scrubbing for images of each domain.

    ``rates`` [K, S]: activation rate of atom j on domain s (NaN: a domain without tokens).
    ref[j, s] is the domain other than s where atom j is least active (lowest rate; ties:
    the lower index), -1 where no other domain has tokens. Needs S >= 2.
    """
    r = check.real(rates, "rates", ndim=2, shape_doc="[K, S]", finite=False)
    K, S = r.shape
    if S < 2:
        raise AnalysisInputError(f"rates: scrubbing with another domain's mean needs at least 2 domains, got {S}")
    filled = np.where(np.isnan(r), np.inf, r)
    ref = np.empty((K, S), np.int64)
    for s in range(S):
        other = filled.copy()
        other[:, s] = np.inf
        best = np.argmin(other, axis=1)  # first minimum: the lower index on ties
        ref[:, s] = np.where(np.isfinite(other[np.arange(K), best]), best, -1)
    return ref


def replaced_atom_keypoints(patches, idx, val, D, W, atoms, values, readout: Callable[[np.ndarray], np.ndarray], *,
                            cue_patch: int = CUE_PATCH, max_logits: int = MAX_LOGITS_PER_CALL) -> np.ndarray:
    """Keypoints [V, B, n_kp, 2] float64 of a head ``readout(tokens @ W.T)`` with one atom's coefficient replaced.

    Variant v sets atom ``atoms[v]``'s coefficient to ``values[v, b]`` in every non-cue token of
    image b (including tokens whose code did not use it) and keeps every other coefficient; the
    tokens are the sparse reconstructions ``D x``. Value 0 is the atom's removal. Because the head
    sees tokens only through ``tokens @ W.T``, variant v's logits are the all-atom logits plus
    ``(values[v, b] - x_{t, j}) (W d_j)`` per token: no token is rebuilt.
    ``patches`` [B, N, d], ``idx`` / ``val`` [B*(N-1), k] (non-cue tokens, image-major) and ``D``
    [d, K] as in :func:`evidence.analysis.ablation.ablation_keypoints`; ``W`` [n_kp, d]; ``atoms``
    [V] int; ``values`` [V, B]; ``readout``: logits [B', N, n_kp] float32 -> keypoints [B', n_kp, 2].
    The cue patch keeps its original logits; logits are summed in float64 and read out in float32.
    """
    P, keep, D, W = check_head_inputs(patches, D, W, cue_patch)
    B, N, d = P.shape
    K, n_kp = D.shape[1], W.shape[0]
    a = _atom_ids(atoms, K)
    vals = check.real(values, "values", ndim=2, shape_doc="[V, B]", allow_empty=True)
    if vals.shape != (a.size, B):
        raise AnalysisInputError(f"values: expected one coefficient per variant and image, [V={a.size}, B={B}], "
                                 f"got shape {vals.shape}")
    idx, val = check_code_rows(idx, val, B * keep.size)
    _atom_ids(idx.ravel(), K)
    T, k = idx.shape
    codes = sp.csr_matrix((val.astype(np.float64).ravel(), idx.ravel().copy(), np.arange(0, T * k + 1, k)),
                          shape=(T, K))
    codes.sum_duplicates()  # an atom picked twice in a row is one coefficient, replaced once (sorts in place)
    WD = (W @ D).T  # [K, n_kp]
    base = np.asarray(codes @ WD).reshape(B, keep.size, n_kp)  # all-atom logits of the non-cue tokens
    cue_logits = P[:, cue_patch] @ W.T
    x_atoms = np.asarray(codes[:, a].todense()).T.reshape(a.size, B, keep.size)  # [V, B, N-1], duplicates summed
    V = a.size
    out = np.empty((V, B, n_kp, 2))
    step = max(1, int(max_logits) // (B * N * n_kp))
    for s in range(0, V, step):
        sl = slice(s, min(V, s + step))
        Vc = sl.stop - sl.start
        delta = vals[sl, :, None] - x_atoms[sl]  # [Vc, B, N-1]
        logits = np.empty((Vc, B, N, n_kp), np.float32)
        logits[:, :, cue_patch] = cue_logits
        logits[:, :, keep] = base[None] + delta[..., None] * WD[a[sl]][:, None, None, :]
        kp = np.asarray(readout(logits.reshape(Vc * B, N, n_kp)), dtype=np.float64)
        if kp.shape != (Vc * B, n_kp, 2):
            raise AnalysisInputError(f"readout: expected keypoints [{Vc * B}, {n_kp}, 2], got shape {kp.shape}")
        out[sl] = kp.reshape(Vc, B, n_kp, 2)
    return out


def corner_errors(keypoints, target, visible, size: float) -> np.ndarray:
    """Keypoint error [V, M, n_kp] in crop px of every variant, 0 where the keypoint is not visible.

    ``keypoints`` [V, M, n_kp, 2] in [0, 1] of the crop side; ``target`` [M, n_kp, 2];
    ``visible`` [M, n_kp] bool; ``size``: crop side in px. Summed over images and divided by
    the visible count this is the MAE of :func:`evidence.analysis.ablation.variant_accuracy`.
    """
    kp = check.real(keypoints, "keypoints", ndim=4, shape_doc="[V, M, n_kp, 2]", allow_empty=True)
    tgt = np.asarray(target, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    if kp.shape[1:] != tgt.shape or tgt.shape[:2] != vis.shape or kp.shape[-1] != 2:
        raise AnalysisInputError(f"keypoints [V, M, n_kp, 2], target [M, n_kp, 2], visible [M, n_kp]: shapes "
                                 f"{kp.shape}, {tgt.shape}, {vis.shape} disagree")
    return np.where(vis, np.linalg.norm((kp - tgt) * float(size), axis=-1), 0.0)


def causal_effects(errors, reference, visible, weights=None, level: float = 0.95) -> CausalEffects:
    """Change in mean visible-keypoint error of V variants against a reference, with bootstrap intervals.

    ``errors`` [V, M, n_kp] and ``reference`` [M, n_kp]: per-keypoint errors in px, 0 where not
    visible (:func:`corner_errors`); ``visible`` [M, n_kp] bool; ``weights`` [R, M]: bootstrap
    multiplicities of the images (:func:`evidence.analysis.resampling.resample_weights`; None: no
    interval). Effect of variant v = sum over visible keypoints of (error_v - error_ref) / their
    count, overall and per corner; in resample r the sums are weighted by ``weights[r]``. Interval:
    the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of the resampled effects (numpy
    ``linear``). See :class:`CausalEffects`.
    """
    E = check.real(errors, "errors", ndim=3, shape_doc="[V, M, n_kp]", allow_empty=True)
    ref = check.real(reference, "reference", ndim=2, shape_doc="[M, n_kp]")
    vis = np.asarray(visible, dtype=bool)
    V, M, n_kp = E.shape
    if ref.shape != (M, n_kp) or vis.shape != (M, n_kp):
        raise AnalysisInputError(f"errors [V, M, n_kp], reference [M, n_kp], visible [M, n_kp]: shapes {E.shape}, "
                                 f"{ref.shape}, {vis.shape} disagree")
    if not 0 < level < 1:
        raise AnalysisInputError(f"level: expected an interval level in (0, 1), got {level}")
    delta = np.where(vis, E - ref, 0.0).transpose(1, 0, 2)  # [M, V, n_kp]
    n_c = vis.sum(axis=0).astype(np.float64)  # [n_kp]
    with np.errstate(invalid="ignore", divide="ignore"):
        per_corner = delta.sum(axis=0) / n_c
        effect = delta.sum(axis=(0, 2)) / n_c.sum()
    lo, hi = (1 - level) / 2, (1 + level) / 2
    if weights is None:
        w = np.zeros((0, M))
    else:
        w = check.real(weights, "weights", ndim=2, shape_doc="[R, M]", allow_empty=True)
        if w.shape[1] != M:
            raise AnalysisInputError(f"weights: expected one multiplicity per image, [R, M={M}], got {w.shape}")
    R = w.shape[0]
    if R == 0:
        nan = np.full((V, 2), np.nan)
        return CausalEffects(effect, nan, per_corner, np.full((V, n_kp, 2), np.nan), np.zeros((0, V)), float(level))
    with np.errstate(invalid="ignore", divide="ignore"):
        corner_s = (w @ delta.reshape(M, V * n_kp)).reshape(R, V, n_kp) / (w @ vis)[:, None, :]
        samples = (w @ delta.sum(axis=2)) / (w @ vis.sum(axis=1))[:, None]
    ci = np.quantile(samples, [lo, hi], axis=0).T  # [V, 2]
    corner_ci = np.moveaxis(np.quantile(corner_s, [lo, hi], axis=0), 0, -1)  # [V, n_kp, 2]
    return CausalEffects(effect, ci, per_corner, corner_ci, samples, float(level))


def spearman(x, y) -> float:
    """Spearman rank correlation of ``x`` and ``y`` [n]: Pearson's r of their mid-ranks (ties share a rank).

    NaN when n < 2 or either has a single value.
    """
    from scipy.stats import rankdata

    a = check.real(x, "x", ndim=1, shape_doc="[n]", allow_empty=True)
    b = check.real(y, "y", ndim=1, shape_doc="[n]", allow_empty=True)
    if a.shape != b.shape:
        raise AnalysisInputError(f"x / y: expected one value each per item, got {a.shape[0]} and {b.shape[0]}")
    if a.size < 2:
        return float("nan")
    ra, rb = rankdata(a) - (a.size + 1) / 2, rankdata(b) - (a.size + 1) / 2
    den = np.sqrt((ra ** 2).sum() * (rb ** 2).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def positive_share(values, mask) -> float:
    """Share of the positive part of ``values`` [n] on the items where ``mask`` [n] bool is True.

    ``sum(max(v, 0)[mask]) / sum(max(v, 0))``: the content share of causal effects when ``values``
    are removal effects and ``mask`` the contentful atoms (negative effects, atoms whose removal
    helps, carry no share). NaN when no value is positive.
    """
    v = check.real(values, "values", ndim=1, shape_doc="[n]", allow_empty=True)
    m = np.asarray(mask)
    if m.dtype != bool or m.shape != v.shape:
        raise AnalysisInputError(f"mask: expected bool [n={v.size}], got {m.dtype} {m.shape}")
    pos = np.maximum(v, 0.0)
    total = pos.sum()
    return float(pos[m].sum() / total) if total > 0 else float("nan")


def _atom_ids(atoms, K: int) -> np.ndarray:
    a = np.asarray(atoms)
    if a.ndim != 1 or (a.size and a.dtype.kind not in "iu"):
        raise AnalysisInputError(f"atoms: expected integer atom ids [V], got {a.dtype} {a.shape}")
    if a.size and (a.min() < 0 or a.max() >= K):
        raise AnalysisInputError(f"atoms: expected atom ids in 0..{K - 1}, got {int(a.min())}..{int(a.max())}")
    return a.astype(np.int64)
