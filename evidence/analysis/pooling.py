"""Which tokens feed the dictionary, and the attention-pooled summary (docs/method.md, Embeddings dictionary pool and Codes used downstream).

Pure numerics: torch tensors or numpy arrays in, the same out; no I/O.
The *cue patch* (index 0, the top-left patch that carries the L/R/C cue) is
excluded from both, but the keypoint head sees all N tokens.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    import torch

#: index of the patch that carries the L/R/C cue (kept importable without torch)
CUE_PATCH = 0


def dictionary_pool_indices(alpha: torch.Tensor, n: int = 4, cue_patch: int = CUE_PATCH) -> torch.Tensor:
    """Indices [B, n] of the ``n`` non-cue patches with the largest ``sum_k alpha[b, p, k]``.

    ``alpha``: soft-argmax weights [B, N, K] (each column sums to 1 over patches).
    Ties are broken towards the lower patch index (``torch.topk`` on a stable key).
    """
    import torch

    if alpha.ndim != 3:
        raise ValueError(f"alpha: expected [B, N, K], got shape {tuple(alpha.shape)}")
    B, N, _ = alpha.shape
    if not 0 < n < N:
        raise ValueError(f"n: expected 1..{N - 1} patches, got {n}")
    score = alpha.sum(-1).to(torch.float64)
    score[:, cue_patch] = -torch.inf
    # tiny index-proportional penalty makes the order deterministic under exact ties
    score = score - torch.arange(N, dtype=torch.float64, device=alpha.device) * 1e-12
    return torch.topk(score, n, dim=1).indices


def pooled_summary(patches: torch.Tensor, alpha: torch.Tensor, cue_patch: int = CUE_PATCH) -> torch.Tensor:
    """Summary vector s [B, d] = mean_k sum_p alpha~[p, k] z_p, alpha~ renormalised without the cue patch.

    ``patches``: tokens [B, N, d]; ``alpha``: [B, N, K].
    """
    import torch

    if patches.ndim != 3 or alpha.ndim != 3 or patches.shape[:2] != alpha.shape[:2]:
        raise ValueError(f"patches [B, N, d] and alpha [B, N, K] must agree, got {tuple(patches.shape)} "
                         f"and {tuple(alpha.shape)}")
    a = alpha.clone()
    a[:, cue_patch, :] = 0
    a = a / a.sum(1, keepdim=True).clamp_min(torch.finfo(a.dtype).tiny)
    s_k = torch.einsum("bpk,bpd->bkd", a, patches)
    return s_k.mean(1)
