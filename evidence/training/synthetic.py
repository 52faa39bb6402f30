"""A tiny planted-truth keypoint dataset (bright quadrilaterals on noise) for tests and benchmarks.

Each item is a runway-like trapezoid whose 4 corners (A=far-right, B=far-left, C=near-left,
D=near-right) are the labels, in the same item format as the LARD crop dataset:
``{"image": float32 [3, S, S] in [0, 1], "keypoints": float32 [4, 2] in [0, 1] (x, y),
"visibility": bool [4], "domain": int}``. Item ``i`` depends only on ``(seed, i)``.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset


class QuadDataset(Dataset):
    """``n`` planted quadrilaterals of side ``size`` px; ``n_domains`` background styles."""

    def __init__(self, n: int, size: int = 56, seed: int = 0, n_domains: int = 2):
        self.n, self.size, self.seed, self.n_domains = n, size, seed, n_domains

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.n:
            raise IndexError(i)
        rng = np.random.default_rng([self.seed, i])
        s = self.size
        cx, cy = rng.uniform(0.3, 0.7, 2) * s
        far_w, near_w = rng.uniform(0.08, 0.18) * s, rng.uniform(0.25, 0.4) * s
        h = rng.uniform(0.3, 0.5) * s
        top, bot = cy - h / 2, cy + h / 2
        corners = np.array([[cx + far_w / 2, top], [cx - far_w / 2, top],
                            [cx - near_w / 2, bot], [cx + near_w / 2, bot]], dtype=np.float64)
        dom = int(i % self.n_domains)
        img = (rng.uniform(0.0, 0.25, (s, s, 3)) + 0.15 * dom).astype(np.float32)
        cv2.fillPoly(img, [np.round(corners).astype(np.int32)], color=(0.9, 0.9, 0.9))
        kp = corners / s
        vis = np.all((kp >= 0) & (kp <= 1), axis=1)
        return {"image": torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))),
                "keypoints": torch.from_numpy(kp.astype(np.float32)),
                "visibility": torch.from_numpy(vis), "domain": dom}
