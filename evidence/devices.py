"""The one place that turns ``run.device`` into a device (torch imported only when called)."""

from __future__ import annotations

from .errors import UserError


def resolve_device(requested: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cuda`` without one is a UserError.

    Returns the device name (``"cpu"`` or ``"cuda"``) for ``torch.device(...)``.
    """
    import torch

    if requested == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if requested == "cuda" and not torch.cuda.is_available():
        raise UserError("run.device: 'cuda' requested but torch sees no CUDA device "
                        "(install a CUDA build of torch, or use 'auto' / 'cpu')")
    if requested not in ("cpu", "cuda"):
        raise UserError(f"run.device: expected auto, cpu or cuda, got {requested!r}")
    return requested
