"""Soft-argmax head and full keypoint model: closed forms on hand-built logits, I/O contract."""

from __future__ import annotations

import pytest
import torch

from evidence.errors import UserError
from evidence.model import (KeypointModel, ViTConfig, VisionTransformer, build_model, load_trained,
                            patch_centres, soft_argmax)


def test_patch_centres_are_row_major_x_then_y():
    c = patch_centres(4)
    assert c.shape == (16, 2)
    # patch p = i*G + j (row i, column j) -> ((j+0.5)/G, (i+0.5)/G)
    for i in range(4):
        for j in range(4):
            assert c[i * 4 + j].tolist() == [(j + 0.5) / 4, (i + 0.5) / 4]


def test_one_hot_logits_give_that_patch_centre():
    G = 5
    logits = torch.zeros(1, G * G, 4)
    targets = [(0, 0), (1, 3), (4, 4), (2, 0)]  # (row, col) per keypoint
    for k, (i, j) in enumerate(targets):
        logits[0, i * G + j, k] = 1e4  # effectively one-hot after the softmax
    kp, alpha = soft_argmax(logits, G)
    for k, (i, j) in enumerate(targets):
        assert kp[0, k].tolist() == pytest.approx([(j + 0.5) / G, (i + 0.5) / G], abs=1e-6)
        assert alpha[0, i * G + j, k].item() == pytest.approx(1.0)


def test_uniform_logits_give_image_centre():
    kp, alpha = soft_argmax(torch.full((2, 64, 4), 3.7), 8)
    torch.testing.assert_close(kp, torch.full((2, 4, 2), 0.5))
    torch.testing.assert_close(alpha, torch.full((2, 64, 4), 1 / 64))


def test_random_logits_match_explicit_sum():
    G = 3
    logits = torch.randn(2, G * G, 4, generator=torch.Generator().manual_seed(0))
    kp, alpha = soft_argmax(logits, G)
    for b in range(2):
        for k in range(4):
            e = torch.exp(logits[b, :, k] - logits[b, :, k].max())
            a = e / e.sum()
            u = sum(a[i * G + j] * (j + 0.5) / G for i in range(G) for j in range(G))
            v = sum(a[i * G + j] * (i + 0.5) / G for i in range(G) for j in range(G))
            assert kp[b, k].tolist() == pytest.approx([u.item(), v.item()], abs=1e-6)
            torch.testing.assert_close(alpha[b, :, k], a)


def _tiny_config():
    return {"backbone": ViTConfig(img_size=32, patch_size=8, embed_dim=16, depth=1, num_heads=2).to_dict(),
            "n_keypoints": 4, "pretrained": None}


def test_model_output_contract():
    model = build_model(_tiny_config(), generator=torch.Generator().manual_seed(0))
    out = model(torch.rand(3, 3, 32, 32))
    assert out["keypoints"].shape == (3, 4, 2) and out.keypoints is out["keypoints"]
    assert out.alpha.shape == (3, 16, 4) and out.cls.shape == (3, 16) and out.patches.shape == (3, 16, 16)
    assert model.head.W.shape == (4, 16)
    torch.testing.assert_close(out.alpha.sum(1), torch.ones(3, 4))
    # the head is exactly softmax(patches @ W^T) -> weighted centres
    kp, _ = soft_argmax(out.patches @ model.head.W.t(), 4)
    torch.testing.assert_close(out.keypoints, kp)
    with pytest.raises(ValueError, match="32"):
        model(torch.rand(1, 3, 40, 40))


def test_load_trained_round_trip(tmp_path):
    mc = _tiny_config()
    model = build_model(mc, generator=torch.Generator().manual_seed(1))
    path = tmp_path / "model.pt"
    torch.save({"model": model.state_dict(), "model_config": mc, "epoch": 3, "metrics": {"x": 1.0}}, path)
    loaded, mc2 = load_trained(path)
    assert mc2 == mc and not loaded.training
    x = torch.rand(2, 3, 32, 32)
    torch.testing.assert_close(loaded(x).keypoints, model.eval()(x).keypoints)

    sd = model.state_dict()
    del sd["head.W"]
    torch.save({"model": sd, "model_config": mc}, path)
    with pytest.raises(UserError, match=r"head\.W"):
        load_trained(path)
    torch.save({"weights": 1}, path)
    with pytest.raises(UserError, match="model_config"):
        load_trained(path)


def test_pretrained_backbone_is_loaded_into_model(tmp_path):
    cfg = ViTConfig(img_size=28, patch_size=14, embed_dim=16, depth=1, num_heads=2)
    bb = VisionTransformer(cfg, torch.Generator().manual_seed(2))
    path = tmp_path / "bb.pth"
    torch.save(bb.state_dict(), path)
    model = build_model({"backbone": cfg.to_dict(), "n_keypoints": 4, "pretrained": str(path)},
                        generator=torch.Generator().manual_seed(9))
    assert isinstance(model, KeypointModel)
    for k, v in bb.state_dict().items():
        assert torch.equal(model.backbone.state_dict()[k], v)
