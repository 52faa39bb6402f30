"""Training loop, evaluation pass and resumable checkpoints for the keypoint model.

Determinism (CPU): weights are drawn from a ``torch.Generator`` seeded from the run seed,
the sample order of epoch ``e`` is a permutation drawn from a generator seeded with
``(seed, e)``, the dataset's own augmentation randomness is keyed by ``set_epoch(e)``, and
the learning rate is a pure function of the step. Resuming from the checkpoint written after
epoch ``e`` therefore reproduces the uninterrupted run exactly.

Items of a dataset are either mappings with keys ``image`` [3, S, S], ``keypoints`` [4, 2]
in [0, 1], ``visibility`` [4] bool and optionally ``domain`` (int), or tuples in that order.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset

from ..config import sha256_of_data
from ..fsutil import atomic_path
from ..model.vit import load_error_reason
from .losses import masked_huber_loss
from .schedule import lr_factor

CHECKPOINT_NAME = "last.pt"


@dataclass
class TrainSettings:
    """Hyper-parameters of one training run (plain data).

    ``huber_delta`` is in normalised units (8 px / S for the paper); ``backbone_lr_mult``
    multiplies ``lr`` for backbone parameters; ``warmup_epochs`` may be fractional.
    """

    epochs: int = 60
    warmup_epochs: float = 5.0
    batch_size: int = 32
    lr: float = 5e-4
    backbone_lr_mult: float = 1.0
    weight_decay: float = 1e-4
    huber_delta: float = 8.0 / 224
    grad_clip: float = 1.0
    min_lr_ratio: float = 0.0
    amp: bool = True
    seed: int = 0
    num_workers: int = 0
    eval_batch_size: int = 64
    curve_eval_samples: int = 0

    def fingerprint(self, model_config: Mapping[str, Any]) -> str:
        """Hash identifying a run; a checkpoint is resumed only if it carries the same one."""
        d = asdict(self)
        d.pop("num_workers")
        d.pop("eval_batch_size")
        return sha256_of_data({"settings": d, "model": dict(model_config)})


def unpack_batch(batch: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Collated batch -> (images [B,3,S,S] float, keypoints [B,4,2], visibility [B,4] bool, domain [B] | None)."""
    if isinstance(batch, Mapping):
        dom = batch.get("domain")
        return (batch["image"], batch["keypoints"], batch["visibility"].bool(),
                dom if isinstance(dom, torch.Tensor) else None)
    img, kp, vis = batch[0], batch[1], batch[2]
    dom = batch[3] if len(batch) > 3 and isinstance(batch[3], torch.Tensor) else None
    return img, kp, vis.bool(), dom


class MaterializedDataset(Dataset):
    """Items of ``ds`` at ``indices`` computed once and held in memory (a small fixed eval subset).

    Used for the per-epoch learning-curve subset, whose crops do not change between epochs,
    so its images are decoded once instead of once per epoch.
    """

    def __init__(self, ds: Dataset, indices: Sequence[int]):
        self.items = [ds[i] for i in indices]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int):
        return self.items[i]


def resolve_device(device: str) -> torch.device:
    """``run.device`` -> a ``torch.device`` (see :func:`evidence.devices.resolve_device`)."""
    from ..devices import resolve_device as resolve

    return torch.device(resolve(device))


def _amp_dtype(device: torch.device, amp: bool) -> torch.dtype | None:
    if not amp or device.type != "cuda":
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def param_groups(model: nn.Module, lr: float, backbone_lr_mult: float, weight_decay: float) -> list[dict]:
    """AdamW groups: backbone / head x decay / no-decay.

    Weight decay applies to weight matrices only; biases, norms, LayerScale gammas and the
    CLS / register / mask / position embeddings are not decayed (the usual ViT practice).
    Each group carries ``base_lr`` so the schedule can rescale it.
    """
    no_decay_names = ("cls_token", "pos_embed", "register_tokens", "mask_token")
    groups: dict[tuple[str, bool], list[nn.Parameter]] = {}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        part = "backbone" if name.startswith("backbone.") else "head"
        decay = p.ndim >= 2 and not any(n in name for n in no_decay_names)
        groups.setdefault((part, decay), []).append(p)
    out = []
    for (part, decay), params in sorted(groups.items()):
        base = lr * (backbone_lr_mult if part == "backbone" else 1.0)
        out.append({"params": params, "lr": base, "base_lr": base, "weight_decay": weight_decay if decay else 0.0,
                    "name": f"{part}{'' if decay else '_nodecay'}"})
    return out


