"""A tiny upstream pipeline for the representation runners' tests (ablation, gallery).

Real ``data`` stage (synthetic images), a small random keypoint model standing in for
``training``, a random unit-norm dictionary standing in for ``ksvd``, a content/style
split computed from random rates (``content_style``) and codes / atom statistics of the
validation split written with the owner module's writers (``codes``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from evidence.analysis.content_style import cv_split
from evidence.artifacts.classes import AtomClasses, write_classes
from evidence.artifacts.codes import AtomStats, Codes, write_atom_stats, write_codes
from evidence.artifacts.dictionary import write_dictionary
from evidence.config import config_from_dict
from evidence.data.dataset import stage_crop_dataset
from evidence.model import build_model
from evidence.runners.data import DataRunner
from evidence.sparse import matching_pursuit

from conftest import stage_context

D_MODEL, K, NNZ, N_VIZ = 16, 12, 3, 4
DATA = {"source": "synth", "images_per_domain": 3, "synth_size": [96, 64], "crop_size": 42, "patch": 14,
        "margin": 4, "samples_per_domain": 1}
MODEL_CONFIG = {"backbone": {"img_size": 42, "patch_size": 14, "embed_dim": D_MODEL, "depth": 1, "num_heads": 2},
                "n_keypoints": 4, "pretrained": None}


def build(tmp_path: Path, seed: int = 0) -> dict:
    """Upstream stage directories (name -> dir) plus the dictionary and classes used."""
    rng = np.random.default_rng(seed)
    ctx = stage_context(tmp_path, "data", {"run": {"stages": ["data"]}, "data": DATA})
    ctx.out_dir.mkdir(parents=True)
    DataRunner().run(ctx)
    dirs = {"data": ctx.out_dir}
    for name in ("training", "ksvd", "content_style", "codes"):
        dirs[name] = tmp_path / name
        dirs[name].mkdir()
    model = build_model(MODEL_CONFIG, generator=torch.Generator().manual_seed(seed))
    save_model(dirs["training"], model)
    D = rng.normal(size=(D_MODEL, K))
    D = (D / np.linalg.norm(D, axis=0)).astype(np.float32)
    write_dictionary(dirs["ksvd"], D, np.array([0]))
    domains = list(stage_crop_dataset(dirs["data"], "test").domains)
    rates = rng.uniform(0.05, 0.6, size=(K, len(domains)))
    rates[-1] = 0.0  # one inactive atom: neither class
    split = cv_split(rates)
    classes = AtomClasses(cv=split.cv, active=split.active, contentful=split.contentful,
                          agreement=np.where(split.active, 1.0, np.nan), rates=rates, threshold=split.threshold,
                          min_agreement=0.95, n_resamples=10, stats_split="val", domains=np.array(domains))
    write_classes(dirs["content_style"], classes)
    write_val_codes(dirs["codes"], dirs["data"], model, D, domains)
    return {"dirs": dirs, "D": D, "classes": classes, "model": model, "domains": domains}


def save_model(train_dir: Path, model) -> None:
    """``model.pt`` as the training stage writes it."""
    torch.save({"model": model.state_dict(), "model_config": MODEL_CONFIG, "epoch": 0, "metrics": {}},
               train_dir / "model.pt")


def write_val_codes(codes_dir: Path, data_dir: Path, model, D: np.ndarray, domains: list[str]) -> None:
    """MP codes of the val split's non-cue tokens and their per-atom statistics (top-k by |x|)."""
    ds = stage_crop_dataset(data_dir, "val")
    with torch.no_grad():
        patches = model(torch.stack([ds[i]["image"] for i in range(len(ds))])).patches.numpy()
    n_img, N, d = patches.shape
    Z = patches[:, 1:].reshape(-1, d)
    idx, val = matching_pursuit(Z, D, NNZ)
    image = np.repeat(np.arange(n_img), N - 1)
    patch = np.tile(np.arange(1, N), n_img)
    dom = np.array([int(ds[i]["domain"]) for i in range(n_img)])
    write_codes(codes_dir, Codes(idx=idx, val=val, image=image, patch=patch,
                                 row_ids=np.array([s.sample_id for s in ds.samples]),
                                 image_split=np.zeros(n_img, np.int8), image_domain=dom,
                                 splits=np.array(["val"]), domains=np.array(domains),
                                 n_atoms=np.int64(K), grid=np.int64(int(round(N ** 0.5)))))
    S = len(domains)
    counts, abs_sums = np.zeros((K, S), np.int64), np.zeros((K, S))
    tok_dom = dom[image]
    np.add.at(counts, (idx.ravel(), np.repeat(tok_dom, NNZ)), (val != 0).ravel())
    np.add.at(abs_sums, (idx.ravel(), np.repeat(tok_dom, NNZ)), np.abs(val).ravel())
    top_val = np.full((K, N_VIZ), np.nan, np.float32)
    top_image = np.full((K, N_VIZ), -1, np.int32)
    top_patch = np.full((K, N_VIZ), -1, np.int16)
    for j in range(K):
        rows, cols = np.nonzero((idx == j) & (val != 0))
        order = np.argsort(-np.abs(val[rows, cols]), kind="stable")[:N_VIZ]
        top_val[j, :order.size] = val[rows, cols][order]
        top_image[j, :order.size] = image[rows[order]]
        top_patch[j, :order.size] = patch[rows[order]]
    write_atom_stats(codes_dir, AtomStats(
        stats_split="val", counts=counts, abs_sums=abs_sums, n_tokens=np.bincount(tok_dom, minlength=S),
        n_images=np.bincount(dom, minlength=S), topk_split="val", top_val=top_val, top_image=top_image,
        top_patch=top_patch, domains=np.array(domains)))


def config(extra: dict | None = None, stages=("ablation",)):
    """A Config for running one of the representation runners on this fixture."""
    return config_from_dict({"run": {"stages": list(stages)}, "data": DATA, "ksvd": {"n_atoms": K, "nnz": NNZ},
                             **(extra or {})})
