"""Randomly initialised backbones in the official DINOv2 checkpoint layout (for rehearsals).

A real DINOv2 checkpoint (``dinov2_vits14_pretrain.pth`` and its siblings) is a plain state
dict of the hub model: built at 518 px, so its position embedding holds a 37 x 37 grid,
with a ``mask_token`` and, for the ``*_reg4`` models, 4 register tokens. This module draws
the same keys with the same shapes from a seeded generator, so a file written from it goes
through exactly the path a real checkpoint takes (:func:`evidence.model.load_backbone`,
:func:`evidence.runners.training_config.model_config_from`: ``weights_only=True`` read, the
architecture inferred from the keys, the grid interpolated to the crops). Its weights are
random: it rehearses the pipeline, it does not reproduce the paper's accuracy.

Pure numerics: tensors out, no file I/O (``evidence model init-dinov2`` writes the file).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import UserError
from .vit import ViTConfig, VisionTransformer

#: input side of the hub models; sets the stored position grid (518 / 14 = 37)
HUB_IMG_SIZE = 518


@dataclass(frozen=True)
class Dinov2Arch:
    """One official DINOv2 backbone: hub name and the architecture of its checkpoint."""

    hub_name: str
    checkpoint: str
    embed_dim: int
    depth: int
    num_heads: int
    num_register_tokens: int = 0


#: ``--arch`` name -> architecture, as ``dinov2/hub/backbones.py`` builds them (ViT-g/14 is left
#: out: its SwiGLU feed-forward layer is not the MLP of :mod:`evidence.model.vit`)
DINOV2_ARCHS: dict[str, Dinov2Arch] = {
    "vits14": Dinov2Arch("dinov2_vits14", "dinov2_vits14_pretrain.pth", 384, 12, 6),
    "vitb14": Dinov2Arch("dinov2_vitb14", "dinov2_vitb14_pretrain.pth", 768, 12, 12),
    "vitl14": Dinov2Arch("dinov2_vitl14", "dinov2_vitl14_pretrain.pth", 1024, 24, 16),
    "vits14_reg4": Dinov2Arch("dinov2_vits14_reg", "dinov2_vits14_reg4_pretrain.pth", 384, 12, 6, 4),
    "vitb14_reg4": Dinov2Arch("dinov2_vitb14_reg", "dinov2_vitb14_reg4_pretrain.pth", 768, 12, 12, 4),
    "vitl14_reg4": Dinov2Arch("dinov2_vitl14_reg", "dinov2_vitl14_reg4_pretrain.pth", 1024, 24, 16, 4),
}


def dinov2_arch(name: str) -> Dinov2Arch:
    """The :class:`Dinov2Arch` called ``name``; UserError listing the known names otherwise."""
    if name in DINOV2_ARCHS:
        return DINOV2_ARCHS[name]
    known = ", ".join(DINOV2_ARCHS)
    if name.startswith("vitg14"):
        raise UserError(f"--arch {name}: ViT-g/14 uses a SwiGLU feed-forward layer, which this ViT does not "
                        f"implement; expected one of {known}")
    raise UserError(f"--arch {name!r}: unknown DINOv2 architecture; expected one of {known}")


def dinov2_vit_config(name: str) -> ViTConfig:
    """The :class:`ViTConfig` of the hub model ``name`` at 518 px (stored grid 37 x 37, patch 14)."""
    a = dinov2_arch(name)
    regs = a.num_register_tokens
    return ViTConfig(img_size=HUB_IMG_SIZE, patch_size=14, embed_dim=a.embed_dim, depth=a.depth,
                     num_heads=a.num_heads, mlp_ratio=4.0, num_register_tokens=regs, layerscale_init=1.0,
                     # the hub's interpolation: *_reg models offset 0 with antialias, the others 0.1 without
                     interpolate_offset=0.0 if regs else 0.1, interpolate_antialias=bool(regs))


def random_dinov2_state_dict(name: str, seed: int) -> dict[str, torch.Tensor]:
    """A state dict in the official layout of DINOv2 ``name`` with weights drawn from ``seed``.

    Keys and shapes are those of the hub checkpoint (for ``vits14``: ``pos_embed``
    [1, 1370, 384], ``patch_embed.proj.weight`` [384, 3, 14, 14], ``blocks.0..11.*``,
    ``mask_token`` [1, 384], ``norm.*``; 22,056,576 float32 values); the values follow the
    upstream initialisation (:meth:`VisionTransformer.reset_parameters`), LayerScale at 1.
    Same ``name`` and ``seed``, same tensors. Tensors are contiguous float32 on the CPU.
    """
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise UserError(f"--seed: expected a non-negative integer, got {seed!r}")
    cfg = dinov2_vit_config(name)
    model = VisionTransformer(cfg, generator=torch.Generator().manual_seed(seed))
    return {k: v.detach().to(torch.float32).contiguous() for k, v in model.state_dict().items()}