def _epoch_order(n: int, seed: int, epoch: int) -> list[int]:
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))
    return torch.randperm(n, generator=g).tolist()


def _save_checkpoint(path: Path, state: dict) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a file object: the archive name is fixed
        torch.save(state, f)


def _load_checkpoint(path: Path, log: Callable[[str], None] = print) -> dict | None:
    if not path.is_file():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # damaged or incompatible: say so and keep it, never overwrite silently
        aside = path.with_suffix(".pt.unreadable")
        os.replace(path, aside)
        log(f"cannot resume from {path} ({load_error_reason(e)}); kept as {aside}, starting over")
        return None


def fit(model: nn.Module, train_ds: Dataset, settings: TrainSettings, model_config: Mapping[str, Any],
        device: torch.device | str = "cpu", work_dir: Path | None = None,
        log: Callable[[str], None] = print, curve_ds: Dataset | None = None,
        on_epoch_end: Callable[[int, dict], None] | None = None) -> list[dict]:
    """Train ``model`` in place; return the history (one dict per epoch).

    History entries: ``epoch`` (1-based), ``loss`` (mean train Huber loss), ``lr`` (head lr at
    the epoch's last step), ``images_per_s``, ``seconds`` and, with ``curve_ds``, the
    ``curve_mae_px`` / ``curve_median_px`` of a fixed evaluation subset (learning curve).
    With ``work_dir``, a checkpoint (weights, optimizer, scaler, epoch, history, settings)
    is written atomically after every epoch and an existing one with the same fingerprint is
    resumed. ``on_epoch_end(epoch, entry)`` is called after the checkpoint is written.
    """
    device = torch.device(device)
    model.to(device)
    fp = settings.fingerprint(model_config)
    opt = torch.optim.AdamW(param_groups(model, settings.lr, settings.backbone_lr_mult, settings.weight_decay),
                            lr=settings.lr, betas=(0.9, 0.999), weight_decay=settings.weight_decay)
    amp_dtype = _amp_dtype(device, settings.amp)
    scaler = torch.amp.GradScaler("cuda", enabled=amp_dtype is torch.float16)
    n = len(train_ds)
    if n == 0:
        from ..errors import UserError

        raise UserError("training: the training split is empty")
    steps_per_epoch = math.ceil(n / settings.batch_size)
    total_steps = steps_per_epoch * settings.epochs
    warmup_steps = int(round(settings.warmup_epochs * steps_per_epoch))
    history: list[dict] = []
    start_epoch = 0

    ck_path = Path(work_dir) / CHECKPOINT_NAME if work_dir is not None else None
    if ck_path is not None:
        ck = _load_checkpoint(ck_path, log)
        if ck is not None and ck.get("fingerprint") == fp:
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            if ck.get("scaler"):
                scaler.load_state_dict(ck["scaler"])
            start_epoch = int(ck["epoch"])
            history = list(ck["history"])
            log(f"resuming from {ck_path} after epoch {start_epoch}/{settings.epochs}")
        elif ck is not None:
            log(f"ignoring {ck_path}: it belongs to a different configuration")

    epoch_times: list[float] = []
    for epoch in range(start_epoch, settings.epochs):
        if hasattr(train_ds, "set_epoch"):
            train_ds.set_epoch(epoch)
        order = _epoch_order(n, settings.seed, epoch)
        loader = DataLoader(Subset(train_ds, order), batch_size=settings.batch_size, shuffle=False,
                            num_workers=settings.num_workers, drop_last=False,
                            pin_memory=device.type == "cuda")
        model.train()
        t0 = time.monotonic()
        loss_sum, seen = 0.0, 0
        step = epoch * steps_per_epoch
        factor = 1.0
        for batch in loader:
            img, kp, vis, _ = unpack_batch(batch)
            img = img.to(device, non_blocking=True).float()
            kp = kp.to(device, non_blocking=True).float()
            vis = vis.to(device, non_blocking=True)
            factor = lr_factor(step, total_steps, warmup_steps, settings.min_lr_ratio)
            for g in opt.param_groups:
                g["lr"] = g["base_lr"] * factor
            with torch.autocast(device_type=device.type, dtype=amp_dtype or torch.float32,
                                enabled=amp_dtype is not None):
                out = model(img)
            loss = masked_huber_loss(out["keypoints"], kp, vis, settings.huber_delta)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if settings.grad_clip > 0:
                scaler.unscale_(opt)
                nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip)
            scaler.step(opt)
            scaler.update()
            loss_sum += float(loss.detach()) * img.shape[0]
            seen += img.shape[0]
            step += 1
        dt = time.monotonic() - t0
        epoch_times.append(dt)
        entry = {"epoch": epoch + 1, "loss": loss_sum / max(seen, 1),
                 "lr": settings.lr * factor, "images_per_s": seen / max(dt, 1e-9), "seconds": dt}
        if curve_ds is not None and len(curve_ds) > 0:
            pr = predict(model, curve_ds, settings.eval_batch_size, device, settings.amp)
            from .metrics import keypoint_errors_px, mae_px, median_px

            size = pr["images_px"]
            err = keypoint_errors_px(pr["pred"], pr["target"], pr["visible"], size)
            entry["curve_mae_px"] = mae_px(err)
            entry["curve_median_px"] = median_px(err)
        history.append(entry)
        remaining = settings.epochs - epoch - 1
        eta = remaining * (sum(epoch_times) / len(epoch_times))
        extra = (f", curve MAE {entry['curve_mae_px']:.2f}px median {entry['curve_median_px']:.2f}px"
                 if "curve_mae_px" in entry else "")
        log(f"epoch {epoch + 1}/{settings.epochs}: loss {entry['loss']:.5f}, lr {entry['lr']:.2e}, "
            f"{entry['images_per_s']:.1f} img/s, ETA {eta:.0f}s{extra}")
        if ck_path is not None:
            _save_checkpoint(ck_path, {
                "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
                "optimizer": opt.state_dict(), "scaler": scaler.state_dict(),
                "epoch": epoch + 1, "history": history, "fingerprint": fp,
                "settings": asdict(settings), "model_config": dict(model_config)})
        if on_epoch_end is not None:
            on_epoch_end(epoch + 1, entry)
    return history


