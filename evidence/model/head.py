"""Soft-argmax keypoint head (docs/method.md, Model) and the full keypoint model.

For keypoint ``k`` and patch token ``z_p`` (``p = i*G + j``, row ``i``, column ``j``)::

    alpha_{pk} = softmax_p(w_k . z_p)           over all N = G*G patches
    (u_k, v_k) = sum_p alpha_{pk} c_p,  c_p = ((j + 0.5) / G, (i + 0.5) / G)

``u`` is the horizontal (x) and ``v`` the vertical (y) image coordinate, both in [0, 1]
of the crop side. ``W`` ([4, d], no bias) is the only head parameter.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from .vit import VisionTransformer


def patch_centres(grid: int, device: torch.device | str | None = None,
                  dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Centres ``c_p`` of a ``grid x grid`` patch grid, row-major: [N, 2] as (u=x, v=y) in [0, 1]."""
    idx = (torch.arange(grid, device=device, dtype=dtype) + 0.5) / grid
    v, u = torch.meshgrid(idx, idx, indexing="ij")  # v varies with row i, u with column j
    return torch.stack((u.reshape(-1), v.reshape(-1)), dim=1)


def soft_argmax(logits: torch.Tensor, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits [B, N, K] over a ``grid x grid`` patch grid -> (keypoints [B, K, 2], alpha [B, N, K]).

    ``alpha`` is the softmax over the patch axis; keypoints are the alpha-weighted patch centres.
    The softmax runs in float32 even under autocast (a 256-way softmax in bf16 is too coarse).
    """
    if logits.shape[1] != grid * grid:
        raise ValueError(f"logits hold {logits.shape[1]} patches, expected {grid}x{grid}")
    alpha = torch.softmax(logits.float(), dim=1)
    c = patch_centres(grid, device=logits.device)
    return torch.einsum("bnk,nc->bkc", alpha, c), alpha


class SoftArgmaxHead(nn.Module):
    """``W`` [K, d] (no bias): patch tokens [B, N, d] -> (keypoints [B, K, 2], alpha [B, N, K])."""

    def __init__(self, embed_dim: int, grid: int, n_keypoints: int = 4,
                 generator: torch.Generator | None = None, init_std: float = 0.02):
        super().__init__()
        self.grid = grid
        self.W = nn.Parameter(torch.empty(n_keypoints, embed_dim))
        with torch.no_grad():
            nn.init.trunc_normal_(self.W, std=init_std, generator=generator)

    def forward(self, patches: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = patches.float() @ self.W.float().t()
        return soft_argmax(logits, self.grid)


class KeypointOutput(dict):
    """Model output: a dict whose entries are also attributes.

    ``keypoints`` [B, 4, 2] in [0, 1] (x, y of the crop), ``alpha`` [B, N, 4],
    ``cls`` [B, d], ``patches`` [B, N, d] (normed backbone tokens).
    """

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


class KeypointModel(nn.Module):
    """Backbone + soft-argmax head; ``model(x)`` -> :class:`KeypointOutput`."""

    def __init__(self, backbone: VisionTransformer, n_keypoints: int = 4,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.backbone = backbone
        self.head = SoftArgmaxHead(backbone.embed_dim, backbone.cfg.grid, n_keypoints, generator)

    def forward(self, x: torch.Tensor) -> KeypointOutput:
        """Images [B, 3, S, S] (S = backbone img_size) -> keypoints, alpha, cls, patches."""
        grid = self.head.grid
        if x.shape[-1] != grid * self.backbone.patch_size or x.shape[-2] != x.shape[-1]:
            raise ValueError(f"expected square images of {grid * self.backbone.patch_size} px, "
                             f"got {tuple(x.shape[-2:])}")
        cls, patches = self.backbone.forward_tokens(x)
        kp, alpha = self.head(patches)
        return KeypointOutput(keypoints=kp, alpha=alpha, cls=cls, patches=patches)
