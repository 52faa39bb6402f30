"""The ``model`` and ``training`` sections, and what they resolve to before training.

:class:`ModelConfig` (the ViT + soft-argmax architecture) and :class:`TrainingConfig`
(optimiser, schedule, evaluation) are registered as the config sections ``model`` and
``training``. :func:`model_config_from` turns the ``model`` section into the plain
``model_config`` of :func:`evidence.model.build_model` (reading a pretrained backbone's
architecture from its file); :func:`resolve_input_size` fills the input size and patch
from the data stage's crops; :func:`effective_backbone_lr_mult` applies the paper's
default multiplier.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..errors import UserError
from ..sections import config_section


@config_section("model")
@dataclass
class ModelConfig:
    """Keypoint model architecture (ViT in the DINOv2 layout + soft-argmax head).

    With ``pretrained`` set, the backbone architecture is read from that local DINOv2 file
    (depth / width / patch / registers inferred from its keys; ``num_heads`` still applies)
    and only ``img_size`` of this section is used otherwise.
    """

    img_size: int = field(default=0, metadata={"min": 0, "max": 2048, "help": "input side S in px (0 = the data stage's crop size)"})
    patch_size: int = field(default=0, metadata={"min": 0, "max": 256, "help": "ViT patch side in px (0 = the data stage's patch)"})
    embed_dim: int = field(default=384, metadata={"min": 8, "max": 8192, "help": "token width d"})
    depth: int = field(default=12, metadata={"min": 1, "max": 128, "help": "transformer blocks"})
    num_heads: int = field(default=6, metadata={"min": 1, "max": 256, "help": "attention heads"})
    mlp_ratio: float = field(default=4.0, metadata={"gt": 0, "max": 64, "help": "MLP hidden width / d"})
    num_register_tokens: int = field(default=0, metadata={"min": 0, "max": 256, "help": "register tokens (DINOv2-reg)"})
    layerscale_init: float = field(default=1.0, metadata={"gt": 0, "max": 100, "help": "LayerScale gamma at init"})
    pretrained: str = field(default="", metadata={"help": "local DINOv2 .pth for the backbone ('' = scratch)"})

    def validate(self) -> list[str]:
        out = []
        if self.img_size and self.patch_size and self.img_size % self.patch_size:
            out.append(f"img_size: {self.img_size} is not a multiple of patch_size {self.patch_size}")
        if not self.pretrained and self.embed_dim % self.num_heads:
            out.append(f"num_heads: embed_dim {self.embed_dim} is not divisible by {self.num_heads}")
        return out


@config_section("training")
@dataclass
class TrainingConfig:
    """Keypoint-model training and evaluation (docs/method.md, Training and accuracy metrics)."""

    epochs: int = field(default=60, metadata={"min": 1, "max": 100_000, "help": "training epochs (paper: 30 pretrained, 60 scratch)"})
    warmup_epochs: float = field(default=5.0, metadata={"min": 0, "max": 100_000, "help": "linear warmup length, epochs"})
    batch_size: int = field(default=32, metadata={"min": 1, "max": 65_536, "help": "training batch size"})
    lr: float = field(default=5e-4, metadata={"gt": 0, "max": 10, "help": "peak learning rate (head)"})
    backbone_lr_mult: float | None = field(
        default=None, metadata={"min": 0, "max": 100, "help": "backbone lr multiplier (null: 0.1 if pretrained, else 1)"})
    weight_decay: float = field(default=1e-4, metadata={"min": 0, "max": 10, "help": "AdamW weight decay"})
    huber_delta_px: float = field(default=8.0, metadata={"gt": 0, "max": 100_000, "help": "Huber delta in crop px"})
    grad_clip: float = field(default=1.0, metadata={"min": 0, "max": 1e6, "help": "grad-norm clip (0 = off)"})
    min_lr_ratio: float = field(default=0.0, metadata={"min": 0, "max": 1, "help": "final lr / peak lr"})
    amp: bool = field(default=True, metadata={"help": "mixed precision on CUDA (bf16, else fp16)"})
    num_workers: int = field(default=0, metadata={"min": 0, "max": 1024, "help": "DataLoader workers"})
    eval_batch_size: int = field(default=64, metadata={"min": 1, "max": 65_536, "help": "evaluation batch size"})
    curve_eval_samples: int = field(
        default=128, metadata={"min": 0, "max": 1_000_000, "help": "test samples scored after each epoch (learning curve)"})
    eval_train_max: int = field(default=0, metadata={"min": 0, "max": 100_000_000, "help": "cap on train samples evaluated (0 = all)"})
    checkpoint: str = field(default="", metadata={"help": "trained model.pt to evaluate instead of training"})


def effective_backbone_lr_mult(model_cfg: ModelConfig, train_cfg: TrainingConfig) -> float:
    """The configured multiplier, or the paper's default (0.1 pretrained, 1.0 scratch)."""
    if train_cfg.backbone_lr_mult is not None:
        return float(train_cfg.backbone_lr_mult)
    return 0.1 if model_cfg.pretrained else 1.0


def model_config_from(cfg: ModelConfig, resolve: Callable[[str], Path]) -> dict:
    """Plain ``model_config`` for :func:`evidence.model.build_model` from the ``model`` section."""
    from ..model import ViTConfig, infer_vit_config, read_state_dict

    if cfg.pretrained:
        path = resolve(cfg.pretrained)
        vit = infer_vit_config(read_state_dict(path), img_size=cfg.img_size, num_heads=cfg.num_heads,
                               source=str(path))
        if cfg.patch_size and vit.patch_size != cfg.patch_size:
            raise UserError(f"model.pretrained: {path} has patch size {vit.patch_size} but the crops use "
                            f"patch {cfg.patch_size} (model.patch_size / the data stage's patch)")
        if vit.img_size % vit.patch_size:
            raise UserError(f"model.img_size: {cfg.img_size} is not a multiple of the checkpoint's "
                            f"patch size {vit.patch_size} ({path})")
        return {"backbone": vit.to_dict(), "n_keypoints": 4, "pretrained": str(path)}
    vit = ViTConfig(img_size=cfg.img_size, patch_size=cfg.patch_size, embed_dim=cfg.embed_dim, depth=cfg.depth,
                    num_heads=cfg.num_heads, mlp_ratio=cfg.mlp_ratio, num_register_tokens=cfg.num_register_tokens,
                    layerscale_init=cfg.layerscale_init)
    return {"backbone": vit.to_dict(), "n_keypoints": 4, "pretrained": None}


def resolve_input_size(model_cfg: ModelConfig, train_ds: Any) -> ModelConfig:
    """``model`` with ``img_size`` / ``patch_size`` 0 replaced by the dataset's crop size / patch.

    The crops (and the L/R/C cue block of ``patch/2`` px) are made by the data stage, so a model
    input size that differs from them is an error naming both settings.
    """
    import dataclasses

    got = {"img_size": getattr(train_ds, "size", None), "patch_size": getattr(train_ds, "patch", None)}
    changes = {}
    for key, data_val in got.items():
        val = getattr(model_cfg, key)
        if val == 0:
            if data_val is None:
                raise UserError(f"model.{key}: 0 means 'as the data stage', but the dataset does not say; set it")
            changes[key] = int(data_val)
        elif data_val is not None and int(data_val) != val:
            what = "crop size" if key == "img_size" else "patch size (cue block)"
            raise UserError(f"model.{key}: {val} differs from the data stage's {what} {data_val}; set "
                            f"model.{key} to {data_val} (or 0 to follow the data stage), or change the data "
                            f"stage's crop settings")
    return dataclasses.replace(model_cfg, **changes) if changes else model_cfg
