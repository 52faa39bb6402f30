"""The out-of-model-scope monitor's features of a batch of crops: one forward pass, the pooled summary, its code.

Pure numerics (a model and tensors in, arrays out; no I/O). The ``ooms`` runner computes
its samples' features with :func:`forward_features` and the exported monitor
(``evidence monitor score``, :mod:`evidence.monitoring`) scores images with the same
function, so the two cannot drift apart.
"""

from __future__ import annotations

import numpy as np


def forward_features(model, x, D: np.ndarray, k: int, coder: str = "mp"):
    """Monitor features of a batch of model-input crops ``x`` [B, 3, S, S] (normalised).

    Returns ``(s float32 [B, d], idx [B, k], val [B, k], entropy_score float64 [B])``:
    the pooled summary, its sparse code against ``D`` [d, K] and minus the mean
    soft-argmax entropy of the head (docs/method.md, OOMS monitor).
    """
    import torch

    from ..sparse import sparse_encode
    from .monitors import softargmax_entropy
    from .pooling import pooled_summary

    with torch.inference_mode():
        out = model(x)
        s = pooled_summary(out.patches.float(), out.alpha.float())
    s = s.cpu().numpy().astype(np.float32)
    idx, val = sparse_encode(s, D, k, coder)
    return s, idx, val, softargmax_entropy(out.alpha.double().cpu().numpy())
