"""``training`` stage: train (or bring) the keypoint model and report its accuracy.

Reads the ``data`` stage, trains the ViT + soft-argmax model on BOGO crops of the train
split (or loads ``training.checkpoint`` and skips training), evaluates train and test in
crop pixels and emits the paper's Table I, the learning curve, the per-domain table, the
error CDF, the model description and the training configuration.

Artifacts (``ctx.out_dir``): ``model.pt`` (``{"model", "model_config", "epoch", "metrics"}``,
weights-only loadable, see :func:`evidence.model.load_trained`), ``metrics.json``,
``history.json``. The resumable checkpoint lives in ``ctx.work_dir``.

The sections and their resolution: :mod:`evidence.runners.training_config`; the
training and scoring: :mod:`evidence.runners.training_run`; the items:
:mod:`evidence.runners.training_report`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .base import Runner, register
from .training_config import TrainingConfig
from .training_report import emit_items
from .training_run import execute, make_datasets


@register
class TrainingRunner(Runner):
    name = "training"
    version = "1"
    requires = ("data",)
    description = "train (or load) the ViT soft-argmax keypoint model; Table I accuracy"
    config_class = TrainingConfig
    # the architecture changes the result as much as the training settings do
    extra_sections = ("model",)
    emits = {
        "training.accuracy": ("test_mae_px", "test_median_px", "train_mae_px", "train_median_px",
                              "baseline_test_mae_px", "baseline_test_median_px", "median_ratio_to_baseline",
                              "test_p90_px", "n_test_samples", "n_train_samples"),
        "training.curve": ("final_train_loss", "epochs", "train_seconds", "images_per_s", "final_curve_mae_px"),
        "training.per_domain": ("median_px_*",),  # one per visual domain
        "training.model": ("params_total", "params_backbone", "params_head", "embed_dim", "n_patches"),
        "training.config": ("epochs", "lr", "batch_size"),
    }

    def input_files(self, config) -> dict[str, Path]:
        out = {}
        if config.model.pretrained:
            out["pretrained_backbone"] = config.resolve_path(config.model.pretrained)
        if config.training.checkpoint:
            out["trained_checkpoint"] = config.resolve_path(config.training.checkpoint)
        return out

    def datasets(self, ctx) -> tuple[Any, Any, list[str]]:
        """Train / test datasets and domain names (overridable, e.g. in tests)."""
        return make_datasets(ctx.upstream("data"))

    def run(self, ctx) -> None:
        started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        mcfg, tcfg = ctx.config.model, ctx.config.training
        res = execute(mcfg, tcfg, ctx.seed, self.datasets(ctx), ctx.out_dir, ctx.work_dir,
                      device=ctx.device or ctx.config.run.device, threads=ctx.config.run.threads,
                      resolve=ctx.config.resolve_path, log=ctx.log)
        emit_items(ctx, res, started)
