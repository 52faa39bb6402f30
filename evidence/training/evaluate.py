"""Evaluation of a trained keypoint model on the train and test splits.

Metrics and baseline: docs/method.md, Training and accuracy metrics.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from .loop import predict
from .metrics import (accuracy_summary, keypoint_errors_px, mean_keypoints, per_domain_summary,
                      per_sample_error_px)


def evaluate_splits(model: nn.Module, train_ds: Dataset, test_ds: Dataset, domain_names: Sequence[str],
                    device: torch.device | str = "cpu", batch_size: int = 64, amp: bool = True,
                    train_indices: Sequence[int] | None = None) -> dict:
    """Accuracy of ``model`` on both splits, in crop pixels, plus the mean-predictor baseline.

    Returns plain data: ``train`` / ``test`` summaries (:func:`accuracy_summary`),
    ``baseline_train`` / ``baseline_test`` (always predict the mean visible training
    keypoints, computed on the evaluated training samples), ``per_domain`` (test split),
    ``per_domain_train``, ``mean_keypoints`` [4][2], and numpy arrays ``test_sample_err`` /
    ``train_sample_err`` / ``baseline_test_sample_err`` (per-sample mean errors, for CDFs).
    ``train_indices`` restricts the train evaluation to a subset (large datasets).
    """
    tr = predict(model, train_ds, batch_size, device, amp, indices=train_indices)
    te = predict(model, test_ds, batch_size, device, amp)
    size = te["images_px"] or tr["images_px"]
    mk = mean_keypoints(tr["target"], tr["visible"])
    base_tr = np.broadcast_to(mk, tr["target"].shape)
    base_te = np.broadcast_to(mk, te["target"].shape)
    out = {
        "images_px": int(size),
        "train": accuracy_summary(tr["pred"], tr["target"], tr["visible"], size),
        "test": accuracy_summary(te["pred"], te["target"], te["visible"], size),
        "baseline_train": accuracy_summary(base_tr, tr["target"], tr["visible"], size),
        "baseline_test": accuracy_summary(base_te, te["target"], te["visible"], size),
        "per_domain": per_domain_summary(te["pred"], te["target"], te["visible"], te["domain"],
                                         domain_names, size),
        "per_domain_train": per_domain_summary(tr["pred"], tr["target"], tr["visible"], tr["domain"],
                                               domain_names, size),
        "mean_keypoints": mk.tolist(),
        "test_sample_err": per_sample_error_px(keypoint_errors_px(te["pred"], te["target"], te["visible"], size)),
        "train_sample_err": per_sample_error_px(keypoint_errors_px(tr["pred"], tr["target"], tr["visible"], size)),
        "baseline_test_sample_err": per_sample_error_px(
            keypoint_errors_px(base_te, te["target"], te["visible"], size)),
    }
    b = out["baseline_test"]["median_px"]
    out["median_ratio_to_baseline"] = (out["test"]["median_px"] / b) if b and np.isfinite(b) and b > 0 \
        else float("nan")
    return out
