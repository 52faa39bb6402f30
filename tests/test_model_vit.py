"""Backbone tests: official DINOv2 key layout, strict loading, pos-embed interpolation, forward pass.

There is no internet and no upstream package here, so "reproduces the official forward pass"
is checked against ``_reference_forward`` below: a second, independent, literal transcription
of upstream ``dinov2/models/vision_transformer.py`` (``prepare_tokens_with_masks`` +
``forward_features``) and ``dinov2/layers/{attention,block,mlp,layer_scale,patch_embed}.py``,
written with plain torch ops directly on the state dict (explicit ``softmax(q k^T * scale)``
attention, not SDPA), including upstream's ``interpolate_pos_encoding``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from evidence.errors import UserError
from evidence.model import ViTConfig, VisionTransformer, interpolate_pos_embed, load_backbone


pytestmark = pytest.mark.usefixtures("one_thread")



def official_vits14_state_dict(depth: int = 12, registers: int = 0, seed: int = 0, d: int = 384,
                               grid: int = 37) -> dict[str, torch.Tensor]:
    """Random weights under the official ViT-S/14 key names and shapes (hub model at 518 px).

    Written out from the upstream module structure, not from our model, so that a naming or
    shape difference in our model is caught. LayerScale gammas are random (not 1) so the test
    is sensitive to where they are applied.
    """
    g = torch.Generator().manual_seed(seed)

    def r(*shape, std=0.05):
        return torch.randn(*shape, generator=g) * std

    sd = {"cls_token": r(1, 1, d, std=0.5), "pos_embed": r(1, 1 + grid * grid, d, std=0.5),
          "mask_token": r(1, d), "patch_embed.proj.weight": r(d, 3, 14, 14),
          "patch_embed.proj.bias": r(d)}
    if registers:
        sd["register_tokens"] = r(1, registers, d, std=0.5)
    for i in range(depth):
        p = f"blocks.{i}."
        sd.update({p + "norm1.weight": 1 + r(d), p + "norm1.bias": r(d),
                   p + "attn.qkv.weight": r(3 * d, d), p + "attn.qkv.bias": r(3 * d),
                   p + "attn.proj.weight": r(d, d), p + "attn.proj.bias": r(d),
                   p + "ls1.gamma": 0.5 + r(d, std=0.3),
                   p + "norm2.weight": 1 + r(d), p + "norm2.bias": r(d),
                   p + "mlp.fc1.weight": r(4 * d, d), p + "mlp.fc1.bias": r(4 * d),
                   p + "mlp.fc2.weight": r(d, 4 * d), p + "mlp.fc2.bias": r(d),
                   p + "ls2.gamma": 0.5 + r(d, std=0.3)})
    sd["norm.weight"] = 1 + r(d)
    sd["norm.bias"] = r(d)
    return sd


def _reference_forward(sd, x, num_heads, patch_size=14, interpolate_offset=0.1, interpolate_antialias=False):
    """Literal transcription of upstream DinoVisionTransformer.forward_features (see module doc)."""
    # prepare_tokens_with_masks
    B, nc, w, h = x.shape
    t = F.conv2d(x, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=patch_size)
    t = t.flatten(2).transpose(1, 2)
    t = torch.cat((sd["cls_token"].expand(t.shape[0], -1, -1), t), dim=1)
    # interpolate_pos_encoding(x, w, h)
    pos_embed_p = sd["pos_embed"]
    npatch = t.shape[1] - 1
    N = pos_embed_p.shape[1] - 1
    if npatch == N and w == h:
        pe = pos_embed_p
    else:
        pos_embed = pos_embed_p.float()
        class_pos_embed = pos_embed[:, 0]
        patch_pos_embed = pos_embed[:, 1:]
        dim = t.shape[-1]
        w0 = w // patch_size
        h0 = h // patch_size
        M = int(math.sqrt(N))
        kwargs = {}
        if interpolate_offset:
            sx = float(w0 + interpolate_offset) / M
            sy = float(h0 + interpolate_offset) / M
            kwargs["scale_factor"] = (sx, sy)
        else:
            kwargs["size"] = (w0, h0)
        patch_pos_embed = F.interpolate(patch_pos_embed.reshape(1, M, M, dim).permute(0, 3, 1, 2),
                                        mode="bicubic", antialias=interpolate_antialias, **kwargs)
        assert (w0, h0) == patch_pos_embed.shape[-2:]
        patch_pos_embed = patch_pos_embed.permute(0, 2, 3, 1).view(1, -1, dim)
        pe = torch.cat((class_pos_embed.unsqueeze(0), patch_pos_embed), dim=1)
    t = t + pe
    R = 0
    if "register_tokens" in sd:
        R = sd["register_tokens"].shape[1]
        t = torch.cat((t[:, :1], sd["register_tokens"].expand(t.shape[0], -1, -1), t[:, 1:]), dim=1)
    depth = 1 + max(int(k.split(".")[1]) for k in sd if k.startswith("blocks."))
    for i in range(depth):
        p = f"blocks.{i}."
        # Block.forward: x = x + ls1(attn(norm1(x))); x = x + ls2(mlp(norm2(x)))
        y = F.layer_norm(t, (t.shape[-1],), sd[p + "norm1.weight"], sd[p + "norm1.bias"], eps=1e-6)
        Bq, Nq, C = y.shape
        qkv = F.linear(y, sd[p + "attn.qkv.weight"], sd[p + "attn.qkv.bias"])
        qkv = qkv.reshape(Bq, Nq, 3, num_heads, C // num_heads).permute(2, 0, 3, 1, 4)
        scale = (C // num_heads) ** -0.5
        q, k, v = qkv[0] * scale, qkv[1], qkv[2]
        attn = (q @ k.transpose(-2, -1)).softmax(dim=-1)
        y = (attn @ v).transpose(1, 2).reshape(Bq, Nq, C)
        y = F.linear(y, sd[p + "attn.proj.weight"], sd[p + "attn.proj.bias"])
        t = t + y * sd[p + "ls1.gamma"]
        y = F.layer_norm(t, (t.shape[-1],), sd[p + "norm2.weight"], sd[p + "norm2.bias"], eps=1e-6)
        y = F.linear(F.gelu(F.linear(y, sd[p + "mlp.fc1.weight"], sd[p + "mlp.fc1.bias"])),
                     sd[p + "mlp.fc2.weight"], sd[p + "mlp.fc2.bias"])
        t = t + y * sd[p + "ls2.gamma"]
    x_norm = F.layer_norm(t, (t.shape[-1],), sd["norm.weight"], sd["norm.bias"], eps=1e-6)
    return x_norm[:, 0], x_norm[:, R + 1:]


# ----------------------------------------------------------------------------- strict loading


@pytest.mark.parametrize("registers", [0, 4])
def test_official_vits14_layout_loads_strictly(registers):
    sd = official_vits14_state_dict(depth=12, registers=registers)
    model = load_backbone(sd, img_size=224)
    c = model.cfg
    assert (c.embed_dim, c.depth, c.num_heads, c.patch_size, c.pos_grid, c.num_register_tokens) == \
        (384, 12, 6, 14, 37, registers)
    assert c.mlp_hidden == 1536
    # upstream hub: plain models interpolate with offset 0.1, *_reg models with size= and antialias
    assert (c.interpolate_offset, c.interpolate_antialias) == ((0.0, True) if registers else (0.1, False))
    ours = model.state_dict()
    assert set(ours) == set(sd)
    for k in sd:
        assert torch.equal(ours[k], sd[k]), k
    # parameter count of the official ViT-S/14 (22,056,576 without registers)
    n = sum(p.numel() for p in model.parameters())
    assert n == 22_056_576 + registers * 384


def test_missing_unexpected_and_misshaped_keys_are_all_listed():
    sd = official_vits14_state_dict(depth=3)
    del sd["blocks.1.attn.qkv.weight"]
    sd["blocks.2.extra.weight"] = torch.zeros(3)
    sd["norm.bias"] = torch.zeros(385)
    with pytest.raises(UserError) as e:
        load_backbone(sd)
    msg = str(e.value)
    assert "blocks.1.attn.qkv.weight" in msg and "missing" in msg
    assert "blocks.2.extra.weight" in msg and "unexpected" in msg
    assert "norm.bias" in msg and "[384]" in msg and "[385]" in msg


def test_single_missing_key_is_named():
    sd = official_vits14_state_dict(depth=2)
    del sd["blocks.0.ls2.gamma"]
    with pytest.raises(UserError, match=r"blocks\.0\.ls2\.gamma"):
        load_backbone(sd)


def test_load_from_file_uses_weights_only(tmp_path):
    sd = official_vits14_state_dict(depth=2)
    path = tmp_path / "dinov2_vits14_pretrain.pth"
    torch.save(sd, path)
    model = load_backbone(path, img_size=112)
    assert torch.equal(model.state_dict()["blocks.1.mlp.fc2.weight"], sd["blocks.1.mlp.fc2.weight"])

    # a pickle with an arbitrary object is refused by weights_only loading
    bad = tmp_path / "evil.pth"
    torch.save({"cls_token": torch.zeros(1), "obj": np.random.default_rng(0)}, bad)
    with pytest.raises(UserError, match="evil.pth"):
        load_backbone(bad)
    with pytest.raises(UserError, match="not found"):
        load_backbone(tmp_path / "absent.pth")


# ----------------------------------------------------------------------------- pos-embed interpolation


def _cubic_weights(t: float, a: float = -0.75) -> np.ndarray:
    """Keys cubic convolution weights for taps at offsets -1, 0, 1, 2 (PyTorch's a = -0.75)."""
    def k(x):
        x = abs(x)
        if x <= 1:
            return (a + 2) * x ** 3 - (a + 3) * x ** 2 + 1
        if x < 2:
            return a * x ** 3 - 5 * a * x ** 2 + 8 * a * x - 4 * a
        return 0.0
    return np.array([k(t + 1), k(t), k(1 - t), k(2 - t)])


def _direct_bicubic(grid: np.ndarray, out: int, inv_scale: float) -> np.ndarray:
    """Separable bicubic of an [M, M, d] grid to [out, out, d], half-pixel centres, clamped borders.

    Output pixel ``o`` samples source coordinate ``(o + 0.5) * inv_scale - 0.5``.
    """
    m = grid.shape[0]

    def matrix():
        A = np.zeros((out, m))
        for o in range(out):
            src = (o + 0.5) * inv_scale - 0.5
            i0 = math.floor(src)
            w = _cubic_weights(src - i0)
            for tap, wt in zip(range(i0 - 1, i0 + 3), w):
                A[o, min(max(tap, 0), m - 1)] += wt
        return A

    A = matrix()
    return np.einsum("om,mnd,pn->opd", A, grid, A)


@pytest.mark.parametrize("offset,grid_out", [(0.1, 16), (0.0, 16), (0.1, 8), (0.0, 40)])
def test_pos_embed_interpolation_matches_direct_bicubic(offset, grid_out):
    g = torch.Generator().manual_seed(1)
    m, d = 37, 5
    pe = torch.randn(1, 1 + m * m, d, generator=g)  # float32, as upstream computes
    got = interpolate_pos_embed(pe, grid_out, grid_out, offset=offset, antialias=False)
    assert got.shape == (1, 1 + grid_out ** 2, d)
    assert torch.equal(got[0, 0], pe[0, 0])  # CLS position is never interpolated
    # with an offset, upstream passes scale_factor=(G+offset)/M, so sampling uses its inverse
    inv = m / (grid_out + offset) if offset else m / grid_out
    want = _direct_bicubic(pe[0, 1:].numpy().reshape(m, m, d), grid_out, inv).reshape(-1, d)
    np.testing.assert_allclose(got[0, 1:].numpy(), want, rtol=0, atol=2e-5)
    if offset:  # the offset really changes the result (we match the scale-factor variant, not size=)
        plain = _direct_bicubic(pe[0, 1:].numpy().reshape(m, m, d), grid_out, m / grid_out).reshape(-1, d)
        assert np.abs(plain - want).max() > 1e-4


def test_pos_embed_same_grid_is_returned_unchanged():
    pe = torch.randn(1, 1 + 16 * 16, 4)
    assert interpolate_pos_embed(pe, 16, 16, offset=0.1) is pe


# ----------------------------------------------------------------------------- forward pass


@pytest.mark.parametrize("depth,registers,img", [(12, 0, 112), (3, 4, 224), (2, 0, 98), (1, 4, 518)])
def test_forward_matches_reference_transcription(depth, registers, img):
    sd = official_vits14_state_dict(depth=depth, registers=registers, seed=depth + registers)
    model = load_backbone(sd, img_size=img).eval()
    x = torch.randn(2, 3, img, img, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        cls, patches = model.forward_tokens(x)
        ref_cls, ref_patches = _reference_forward(
            sd, x, num_heads=6, interpolate_offset=model.cfg.interpolate_offset,
            interpolate_antialias=model.cfg.interpolate_antialias)
    g = img // 14
    assert cls.shape == (2, 384) and patches.shape == (2, g * g, 384)
    torch.testing.assert_close(cls, ref_cls, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(patches, ref_patches, rtol=1e-5, atol=1e-5)


def test_scratch_init_is_seeded_and_configurable():
    cfg = ViTConfig(img_size=32, patch_size=8, embed_dim=24, depth=2, num_heads=3, num_register_tokens=2)
    a = VisionTransformer(cfg, torch.Generator().manual_seed(5)).state_dict()
    b = VisionTransformer(cfg, torch.Generator().manual_seed(5)).state_dict()
    c = VisionTransformer(cfg, torch.Generator().manual_seed(6)).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["blocks.0.attn.qkv.weight"], c["blocks.0.attn.qkv.weight"])
    assert a["pos_embed"].shape == (1, 1 + 16, 24) and a["register_tokens"].shape == (1, 2, 24)
    with pytest.raises(UserError, match="multiple"):
        ViTConfig(img_size=30, patch_size=8)
