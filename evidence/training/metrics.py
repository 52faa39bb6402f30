"""Keypoint accuracy metrics in crop pixels (docs/method.md, Training and accuracy metrics), pure numpy.

Definitions (errors are Euclidean distances in pixels of the ``S x S`` crop):

* **MAE** = mean error over all visible keypoints of all samples;
* **median** = median over samples of the per-sample mean visible-keypoint error
  (samples without any visible keypoint are left out of both);
* **mean-predictor baseline**: always predict the mean training keypoints (per corner,
  mean over the training samples where that corner is visible).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

PERCENTILES = (50, 75, 90, 95, 99)


def keypoint_errors_px(pred: np.ndarray, target: np.ndarray, visible: np.ndarray,
                       size: float) -> np.ndarray:
    """Per-keypoint Euclidean error in px: pred/target [M, K, 2] in [0, 1], visible [M, K] -> [M, K].

    Entries of invisible keypoints are NaN.
    """
    pred = np.asarray(pred, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    if pred.shape != target.shape or pred.shape[:2] != vis.shape:
        raise ValueError(f"shape mismatch: pred {pred.shape}, target {target.shape}, visible {vis.shape}")
    err = np.linalg.norm((pred - target) * float(size), axis=-1)
    return np.where(vis, err, np.nan)


def per_sample_error_px(err: np.ndarray) -> np.ndarray:
    """[M, K] keypoint errors (NaN = invisible) -> [M'] mean visible error of each sample that has one."""
    err = np.asarray(err, dtype=np.float64)
    has = np.isfinite(err).any(axis=1)
    e = err[has]
    return np.nansum(e, axis=1) / np.isfinite(e).sum(axis=1)


def mae_px(err: np.ndarray) -> float:
    """Mean error over all visible keypoints (NaN if none)."""
    v = np.asarray(err, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def median_px(err: np.ndarray) -> float:
    """Median over samples of the per-sample mean visible-keypoint error (NaN if none)."""
    s = per_sample_error_px(err)
    return float(np.median(s)) if s.size else float("nan")


def error_percentiles(err: np.ndarray, qs: Sequence[float] = PERCENTILES) -> dict[str, float]:
    """Percentiles (linear interpolation) of the per-sample mean error: {"p50": ..., ...}."""
    s = per_sample_error_px(err)
    return {f"p{int(q) if float(q).is_integer() else q}": (float(np.percentile(s, q)) if s.size else float("nan"))
            for q in qs}


def mean_keypoints(keypoints: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Mean of each keypoint over the samples where it is visible: [M, K, 2] -> [K, 2].

    A keypoint never visible gets the crop centre (0.5, 0.5).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    w = vis[..., None].astype(np.float64)
    n = w.sum(axis=0)
    mean = (kp * w).sum(axis=0) / np.maximum(n, 1.0)
    return np.where(n > 0, mean, 0.5)


def accuracy_summary(pred: np.ndarray, target: np.ndarray, visible: np.ndarray, size: float) -> dict:
    """MAE, median, percentiles and counts of one split (plain floats / ints)."""
    err = keypoint_errors_px(pred, target, visible, size)
    out = {"mae_px": mae_px(err), "median_px": median_px(err),
           "n_samples": int(np.asarray(visible).shape[0]),
           "n_visible_keypoints": int(np.isfinite(err).sum()),
           "n_samples_scored": int(np.isfinite(err).any(axis=1).sum())}
    out.update({f"{k}_px": v for k, v in error_percentiles(err).items()})
    return out


def per_domain_summary(pred: np.ndarray, target: np.ndarray, visible: np.ndarray,
                       domains: np.ndarray, names: Sequence[str], size: float) -> list[dict]:
    """One summary per domain index present in ``domains`` ([M] ints), named by ``names``."""
    domains = np.asarray(domains)
    rows = []
    for d in sorted(set(domains.tolist())):
        m = domains == d
        row = {"domain": names[d] if 0 <= d < len(names) else str(d)}
        row.update(accuracy_summary(np.asarray(pred)[m], np.asarray(target)[m], np.asarray(visible)[m], size))
        rows.append(row)
    return rows
