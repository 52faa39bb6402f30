"""Learning-rate schedule: linear warmup, then cosine decay (per optimisation step)."""

from __future__ import annotations

import math


def lr_factor(step: int, total_steps: int, warmup_steps: int, min_ratio: float = 0.0) -> float:
    """Multiplier of the base learning rate at optimisation step ``step`` (0-based).

    Warmup: ``(step + 1) / warmup_steps`` for ``step < warmup_steps`` (so the first step does
    not run at lr 0). Then cosine from 1 to ``min_ratio`` over the remaining steps:
    ``min_ratio + (1 - min_ratio) * 0.5 * (1 + cos(pi * t))``, ``t = (step - warmup) / (total - warmup)``.
    """
    if total_steps <= 0:
        raise ValueError("total_steps must be positive")
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    t = min(1.0, (step - warmup_steps) / span)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * t))
