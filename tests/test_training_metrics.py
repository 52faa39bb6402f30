"""Loss, metrics and schedule against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from evidence.training.losses import masked_huber_loss
from evidence.training.metrics import (accuracy_summary, keypoint_errors_px, mae_px, mean_keypoints,
                                       median_px, per_domain_summary)
from evidence.training.schedule import lr_factor


def test_huber_values_and_visibility_mask():
    delta = 0.1
    target = torch.zeros(1, 4, 2)
    pred = torch.tensor([[[0.05, 0.0], [0.3, 0.0], [5.0, 5.0], [0.0, -0.2]]], requires_grad=True)
    vis = torch.tensor([[True, True, False, True]])
    loss = masked_huber_loss(pred, target, vis, delta)
    # visible coordinates: 0.05 (quadratic), 0, 0.3 (linear), 0, 0, -0.2 (linear)
    want = (0.5 * 0.05 ** 2 + 0 + 0.1 * (0.3 - 0.05) + 0 + 0 + 0.1 * (0.2 - 0.05)) / 6
    assert loss.item() == pytest.approx(want, rel=1e-6)
    loss.backward()
    assert torch.all(pred.grad[0, 2] == 0)  # the invisible keypoint gets no gradient
    assert pred.grad[0, 1, 0].item() == pytest.approx(0.1 / 6)
    # an invisible keypoint with a NaN label changes nothing
    t2 = target.clone()
    t2[0, 2] = float("nan")
    assert masked_huber_loss(pred.detach(), t2, vis, delta).item() == pytest.approx(want, rel=1e-6)
    assert masked_huber_loss(pred.detach(), target, torch.zeros(1, 4, dtype=torch.bool), delta).item() == 0.0


def test_metrics_hand_computed_example():
    S = 100
    target = np.zeros((3, 4, 2))
    pred = np.zeros((3, 4, 2))
    vis = np.ones((3, 4), bool)
    # sample 0: errors 3, 4, 0, 5 px (3-4-5 triangle on the last)
    pred[0, 0] = [0.03, 0]
    pred[0, 1] = [0, 0.04]
    pred[0, 3] = [0.03, 0.04]
    # sample 1: one visible keypoint with error 10 px, the others invisible (their error is ignored)
    vis[1] = [False, True, False, False]
    pred[1, 1] = [0.1, 0]
    pred[1, 0] = [0.9, 0.9]
    # sample 2: all errors 1 px
    pred[2, :, 0] = 0.01
    err = keypoint_errors_px(pred, target, vis, S)
    assert np.isnan(err[1, 0]) and err[0].tolist() == pytest.approx([3, 4, 0, 5])
    # MAE over the 4 + 1 + 4 visible keypoints
    assert mae_px(err) == pytest.approx((3 + 4 + 0 + 5 + 10 + 4 * 1) / 9)
    # per-sample means: 3, 10, 1 -> median 3
    assert median_px(err) == pytest.approx(3.0)
    s = accuracy_summary(pred, target, vis, S)
    assert s["n_visible_keypoints"] == 9 and s["p50_px"] == pytest.approx(3.0)
    assert s["p90_px"] == pytest.approx(np.percentile([3, 10, 1], 90))
    rows = per_domain_summary(pred, target, vis, np.array([0, 1, 0]), ["a", "b"], S)
    assert [r["domain"] for r in rows] == ["a", "b"]
    assert rows[0]["median_px"] == pytest.approx(2.0) and rows[1]["mae_px"] == pytest.approx(10.0)


def test_samples_without_visible_keypoints_are_skipped():
    err = keypoint_errors_px(np.zeros((2, 4, 2)), np.ones((2, 4, 2)), np.array([[0, 0, 0, 0], [1, 0, 0, 0]], bool), 10)
    assert median_px(err) == pytest.approx(math.sqrt(200))


def test_mean_keypoints_uses_visible_only():
    kp = np.array([[[0.2, 0.4]] * 4, [[0.6, 0.8]] * 4, [[9, 9]] * 4])
    vis = np.array([[1, 1, 0, 1], [1, 0, 0, 1], [0, 0, 0, 0]], bool)
    mk = mean_keypoints(kp, vis)
    assert mk[0].tolist() == pytest.approx([0.4, 0.6])
    assert mk[1].tolist() == pytest.approx([0.2, 0.4])
    assert mk[2].tolist() == [0.5, 0.5]  # never visible -> crop centre


def test_warmup_then_cosine():
    total, warm = 100, 10
    assert lr_factor(0, total, warm) == pytest.approx(0.1)
    assert lr_factor(9, total, warm) == pytest.approx(1.0)
    assert lr_factor(10, total, warm) == pytest.approx(1.0)
    assert lr_factor(55, total, warm) == pytest.approx(0.5)
    assert lr_factor(100, total, warm) == pytest.approx(0.0, abs=1e-12)
    assert lr_factor(55, total, warm, min_ratio=0.2) == pytest.approx(0.6)
    f = [lr_factor(s, total, warm) for s in range(warm, total)]
    assert all(a >= b for a, b in zip(f, f[1:]))
    assert lr_factor(0, 10, 0) == 1.0
