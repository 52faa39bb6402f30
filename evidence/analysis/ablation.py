"""Ablation test of head reliance: feed the keypoint head sparse reconstructions of its tokens.

Pure numerics (arrays in, arrays out; no I/O). The reliance score says which atoms the
head's weights *could* respond to; the ablation asks what the head actually *does*
when a class of atoms is taken away. Every non-cue patch token is replaced by its
sparse reconstruction from (a) all atoms, (b) the contentful atoms only, (c) the
stylistic atoms only; the cue patch is passed through unchanged, so the L/R/C cue the
head needs to pick the target runway is never ablated (docs/method.md, head reliance).

If the head relies on content, (b) stays close to (a) and (c) degrades;
:func:`ablation_verdict` names which of the four possible outcomes was observed.

Both classes lose accuracy whenever half the atoms are taken away, so the two losses
mean something only beside a control: random partitions of the same atoms into parts of
the classes' sizes (:func:`random_partitions`), fed to the head the same way
(:func:`linear_head_keypoints`, every partition in one sparse product instead of a
forward pass each), and where each class falls among them (:func:`random_split_comparison`).
"""

from __future__ import annotations

from typing import Callable, Mapping, NamedTuple

import numpy as np
import scipy.sparse as sp

from ..training.metrics import keypoint_errors_px, mae_px, median_px
from ..validation import ANALYSIS as check, AnalysisInputError
from .pooling import CUE_PATCH
from .reliance import reconstruct

#: the unablated tokens; the other variants are named by their atom masks
ORIGINAL = "original"

#: verdict outcomes of :func:`ablation_verdict`
CONTENT, STYLE, EITHER, NEITHER = "content", "style", "either", "neither"


class VariantAccuracy(NamedTuple):
    """Keypoint accuracy of one variant: MAE and median in crop px, and the keypoints scored."""

    mae_px: float
    median_px: float
    n_keypoints: int


class AblationVerdict(NamedTuple):
    """Result of :func:`ablation_verdict`.

    outcome: ``"content"`` (content-only stays within ``tolerance`` of all-atoms, style-only
    does not), ``"style"`` (the reverse), ``"either"`` (both stay close), ``"neither"``
    (both degrade). rel_content / rel_style: ``mae_variant / mae_all - 1``.
    closer: ``"content"`` or ``"style"``, whichever subset's MAE is nearer (a); ``"tie"``
    when equal. tolerance: the relative MAE increase still counted as close.
    """

    outcome: str
    rel_content: float
    rel_style: float
    closer: str
    tolerance: float


def non_cue_patches(n_patches: int, cue_patch: int = CUE_PATCH) -> np.ndarray:
    """Patch indices [N - 1] of every patch but the cue patch, ascending."""
    return np.array([p for p in range(int(n_patches)) if p != cue_patch], dtype=np.int64)


def ablation_keypoints(patches, idx, val, D, atom_masks: Mapping[str, np.ndarray],
                       head: Callable[[np.ndarray], np.ndarray], *,
                       cue_patch: int = CUE_PATCH) -> dict[str, np.ndarray]:
    """Head keypoints for the original tokens and for each reconstruction variant.

    ``patches`` [B, N, d] float: the backbone's patch tokens of B images (N = G*G).
    ``idx`` / ``val`` [B*(N-1), k]: sparse codes of the non-cue tokens, image-major and
    patch-ascending within an image (the rows of ``patches[:, non_cue_patches(N)]``
    flattened). ``D`` [d, K]. ``atom_masks``: variant name -> bool [K] of the atoms kept
    (e.g. ``{"all": ..., "content": ..., "style": ...}``; not ``"original"``).
    ``head``: tokens [B, N, d] (same dtype as ``patches``) -> keypoints [B, n_kp, 2].

    Returns name -> keypoints [B, n_kp, 2] float64, ``"original"`` first, then the
    variants in the order given. In every variant the cue patch is the original token.
    """
    # float32 tokens stay float32 (what the model produces); anything else is widened
    dtype = np.float32 if np.asarray(patches).dtype == np.float32 else np.float64
    P = check.real(patches, "patches", ndim=3, shape_doc="[B, N, d]", dtype=dtype)
    B, N, d = P.shape
    if not 0 <= cue_patch < N:
        raise AnalysisInputError(f"cue_patch: expected a patch index in 0..{N - 1}, got {cue_patch}")
    keep = non_cue_patches(N, cue_patch)
    idx = np.asarray(idx)
    if idx.ndim != 2 or idx.shape[0] != B * keep.size:
        raise AnalysisInputError(f"idx: expected one code row per non-cue token, [B*(N-1), k] = "
                                 f"[{B * keep.size}, k], got shape {idx.shape}")
    if np.asarray(D).shape[0] != d:
        raise AnalysisInputError(f"D: expected {d} rows (the token width of patches), got shape {np.shape(D)}")
    if ORIGINAL in atom_masks:
        raise AnalysisInputError(f"atom_masks: {ORIGINAL!r} is reserved for the unablated tokens")
    out = {ORIGINAL: _keypoints(head, P, B)}
    for name, mask in atom_masks.items():
        rec = reconstruct(idx, val, D, mask).astype(P.dtype, copy=False)
        tokens = P.copy()
        tokens[:, keep] = rec.reshape(B, keep.size, d)
        out[name] = _keypoints(head, tokens, B)
    return out


