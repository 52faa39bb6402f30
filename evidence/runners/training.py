"""``training`` stage: train (or bring) the keypoint model and report its accuracy.

Reads the ``data`` stage, trains the ViT + soft-argmax model on BOGO crops of the train
split (or loads ``training.checkpoint`` and skips training), evaluates train and test in
crop pixels and emits the paper's Table I, the learning curve, the per-domain table, the
error CDF, the model description and the training configuration.

Artifacts (``ctx.out_dir``): ``model.pt`` (``{"model", "model_config", "epoch", "metrics"}``,
weights-only loadable, see :func:`evidence.model.load_trained`), ``metrics.json``,
``history.json``. The resumable checkpoint lives in ``ctx.work_dir``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..artifacts.checkpoint import write_model
from ..sections import config_section
from ..errors import UserError
from ..fsutil import dumps_json, write_json_atomic
from .base import Runner, metric, register, table



@config_section("model")
@dataclass
class ModelConfig:
    """Keypoint model architecture (ViT in the DINOv2 layout + soft-argmax head).

    With ``pretrained`` set, the backbone architecture is read from that local DINOv2 file
    (depth / width / patch / registers inferred from its keys; ``num_heads`` still applies)
    and only ``img_size`` of this section is used otherwise.
    """

    img_size: int = field(default=0, metadata={"min": 0, "max": 2048, "help": "input side S in px (0 = the data stage's crop size)"})
    patch_size: int = field(default=0, metadata={"min": 0, "max": 256, "help": "ViT patch side in px (0 = the data stage's patch)"})
    embed_dim: int = field(default=384, metadata={"min": 8, "max": 8192, "help": "token width d"})
    depth: int = field(default=12, metadata={"min": 1, "max": 128, "help": "transformer blocks"})
    num_heads: int = field(default=6, metadata={"min": 1, "max": 256, "help": "attention heads"})
    mlp_ratio: float = field(default=4.0, metadata={"gt": 0, "max": 64, "help": "MLP hidden width / d"})
    num_register_tokens: int = field(default=0, metadata={"min": 0, "max": 256, "help": "register tokens (DINOv2-reg)"})
    layerscale_init: float = field(default=1.0, metadata={"gt": 0, "max": 100, "help": "LayerScale gamma at init"})
    pretrained: str = field(default="", metadata={"help": "local DINOv2 .pth for the backbone ('' = scratch)"})

    def validate(self) -> list[str]:
        out = []
        if self.img_size and self.patch_size and self.img_size % self.patch_size:
            out.append(f"img_size: {self.img_size} is not a multiple of patch_size {self.patch_size}")
        if not self.pretrained and self.embed_dim % self.num_heads:
            out.append(f"num_heads: embed_dim {self.embed_dim} is not divisible by {self.num_heads}")
        return out


@config_section("training")
@dataclass
class TrainingConfig:
    """Keypoint-model training and evaluation (docs/method.md, Training and accuracy metrics)."""

    epochs: int = field(default=60, metadata={"min": 1, "max": 100_000, "help": "training epochs (paper: 30 pretrained, 60 scratch)"})
    warmup_epochs: float = field(default=5.0, metadata={"min": 0, "max": 100_000, "help": "linear warmup length, epochs"})
    batch_size: int = field(default=32, metadata={"min": 1, "max": 65_536, "help": "training batch size"})
    lr: float = field(default=5e-4, metadata={"gt": 0, "max": 10, "help": "peak learning rate (head)"})
    backbone_lr_mult: float | None = field(
        default=None, metadata={"min": 0, "help": "backbone lr multiplier (null: 0.1 if pretrained, else 1)"})
    weight_decay: float = field(default=1e-4, metadata={"min": 0, "help": "AdamW weight decay"})
    huber_delta_px: float = field(default=8.0, metadata={"gt": 0, "help": "Huber delta in crop px"})
    grad_clip: float = field(default=1.0, metadata={"min": 0, "help": "grad-norm clip (0 = off)"})
    min_lr_ratio: float = field(default=0.0, metadata={"min": 0, "max": 1, "help": "final lr / peak lr"})
    amp: bool = field(default=True, metadata={"help": "mixed precision on CUDA (bf16, else fp16)"})
    num_workers: int = field(default=0, metadata={"min": 0, "max": 1024, "help": "DataLoader workers"})
    eval_batch_size: int = field(default=64, metadata={"min": 1, "max": 65_536, "help": "evaluation batch size"})
    curve_eval_samples: int = field(
        default=128, metadata={"min": 0, "max": 1_000_000, "help": "test samples scored after each epoch (learning curve)"})
    eval_train_max: int = field(default=0, metadata={"min": 0, "max": 100_000_000, "help": "cap on train samples evaluated (0 = all)"})
    checkpoint: str = field(default="", metadata={"help": "trained model.pt to evaluate instead of training"})


def effective_backbone_lr_mult(model_cfg: ModelConfig, train_cfg: TrainingConfig) -> float:
    """The configured multiplier, or the paper's default (0.1 pretrained, 1.0 scratch)."""
    if train_cfg.backbone_lr_mult is not None:
        return float(train_cfg.backbone_lr_mult)
    return 0.1 if model_cfg.pretrained else 1.0


