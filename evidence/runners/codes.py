"""``codes`` runner: sparse-code every non-cue patch token of the evaluation splits, streamed.

The trained model runs over the BOGO crops of ``codes.splits`` batch by batch; each
image's patch tokens except the cue patch (patch 0) are coded against the ``ksvd``
stage's dictionary at its ``k`` (``ksvd.nnz``, ``ksvd.coder``) by
:class:`evidence.sparse.StreamingEncoder`, one encoder per split. Only the sparse
codes and fixed-size statistics are kept: memory grows with the number of tokens by
the codes alone (about twice the codes for a moment at the end, while the splits are
joined into one file; see docs/method.md, "Codes used downstream").

Artifacts (read them through :mod:`evidence.artifacts.codes`):

* ``codes.npz``: the codes of every split, with the image and patch of each token;
* ``atom_stats.npz``: per atom and domain the activation counts and sums of ``|x_j|``
  over ``codes.stats_split``, and per atom the top ``codes.n_viz`` coefficients on
  ``codes.gallery_split`` with their image and patch.

Evidence item ``codes.summary``: images and tokens per split and domain, the share of
atoms ever active, the reconstruction VE of the coded tokens of the statistics split
and the throughput; and the dictionary's coverage (docs/method.md, "Dictionary against
baselines and coverage"): on ``codes.coverage_rows`` evenly spaced rows of the statistics
split, the VE of the non-cue patch tokens of their BOGO (in scope) and inverse-BOGO (out of
scope) crops, per domain and per ODD distance band, and the ratio of their unexplained
variance. The inverse crops are the only crops this stage forwards beyond the coded
splits; their tokens are coded for these numbers and not stored.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..artifacts.codes import AtomStats, Codes, write_atom_stats, write_codes
from ..errors import UserError
from ..sections import config_section
from .base import Runner, register
from .codes_coverage import COVERAGE_METRICS, CUE, chosen_images, coverage_plan, coverage_table
from .codes_report import emit_summary


@config_section("codes")
@dataclass
class CodesConfig:
    splits: list[str] = field(default_factory=lambda: ["test", "val"],
                              metadata={"help": "splits whose BOGO crops are coded"})
    stats_split: str = field(default="test", metadata={"help": "split of the per-atom counts and |x| sums"})
    gallery_split: str = field(default="val", metadata={"help": "split of the per-atom top coefficients"})
    n_viz: int = field(default=4, metadata={"min": 1, "max": 10_000, "help": "top coefficients kept per atom"})
    top_by: Literal["value", "abs"] = field(default="value", metadata={
        "help": "rank the top coefficients by signed value or by magnitude"})
    batch_size: int = field(default=64, metadata={"min": 1, "max": 65_536, "help": "images per forward pass"})
    max_images: int = field(default=0, metadata={"min": 0, "max": 100_000_000,
                                                 "help": "cap on images per split (0 = all)"})
    index_dtype: Literal["uint16", "int32"] = field(default="uint16", metadata={
        "help": "storage of atom indices while streaming (uint16 needs K <= 65535)"})
    value_dtype: Literal["float16", "float32"] = field(default="float16", metadata={
        "help": "storage of coefficients in codes.npz (statistics always use float32)"})
    coverage_rows: int = field(default=256, metadata={
        "min": 0, "max": 100_000_000,
        "help": "rows of stats_split (evenly spaced among those with an inverse crop) whose BOGO and inverse "
                "crops give the coverage table; 0 = no coverage table"})

    def validate(self) -> list[str]:
        errors = []
        if not self.splits:
            errors.append("splits: expected at least one split")
        if len(set(self.splits)) != len(self.splits):
            errors.append(f"splits: expected distinct names, got {self.splits}")
        for key in ("stats_split", "gallery_split"):
            if getattr(self, key) not in self.splits:
                errors.append(f"{key}: expected one of splits {self.splits}, got {getattr(self, key)!r}")
        return errors


@register
class CodesRunner(Runner):
    name = "codes"
    version = "1"
    requires = ("data", "training", "ksvd")
    description = "streamed sparse codes of every non-cue patch token; per-atom statistics and top-k"
    config_class = CodesConfig
    extra_sections = ("ksvd",)  # k and the coder come from the dictionary's fit
    emits = {"codes.summary": ("n_images", "n_tokens", "n_images_stats", "n_tokens_stats", "n_tokens_gallery",
                               "n_atoms", "nnz", "active_atom_fraction", "n_inactive_atoms",
                               "variance_explained", "tokens_per_s", "codes_mb", *COVERAGE_METRICS)}

    def run(self, ctx) -> None:
        from ..artifacts.dictionary import read_dictionary
        from ..data.dataset import load_stage_dataset, stage_crop_dataset
        from ..model import load_trained

        cfg: CodesConfig = ctx.section
        k, coder = int(ctx.config.ksvd.nnz), ctx.config.ksvd.coder
        D = read_dictionary(ctx.upstream("ksvd"))
        K = D.shape[1]
        if cfg.index_dtype == "uint16" and K > 65535:
            raise UserError(f"codes.index_dtype: uint16 holds atom indices below 65536, the dictionary has "
                            f"K={K} atoms; set codes.index_dtype: int32")
        if k > K:
            raise UserError(f"ksvd.nnz: k={k} exceeds the dictionary's K={K} atoms "
                            f"({ctx.upstream('ksvd')}); was the ksvd stage run with this config?")
        model, _ = load_trained(ctx.upstream("training") / "model.pt", map_location=ctx.device)
        model.to(ctx.device)
        dataset = load_stage_dataset(ctx.upstream("data"))
        crops = {s: stage_crop_dataset(ctx.upstream("data"), s, mode="bogo", dataset=dataset) for s in cfg.splits}
        domains = list(crops[cfg.splits[0]].domains)
        for s, ds in crops.items():
            if len(ds) == 0:
                raise UserError(f"codes.splits: split {s!r} has no images")
            if list(ds.domains) != domains:
                raise UserError(f"codes.splits: split {s!r} has domains {list(ds.domains)}, "
                                f"expected {domains} as in split {cfg.splits[0]!r}")

        plan = coverage_plan(ctx, cfg, crops[cfg.stats_split], dataset)
        row_ids: list[str] = []
        image_split: list[int] = []
        image_domain: list[int] = []
        per_split: dict[str, dict] = {}
        t0 = time.perf_counter()
        for si, split in enumerate(cfg.splits):
            keep = plan["bogo"] if split == cfg.stats_split else ()
            per_split[split] = self._stream(ctx, model, D, k, coder, crops[split], split, si, row_ids,
                                            image_split, image_domain, len(domains), keep=keep)
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        cov = coverage_table(ctx, model, D, k, coder, plan, crops[cfg.stats_split],
                             per_split[cfg.stats_split]["kept"], domains)
        cov["seconds"] = time.perf_counter() - t1

        codes = self._codes(per_split, cfg, row_ids, image_split, image_domain, domains, K)
        write_codes(ctx.out_dir, codes)
        stats = self._stats(per_split, cfg, image_domain, image_split, domains)
        write_atom_stats(ctx.out_dir, stats)
        emit_summary(ctx, cfg, per_split, codes, stats, domains, k, coder, wall, cov)

    # ------------------------------------------------------------------ streaming
    def _stream(self, ctx, model, D, k, coder, ds, split, split_index, row_ids, image_split, image_domain,
                n_domains, keep=()) -> dict:
        """Forward the crops of one split batch by batch into its own encoder; image bookkeeping appended.

        The tokens of the crops whose dataset index is in ``keep`` are also returned (``kept``:
        index -> [N - 1, d] float32), so the coverage table needs no second forward of them.
        """
        import torch

        from ..sparse import SparseInputError, StreamingEncoder

        cfg: CodesConfig = ctx.section
        chosen = chosen_images(len(ds), cfg.max_images)
        n_img = len(chosen)
        keep = set(keep)
        kept: dict[int, np.ndarray] = {}
        enc = None
        first_image = len(row_ids)
        forward_s = 0.0
        starts = range(0, n_img, cfg.batch_size)
        for s in ctx.progress(starts, total=len(starts), desc=f"{split} batches"):
            batch = [ds[int(i)] for i in chosen[s:s + cfg.batch_size]]
            x = torch.stack([b["image"] for b in batch]).to(ctx.device)
            t = time.perf_counter()
            with torch.inference_mode():
                patches = model(x).patches
            # every patch but the cue patch, image-major: token = image * (N - 1) + (patch - 1)
            Z = patches[:, CUE + 1:, :].float().cpu().numpy()
            forward_s += time.perf_counter() - t
            B, n_patch, dim = Z.shape
            for j, i in enumerate(chosen[s:s + cfg.batch_size]):
                if int(i) in keep:
                    kept[int(i)] = Z[j].copy()
            if enc is None:
                if dim != D.shape[0]:
                    raise UserError(f"{ctx.upstream('ksvd')}: the dictionary has atoms of width {D.shape[0]}, "
                                    f"the model's tokens have width {dim}; rerun the ksvd stage")
                grid = int(round((n_patch + 1) ** 0.5))
                if grid * grid != n_patch + 1:
                    raise UserError(f"model: {n_patch + 1} patch tokens do not form a square grid")
                enc = StreamingEncoder(
                    D, k, n_domains, coder=coder, top_k=cfg.n_viz if split == cfg.gallery_split else 0,
                    top_by=cfg.top_by, store_codes=True, index_dtype=cfg.index_dtype,
                    value_dtype=cfg.value_dtype, block_tokens=max(1, n_img * n_patch),
                    track_fit=split == cfg.stats_split, backend=ctx.config.ksvd.backend, device=ctx.device)
            img = np.arange(len(row_ids), len(row_ids) + B)
            dom = np.array([int(b["domain"]) for b in batch])
            row_ids.extend(b["row_id"] for b in batch)
            image_split.extend([split_index] * B)
            image_domain.extend(dom.tolist())
            try:
                enc.update(Z.reshape(B * n_patch, dim), domain=np.repeat(dom, n_patch),
                           image=np.repeat(img, n_patch), patch=np.tile(np.arange(CUE + 1, CUE + 1 + n_patch), B))
            except SparseInputError as e:  # float16 overflow: a storage choice of this config
                raise UserError(f"codes.value_dtype: {e}") from None
        enc.finalize()
        return {"enc": enc, "images": np.arange(first_image, first_image + n_img), "n_patch": n_patch,
                "grid": grid, "forward_s": forward_s, "kept": kept}

    @staticmethod
    def _codes(per_split, cfg, row_ids, image_split, image_domain, domains, K) -> Codes:
        idx, val, image, patch = [], [], [], []
        for split in cfg.splits:
            p = per_split[split]
            i, v = p["enc"].codes()
            idx.append(i)
            val.append(v)
            image.append(np.repeat(p["images"], p["n_patch"]).astype(np.int32))
            patch.append(np.tile(np.arange(CUE + 1, CUE + 1 + p["n_patch"], dtype=np.int16), len(p["images"])))
        grid = per_split[cfg.splits[0]]["grid"]
        return Codes(idx=np.concatenate(idx), val=np.concatenate(val), image=np.concatenate(image),
                     patch=np.concatenate(patch), row_ids=np.array(row_ids), image_split=np.array(image_split),
                     image_domain=np.array(image_domain), splits=np.array(cfg.splits), domains=np.array(domains),
                     n_atoms=K, grid=grid)

    @staticmethod
    def _stats(per_split, cfg, image_domain, image_split, domains) -> AtomStats:
        st = per_split[cfg.stats_split]["enc"]
        ga = per_split[cfg.gallery_split]["enc"]
        empty = ga.top_image < 0
        dom = np.asarray(image_domain)[np.asarray(image_split) == cfg.splits.index(cfg.stats_split)]
        return AtomStats(
            stats_split=cfg.stats_split, counts=st.counts.T, abs_sums=st.abs_sums.T,
            n_tokens=st.tokens_per_domain, n_images=np.bincount(dom, minlength=len(domains)),
            topk_split=cfg.gallery_split, top_val=np.where(empty, np.nan, ga.top_values),
            top_image=ga.top_image, top_patch=ga.top_patch, domains=np.array(domains))
