"""How much the keypoint head relies on each dictionary atom, and the ablation reconstruction.

Pure numerics (arrays in, arrays out; no I/O). The head's logits are ``W z`` with
``W`` [4, d]; an atom ``d_j`` entering a token with coefficient ``x_j`` moves them by
``x_j W d_j``. Atom ``j``'s reliance score is therefore ``||W d_j||_2 * E|x_j|``, the
expectation taken over every (non-cue) patch of the evaluation split, zeros included
(docs/method.md, Head reliance). The content share is the part of the total score
carried by contentful atoms; what it would be by chance (random class labels of the
same sizes: closed-form mean and sd, a permutation p-value), how far one atom's class
moves it, and the shape of its bootstrap distribution are measured here too.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..sparse import reconstruct as _sparse_reconstruct
from ..validation import ANALYSIS as check, AnalysisInputError
from .content_style import _CONTENT, DomainBlocks, _classes
from .resampling import resample_weights


class ShareInterval(NamedTuple):
    """Result of :func:`bootstrap_content_share`.

    estimate: the full-sample content share; low, high: the percentile interval at
    ``level``; samples [B]: the share in every resample; recompute_split: whether the
    contentful class was recomputed in every resample; tracked [B, n_track] bool (None
    when no atoms were tracked): whether each tracked atom was contentful in each resample.
    """

    estimate: float
    low: float
    high: float
    samples: np.ndarray
    level: float
    recompute_split: bool
    tracked: np.ndarray | None = None


def head_norms(W, D) -> np.ndarray:
    """``||W d_j||_2`` [K] float64 for head ``W`` [4, d] and dictionary ``D`` [d, K]."""
    W = check.real(W, "W", ndim=2, shape_doc="[4, d]")
    D = check.real(D, "D", ndim=2, shape_doc="[d, K]")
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
    m = check.real(mean_abs, "mean_abs", ndim=1, shape_doc="[K]")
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
    n_p = check.real(n_patches, "n_patches", ndim=1, shape_doc="[n_images]")
    if (n_p <= 0).any():
        raise AnalysisInputError("n_patches: every image needs at least one patch")
    a = check.per_image(abs_sums, "abs_sums", n_p.shape[0])
    return np.asarray(a.sum(0)).ravel() / n_p.sum()


def content_share(scores, contentful) -> float:
    """``sum(scores[contentful]) / sum(scores)``: the share of reliance carried by contentful atoms.

    ``scores`` [K] >= 0 (from :func:`reliance_scores`); ``contentful`` [K] bool. A zero
    total (no atom carries any score) has no share and is an error.
    """
    s = check.real(scores, "scores", ndim=1, shape_doc="[K]")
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
    s = check.real(scores, "scores", ndim=1, shape_doc="[K]")
    if (s < 0).any() or s.sum() <= 0:
        raise AnalysisInputError("scores: expected reliance scores >= 0 with a positive total")
    order = np.argsort(-s, kind="stable")
    cum = np.cumsum(s[order]) / s.sum()
    return order, cum


#: two shares closer than this count as equal in the permutation test: the same class
#: assignment summed in another order must not fall below the observed share
_TIE = 1e-12


class PermutationTest(NamedTuple):
    """Result of :func:`content_share_permutation_test`.

    observed: the content share with the given classes; p_value: one-sided,
    ``(1 + #{permuted share >= observed}) / (1 + n_permutations)``; samples
    [n_permutations]: the share under each random assignment; n_eligible: atoms the
    labels were shuffled over; n_contentful: contentful labels in every assignment.
    """

    observed: float
    p_value: float
    samples: np.ndarray
    n_permutations: int
    n_eligible: int
    n_contentful: int


class FlipRange(NamedTuple):
    """Result of :func:`flipped_shares`: the content share with one atom's class flipped.

    atoms [N] int: the eligible atoms with the highest scores, highest first (ties by
    lower id); score_share [N]: each atom's part of the total score; contentful [N]
    bool: its class; flipped [N]: the content share with that atom alone moved to the
    other class (contentful -> stylistic or back).
    """

    atoms: np.ndarray
    score_share: np.ndarray
    contentful: np.ndarray
    flipped: np.ndarray


class SampleSpread(NamedTuple):
    """Result of :func:`sample_spread`: plain numbers on the shape of a set of resampled values.

    low, high: the smallest and largest value; midpoint: ``(low + high) / 2``;
    frac_below_midpoint: share of the values strictly below it; gap: the widest gap
    between two consecutive sorted values, from gap_low to gap_high; frac_below_gap:
    share of the values at or below gap_low. Same unit as the values.
    """

    low: float
    high: float
    midpoint: float
    frac_below_midpoint: float
    gap: float
    gap_low: float
    gap_high: float
    frac_below_gap: float


def _labelled_scores(scores, contentful, eligible) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checked ``scores`` [K] (>= 0, positive total), ``contentful`` [K] and ``eligible`` [K] bool masks."""
    s = check.real(scores, "scores", ndim=1, shape_doc="[K]")
    if (s < 0).any() or s.sum() <= 0:
        raise AnalysisInputError("scores: expected reliance scores >= 0 with a positive total")
    masks = []
    for name, m in (("contentful", contentful), ("eligible", np.ones(s.shape, bool) if eligible is None
                                                 else eligible)):
        m = np.asarray(m)
        if m.dtype != bool or m.shape != s.shape:
            raise AnalysisInputError(f"{name}: expected a bool mask of shape {s.shape}, got {m.dtype} {m.shape}")
        masks.append(m)
    c, e = masks
    if (c & ~e).any():
        raise AnalysisInputError(f"contentful: atom {int(np.flatnonzero(c & ~e)[0])} is contentful but not "
                                 f"eligible; the classes can only fall on eligible atoms")
    return s, c, e


def content_share_null_mean(scores, contentful, eligible=None) -> float:
    """Expected content share if the contentful labels fell on eligible atoms at random.

    ``scores`` [K] >= 0; ``contentful`` [K] bool; ``eligible`` [K] bool, the atoms the
    split can classify (default all; with the CV split, the active atoms: inactive atoms
    belong to neither class). The null draws the ``n_c = contentful.sum()`` contentful
    atoms uniformly among the ``A`` eligible ones. The total score does not depend on the
    labels, so ``E[share] = (n_c / A) * sum(scores[eligible]) / sum(scores)`` exactly:
    ``n_c / K`` when every atom is eligible, ``n_c / A`` when the others score 0. Unitless.
    """
    s, c, e = _labelled_scores(scores, contentful, eligible)
    return float(c.sum() / e.sum() * s[e].sum() / s.sum())


def content_share_null_sd(scores, contentful, eligible=None) -> float:
    """Standard deviation of the content share under the null of :func:`content_share_null_mean`.

    Drawing ``n_c`` of the ``A`` eligible shares ``v_j = scores_j / sum(scores)``
    without replacement: ``Var = n_c (A - n_c) / (A - 1) * var(v)`` with ``var`` the
    population variance (ddof 0) over the eligible atoms; 0 when ``A = 1``. Unitless.
    """
    s, c, e = _labelled_scores(scores, contentful, eligible)
    A, n = int(e.sum()), int(c.sum())
    if A < 2:
        return 0.0
    v = s[e] / s.sum()
    return float(np.sqrt(n * (A - n) / (A - 1) * v.var()))


def content_share_permutation_test(scores, contentful, eligible=None, *, n_permutations: int = 9999, seed=0,
                                   chunk: int = 1000) -> PermutationTest:
    """One-sided permutation test of the content share against random class labels of the same sizes.

    ``scores`` [K] >= 0; ``contentful`` [K] bool; ``eligible`` [K] bool (default all
    atoms): the labels are shuffled over the eligible atoms only, keeping
    ``contentful.sum()`` of them contentful (see :func:`content_share_null_mean`). Each
    of the ``n_permutations`` assignments is an independent uniform shuffle (seeded numpy
    Generator from ``seed``); ``p = (1 + count) / (1 + n_permutations)`` with ``count``
    the assignments whose share is >= the observed one (shares within 1e-12 count as
    equal): never 0, and valid at any ``n_permutations`` (under the null, P(p <= a) <= a).
    Works ``chunk`` assignments at a time ([chunk, A] booleans).
    """
    s, c, e = _labelled_scores(scores, contentful, eligible)
    n_permutations = check.integer(n_permutations, "n_permutations", min_value=1)
    chunk = check.integer(chunk, "chunk", min_value=1)
    rng = check.generator(seed)
    total = s.sum()
    observed = float(s[c].sum() / total)
    v = s[e] / total
    base = c[e]
    samples = np.concatenate([rng.permuted(np.tile(base, (min(chunk, n_permutations - i), 1)), axis=1) @ v
                              for i in range(0, n_permutations, chunk)])
    count = int((samples >= observed - _TIE).sum())
    return PermutationTest(observed, (1 + count) / (1 + n_permutations), samples, n_permutations,
                           int(e.sum()), int(c.sum()))


def flipped_shares(scores, contentful, eligible=None, top_n: int = 10) -> FlipRange:
    """The content share with the class of one top atom flipped, for each of the ``top_n`` eligible atoms.

    ``scores`` [K] >= 0; ``contentful`` [K] bool; ``eligible`` [K] bool (default all; the
    atoms that have a class). An atom carrying a part ``v_j`` of the total moves the share
    by ``-v_j`` (contentful -> stylistic) or ``+v_j``; the range over the top atoms shows
    how far one misclassified atom could move the share. Returns a :class:`FlipRange`
    (fewer than ``top_n`` rows when fewer atoms are eligible).
    """
    s, c, e = _labelled_scores(scores, contentful, eligible)
    top_n = check.integer(top_n, "top_n", min_value=1)
    total = s.sum()
    share = s[c].sum() / total
    order = np.argsort(-s, kind="stable")
    atoms = order[e[order]][:top_n]
    part = s[atoms] / total
    cls = c[atoms]
    return FlipRange(atoms.astype(np.int64), part, cls, np.where(cls, share - part, share + part))


def sample_spread(samples) -> SampleSpread:
    """Range, midpoint split and widest gap of resampled values ``samples`` [B] (see :class:`SampleSpread`).

    Descriptive only: a large share of the values on each side of the midpoint, or a gap
    that is a large part of the range, says the values gather in separate groups.
    """
    x = np.sort(check.real(samples, "samples", ndim=1, shape_doc="[B]"))
    lo, hi = float(x[0]), float(x[-1])
    mid = (lo + hi) / 2
    if x.size > 1:
        d = np.diff(x)
        i = int(np.argmax(d))
        gap, g_lo, g_hi, below = float(d[i]), float(x[i]), float(x[i + 1]), (i + 1) / x.size
    else:
        gap, g_lo, g_hi, below = 0.0, lo, hi, 1.0
    return SampleSpread(lo, hi, mid, float((x < mid).mean()), gap, g_lo, g_hi, float(below))


def bootstrap_content_share(abs_sums, n_patches, domain, norms, *, contentful=None, counts=None,
                            B: int = 200, seed=0, level: float = 0.95, chunk: int = 50,
                            clusters=None, track=None) -> ShareInterval:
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

    ``track`` [n_track] atom ids: also return, per resample, whether each of these atoms
    was contentful (``tracked``), which shows which atoms' class changes move the share.
    Resample ``b`` is the same whatever ``B`` and ``chunk`` are (the ``b``-th draws of the
    seeded generator), so a larger ``B`` extends a smaller one.
    """
    if (contentful is None) == (counts is None):
        raise AnalysisInputError("give exactly one of contentful (fixed split) or counts (split recomputed "
                                 "in every resample)")
    n_p, dom, S = check.image_table(n_patches, domain)
    a = check.per_image(abs_sums, "abs_sums", n_p.shape[0])
    nrm = check.real(norms, "norms", ndim=1, shape_doc="[K]")
    if nrm.shape[0] != a.shape[1]:
        raise AnalysisInputError(f"norms: expected one value per atom ({a.shape[1]}), got {nrm.shape[0]}")
    B = check.integer(B, "B", min_value=1)
    level = check.fraction(level, "level")
    chunk = check.integer(chunk, "chunk", min_value=1)
    abs_blocks = DomainBlocks(a, dom, S)
    if counts is not None:
        count_blocks = DomainBlocks(check.per_image(counts, "counts", n_p.shape[0]), dom, S)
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
        return (scores * mask).sum(1) / total, mask[:, tracked_ids]

    if track is None:
        tracked_ids = np.zeros(0, dtype=np.int64)
    else:
        tracked_ids = np.asarray(track)
        if tracked_ids.ndim != 1 or tracked_ids.dtype.kind not in "iu" or (
                tracked_ids.size and (tracked_ids.min() < 0 or tracked_ids.max() >= a.shape[1])):
            raise AnalysisInputError(f"track: expected a 1-D array of integer atom ids in 0..{a.shape[1] - 1}")
    estimate = float(shares(np.ones((1, n_p.size)))[0][0])
    rng = check.generator(seed)
    parts = [shares(resample_weights(dom, S, min(chunk, B - s), rng, clusters)) for s in range(0, B, chunk)]
    samples = np.concatenate([p[0] for p in parts])
    lo, hi = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2])
    tracked = np.concatenate([p[1] for p in parts]) if track is not None else None
    return ShareInterval(estimate, float(lo), float(hi), samples, level, counts is not None, tracked)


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
