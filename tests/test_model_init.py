"""``evidence model init-dinov2``: a random backbone in the official DINOv2 checkpoint layout.

The oracle is the official ``dinov2_vits14_pretrain.pth`` layout written out by hand (key
names and shapes of the 518 px hub model, its parameter count from the shapes), not the
module's own model; the file must load through the path a real checkpoint takes.
"""

from __future__ import annotations

import os

import pytest
import torch

from evidence.cli import main
from evidence.config import config_from_dict
from evidence.model import build_model, load_backbone
from evidence.model.init_checkpoint import DINOV2_ARCHS, dinov2_vit_config, random_dinov2_state_dict
from evidence.runners.training_config import model_config_from


def official_vits14_shapes(registers: int = 0) -> dict[str, tuple[int, ...]]:
    """Key -> shape of the official DINOv2 ViT-S/14 checkpoint (hub model built at 518 px)."""
    d, hidden, grid = 384, 1536, 518 // 14
    shapes = {"cls_token": (1, 1, d), "pos_embed": (1, 1 + grid * grid, d), "mask_token": (1, d),
              "patch_embed.proj.weight": (d, 3, 14, 14), "patch_embed.proj.bias": (d,),
              "norm.weight": (d,), "norm.bias": (d,)}
    if registers:
        shapes["register_tokens"] = (1, registers, d)
    for i in range(12):
        b = f"blocks.{i}."
        shapes.update({b + "norm1.weight": (d,), b + "norm1.bias": (d,),
                       b + "attn.qkv.weight": (3 * d, d), b + "attn.qkv.bias": (3 * d,),
                       b + "attn.proj.weight": (d, d), b + "attn.proj.bias": (d,), b + "ls1.gamma": (d,),
                       b + "norm2.weight": (d,), b + "norm2.bias": (d,),
                       b + "mlp.fc1.weight": (hidden, d), b + "mlp.fc1.bias": (hidden,),
                       b + "mlp.fc2.weight": (d, hidden), b + "mlp.fc2.bias": (d,), b + "ls2.gamma": (d,)})
    return shapes


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """``dinov2_vits14_random.pth`` written by the command (seed 0)."""
    path = tmp_path_factory.mktemp("init") / "dinov2_vits14_random.pth"
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(path)]) == 0
    return path


def test_the_file_has_the_official_vits14_layout(checkpoint):
    sd = torch.load(checkpoint, weights_only=True)
    want = official_vits14_shapes()
    assert {k: tuple(v.shape) for k, v in sd.items()} == want
    assert all(v.dtype == torch.float32 for v in sd.values())
    n = 0
    for shape in want.values():
        n += torch.Size(shape).numel()
    assert sum(v.numel() for v in sd.values()) == n == 22_056_576  # ViT-S/14: 22.06 M, as published
    assert torch.equal(sd["blocks.0.ls1.gamma"], torch.ones(384))  # LayerScale at 1, the hub's init_values
    assert sd["blocks.0.attn.qkv.weight"].std().item() == pytest.approx(0.02, rel=0.1)  # trunc-normal(0.02)


def test_the_file_loads_through_the_path_of_a_real_checkpoint(checkpoint, monkeypatch):
    calls = []
    real_load = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **kw: (calls.append(kw.get("weights_only")), real_load(*a, **kw))[1])
    backbone = load_backbone(checkpoint, img_size=224, num_heads=6)
    assert calls and all(w is True for w in calls)
    c = backbone.cfg
    assert (c.patch_size, c.embed_dim, c.depth, c.pos_grid, c.num_register_tokens) == (14, 384, 12, 37, 0)
    assert (c.interpolate_offset, c.interpolate_antialias) == (0.1, False)  # the hub's dinov2_vits14
    cls, patches = backbone(torch.zeros(1, 3, 224, 224))
    assert cls.shape == (1, 384) and patches.shape == (1, 256, 384)  # 16 x 16 patches at 224 px
    # model.pretrained, as the training stage reads it
    cfg = config_from_dict({"model": {"img_size": 224, "patch_size": 14, "pretrained": str(checkpoint)}})
    mc = model_config_from(cfg.model, cfg.resolve_path)
    assert mc["pretrained"] == str(checkpoint) and mc["backbone"]["pos_grid"] == 37
    model = build_model(mc)
    sd = torch.load(checkpoint, weights_only=True)
    assert torch.equal(model.backbone.pos_embed, sd["pos_embed"])


def test_same_seed_same_bytes_other_seed_other_weights(checkpoint, tmp_path):
    again, other = tmp_path / "again.pth", tmp_path / "other.pth"
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(again), "--seed", "0"]) == 0
    assert again.read_bytes() == checkpoint.read_bytes()
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(other), "--seed", "1"]) == 0
    a, b = (torch.load(p, weights_only=True)["blocks.0.attn.qkv.weight"] for p in (checkpoint, other))
    assert not torch.equal(a, b)


def test_register_variant_and_the_other_sizes():
    sd = random_dinov2_state_dict("vits14_reg4", 0)
    assert {k: tuple(v.shape) for k, v in sd.items()} == official_vits14_shapes(registers=4)
    backbone = load_backbone(sd, img_size=224, num_heads=6)
    assert (backbone.cfg.interpolate_offset, backbone.cfg.interpolate_antialias) == (0.0, True)  # *_reg hub models
    # the hub's widths, depths and heads (dinov2/hub/backbones.py: vit_base, vit_large)
    assert [(dinov2_vit_config(a).embed_dim, dinov2_vit_config(a).depth, dinov2_vit_config(a).num_heads)
            for a in ("vitb14", "vitl14")] == [(768, 12, 12), (1024, 24, 16)]
    assert set(DINOV2_ARCHS) == {"vits14", "vitb14", "vitl14", "vits14_reg4", "vitb14_reg4", "vitl14_reg4"}


def test_an_existing_file_is_kept_without_force(checkpoint, tmp_path, capsys):
    path = tmp_path / "mine.pth"
    path.write_bytes(b"my own weights")
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(path)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and path.read_bytes() == b"my own weights"
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(path), "--force"]) == 0
    assert path.read_bytes() == checkpoint.read_bytes()


@pytest.mark.parametrize("args, message", [
    (["--arch", "vits16"], "unknown DINOv2 architecture; expected one of vits14"),
    (["--arch", "vitg14"], "SwiGLU"),
    (["--arch", "vits14", "--seed", "-1"], "--seed: expected an integer from 0"),
    (["--arch", "vits14", "--seed", str(2 ** 32)], "--seed: expected an integer from 0"),
])
def test_bad_arguments_exit_2_naming_them(tmp_path, capsys, args, message):
    out = tmp_path / "x.pth"
    assert main(["model", "init-dinov2", "--out", str(out), *args]) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_a_directory_or_a_failed_write_leaves_nothing(tmp_path, capsys, monkeypatch):
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    out = tmp_path / "sub" / "x.pth"
    out.parent.mkdir()
    out.write_bytes(b"before")

    def full_disk(obj, f):
        f.write(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(out), "--force"]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert out.read_bytes() == b"before" and os.listdir(out.parent) == ["x.pth"]  # no temporary file left