def _keypoints(head, tokens: np.ndarray, B: int) -> np.ndarray:
    kp = np.asarray(head(tokens), dtype=np.float64)
    if kp.ndim != 3 or kp.shape[0] != B or kp.shape[2] != 2:
        raise AnalysisInputError(f"head: expected keypoints [B={B}, n_kp, 2], got shape {kp.shape}")
    return kp


def variant_accuracy(keypoints: Mapping[str, np.ndarray], target, visible, size: float) -> dict[str, VariantAccuracy]:
    """MAE and median error in crop px of every variant's keypoints.

    ``keypoints``: name -> [M, n_kp, 2] in [0, 1] of the crop side (from
    :func:`ablation_keypoints`, batches concatenated); ``target`` [M, n_kp, 2];
    ``visible`` [M, n_kp] bool; ``size``: crop side S in px. Only visible keypoints are
    scored; MAE is over keypoints, the median over images of their mean error
    (:mod:`evidence.training.metrics`, the same definitions as the accuracy item).
    """
    out = {}
    for name, kp in keypoints.items():
        err = keypoint_errors_px(kp, target, visible, size)
        out[name] = VariantAccuracy(mae_px(err), median_px(err), int(np.isfinite(err).sum()))
    return out


def ablation_verdict(mae_all: float, mae_content: float, mae_style: float,
                     tolerance: float = 0.10) -> AblationVerdict:
    """Which atom class the head's accuracy survives on, from the three reconstruction MAEs.

    A subset "stays close" when its MAE is at most ``(1 + tolerance) * mae_all``.
    Content reliance is supported when the content-only MAE stays close and the
    style-only MAE does not (outcome ``"content"``); see :class:`AblationVerdict`.
    """
    vals = [float(v) for v in (mae_all, mae_content, mae_style)]
    if not all(np.isfinite(vals)) or vals[0] <= 0 or min(vals) < 0:
        raise AnalysisInputError(f"ablation MAEs: expected finite values with mae_all > 0, got {vals}")
    if not 0 <= tolerance < np.inf:
        raise AnalysisInputError(f"tolerance: expected a relative MAE increase >= 0, got {tolerance}")
    rel_c, rel_s = vals[1] / vals[0] - 1, vals[2] / vals[0] - 1
    close_c, close_s = rel_c <= tolerance, rel_s <= tolerance
    outcome = {(True, False): CONTENT, (False, True): STYLE, (True, True): EITHER,
               (False, False): NEITHER}[(close_c, close_s)]
    closer = CONTENT if rel_c < rel_s else STYLE if rel_s < rel_c else "tie"
    return AblationVerdict(outcome, rel_c, rel_s, closer, float(tolerance))


#: quantile levels of the random-partition distribution that are reported
RANDOM_QUANTILES = (0.05, 0.50, 0.95)
#: logits [variants, images, patches, keypoints] per readout call of :func:`linear_head_keypoints`
MAX_LOGITS_PER_CALL = 1 << 22