def model_config_from(cfg: ModelConfig, resolve: Callable[[str], Path]) -> dict:
    """Plain ``model_config`` for :func:`evidence.model.build_model` from the ``model`` section."""
    from ..model import ViTConfig, infer_vit_config, read_state_dict

    if cfg.pretrained:
        path = resolve(cfg.pretrained)
        vit = infer_vit_config(read_state_dict(path), img_size=cfg.img_size, num_heads=cfg.num_heads,
                               source=str(path))
        if cfg.patch_size and vit.patch_size != cfg.patch_size:
            raise UserError(f"model.pretrained: {path} has patch size {vit.patch_size} but the crops use "
                            f"patch {cfg.patch_size} (model.patch_size / the data stage's patch)")
        if vit.img_size % vit.patch_size:
            raise UserError(f"model.img_size: {cfg.img_size} is not a multiple of the checkpoint's "
                            f"patch size {vit.patch_size} ({path})")
        return {"backbone": vit.to_dict(), "n_keypoints": 4, "pretrained": str(path)}
    vit = ViTConfig(img_size=cfg.img_size, patch_size=cfg.patch_size, embed_dim=cfg.embed_dim, depth=cfg.depth,
                    num_heads=cfg.num_heads, mlp_ratio=cfg.mlp_ratio, num_register_tokens=cfg.num_register_tokens,
                    layerscale_init=cfg.layerscale_init)
    return {"backbone": vit.to_dict(), "n_keypoints": 4, "pretrained": None}


def make_datasets(data_dir: Path) -> tuple[Any, Any, list[str]]:
    """Train / test BOGO-crop datasets of the ``data`` stage (its crop settings) and the domain names."""
    from ..data.dataset import load_stage_dataset, stage_crop_dataset

    samples = load_stage_dataset(data_dir)
    train = stage_crop_dataset(data_dir, "train", mode="bogo", dataset=samples)
    test = stage_crop_dataset(data_dir, "test", mode="bogo", dataset=samples)
    return train, test, list(train.domains)


def resolve_input_size(model_cfg: ModelConfig, train_ds: Any) -> ModelConfig:
    """``model`` with ``img_size`` / ``patch_size`` 0 replaced by the dataset's crop size / patch.

    The crops (and the L/R/C cue block of ``patch/2`` px) are made by the data stage, so a model
    input size that differs from them is an error naming both settings.
    """
    import dataclasses

    got = {"img_size": getattr(train_ds, "size", None), "patch_size": getattr(train_ds, "patch", None)}
    changes = {}
    for key, data_val in got.items():
        val = getattr(model_cfg, key)
        if val == 0:
            if data_val is None:
                raise UserError(f"model.{key}: 0 means 'as the data stage', but the dataset does not say; set it")
            changes[key] = int(data_val)
        elif data_val is not None and int(data_val) != val:
            what = "crop size" if key == "img_size" else "patch size (cue block)"
            raise UserError(f"model.{key}: {val} differs from the data stage's {what} {data_val}; set "
                            f"model.{key} to {data_val} (or 0 to follow the data stage), or change the data "
                            f"stage's crop settings")
    return dataclasses.replace(model_cfg, **changes) if changes else model_cfg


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


