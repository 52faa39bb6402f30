"""``embeddings`` runner: stream the trained model over evaluation crops into the dictionary pool.

Per image (docs/method.md, Embeddings dictionary pool) the pool keeps the CLS token and the ``pool_patches``
non-cue patch tokens with the largest summed soft-argmax weight. Tokens are
computed batch by batch, so memory holds only the pool, never all tokens.

Artifact ``pool.npz``: ``Z`` float32 [n, d]; ``is_cls`` bool [n]; ``image`` int64 [n]
(index into ``row_ids``); ``patch`` int64 [n] (-1 for CLS); ``domain`` int64 [n]
(index into ``domains``); ``row_ids`` and ``domains`` string arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..artifacts.pool import Pool, write_pool
from ..sections import config_section
from ..errors import UserError
from .base import Runner, metric, register, table


@config_section("embeddings")
@dataclass
class EmbeddingsConfig:
    splits: list[str] = field(default_factory=lambda: ["test"],
                              metadata={"help": "splits whose BOGO crops feed the dictionary pool"})
    pool_patches: int = field(default=4, metadata={"min": 1, "max": 65_536, "help": "top-alpha non-cue patches kept per image"})
    batch_size: int = field(default=64, metadata={"min": 1, "max": 65_536, "help": "images per forward pass"})
    max_images: int = field(default=0, metadata={"min": 0, "max": 100_000_000, "help": "cap on images per split (0 = all)"})


@register
class EmbeddingsRunner(Runner):
    name = "embeddings"
    version = "1"
    requires = ("data", "training")
    description = "dictionary pool: CLS + top-alpha patch tokens of the trained model"
    config_class = EmbeddingsConfig
    emits = {"embeddings.pool": ("n_images", "n_tokens", "embed_dim")}

    def run(self, ctx):
        import torch

        from ..analysis.pooling import dictionary_pool_indices

        from ..data.dataset import load_stage_dataset, stage_crop_dataset
        from ..artifacts.checkpoint import read_model

        cfg: EmbeddingsConfig = ctx.section
        model, _ = read_model(ctx.upstream("training"), ctx.device)
        dataset = load_stage_dataset(ctx.upstream("data"))
        Z, is_cls, image, patch, domain, row_ids = [], [], [], [], [], []
        domains: list[str] = []
        for split in cfg.splits:
            ds = stage_crop_dataset(ctx.upstream("data"), split, mode="bogo", dataset=dataset)
            if not domains:
                domains = list(ds.domains)
            if len(ds) == 0:
                raise UserError(f"embeddings.splits: split {split!r} has no images")
            # a cap takes evenly spaced images: CSVs are often grouped by domain
            chosen = (np.arange(len(ds)) if cfg.max_images == 0 or cfg.max_images >= len(ds) else
                      np.unique(np.linspace(0, len(ds) - 1, cfg.max_images).round().astype(int)))
            n = len(chosen)
            starts = range(0, n, cfg.batch_size)
            for s in ctx.progress(starts, total=len(starts), desc=f"{split} batches"):
                batch = [ds[int(i)] for i in chosen[s:s + cfg.batch_size]]
                x = torch.stack([b["image"] for b in batch]).to(ctx.device)
                with torch.inference_mode():
                    out = model(x)
                idx = dictionary_pool_indices(out.alpha, cfg.pool_patches)
                picked = torch.gather(out.patches, 1, idx[..., None].expand(-1, -1, out.patches.shape[-1]))
                for j, b in enumerate(batch):
                    img = len(row_ids)
                    row_ids.append(b["row_id"])
                    dom = int(b["domain"])
                    Z.append(out.cls[j].float().cpu().numpy()[None])
                    Z.append(picked[j].float().cpu().numpy())
                    is_cls += [True] + [False] * cfg.pool_patches
                    patch += [-1] + idx[j].cpu().tolist()
                    image += [img] * (1 + cfg.pool_patches)
                    domain += [dom] * (1 + cfg.pool_patches)
        Zm = np.concatenate(Z).astype(np.float32)
        arrays = dict(Z=Zm, is_cls=np.array(is_cls), image=np.array(image, dtype=np.int64),
                      patch=np.array(patch, dtype=np.int64), domain=np.array(domain, dtype=np.int64),
                      row_ids=np.array(row_ids), domains=np.array(domains))
        write_pool(ctx.out_dir, Pool(**arrays))

        dom = arrays["domain"]
        rows = []
        for d, name in enumerate(domains):
            m = dom == d
            rows.append([name, int((m & arrays["is_cls"]).sum()), int(m.sum()),
                         float(np.linalg.norm(Zm[m], axis=1).mean()) if m.any() else None])
        ctx.emit(
            id="embeddings.pool",
            title="Dictionary pool of embeddings",
            summary=(f"{len(row_ids)} BOGO crops of split(s) {', '.join(cfg.splits)} passed through the trained "
                     f"model; per image the CLS token and the {cfg.pool_patches} non-cue patch tokens with the "
                     f"largest summed soft-argmax weight were kept: {Zm.shape[0]} tokens of width {Zm.shape[1]}."),
            objectives=["EXP-03", "HF-01"],
            metrics={"n_images": metric(len(row_ids), "images"), "n_tokens": metric(Zm.shape[0], "tokens"),
                     "embed_dim": metric(Zm.shape[1], "")},
            tables=[table("Pool per domain", ["domain", "images", "tokens", "mean token norm"], rows)],
        )