class RandomSplitComparison(NamedTuple):
    """Result of :func:`random_split_comparison` (relative MAE changes, ``MAE / MAE(all) - 1``).

    control_content / control_style: the random subsets each class is compared with, those of
    the class's own size ([n_c] and [n_s] values). q_content / q_style: their quantiles at
    ``levels`` (numpy's ``linear`` rule). content_percentile / style_percentile, 0..100: the
    mid-rank percentile of each class's value among its control
    (:func:`percentile_among`). pooled: whether both parts of every partition were used for
    both controls (the classes have the same size).
    """

    control_content: np.ndarray
    control_style: np.ndarray
    q_content: np.ndarray
    q_style: np.ndarray
    content_percentile: float
    style_percentile: float
    pooled: bool
    levels: tuple


def random_partitions(pool, n_first: int, n_splits: int, seed) -> tuple[np.ndarray, np.ndarray]:
    """``n_splits`` random partitions of the atoms in ``pool`` into ``n_first`` atoms and the rest.

    ``pool`` [K] bool: the atoms partitioned (atoms outside it are in neither part);
    ``n_first``: 0..``pool.sum()``; ``seed``: int or numpy Generator. Returns ``(first,
    second)``, both bool [n_splits, K]: ``first[r]`` holds ``n_first`` atoms of the pool drawn
    uniformly without replacement and ``second[r]`` the other pool atoms, so that the two parts
    have the sizes of a class split of the same pool. Partitions are independent draws (two of
    them can coincide when the pool is small, as they would by chance).
    """
    pool = np.asarray(pool)
    if pool.dtype != bool or pool.ndim != 1:
        raise AnalysisInputError(f"pool: expected a bool mask [K], got {pool.dtype} {pool.shape}")
    atoms = np.flatnonzero(pool)
    n_first = check.integer(n_first, "n_first", min_value=0)
    n_splits = check.integer(n_splits, "n_splits", min_value=0)
    if n_first > atoms.size:
        raise AnalysisInputError(f"n_first: expected at most the {atoms.size} atoms of the pool, got {n_first}")
    rng = check.generator(seed)
    first = np.zeros((n_splits, pool.shape[0]), bool)
    if n_splits and atoms.size:
        drawn = rng.permuted(np.broadcast_to(atoms, (n_splits, atoms.size)), axis=1)[:, :n_first]
        np.put_along_axis(first, drawn, True, axis=1)
    return first, pool & ~first


def check_head_inputs(patches, D, W, cue_patch: int):
    """``(patches [B, N, d], non-cue patch ids [N-1], D [d, K], W [n_kp, d])`` checked for a linear head.

    The inputs every logit-space intervention shares: real arrays of those shapes with one
    token width ``d``, and a cue patch inside the grid. AnalysisInputError naming the array.
    """
    P = check.real(patches, "patches", ndim=3, shape_doc="[B, N, d]")
    B, N, d = P.shape
    if not 0 <= cue_patch < N:
        raise AnalysisInputError(f"cue_patch: expected a patch index in 0..{N - 1}, got {cue_patch}")
    D = check.real(D, "D", ndim=2, shape_doc="[d, K]")
    W = check.real(W, "W", ndim=2, shape_doc="[n_kp, d]")
    if D.shape[0] != d or W.shape[1] != d:
        raise AnalysisInputError(f"D [d, K] and W [n_kp, d]: expected d = {d} (the token width of patches), "
                                 f"got shapes {D.shape} and {W.shape}")
    return P, non_cue_patches(N, cue_patch), D, W


