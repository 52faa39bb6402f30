"""Ablation test of head reliance: feed the keypoint head sparse reconstructions of its tokens.

Pure numerics (arrays in, arrays out; no I/O). The reliance score says which atoms the
head's weights *could* respond to; the ablation asks what the head actually *does*
when a class of atoms is taken away. Every non-cue patch token is replaced by its
sparse reconstruction from (a) all atoms, (b) the contentful atoms only, (c) the
stylistic atoms only; the cue patch is passed through unchanged, so the L/R/C cue the
head needs to pick the target runway is never ablated (docs/method.md, head reliance).

If the head relies on content, (b) stays close to (a) and (c) degrades;
:func:`ablation_verdict` names which of the four possible outcomes was observed.
"""

from __future__ import annotations

from typing import Callable, Mapping, NamedTuple

import numpy as np

from ..training.metrics import keypoint_errors_px, mae_px, median_px
from ._checks import AnalysisInputError, as_real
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
    P = as_real(patches, "patches", ndim=3, shape_doc="[B, N, d]", dtype=dtype)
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
