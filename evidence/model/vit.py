"""ViT backbone in the DINOv2 layout, able to load official DINOv2 checkpoints strictly.

Layout (parameter names are the official ``facebookresearch/dinov2`` ones, so an official
state dict loads with ``strict=True``)::

    patch_embed.proj            Conv2d(3, d, p, stride=p)
    cls_token                   [1, 1, d]
    pos_embed                   [1, 1 + M*M, d]   (M = stored grid side, 37 for the 518 px hub models)
    register_tokens             [1, R, d]          (only when R > 0)
    mask_token                  [1, d]             (unused at inference; kept for strict loading)
    blocks.{i}.norm1 / attn.qkv / attn.proj / ls1.gamma / norm2 / mlp.fc1 / mlp.fc2 / ls2.gamma
    norm                        LayerNorm(d, eps=1e-6)

Forward pass (``forward_tokens``), transcribed from ``dinov2/models/vision_transformer.py``
(``prepare_tokens_with_masks`` + ``forward_features``, upstream revision with
``interpolate_offset`` / ``interpolate_antialias``):

1. ``x = patch_embed(img)`` -> ``[B, N, d]`` (row-major patch order: patch ``(i, j)`` at ``i*G + j``);
2. prepend CLS; add the position embedding, interpolated to the grid in use
   (:func:`interpolate_pos_embed`);
3. insert the ``R`` register tokens after CLS (after the position embedding was added);
4. pre-norm blocks ``x += ls1(attn(norm1(x))); x += ls2(mlp(norm2(x)))``;
5. ``norm``; CLS = ``x[:, 0]``, patches = ``x[:, 1+R:]``.

Position-embedding interpolation follows the upstream code exactly, including its two modes:
with ``interpolate_offset > 0`` it calls ``F.interpolate(..., scale_factor=((G+offset)/M, ...),
mode="bicubic", antialias=...)`` (the historical DINO kludge; the *scale factor*, not the
output size, drives the sampling positions), otherwise ``size=(G, G)``. The hub defaults are
matched by :func:`load_backbone`: ``dinov2_vits14`` uses offset 0.1 / antialias False,
``dinov2_vits14_reg`` uses offset 0.0 / antialias True (``dinov2/hub/backbones.py``).

Version matched: the upstream ``vision_transformer.py`` that has ``num_register_tokens``,
``interpolate_antialias`` and ``interpolate_offset`` (2023-10 onwards, current ``main``).
The older revision (before registers) always used ``scale_factor=((G + 0.1)/M, ...)`` without
an antialias argument, i.e. exactly our ``interpolate_offset=0.1, interpolate_antialias=False``,
so checkpoints of either revision give the same tokens. Attention uses
``F.scaled_dot_product_attention`` (same math as upstream's explicit
``softmax(q k^T * head_dim**-0.5) v``, equal to float32 precision; tested).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import UserError

#: LayerNorm epsilon of every DINOv2 norm layer
LN_EPS = 1e-6


@dataclass
class ViTConfig:
    """Architecture of the backbone (plain data; stored in checkpoints as a dict).

    ``img_size`` is the input side in pixels, ``pos_grid`` the side of the *stored* position
    embedding grid (``img_size // patch_size`` when trained here, 37 for official DINOv2
    checkpoints); ``layerscale_init`` the LayerScale gamma at initialisation.
    """

    img_size: int = 224
    patch_size: int = 14
    embed_dim: int = 384
    depth: int = 12
    num_heads: int = 6
    mlp_ratio: float = 4.0
    num_register_tokens: int = 0
    pos_grid: int = 0  # 0 -> img_size // patch_size
    layerscale_init: float = 1.0
    interpolate_offset: float = 0.1
    interpolate_antialias: bool = False

    def __post_init__(self) -> None:
        if self.pos_grid == 0:
            self.pos_grid = self.img_size // self.patch_size
        problems = []
        if self.img_size % self.patch_size:
            problems.append(f"img_size {self.img_size} is not a multiple of patch_size {self.patch_size}")
        if self.embed_dim % self.num_heads:
            problems.append(f"embed_dim {self.embed_dim} is not divisible by num_heads {self.num_heads}")
        if problems:
            raise UserError("model: " + "; ".join(problems))

    @property
    def grid(self) -> int:
        """Patch grid side ``G`` at ``img_size``."""
        return self.img_size // self.patch_size

    @property
    def mlp_hidden(self) -> int:
        return int(self.embed_dim * self.mlp_ratio)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ViTConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise UserError(f"model config: unknown backbone keys {unknown}")
        return cls(**dict(data))


def interpolate_pos_embed(pos_embed: torch.Tensor, grid_h: int, grid_w: int,
                          offset: float = 0.1, antialias: bool = False) -> torch.Tensor:
    """DINOv2's ``interpolate_pos_encoding`` as a pure function.

    ``pos_embed`` [1, 1 + M*M, d] (CLS first, then an M x M row-major grid) ->
    [1, 1 + grid_h*grid_w, d]. Returned unchanged when the grid already matches and is square
    (upstream's shortcut, which also skips the interpolation rounding). Computed in float32 and
    cast back to the input dtype, like upstream.
    """
    n_stored = pos_embed.shape[1] - 1
    if n_stored == grid_h * grid_w and grid_h == grid_w:
        return pos_embed
    m = int(math.sqrt(n_stored))
    if m * m != n_stored:
        raise ValueError(f"pos_embed holds {n_stored} patch positions, not a square grid")
    dtype = pos_embed.dtype
    pe = pos_embed.float()
    cls_pe, patch_pe = pe[:, 0], pe[:, 1:]
    dim = pe.shape[-1]
    kwargs: dict[str, Any] = {}
    if offset:
        # upstream: "historical kludge" - the scale factor (not the size) sets sample positions
        kwargs["scale_factor"] = (float(grid_h + offset) / m, float(grid_w + offset) / m)
    else:
        kwargs["size"] = (grid_h, grid_w)
    patch_pe = F.interpolate(patch_pe.reshape(1, m, m, dim).permute(0, 3, 1, 2),
                             mode="bicubic", antialias=antialias, **kwargs)
    if tuple(patch_pe.shape[-2:]) != (grid_h, grid_w):  # pragma: no cover - upstream asserts too
        raise ValueError(f"interpolated grid {tuple(patch_pe.shape[-2:])} != {(grid_h, grid_w)}")
    patch_pe = patch_pe.permute(0, 2, 3, 1).reshape(1, -1, dim)
    return torch.cat((cls_pe.unsqueeze(0), patch_pe), dim=1).to(dtype)


# ----------------------------------------------------------------------------- modules


class PatchEmbed(nn.Module):
    """[B, 3, H, W] -> [B, (H/p)*(W/p), d], row-major over the patch grid."""

    def __init__(self, patch_size: int, embed_dim: int, in_chans: int = 3):
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        if h % self.patch_size or w % self.patch_size:
            raise ValueError(f"input {h}x{w} is not a multiple of the patch size {self.patch_size}")
        return self.proj(x).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with a fused qkv projection (DINOv2 ``Attention``)."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3, bias=True)
        self.proj = nn.Linear(dim, dim, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        # SDPA's default scale is head_dim ** -0.5, the same as upstream's explicit scale
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class LayerScale(nn.Module):
    """Per-channel scale ``x * gamma``."""

    def __init__(self, dim: int, init: float):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()  # exact (erf) GELU, as upstream's nn.GELU default
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block with LayerScale on both residual branches."""

    def __init__(self, dim: int, num_heads: int, mlp_hidden: int, ls_init: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=LN_EPS)
        self.attn = Attention(dim, num_heads)
        self.ls1 = LayerScale(dim, ls_init)
        self.norm2 = nn.LayerNorm(dim, eps=LN_EPS)
        self.mlp = Mlp(dim, mlp_hidden)
        self.ls2 = LayerScale(dim, ls_init)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class VisionTransformer(nn.Module):
    """DINOv2-layout ViT; see the module docstring for the exact forward pass."""

    def __init__(self, cfg: ViTConfig, generator: torch.Generator | None = None, init: bool = True):
        super().__init__()
        self.cfg = cfg
        d = cfg.embed_dim
        self.embed_dim = d
        self.patch_size = cfg.patch_size
        self.num_register_tokens = cfg.num_register_tokens
        self.patch_embed = PatchEmbed(cfg.patch_size, d)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + cfg.pos_grid ** 2, d))
        if cfg.num_register_tokens:
            self.register_tokens = nn.Parameter(torch.zeros(1, cfg.num_register_tokens, d))
        else:
            self.register_tokens = None
        self.blocks = nn.ModuleList(
            Block(d, cfg.num_heads, cfg.mlp_hidden, cfg.layerscale_init) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(d, eps=LN_EPS)
        self.mask_token = nn.Parameter(torch.zeros(1, d))
        if init:  # skipped when the weights are about to be loaded (the init of 22M params is slow)
            self.reset_parameters(generator)

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Upstream's init (timm): trunc-normal(0.02) linears / pos_embed, CLS & registers N(0, 1e-6).

        Uses ``generator`` (never the global RNG) so a seed fully determines the weights.
        """
        g = generator
        nn.init.trunc_normal_(self.pos_embed, std=0.02, generator=g)
        nn.init.normal_(self.cls_token, std=1e-6, generator=g)
        if self.register_tokens is not None:
            nn.init.normal_(self.register_tokens, std=1e-6, generator=g)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02, generator=g)
                nn.init.zeros_(m.bias)
        # patch projection: PyTorch's Conv2d default (kaiming-uniform), drawn from the generator
        w = self.patch_embed.proj.weight
        fan_in = w.shape[1] * w.shape[2] * w.shape[3]
        bound = 1.0 / math.sqrt(fan_in)
        nn.init.uniform_(w, -bound, bound, generator=g)
        nn.init.uniform_(self.patch_embed.proj.bias, -bound, bound, generator=g)

    def prepare_tokens(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, H, W] -> [B, 1 + R + N, d] (CLS, registers, patches), position embedding added."""
        h, w = x.shape[-2:]
        t = self.patch_embed(x)
        t = torch.cat((self.cls_token.expand(t.shape[0], -1, -1), t), dim=1)
        t = t + interpolate_pos_embed(self.pos_embed, h // self.patch_size, w // self.patch_size,
                                      self.cfg.interpolate_offset, self.cfg.interpolate_antialias)
        if self.register_tokens is not None:
            t = torch.cat((t[:, :1], self.register_tokens.expand(t.shape[0], -1, -1), t[:, 1:]), dim=1)
        return t

    def forward_tokens(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Image [B, 3, H, W] -> (normed CLS [B, d], normed patch tokens [B, N, d]).

        Equal to upstream's ``x_norm_clstoken`` / ``x_norm_patchtokens``.
        """
        t = self.prepare_tokens(x)
        for blk in self.blocks:
            t = blk(t)
        t = self.norm(t)
        return t[:, 0], t[:, 1 + self.num_register_tokens:]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_tokens(x)


# ----------------------------------------------------------------------------- loading

_BLOCK_RE = re.compile(r"^blocks\.(\d+)\.")


def infer_vit_config(state_dict: Mapping[str, torch.Tensor], img_size: int = 224,
                     num_heads: int | None = None, source: str = "state dict") -> ViTConfig:
    """Architecture of a DINOv2-layout state dict, read from its keys and shapes.

    Heads cannot be read from the weights; DINOv2 uses 64 channels per head for every size
    (S: 6, B: 12, L: 16, g: 24), so ``num_heads`` defaults to ``embed_dim // 64``. Registered
    models get the ``*_reg`` hub interpolation (offset 0, antialias), others the plain hub one.
    """
    for key in ("cls_token", "pos_embed", "patch_embed.proj.weight", "blocks.0.mlp.fc1.weight"):
        if key not in state_dict:
            raise UserError(f"{source}: not a DINOv2 ViT state dict: key {key!r} is missing")
    d = int(state_dict["cls_token"].shape[-1])
    patch = int(state_dict["patch_embed.proj.weight"].shape[-1])
    depth = 1 + max(int(m.group(1)) for k in state_dict if (m := _BLOCK_RE.match(k)))
    n_pos = int(state_dict["pos_embed"].shape[1]) - 1
    grid = int(round(math.sqrt(n_pos)))
    hidden = int(state_dict["blocks.0.mlp.fc1.weight"].shape[0])
    regs = int(state_dict["register_tokens"].shape[1]) if "register_tokens" in state_dict else 0
    heads = num_heads or max(1, d // 64)
    return ViTConfig(img_size=img_size, patch_size=patch, embed_dim=d, depth=depth, num_heads=heads,
                     mlp_ratio=hidden / d, num_register_tokens=regs, pos_grid=grid,
                     interpolate_offset=0.0 if regs else 0.1, interpolate_antialias=bool(regs))


def check_state_dict(module: nn.Module, state_dict: Mapping[str, Any], source: str) -> None:
    """Raise one :class:`UserError` listing every missing key, unexpected key and wrong shape."""
    expected = module.state_dict()
    missing = [k for k in expected if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected]
    bad_shape = []
    for k, v in state_dict.items():
        if k in expected:
            if not isinstance(v, torch.Tensor):
                bad_shape.append(f"{k}: expected a tensor, got {type(v).__name__}")
            elif tuple(v.shape) != tuple(expected[k].shape):
                bad_shape.append(f"{k}: expected shape {list(expected[k].shape)}, got {list(v.shape)}")
    if missing or unexpected or bad_shape:
        lines = [f"{source}: state dict does not match the model"]
        if missing:
            lines.append(f"missing keys ({len(missing)}): " + ", ".join(missing))
        if unexpected:
            lines.append(f"unexpected keys ({len(unexpected)}): " + ", ".join(unexpected))
        if bad_shape:
            lines.append(f"wrong shapes ({len(bad_shape)}): " + "; ".join(bad_shape))
        raise UserError("\n  ".join(lines))


#: Sentences of torch's load errors that advise loading anyway (``weights_only=False``, allow-listing
#: globals): never passed on, since for a file of unknown origin that would run its code.
_UNSAFE_ADVICE = re.compile(r"weights_only|trust(ed)? (the )?source|safe_globals|file an issue|"
                            r"documentation of torch\.load|arbitrary code", re.IGNORECASE)
_ADVICE_CUTS = (" This is an internal miniz error", " Please use `torch.serialization", " To load", ". Please ")
#: How to write a checkpoint evidence reads: tensors and plain containers, no pickled objects.
PLAIN_CHECKPOINT = "torch.save(model.state_dict(), path)"


def _load_detail(text: str) -> str:
    """The cause in a torch load error's text, without torch's advice."""
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1]
    for line in text.splitlines():
        line = line.strip()
        for cut in _ADVICE_CUTS:
            line = line.split(cut, 1)[0]
        line = line.strip().rstrip(". ")
        if line and not line.startswith("Weights only load failed") and not _UNSAFE_ADVICE.search(line):
            return line
    return ""


def pickled_objects(e: BaseException) -> list[str] | None:
    """The Python globals (classes, functions) a ``weights_only=True`` load refused to unpickle.

    ``None`` when ``e`` is no such refusal: a damaged, truncated or foreign file (torch's
    weights-only reader then fails on an opcode, not on a named global).
    """
    names = re.findall(r"GLOBAL ([A-Za-z_][\w.]*)", str(e))
    return list(dict.fromkeys(n.rstrip(".") for n in names)) or None


def load_error_reason(e: BaseException) -> str:
    """The cause in a failed ``torch.load(weights_only=True)``, without torch's advice to unpickle freely.

    Torch suggests ``weights_only=False`` (or allow-listing the globals); for a file of unknown
    origin that would run its code. A refusal of pickled objects is said as such.
    """
    if isinstance(e, EOFError):
        return "the file is empty or truncated"
    objects = pickled_objects(e)
    if objects is not None:
        return f"it holds pickled Python objects ({', '.join(objects)}), which evidence refuses to execute"
    detail = _load_detail(str(e))
    return detail if detail and not detail.isdigit() else f"{type(e).__name__} {detail}".strip()


def torch_load_weights(path: str | Path, map_location: Any = "cpu", plain: str = PLAIN_CHECKPOINT) -> Any:
    """``torch.load(path, weights_only=True)``; a damaged or unsafe file is a UserError naming it.

    A file holding pickled Python objects (custom classes, functions, whole modules) is
    refused without the advice to load it anyway; the message says how to write a plain
    checkpoint instead (``plain``, default ``torch.save(model.state_dict(), path)``).
    """
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # unpickling errors come in many types
        if pickled_objects(e) is not None:
            raise UserError(f"{path}: {load_error_reason(e)} (checkpoints are read as tensors and plain data "
                            f"only); write a plain state-dict checkpoint instead: {plain}") from None
        raise UserError(f"{path}: not a readable torch checkpoint (damaged, truncated, or not written by "
                        f"torch.save of tensors and plain data): {load_error_reason(e)}") from None


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """Read a checkpoint file with ``torch.load(weights_only=True)``; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint file not found (give a local path; nothing is downloaded)")
    obj = torch_load_weights(path)
    if not isinstance(obj, dict):
        raise UserError(f"{path}: expected a state dict (mapping of tensors), got {type(obj).__name__}")
    return obj


def load_backbone(path_or_state_dict: str | Path | Mapping[str, torch.Tensor], img_size: int = 224,
                  num_heads: int | None = None) -> VisionTransformer:
    """Build a :class:`VisionTransformer` from an official DINOv2 checkpoint and load it strictly.

    ``path_or_state_dict``: a local ``.pth`` (read with ``weights_only=True``) or a state dict.
    Depth, width, patch size, MLP width, registers and stored grid are inferred from the keys;
    the model runs at ``img_size`` pixels (position embedding interpolated as upstream does).
    Any missing / unexpected key or wrong shape raises one :class:`UserError` listing all.
    """
    if isinstance(path_or_state_dict, (str, Path)):
        source = str(path_or_state_dict)
        sd = read_state_dict(path_or_state_dict)
    else:
        source, sd = "state dict", dict(path_or_state_dict)
    cfg = infer_vit_config(sd, img_size=img_size, num_heads=num_heads, source=source)
    model = VisionTransformer(cfg, init=False)
    check_state_dict(model, sd, source)
    model.load_state_dict(sd, strict=True)
    return model