def check_code_rows(idx, val, n_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """``idx`` / ``val`` [n_rows, k] as arrays: one code row per non-cue token, matching shapes.

    The atom ids' range is the caller's to check (it knows K). AnalysisInputError otherwise.
    """
    idx, val = np.asarray(idx), np.asarray(val)
    if idx.ndim != 2 or idx.shape != val.shape or idx.shape[0] != n_rows:
        raise AnalysisInputError(f"idx / val: expected matching code rows, one per non-cue token, [B*(N-1), k] = "
                                 f"[{n_rows}, k], got shapes {idx.shape} and {val.shape}")
    return idx, val


def linear_head_keypoints(patches, idx, val, D, masks, W, readout: Callable[[np.ndarray], np.ndarray], *,
                          cue_patch: int = CUE_PATCH, max_logits: int = MAX_LOGITS_PER_CALL) -> np.ndarray:
    """Keypoints [V, B, n_kp, 2] float64 of a head ``readout(tokens @ W.T)`` fed V masked reconstructions.

    The same as :func:`ablation_keypoints` with one variant per row of ``masks`` for a head
    whose tokens enter only through the logits ``tokens @ W.T`` (the soft-argmax head), without
    rebuilding any token: a reconstruction's logits are ``sum_t x_t m_{j_t} (W d_{j_t})``, so the
    logits of every variant are one sparse product of the codes with ``W D`` masked per variant.
    ``patches`` [B, N, d], ``idx`` / ``val`` [B*(N-1), k] and ``D`` [d, K] as in
    :func:`ablation_keypoints`; ``masks`` [V, K] bool (atoms kept per variant); ``W`` [n_kp, d];
    ``readout``: logits [B', N, n_kp] float32 -> keypoints [B', n_kp, 2]. The cue patch keeps its
    original logits. Variants are read out ``max_logits // (B N n_kp)`` at a time (at least one).
    Logits are summed in float64 and handed to ``readout`` in float32, the head's own precision.
    """
    P, keep, D, W = check_head_inputs(patches, D, W, cue_patch)
    B, N, d = P.shape
    K, n_kp = D.shape[1], W.shape[0]
    masks = np.asarray(masks)
    if masks.dtype != bool or masks.ndim != 2 or masks.shape[1] != K:
        raise AnalysisInputError(f"masks: expected bool [V, K={K}] (atoms kept per variant), "
                                 f"got {masks.dtype} {masks.shape}")
    idx, val = check_code_rows(idx, val, B * keep.size)
    if idx.dtype.kind not in "iu" or (idx.size and (idx.min() < 0 or idx.max() >= K)):
        raise AnalysisInputError(f"idx: expected integer atom ids in 0..{K - 1}")
    T, k = idx.shape
    # duplicate atoms in a row (possible in matching pursuit) are summed, as reconstruct sums them
    codes = sp.csr_matrix((val.astype(np.float64).ravel(), idx.ravel(), np.arange(0, T * k + 1, k)), shape=(T, K))
    WD = (W @ D).T  # [K, n_kp]: each atom's logit contribution per unit coefficient
    cue_logits = P[:, cue_patch] @ W.T  # [B, n_kp]
    V = masks.shape[0]
    out = np.empty((V, B, n_kp, 2))
    step = max(1, int(max_logits) // (B * N * n_kp))
    for s in range(0, V, step):
        m = masks[s:s + step]
        Vc = m.shape[0]
        masked = (m[:, :, None] * WD[None]).transpose(1, 0, 2).reshape(K, Vc * n_kp)  # [K, Vc*n_kp]
        logits = np.empty((Vc, B, N, n_kp), np.float32)
        logits[:, :, cue_patch] = cue_logits
        logits[:, :, keep] = np.asarray(codes @ masked).reshape(B, keep.size, Vc, n_kp).transpose(2, 0, 1, 3)
        kp = np.asarray(readout(logits.reshape(Vc * B, N, n_kp)), dtype=np.float64)
        if kp.shape != (Vc * B, n_kp, 2):
            raise AnalysisInputError(f"readout: expected keypoints [{Vc * B}, {n_kp}, 2], got shape {kp.shape}")
        out[s:s + Vc] = kp.reshape(Vc, B, n_kp, 2)
    return out


def variant_error_sums(keypoints, target, visible, size: float) -> tuple[np.ndarray, int]:
    """Summed error over visible keypoints of every variant, and how many keypoints were scored.

    ``keypoints`` [V, M, n_kp, 2] in [0, 1] of the crop side (from :func:`linear_head_keypoints`);
    ``target`` [M, n_kp, 2]; ``visible`` [M, n_kp] bool; ``size``: crop side in px. Returns
    (sums [V] in px, n visible keypoints): sums over batches divided by the summed counts give each
    variant's MAE in crop px, the definition of :func:`variant_accuracy`.
    """
    kp = check.real(keypoints, "keypoints", ndim=4, shape_doc="[V, M, n_kp, 2]", allow_empty=True)
    tgt = np.asarray(target, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    if kp.shape[1:] != tgt.shape or tgt.shape[:2] != vis.shape or kp.shape[-1] != 2:
        raise AnalysisInputError(f"keypoints [V, M, n_kp, 2], target [M, n_kp, 2], visible [M, n_kp]: shapes "
                                 f"{kp.shape}, {tgt.shape}, {vis.shape} disagree")
    err = np.linalg.norm((kp - tgt) * float(size), axis=-1)  # [V, M, n_kp]
    return np.where(vis, err, 0.0).sum(axis=(1, 2)), int(vis.sum())


def percentile_among(value: float, samples) -> float:
    """Mid-rank percentile, 0..100, of ``value`` among ``samples`` [n]: ``100 (below + equal / 2) / n``.

    ``below`` counts samples strictly below ``value`` and ``equal`` those equal to it, so a
    value below every sample is at 0, above every sample at 100, and a tie counts half (a value
    equal to all n samples is at 50). NaN when there are no samples.
    """
    x = check.real(samples, "samples", ndim=1, shape_doc="[n]", allow_empty=True)
    v = float(value)
    if not np.isfinite(v):
        raise AnalysisInputError(f"value: expected a finite number, got {value!r}")
    if x.size == 0:
        return float("nan")
    return float(100.0 * ((x < v).sum() + 0.5 * (x == v).sum()) / x.size)


def sample_quantiles(samples, levels=RANDOM_QUANTILES) -> np.ndarray:
    """Quantiles [len(levels)] of ``samples`` [n] at ``levels`` in [0, 1], numpy's ``linear`` rule.

    The ``linear`` rule (Hyndman & Fan type 7): sorted samples ``x_(0) <= ... <= x_(n-1)``,
    position ``h = (n - 1) q``, value ``x_(floor h) + (h - floor h)(x_(floor h + 1) - x_(floor h))``.
    NaN for every level when there are no samples.
    """
    x = check.real(samples, "samples", ndim=1, shape_doc="[n]", allow_empty=True)
    q = check.real(levels, "levels", ndim=1, shape_doc="[L]")
    if ((q < 0) | (q > 1)).any():
        raise AnalysisInputError(f"levels: expected quantile levels in [0, 1], got {q.tolist()}")
    if x.size == 0:
        return np.full(q.shape, np.nan)
    return np.quantile(x, q, method="linear")


def random_split_comparison(rel_content: float, rel_style: float, rel_first, rel_second, n_content: int,
                            n_style: int, levels=RANDOM_QUANTILES) -> RandomSplitComparison:
    """Where content-only and style-only fall among random partitions of the same atoms.

    ``rel_content`` / ``rel_style``: the classes' relative MAE changes; ``rel_first`` /
    ``rel_second`` [R]: those of the parts of R random partitions (:func:`random_partitions`
    with ``n_first = n_content``), ``first`` of ``n_content`` atoms and ``second`` of
    ``n_style``. Each class is compared with the random subsets of its own size: the first
    parts for content and the second for style, or, when ``n_content == n_style``, both parts
    of every partition for both classes (2R values, each a uniform random subset of that size;
    the two parts of one partition are complements, not independent draws). See
    :class:`RandomSplitComparison`.
    """
    first = check.real(rel_first, "rel_first", ndim=1, shape_doc="[R]", allow_empty=True)
    second = check.real(rel_second, "rel_second", ndim=1, shape_doc="[R]", allow_empty=True)
    if first.shape != second.shape:
        raise AnalysisInputError(f"rel_first / rel_second: expected one value per partition each, got "
                                 f"{first.shape[0]} and {second.shape[0]}")
    pooled = check.integer(n_content, "n_content", min_value=0) == check.integer(n_style, "n_style", min_value=0)
    ctrl_c, ctrl_s = (np.concatenate([first, second]),) * 2 if pooled else (first, second)
    return RandomSplitComparison(ctrl_c, ctrl_s, sample_quantiles(ctrl_c, levels), sample_quantiles(ctrl_s, levels),
                                 percentile_among(rel_content, ctrl_c), percentile_among(rel_style, ctrl_s),
                                 bool(pooled), tuple(float(q) for q in levels))
