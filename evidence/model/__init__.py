"""Keypoint model: DINOv2-layout ViT backbone + soft-argmax head.

Public API::

    build_model(model_config, generator=None) -> KeypointModel
    load_backbone(path_or_state_dict, img_size=224) -> VisionTransformer   (official DINOv2 weights)
    load_trained(path) -> (KeypointModel, model_config)                      (a training checkpoint)
    model(x) -> KeypointOutput(keypoints [B,4,2], alpha [B,N,4], cls [B,d], patches [B,N,d])
    model.head.W -> [4, d]

``model_config`` is plain data, stored in every checkpoint::

    {"backbone": ViTConfig.to_dict(), "n_keypoints": 4, "pretrained": str | None}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import torch

from ..errors import UserError
from .head import KeypointModel, KeypointOutput, SoftArgmaxHead, patch_centres, soft_argmax
from .vit import (ViTConfig, VisionTransformer, check_state_dict, infer_vit_config,
                  interpolate_pos_embed, load_backbone, read_state_dict, torch_load_weights)

__all__ = [
    "KeypointModel", "KeypointOutput", "SoftArgmaxHead", "ViTConfig", "VisionTransformer",
    "build_model", "check_state_dict", "describe_model", "infer_vit_config", "interpolate_pos_embed",
    "load_backbone", "load_trained", "parameter_counts", "patch_centres", "read_state_dict",
    "soft_argmax",
]


def build_model(model_config: Mapping[str, Any], generator: torch.Generator | None = None,
                load_pretrained: bool = True, init: bool = True) -> KeypointModel:
    """A :class:`KeypointModel` from plain ``model_config`` (see module docstring).

    With ``pretrained`` set and ``load_pretrained`` true, the backbone weights are read
    strictly from that local DINOv2 file (its architecture must equal ``backbone``);
    otherwise all weights are drawn from ``generator``. ``init=False`` leaves the backbone
    uninitialised (for callers that load a full state dict right after).
    """
    cfg = ViTConfig.from_dict(model_config["backbone"])
    pretrained = model_config.get("pretrained")
    backbone = VisionTransformer(cfg, generator=generator, init=init and not (pretrained and load_pretrained))
    if pretrained and load_pretrained:
        sd = read_state_dict(pretrained)
        check_state_dict(backbone, sd, str(pretrained))
        backbone.load_state_dict(sd, strict=True)
    return KeypointModel(backbone, int(model_config.get("n_keypoints", 4)), generator=generator)


#: how to write a checkpoint :func:`load_trained` reads (in the refusal of a pickled one)
_PLAIN_TRAINED = ("torch.save({'model': model.state_dict(), 'model_config': model_config, 'epoch': epoch}, path), "
                  "with a model_config of numbers, strings, lists and dicts")


def load_trained(path: str | Path, map_location: str | torch.device = "cpu"
                 ) -> tuple[KeypointModel, dict]:
    """Load a trained keypoint model checkpoint (``model.pt`` of the training stage).

    The file holds ``{"model": state_dict, "model_config": dict, "epoch": int, "metrics": dict}``
    and is read with ``weights_only=True``. Returns the model in eval mode and its config.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: trained model checkpoint not found")
    ck = torch_load_weights(path, map_location, plain=_PLAIN_TRAINED)
    if not isinstance(ck, dict) or "model" not in ck or "model_config" not in ck:
        raise UserError(f"{path}: not a keypoint-model checkpoint: expected keys 'model' and "
                        f"'model_config', got {sorted(ck) if isinstance(ck, dict) else type(ck).__name__}")
    mc = ck["model_config"]
    try:
        model = build_model(mc, load_pretrained=False, init=False)
    except (KeyError, TypeError) as e:
        raise UserError(f"{path}: model_config is malformed: {e}") from None
    check_state_dict(model, ck["model"], str(path))
    model.load_state_dict(ck["model"], strict=True)
    model.eval()
    return model, dict(mc)


def parameter_counts(model: KeypointModel) -> dict[str, int]:
    """Parameter counts: ``backbone``, ``head`` (= 4 x d), ``total``."""
    bb = sum(p.numel() for p in model.backbone.parameters())
    hd = sum(p.numel() for p in model.head.parameters())
    return {"backbone": bb, "head": hd, "total": bb + hd}


def describe_model(model: KeypointModel) -> dict[str, Any]:
    """Plain-data architecture summary (for the dossier's model description)."""
    c = model.backbone.cfg
    return {
        "backbone": f"ViT (DINOv2 layout), patch {c.patch_size}, width {c.embed_dim}, depth {c.depth}, "
                    f"{c.num_heads} heads, MLP {c.mlp_hidden}, {c.num_register_tokens} registers",
        "input_px": c.img_size, "patch_px": c.patch_size, "grid": c.grid, "n_patches": c.grid ** 2,
        "embed_dim": c.embed_dim, "depth": c.depth, "num_heads": c.num_heads,
        "mlp_hidden": c.mlp_hidden, "register_tokens": c.num_register_tokens,
        "head": f"soft-argmax, W {model.head.W.shape[0]} x {model.head.W.shape[1]}, no bias",
        "head_shape": list(model.head.W.shape),
        "params": parameter_counts(model),
    }
