"""Training (or bringing) the keypoint model and scoring it: the ``training`` stage's work.

:func:`execute` builds the model from the resolved config (or loads the supplied
checkpoint), trains it (:func:`evidence.training.loop.fit`), evaluates the train and test
splits (:func:`evidence.training.evaluate.evaluate_splits`) and writes ``model.pt``,
``metrics.json`` and ``history.json``; it returns a :class:`TrainingResult` that
:mod:`evidence.runners.training_report` turns into evidence items.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..artifacts.checkpoint import write_model
from ..errors import UserError
from ..fsutil import write_json_atomic
from .training_config import (ModelConfig, TrainingConfig, effective_backbone_lr_mult, model_config_from,
                              resolve_input_size)


def make_datasets(data_dir: Path) -> tuple[Any, Any, list[str]]:
    """Train / test BOGO-crop datasets of the ``data`` stage (its crop settings) and the domain names."""
    from ..data.dataset import load_stage_dataset, stage_crop_dataset

    samples = load_stage_dataset(data_dir)
    train = stage_crop_dataset(data_dir, "train", mode="bogo", dataset=samples)
    test = stage_crop_dataset(data_dir, "test", mode="bogo", dataset=samples)
    return train, test, list(train.domains)


@dataclass
class TrainingResult:
    """Everything the runner / CLI reports (plain data + a few numpy arrays)."""

    model_config: dict
    description: dict
    history: list
    evaluation: dict
    settings: dict
    trained: bool
    seconds_train: float
    seconds_total: float
    source_checkpoint: str | None
    device: str


def execute(model_cfg: ModelConfig, train_cfg: TrainingConfig, seed: int, datasets: tuple[Any, Any, list[str]],
            out_dir: Path, work_dir: Path, device: str = "auto", threads: int = 0,
            resolve: Callable[[str], Path] = Path, log: Callable[[str], None] = print) -> TrainingResult:
    """Train (or load) the model, evaluate both splits, write ``model.pt`` / ``metrics.json`` / ``history.json``."""
    import torch

    from ..model import build_model, describe_model, load_trained
    from ..model.vit import torch_load_weights
    from ..training.evaluate import evaluate_splits
    from ..training.loop import MaterializedDataset, TrainSettings, fit, resolve_device

    t_start = time.monotonic()
    if threads > 0:
        torch.set_num_threads(threads)
    dev = resolve_device(device)
    train_ds, test_ds, names = datasets
    model_cfg = resolve_input_size(model_cfg, train_ds)
    if len(test_ds) == 0:
        raise UserError("training: the data stage's test split has no crops; the accuracy evidence needs a "
                        "test split (check the dataset's metadata_*_test.csv or data.split_fractions)")
    log(f"device {dev}, {torch.get_num_threads()} threads; {len(train_ds)} train / {len(test_ds)} test crops")
    settings = TrainSettings(
        epochs=train_cfg.epochs, warmup_epochs=train_cfg.warmup_epochs, batch_size=train_cfg.batch_size,
        lr=train_cfg.lr, backbone_lr_mult=effective_backbone_lr_mult(model_cfg, train_cfg),
        weight_decay=train_cfg.weight_decay, huber_delta=train_cfg.huber_delta_px / model_cfg.img_size,
        grad_clip=train_cfg.grad_clip, min_lr_ratio=train_cfg.min_lr_ratio, amp=train_cfg.amp, seed=seed,
        num_workers=train_cfg.num_workers, eval_batch_size=train_cfg.eval_batch_size,
        curve_eval_samples=train_cfg.curve_eval_samples)

    history: list[dict] = []
    t_train = 0.0
    if train_cfg.checkpoint:
        src = resolve(train_cfg.checkpoint)
        model, mc = load_trained(src)
        s_model, p_model = int(mc["backbone"]["img_size"]), int(mc["backbone"]["patch_size"])
        if (s_model, p_model) != (model_cfg.img_size, model_cfg.patch_size):
            raise UserError(f"training.checkpoint: {src} takes {s_model} px crops with patch {p_model}, but the "
                            f"crops here are {model_cfg.img_size} px with patch {model_cfg.patch_size} "
                            f"(model.img_size / model.patch_size and the data stage's crop settings)")
        ck = torch_load_weights(src)  # the epoch; load_trained has read it once already
        epoch = int(ck.get("epoch", 0))
        log(f"evaluating the supplied checkpoint {src} (epoch {epoch}); training skipped")
        source = str(src)
    else:
        mc = model_config_from(model_cfg, resolve)
        gen = torch.Generator().manual_seed(int(seed))
        model = build_model(mc, generator=gen)
        n_curve = min(train_cfg.curve_eval_samples, len(test_ds))
        # evenly spaced over the test split (so every domain is in it), decoded once
        idx = np.linspace(0, len(test_ds) - 1, n_curve).round().astype(int).tolist() if n_curve else []
        curve = MaterializedDataset(test_ds, idx) if n_curve else None
        t0 = time.monotonic()
        history = fit(model, train_ds, settings, mc, device=dev, work_dir=work_dir, log=log, curve_ds=curve)
        t_train = time.monotonic() - t0
        epoch = settings.epochs
        source = None

    if hasattr(train_ds, "set_epoch"):
        # score the train split on its epoch-0 crops, as for a supplied checkpoint
        train_ds.set_epoch(0)
    train_idx = None
    if train_cfg.eval_train_max and len(train_ds) > train_cfg.eval_train_max:
        # evenly spaced subset: deterministic and covers every part of the split
        train_idx = np.linspace(0, len(train_ds) - 1, train_cfg.eval_train_max).round().astype(int).tolist()
    ev = evaluate_splits(model, train_ds, test_ds, names, device=dev, batch_size=train_cfg.eval_batch_size,
                         amp=train_cfg.amp, train_indices=train_idx)
    desc = describe_model(model)
    flat = flat_metrics(ev)
    out_dir.mkdir(parents=True, exist_ok=True)
    model.cpu()
    write_model(out_dir, model, mc, epoch, flat)
    arrays = {k for k, v in ev.items() if isinstance(v, np.ndarray)}
    write_json_atomic(out_dir / "metrics.json", _finite({
        **{k: v for k, v in ev.items() if k not in arrays}, "flat": flat,
        "trained_here": source is None, "source_checkpoint": source}))
    write_json_atomic(out_dir / "history.json", _finite(history))
    return TrainingResult(model_config=mc, description=desc, history=history, evaluation=ev,
                          settings=asdict(settings), trained=source is None, seconds_train=t_train,
                          seconds_total=time.monotonic() - t_start, source_checkpoint=source, device=str(dev))


def flat_metrics(ev: dict) -> dict[str, float]:
    """The headline numbers as a flat name -> float mapping (stored in ``model.pt``)."""
    return {
        "train_mae_px": ev["train"]["mae_px"], "train_median_px": ev["train"]["median_px"],
        "test_mae_px": ev["test"]["mae_px"], "test_median_px": ev["test"]["median_px"],
        "baseline_test_mae_px": ev["baseline_test"]["mae_px"],
        "baseline_test_median_px": ev["baseline_test"]["median_px"],
        "median_ratio_to_baseline": ev["median_ratio_to_baseline"],
    }


def _finite(obj: Any) -> Any:
    """Plain data with NaN / inf replaced by None (JSON artifacts refuse non-finite numbers)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
