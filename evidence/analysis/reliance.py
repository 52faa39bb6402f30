"""How much the keypoint head relies on each dictionary atom, and the ablation reconstruction.

Pure numerics (arrays in, arrays out; no I/O). The head's logits are ``W z`` with
``W`` [4, d]; an atom ``d_j`` entering a token with coefficient ``x_j`` moves them by
``x_j W d_j``. Atom ``j``'s reliance score is therefore ``||W d_j||_2 * E|x_j|``, the
expectation taken over every (non-cue) patch of the evaluation split, zeros included
(docs/method.md, Head reliance). The content share is the part of the total score
carried by contentful atoms.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..sparse import reconstruct as _sparse_reconstruct
from ._checks import (AnalysisInputError, as_generator, as_image_table, as_per_image, as_real, check_fraction,
                      check_int, resample_weights)
from .content_style import _CONTENT, DomainBlocks, _classes


class ShareInterval(NamedTuple):
    """Result of :func:`bootstrap_content_share`.

    estimate: the full-sample content share; low, high: the percentile interval at
    ``level``; samples [B]: the share in every resample; recompute_split: whether the
    contentful class was recomputed in every resample.
    """

    estimate: float
    low: float
    high: float
    samples: np.ndarray
    level: float
    recompute_split: bool


def head_norms(W, D) -> np.ndarray:
    """``||W d_j||_2`` [K] float64 for head ``W`` [4, d] and dictionary ``D`` [d, K]."""
    W = as_real(W, "W", ndim=2, shape_doc="[4, d]")
    D = as_real(D, "D", ndim=2, shape_doc="[d, K]")
    if W.shape[1] != D.shape[0]:
        raise AnalysisInputError(
            f"W [4, d] and D [d, K] disagree on d: {W.shape} and {D.shape} (atoms are the columns of D)")
    return np.linalg.norm(W @ D, axis=0)


def reliance_scores(W, D, mean_abs) -> np.ndarray:
    """Reliance score per atom [K] = ``||W d_j||_2 * mean_abs[j]``.

    ``W`` [4, d] head weights (no bias); ``D`` [d, K] dictionary (atoms are columns);
    ``mean_abs`` [K] >= 0: mean |coefficient| of each atom over all evaluated patches
    (patches where the atom is unused count as 0). Units: logit change per patch.
    """
    norms = head_norms(W, D)
    m = as_real(mean_abs, "mean_abs", ndim=1, shape_doc="[K]")
    if m.shape[0] != norms.shape[0]:
        raise AnalysisInputError(f"mean_abs: expected one value per atom ({norms.shape[0]}), got {m.shape[0]}")
    if (m < 0).any():
        raise AnalysisInputError("mean_abs: expected mean absolute coefficients >= 0")
    return norms * m


def mean_abs_per_atom(abs_sums, n_patches) -> np.ndarray:
    """``E|x_j|`` [K] over all patches: summed |x_j| over images / total patches.

    ``abs_sums`` [n_images, K] (sparse or dense) per-image sums of |x_j| over the image's
    (non-cue) patches; ``n_patches`` [n_images]. Patches where atom ``j`` is unused count
    as zeros, which is what the reliance score needs.
    """
    n_p = as_real(n_patches, "n_patches", ndim=1, shape_doc="[n_images]")
    if (n_p <= 0).any():
        raise AnalysisInputError("n_patches: every image needs at least one patch")
    a = as_per_image(abs_sums, "abs_sums", n_p.shape[0])
    return np.asarray(a.sum(0)).ravel() / n_p.sum()


def content_share(scores, contentful) -> float:
    """``sum(scores[contentful]) / sum(scores)``: the share of reliance carried by contentful atoms.

    ``scores`` [K] >= 0 (from :func:`reliance_scores`); ``contentful`` [K] bool. A zero
    total (no atom carries any score) has no share and is an error.
    """
    s = as_real(scores, "scores", ndim=1, shape_doc="[K]")
    c = np.asarray(contentful)
    if c.dtype != bool or c.shape != s.shape:
        raise AnalysisInputError(f"contentful: expected a bool mask of shape {s.shape}, got {c.dtype} {c.shape}")
    if (s < 0).any():
        raise AnalysisInputError("scores: reliance scores must be >= 0")
    total = s.sum()
    if total <= 0:
        raise AnalysisInputError("scores: all reliance scores are zero, so the content share is undefined")
    return float(s[c].sum() / total)


def cumulative_reliance(scores) -> tuple[np.ndarray, np.ndarray]:
    """Atoms ranked by score and the cumulative share of the total, for the cumulative curve.

    Returns ``order`` [K] int (atom ids, highest score first; ties by lower id) and
    ``cumulative`` [K] float64 with ``cumulative[i]`` = share of the total score held by
    the ``i + 1`` top atoms (ends at 1).
    """
    s = as_real(scores, "scores", ndim=1, shape_doc="[K]")
    if (s < 0).any() or s.sum() <= 0:
        raise AnalysisInputError("scores: expected reliance scores >= 0 with a positive total")
    order = np.argsort(-s, kind="stable")
    cum = np.cumsum(s[order]) / s.sum()
    return order, cum


def bootstrap_content_share(abs_sums, n_patches, domain, norms, *, contentful=None, counts=None,
                            B: int = 200, seed=0, level: float = 0.95, chunk: int = 50,
                            clusters=None) -> ShareInterval:
    """Percentile interval of the content share over images resampled within each domain.

    ``abs_sums`` [n_images, K] (scipy sparse or dense): per image, the sum of |x_j| over
    its (non-cue) patches; ``n_patches`` [n_images]; ``domain`` [n_images] ids 0..S-1;
    ``norms`` [K] = :func:`head_norms` (fixed: the head and dictionary are not resampled).

    Give exactly one of:

    * ``counts`` [n_images, K] per-image activation counts: the content/style split is
      recomputed in every resample (from the same resampled images), so the interval
      includes the split's own fragility. This is the recommended choice.
    * ``contentful`` [K] bool: the split is held fixed and only ``E|x_j|`` varies.

    Each resample draws every domain's images with replacement (seeded), or whole
    ``clusters`` [n_images] of images that are not independent, recomputes ``mean_abs``
    over all resampled patches, the scores and the share. Returns a
    :class:`ShareInterval` (``estimate`` from the full sample).
    """
    if (contentful is None) == (counts is None):
        raise AnalysisInputError("give exactly one of contentful (fixed split) or counts (split recomputed "
                                 "in every resample)")
    n_p, dom, S = as_image_table(n_patches, domain)
    a = as_per_image(abs_sums, "abs_sums", n_p.shape[0])
    nrm = as_real(norms, "norms", ndim=1, shape_doc="[K]")
    if nrm.shape[0] != a.shape[1]:
        raise AnalysisInputError(f"norms: expected one value per atom ({a.shape[1]}), got {nrm.shape[0]}")
    B = check_int(B, "B", min_value=1)
    level = check_fraction(level, "level")
    chunk = check_int(chunk, "chunk", min_value=1)
    abs_blocks = DomainBlocks(a, dom, S)
    if counts is not None:
        count_blocks = DomainBlocks(as_per_image(counts, "counts", n_p.shape[0]), dom, S)
    else:
        fixed = np.asarray(contentful)
        if fixed.dtype != bool or fixed.shape != (a.shape[1],):
            raise AnalysisInputError(f"contentful: expected a bool mask [{a.shape[1]}]")

    def shares(w: np.ndarray) -> np.ndarray:
        patches = np.stack([w[:, dom == s] @ n_p[dom == s] for s in range(S)], axis=1)  # [b, S]
        scores = nrm[None, :] * abs_blocks.sums(w).sum(-1) / patches.sum(1)[:, None]
        if counts is not None:
            codes, _ = _classes(count_blocks.sums(w) / patches[:, None, :])
            mask = codes == _CONTENT
        else:
            mask = np.broadcast_to(fixed, scores.shape)
        total = scores.sum(1)
        if (total <= 0).any():
            raise AnalysisInputError("abs_sums: a resample has zero total reliance; no share is defined")
        return (scores * mask).sum(1) / total

    estimate = float(shares(np.ones((1, n_p.size)))[0])
    rng = as_generator(seed)
    samples = np.concatenate([shares(resample_weights(dom, S, min(chunk, B - s), rng, clusters))
                              for s in range(0, B, chunk)])
    lo, hi = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2])
    return ShareInterval(estimate, float(lo), float(hi), samples, level, counts is not None)


def reconstruct(idx, val, D, atom_mask) -> np.ndarray:
    """Tokens [n, d] rebuilt from sparse codes using only the atoms where ``atom_mask`` is True.

    ``idx`` [n, k] int atom ids and ``val`` [n, k] coefficients (one row per token, as
    from :func:`evidence.sparse.matching_pursuit`); ``D`` [d, K]; ``atom_mask`` [K] bool
    (e.g. all True, the contentful or the stylistic mask). A token whose atoms are all
    masked out becomes the zero vector. Float64 when ``D`` and ``val`` are, else float32.
    """
    D = np.asarray(D)
    mask = np.asarray(atom_mask)
    if D.ndim != 2 or mask.dtype != bool or mask.shape != (D.shape[1],):
        raise AnalysisInputError(
            f"atom_mask: expected a bool mask with one entry per atom (column of D {D.shape}), "
            f"got {mask.dtype} {mask.shape}")
    idx = np.asarray(idx)
    val = np.asarray(val)
    if idx.shape != val.shape or idx.ndim != 2:
        raise AnalysisInputError(f"idx and val: expected matching [n, k] arrays, got {idx.shape} and {val.shape}")
    if idx.dtype.kind not in "iu" or (idx.size and (idx.min() < 0 or idx.max() >= D.shape[1])):
        raise AnalysisInputError(f"idx: expected integer atom ids in 0..{D.shape[1] - 1}")
    kept = np.where(mask[idx], val, np.zeros((), dtype=val.dtype))
    return _sparse_reconstruct(D, idx, kept)
