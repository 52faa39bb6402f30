"""``data`` stage: build or validate the dataset and report its composition, labels and crops.

``data.source: synth`` generates the procedural dataset into the stage directory
(``dataset/``); ``lard`` validates a LARD v1 / LARDv2 dataset at ``data.path``
(every row; image headers, or full decodes with ``verify: decode``) and hashes
its CSVs (and, with ``hash_images``, every image) into the cache key.

Artifacts: ``dataset.json`` (dataset root - relative to the stage directory
for synth -, CSV hashes, crop settings, domains, summary, the per-pixel concepts the
dataset carries: docs/concept-maps.md) which downstream stages
read through :func:`evidence.data.dataset.load_stage_dataset` /
:func:`evidence.data.dataset.stage_crop_dataset`; ``crop_stats.json``.

Items: ``data.composition`` (DM-01, DA-03), ``data.split_independence`` (DM-06),
``data.labels`` (DM-02-SL), ``data.crops`` (DM-04), ``data.samples`` (DM-02-SL,
DM-04), all supporting ``CLM-DATA``. The section is :class:`evidence.runners.data_config.DataConfig`;
the items' numbers, tables and figures are made in :mod:`evidence.runners.data_report`.
"""

from __future__ import annotations

from pathlib import Path

from ..progress import throttled
from ..artifacts.dataset_info import write_dataset_info
from ..data.lard_reader import find_csvs, load_lard
from ..errors import UserError
from ..fsutil import sha256_file, write_json_atomic
from .base import Runner, register
from .data_config import DataConfig, synth_counts
from .data_report import (concept_shares, emit_composition, emit_crops, emit_labels, emit_samples,
                          emit_split_independence)

__all__ = ["DataRunner"]


def _lard_root(path: Path) -> tuple[Path, str | None]:
    """(dataset root, CSV name relative to it or None when the path is a directory)."""
    return (path, None) if path.is_dir() else (path.parent, path.name)


def _csv_name(root: Path, p: Path) -> str:
    return str(Path(p).resolve().relative_to(Path(root).resolve()))


def _concepts(root: Path, chosen) -> dict:
    """The per-pixel concepts of the dataset: where they come from, their names, their pixel shares."""
    from ..data.concept_maps import PIXEL_COVERAGE, read_legend

    legend = read_legend(root)
    names, shares, n, split = concept_shares(root, chosen, legend)
    return {"source": "maps" if legend is not None else "labels", "names": names,
            "pixel_coverage": legend.pixel_coverage if legend is not None else PIXEL_COVERAGE,
            "shares": [float(v) for v in shares], "n_images": n, "split": split}