# ----------------------------------------------------------------------------- figures


def curve_figure(history: list[dict]):
    """Train loss and learning-curve errors per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ep = [h["epoch"] for h in history]
    ax.plot(ep, [h["loss"] for h in history], color="C0", label="train Huber loss")
    ax.set_xlabel("epoch")
    ax.set_ylabel("train loss (normalised units)", color="C0")
    ax.set_yscale("log")
    if history and "curve_mae_px" in history[0]:
        ax2 = ax.twinx()
        ax2.plot(ep, [h["curve_mae_px"] for h in history], color="C1", label="test-subset MAE")
        ax2.plot(ep, [h["curve_median_px"] for h in history], color="C2", label="test-subset median")
        ax2.set_ylabel("error (crop px)")
        ax2.legend(loc="upper right", fontsize=8)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def cdf_figure(ev: dict):
    """Empirical CDF of the per-sample mean keypoint error (test, train, mean-predictor baseline)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for key, label, style in (("test_sample_err", "test", "-"), ("train_sample_err", "train", "--"),
                              ("baseline_test_sample_err", "mean predictor (test)", ":")):
        e = np.sort(np.asarray(ev[key]))
        if e.size:
            ax.step(e, np.arange(1, e.size + 1) / e.size, where="post", linestyle=style, label=label)
    ax.set_xlabel("per-sample mean keypoint error (crop px)")
    ax.set_ylabel("fraction of samples")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------- runner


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


