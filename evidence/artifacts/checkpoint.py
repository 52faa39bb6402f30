"""The trained model of the ``training`` stage: ``model.pt``, its writer and its readers.

``model.pt`` is a torch archive read with ``weights_only=True``:
``{"model": state_dict, "model_config": dict, "epoch": int, "metrics": {name: float}}``.
Every stage that needs the model reads it here, so the file's name, layout and the
error a missing or damaged one gives are stated once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import ArtifactError
from ..fsutil import atomic_path

FILENAME = "model.pt"


def model_path(stage_dir: str | Path) -> Path:
    """``model.pt`` of a ``training`` stage folder (or the file itself when given one)."""
    p = Path(stage_dir)
    if p.is_dir():
        return p / FILENAME
    # a file (or a missing one named like a checkpoint) is the checkpoint itself
    return p if p.is_file() or p.suffix in (".pt", ".pth", ".ckpt") else p / FILENAME


def write_model(stage_dir: str | Path, model, model_config: Mapping[str, Any], epoch: int,
                metrics: Mapping[str, float]) -> Path:
    """Write the trained ``model`` (a torch module, moved to CPU) and its config atomically.

    Saved through a file object: given a path, torch names the archive's folder after the
    (random) temporary file, and the same model would not give the same bytes.
    """
    import torch

    path = model_path(stage_dir)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save({"model": state, "model_config": dict(model_config), "epoch": int(epoch),
                    "metrics": dict(metrics)}, f)
    return path


def read_model(stage_dir: str | Path, device: Any = "cpu"):
    """The trained keypoint model (eval mode, on ``device``) and its config dict.

    ArtifactError naming the stage when the file is missing; a damaged or unsafe file
    is a UserError from :func:`evidence.model.load_trained` naming it.
    """
    from ..model import load_trained

    path = model_path(stage_dir)
    if not path.is_file():
        raise ArtifactError(f"{path}: the trained model is missing (did the training stage run?)")
    model, mc = load_trained(path, map_location=device)
    return model.to(device), mc


def read_head_weights(stage_dir: str | Path) -> np.ndarray:
    """The keypoint head's readout ``W`` [4, d] float64 of the trained model."""
    model, _ = read_model(stage_dir, "cpu")
    return model.head.W.detach().cpu().double().numpy()