@register
class DataRunner(Runner):
    name = "data"
    version = "2"  # 2: concept maps and info["concepts"]
    description = "dataset composition, split independence, label sanity, crop statistics, samples"
    config_class = DataConfig
    # the data and crops are fixed across retraining seeds (synth_seed / crop_seed say how):
    # the stage key leaves run.seed out and `evidence run --seeds` computes it once
    seed_independent = True
    emits = {
        "data.composition": ("n_images", "n_runways", "n_domains", "empty_domain_split_cells",
                             "min_images_per_domain_split", "images_excluded_other_domains"),
        "data.split_independence": tuple(f"{kind}s_shared_{a}_{b}" for a, b in
                                         (("train", "test"), ("train", "val"), ("val", "test"))
                                         for kind in ("airport", "scenario", "image")),
        "data.labels": ("n_runways", "frac_target_all_corners_inside", "runways_partly_outside",
                        "runways_all_outside", "invalid_geometry", "threshold_above_far", "n_concepts"),
        "data.crops": ("median_downscale", "min_downscale", "frac_downscaled", "bogo_skipped",
                       "inverse_skipped", "inverse_skipped_frac"),
        "data.samples": ("n_crops_shown",),
    }

    def input_files(self, config):
        cfg = config.section("data")
        if cfg.source != "lard":
            return {}
        path = config.resolve_path(cfg.path)
        root, _ = _lard_root(path)
        out = {f"csv:{_csv_name(root, p)}": p for p, _ in find_csvs(path, cfg.split)}
        # a dataset's concept maps come with their legend: adding, removing or changing it re-runs the stage
        # and so the concepts stage (the maps themselves, like the images, only with hash_images)
        from ..data.concept_maps import LEGEND_NAME, concept_map_path
        from ..fsutil import DirCache

        has_maps = (root / LEGEND_NAME).is_file()
        if has_maps:
            out[f"legend:{LEGEND_NAME}"] = root / LEGEND_NAME
        if cfg.hash_images:
            ds = load_lard(path, default_split=cfg.split, verify="none", type_map=cfg.type_map,
                           on_error="collect")
            dirs = DirCache()  # the maps lie in a few folders: resolve each once
            for s in ds.samples:
                if isinstance(s.image, Path):
                    out[f"image:{_csv_name(root, s.image)}"] = s.image
                if has_maps:
                    m = concept_map_path(root, s, dirs)
                    if m.is_file():
                        out[f"concepts:{_csv_name(root, m)}"] = m
        return out

    # ------------------------------------------------------------------ run

    def run(self, ctx):
        cfg: DataConfig = ctx.section
        if cfg.source == "synth":
            from ..data.synth import generate_dataset

            root = ctx.out_dir / "dataset"
            ctx.log(f"generating {synth_counts(cfg)} at "
                    f"{cfg.synth_size[0]}x{cfg.synth_size[1]} (seed {cfg.synth_seed})")
            # the stage directory is fresh scratch owned by this stage: replacing is safe
            generate_dataset(root, cfg.images_per_domain, cfg.synth_seed, size=tuple(cfg.synth_size),
                             split_fractions=tuple(cfg.split_fractions), force=True,
                             progress=throttled(ctx.log), images_per_split=cfg.images_per_split or None,
                             artifact=cfg.synth_artifact)
            ds = load_lard(root, verify="header")
            rel_root, root_str, csv_path = True, "dataset", None
        else:
            path = ctx.config.resolve_path(cfg.path)
            root, csv_path = _lard_root(path)
            ctx.log(f"validating {path}")
            ds = load_lard(path, default_split=cfg.split, verify=cfg.verify, type_map=cfg.type_map)
            rel_root, root_str = False, str(root.resolve())
        from ..data.check import dataset_summary

        summary = dataset_summary(ds)
        csv_sha = {_csv_name(root, p): sha256_file(p) for p in ds.csv_files}
        chosen = [s for s in ds.samples if s.domain in cfg.domains]
        concepts = _concepts(root, chosen)
        crop = {"size": cfg.crop_size, "patch": cfg.patch, "margin": cfg.margin, "strict": cfg.strict,
                "seed": cfg.crop_seed}
        write_dataset_info(ctx.out_dir, {
            "source": cfg.source, "root": root_str, "root_relative": rel_root,
            "csv_path": csv_path, "default_split": cfg.split, "type_map": dict(cfg.type_map),
            "domains": list(cfg.domains), "crop": crop, "csv_sha256": csv_sha, "summary": summary,
            "n_images_used": len(chosen),
            "concepts": {k: concepts[k] for k in ("source", "names", "pixel_coverage")},
        })
        if not chosen:
            raise UserError(f"data: no image of the configured domains ({', '.join(cfg.domains)}) in the "
                            f"dataset (it has: {', '.join(ds.domains) or 'none'})")
        emit_composition(ctx, cfg, ds, summary, chosen)
        emit_split_independence(ctx, chosen)
        emit_labels(ctx, cfg, chosen, concepts)
        stats = emit_crops(ctx, cfg, chosen)
        write_json_atomic(ctx.out_dir / "crop_stats.json", stats)
        emit_samples(ctx, cfg, ds)