def emit_items(ctx, res: TrainingResult, started: str | None = None) -> None:
    """The five training evidence items."""
    ev, desc, mc = res.evaluation, res.description, res.model_config
    tr, te, bt = ev["train"], ev["test"], ev["baseline_test"]
    ratio = ev["median_ratio_to_baseline"]
    S = ev["images_px"]
    origin = ("trained in this run" if res.trained
              else f"supplied checkpoint {res.source_checkpoint} (training skipped)")
    init = f"DINOv2 weights from {mc['pretrained']}" if mc.get("pretrained") else "random init (scratch)"

    ctx.emit(
        id="training.accuracy", title="Keypoint accuracy (Table I layout)",
        summary=(f"Test MAE {te['mae_px']:.2f} px, median {te['median_px']:.2f} px over "
                 f"{te['n_samples_scored']} test crops of {S}x{S} px (train, {tr['n_samples_scored']} crops: "
                 f"{tr['mae_px']:.2f} / {tr['median_px']:.2f} px). Always predicting the mean training "
                 f"keypoints gives a test median of {bt['median_px']:.2f} px; the model's median is "
                 f"{ratio:.1%} of it. Model: {origin}, {init}."),
        objectives=["LM-05", "LM-09"], started=started,
        metrics={
            "test_mae_px": metric(te["mae_px"], "px", False, "mean Euclidean error over visible test keypoints"),
            "test_median_px": metric(te["median_px"], "px", False,
                                     "median over test samples of the mean visible-keypoint error"),
            "train_mae_px": metric(tr["mae_px"], "px", False),
            "train_median_px": metric(tr["median_px"], "px", False),
            "baseline_test_mae_px": metric(bt["mae_px"], "px", False, "mean-predictor baseline, test MAE"),
            "baseline_test_median_px": metric(bt["median_px"], "px", False, "mean-predictor baseline, test median"),
            "median_ratio_to_baseline": metric(ratio, "", False, "test median / baseline test median"),
            "test_p90_px": metric(te["p90_px"], "px", False, "90th percentile of per-sample error (test)"),
            "n_test_samples": metric(te["n_samples_scored"], "samples"),
            "n_train_samples": metric(tr["n_samples_scored"], "samples"),
        },
        tables=[
            table("Table I: keypoint error in crop pixels", ["Model", "Train MAE", "Train median",
                                                              "Test MAE", "Test median"],
                  [[f"ViT-{desc['embed_dim']}/{desc['patch_px']} ({'pretrained' if mc.get('pretrained') else 'scratch'})",
                    tr["mae_px"], tr["median_px"], te["mae_px"], te["median_px"]],
                   ["mean predictor (baseline)", ev["baseline_train"]["mae_px"], ev["baseline_train"]["median_px"],
                    bt["mae_px"], bt["median_px"]]],
                  note="MAE = mean over all visible keypoints; median = median over samples of the "
                       "per-sample mean visible-keypoint error (docs/method.md, Training and accuracy metrics)."),
            table("Error percentiles (per-sample mean error, px)", ["split", "p50", "p75", "p90", "p95", "p99"],
                  [[name, d["p50_px"], d["p75_px"], d["p90_px"], d["p95_px"], d["p99_px"]]
                   for name, d in (("train", tr), ("test", te), ("baseline (test)", bt))]),
        ],
        figures=[ctx.save_figure(cdf_figure(ev), "training_error_cdf.svg",
                                 "Empirical CDF of the per-sample mean keypoint error (crop px).")],
    )

    if res.history:
        h = res.history
        curve_metrics = {"final_train_loss": metric(h[-1]["loss"], "", False),
                         "epochs": metric(len(h), "epochs"),
                         "train_seconds": metric(res.seconds_train, "s", False),
                         "images_per_s": metric(float(np.mean([e["images_per_s"] for e in h])), "img/s", True)}
        if "curve_mae_px" in h[-1]:
            curve_metrics["final_curve_mae_px"] = metric(h[-1]["curve_mae_px"], "px", False)
        cols = ["epoch", "loss", "lr", "images/s"] + (["subset MAE px", "subset median px"]
                                                       if "curve_mae_px" in h[0] else [])
        rows = [[e["epoch"], e["loss"], e["lr"], e["images_per_s"]]
                + ([e["curve_mae_px"], e["curve_median_px"]] if "curve_mae_px" in e else []) for e in h]
        ctx.emit(id="training.curve", title="Learning curve",
                 summary=(f"{len(h)} epochs in {res.seconds_train:.0f} s on {res.device}; train loss "
                          f"{h[0]['loss']:.4g} -> {h[-1]['loss']:.4g}. The per-epoch test-subset error is "
                          f"monitoring only; no model selection uses it (the final epoch is kept)."),
                 objectives=["LM-05"], started=started, metrics=curve_metrics,
                 tables=[table("Per-epoch history", cols, rows)],
                 figures=[ctx.save_figure(curve_figure(h), "training_curve.svg",
                                          "Train loss (left) and test-subset keypoint error (right) per epoch.")])
    else:
        ctx.emit(id="training.curve", title="Learning curve",
                 summary=f"No learning curve: the model is a {origin}; its training history is not part of "
                         f"this run.", objectives=["LM-05"], started=started)

    pd_rows = [[r["domain"], r["n_samples_scored"], r["mae_px"], r["median_px"], r["p90_px"]]
               for r in ev["per_domain"]]
    worst = max(ev["per_domain"], key=lambda r: (r["median_px"] if np.isfinite(r["median_px"]) else -1),
                default=None)
    ctx.emit(
        id="training.per_domain", title="Keypoint error per visual domain (test)",
        summary=(f"Test error per domain over {len(pd_rows)} domain(s)"
                 + (f"; worst median {worst['median_px']:.2f} px on {worst['domain']}." if worst else ".")),
        objectives=["LM-09"], started=started,
        metrics={f"median_px_{r['domain']}": metric(r["median_px"], "px", False) for r in ev["per_domain"]
                 if str(r["domain"]).replace("_", "").isalnum() and str(r["domain"]).islower()},
        tables=[table("Test error by domain", ["domain", "samples", "MAE px", "median px", "p90 px"], pd_rows),
                table("Train error by domain", ["domain", "samples", "MAE px", "median px", "p90 px"],
                      [[r["domain"], r["n_samples_scored"], r["mae_px"], r["median_px"], r["p90_px"]]
                       for r in ev["per_domain_train"]])],
    )

    p = desc["params"]
    b = mc["backbone"]
    ctx.emit(
        id="training.model", title="Model description",
        summary=(f"{desc['backbone']}; input {desc['input_px']} px -> {desc['grid']}x{desc['grid']} = "
                 f"{desc['n_patches']} patch tokens of width {desc['embed_dim']}; {desc['head']} "
                 f"(alpha = softmax over patches of W z_p; keypoint = alpha-weighted patch centres). "
                 f"{p['total']:,} parameters ({p['backbone']:,} backbone, {p['head']:,} head). {init}."),
        objectives=["LM-01", "LM-15"], started=started,
        metrics={"params_total": metric(p["total"], "parameters"), "params_backbone": metric(p["backbone"], "parameters"),
                 "params_head": metric(p["head"], "parameters"), "embed_dim": metric(desc["embed_dim"], ""),
                 "n_patches": metric(desc["n_patches"], "tokens")},
        tables=[table("Architecture", ["property", "value"], [
            ["backbone", "ViT, DINOv2 layout (pre-norm blocks, LayerScale, LayerNorm eps 1e-6)"],
            ["input", f"{desc['input_px']} x {desc['input_px']} px RGB crop"],
            ["patch size", desc["patch_px"]], ["patch grid", f"{desc['grid']} x {desc['grid']}"],
            ["width d", desc["embed_dim"]], ["depth", desc["depth"]], ["heads", desc["num_heads"]],
            ["MLP hidden", desc["mlp_hidden"]], ["register tokens", desc["register_tokens"]],
            ["position embedding", f"learned, stored {b['pos_grid']}x{b['pos_grid']}, bicubic interpolation "
                                   f"(offset {b['interpolate_offset']}, antialias {b['interpolate_antialias']})"],
            ["head", f"soft-argmax, W {desc['head_shape'][0]} x {desc['head_shape'][1]}, no bias"],
            ["parameters (backbone / head / total)", f"{p['backbone']} / {p['head']} / {p['total']}"],
            ["initialisation", init],
            ["weights", origin],
        ])],
    )

    s = res.settings
    ctx.emit(
        id="training.config", title="Training configuration",
        summary=(f"Huber loss (delta {s['huber_delta'] * S:.1f} px = {s['huber_delta']:.4f} normalised) on visible "
                 f"keypoints; AdamW (weight decay {s['weight_decay']:g}, matrices only), lr {s['lr']:g}, backbone "
                 f"x{s['backbone_lr_mult']:g}; {s['warmup_epochs']:g} warmup epochs then cosine over "
                 f"{s['epochs']} epochs; grad-norm clip {s['grad_clip']:g}; batch {s['batch_size']}; seed "
                 f"{s['seed']}; device {res.device}" + ("" if res.trained else "; NOT used: training was skipped")
                 + "."),
        objectives=["LM-02"], started=started,
        metrics={"epochs": metric(s["epochs"], "epochs"), "lr": metric(s["lr"], ""),
                 "batch_size": metric(s["batch_size"], "images")},
        tables=[table("Hyper-parameters", ["parameter", "value"],
                      [[k, v if isinstance(v, (int, float, str, bool)) else str(v)] for k, v in sorted(s.items())]
                      + [["device", res.device], ["train seconds", res.seconds_train],
                         ["stage seconds", res.seconds_total]])],
        text=dumps_json({"model_config": mc, "settings": s}),
    )
