"""Training loss: Huber on normalised coordinates of visible keypoints only."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def masked_huber_loss(pred: torch.Tensor, target: torch.Tensor, visible: torch.Tensor,
                      delta: float) -> torch.Tensor:
    """Mean Huber loss over the coordinates of visible keypoints.

    ``pred``, ``target``: [B, K, 2] in [0, 1] crop units; ``visible``: [B, K] bool;
    ``delta`` in the same units (the paper's 8 px is ``8 / S``). Per coordinate
    ``0.5 e^2`` if ``|e| < delta`` else ``delta (|e| - delta/2)``; averaged over the
    ``2 * (#visible)`` coordinates. Invisible keypoints contribute neither value nor gradient;
    a batch with no visible keypoint gives 0 (still differentiable).
    """
    pred = pred.float()
    # invisible targets are replaced by the (detached) prediction before the loss, so a
    # NaN/inf there reaches neither the value nor the gradient (where() after the loss
    # protects the value only: the backward pass would still multiply 0 by NaN)
    target = torch.where(visible.unsqueeze(-1), target.float(), pred.detach())
    per = F.huber_loss(pred, target, reduction="none", delta=delta)  # [B, K, 2]
    mask = visible.to(per.dtype).unsqueeze(-1).expand_as(per)
    per = torch.where(mask > 0, per, torch.zeros_like(per))
    return per.sum() / mask.sum().clamp_min(1.0)