@torch.no_grad()
def predict(model: nn.Module, ds: Dataset, batch_size: int = 64, device: torch.device | str = "cpu",
            amp: bool = True, indices: Sequence[int] | None = None) -> dict:
    """Run the model over ``ds`` (in order): numpy ``pred`` / ``target`` [M,4,2], ``visible`` [M,4],
    ``domain`` [M] (-1 when the dataset has none), ``images_px`` (crop side S).
    """
    device = torch.device(device)
    model.to(device)
    was_training = model.training
    model.eval()
    amp_dtype = _amp_dtype(device, amp)
    sub = Subset(ds, list(indices)) if indices is not None else ds
    # pinned host memory on CUDA: the copy to the GPU is then asynchronous (non_blocking)
    loader = DataLoader(sub, batch_size=batch_size, shuffle=False, num_workers=0, pin_memory=device.type == "cuda")
    preds, tgts, viss, doms = [], [], [], []
    size = None
    for batch in loader:
        img, kp, vis, dom = unpack_batch(batch)
        size = int(img.shape[-1])
        with torch.autocast(device_type=device.type, dtype=amp_dtype or torch.float32,
                            enabled=amp_dtype is not None):
            out = model(img.to(device, non_blocking=True).float())
        preds.append(out["keypoints"].float().cpu().numpy())
        tgts.append(kp.float().numpy())
        viss.append(vis.numpy())
        doms.append(dom.numpy().astype(np.int64) if dom is not None else np.full(len(kp), -1, np.int64))
    model.train(was_training)
    if not preds:
        return {"pred": np.zeros((0, 4, 2)), "target": np.zeros((0, 4, 2)), "visible": np.zeros((0, 4), bool),
                "domain": np.zeros(0, np.int64), "images_px": size or 0}
    return {"pred": np.concatenate(preds), "target": np.concatenate(tgts), "visible": np.concatenate(viss),
            "domain": np.concatenate(doms), "images_px": size}
