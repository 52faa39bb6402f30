"""The items of the ``data`` stage: composition, split independence, labels, crops, sample figures.

Each ``emit_*`` function computes one item's numbers from the loaded samples and emits
it through the stage context, its tables and figures with it;
:class:`evidence.runners.data.DataRunner` calls them in turn once the dataset is built
or validated.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from ..data.lard import CORNER_NAMES, SPLITS, LardDataset, Sample
from ..fsutil import DirCache
from .base import metric, pyplot, table
from .data_config import DataConfig, synth_counts


def _cell_order(domains: list[str], cell: tuple[str, str]) -> tuple:
    """Sort key of a (domain, split) cell: configured domain order, then train/val/test, then other splits by name."""
    d, sp = cell
    return domains.index(d), SPLITS.index(sp) if sp in SPLITS else 9, sp


def emit_composition(ctx, cfg: DataConfig, ds: LardDataset, summary: dict, chosen: list[Sample]) -> None:
    """``data.composition``: images, runway rows and cues per domain and split, image sizes, ODD coverage.

    ``summary``: :func:`evidence.data.check.dataset_summary` of ``ds``; ``chosen``: the samples of the
    configured domains. Counts in images / rows; ODD ranges in the CSV's LARD units (NM, ft, degrees).
    """
    rows = [[r["domain"], r["split"], r["images"], r["runways"], r["L"], r["R"], r["C"], r["none"],
             r["parallel_images"]] for r in summary["by_domain_split"] if r["domain"] in cfg.domains]
    per_cell = defaultdict(int)
    for s in chosen:
        per_cell[(s.domain, s.split)] += 1
    splits = [sp for sp in SPLITS if any(s.split == sp for s in chosen)] or sorted({s.split for s in chosen})
    empty = [f"{d}/{sp}" for d in cfg.domains for sp in splits if per_cell[(d, sp)] == 0]
    excluded = len(ds.samples) - len(chosen)
    odd_rows = [[d, p, v[0], v[1], v[2]] for d, params in summary["odd_ranges"].items()
                if d in cfg.domains for p, v in params.items()]
    cat_rows = [[c, k, v] for c, vals in summary["odd_counts"].items() for k, v in vals.items()]
    src = ("procedural generator (LARDv2 format, seed %d, %s)"
           % (cfg.synth_seed, synth_counts(cfg))) if cfg.source == "synth" else f"LARD dataset {cfg.path}"
    n_rw = sum(len(s.runways) for s in chosen)
    ctx.emit(
        id="data.composition",
        title="Dataset composition per domain and split",
        summary=(f"Source: {src}. {len(chosen)} images with {n_rw} runway rows in "
                 f"{len(cfg.domains)} domains ({', '.join(cfg.domains)}) and splits {', '.join(splits)}. "
                 + (f"Empty domain/split cells: {', '.join(empty)}. " if empty else
                    "Every domain has images in every split. ")
                 + (f"{excluded} images of other domains ({', '.join(d for d in ds.domains if d not in cfg.domains)}) "
                    "are not used. " if excluded else "")
                 + "The L/R/C columns count the cue of the target runway; ODD parameters are given as "
                   "recorded in the CSV (LARD units: distances in NM, height in ft, angles in degrees)."),
        objectives=["DM-01", "DA-03"],
        metrics={
            "n_images": metric(len(chosen), "images"),
            "n_runways": metric(n_rw, "rows"),
            "n_domains": metric(len({s.domain for s in chosen}), "domains"),
            "empty_domain_split_cells": metric(len(empty), "cells", higher_is_better=False),
            "min_images_per_domain_split": metric(
                min((per_cell[(d, sp)] for d in cfg.domains for sp in splits), default=0), "images",
                higher_is_better=True),
            "images_excluded_other_domains": metric(excluded, "images"),
        },
        tables=[
            table("Images and runways per domain and split",
                  ["domain", "split", "images", "runways", "L", "R", "C", "none", "parallel"], rows,
                  note="runways: CSV rows (one per visible runway); L/R/C/none: target-runway cue; "
                       "parallel: images with more than one runway row."),
            table("Image sizes", ["size (WxH)", "images"], list(summary["image_sizes"].items())),
            table("ODD parameter coverage per domain", ["domain", "parameter", "min", "max", "images"],
                  odd_rows, note="over the target rows; LARD units (NM, ft, degrees)."),
            table("ODD categories", ["column", "value", "images"], cat_rows),
        ],
    )


def emit_split_independence(ctx, chosen: list[Sample]) -> None:
    """``data.split_independence``: airports, scenarios and images shared by each pair of splits (counts).

    A count is null when either split of its pair is missing; empty cells are not compared.
    """
    by = defaultdict(lambda: {"airport": set(), "scenario": set(), "image": set()})
    missing = defaultdict(int)  # empty cells are unknown, not a shared value
    for s in chosen:
        for kind, v in (("airport", s.airport), ("scenario", s.scenario)):
            if v:
                by[s.split][kind].add(v)
            else:
                missing[kind] += 1
        by[s.split]["image"].add(str(s.image) if isinstance(s.image, Path) else s.sample_id)
    pairs = [("train", "test"), ("train", "val"), ("val", "test")]
    metrics, rows = {}, []
    applicable = "train" in by and "test" in by
    for a, b in pairs:
        for kind in ("airport", "scenario", "image"):
            if a in by and b in by:
                shared = sorted(by[a][kind] & by[b][kind])
                val = len(shared)
                rows.append([f"{a}/{b}", kind + "s", val, ", ".join(shared[:20]) + (" ..." if val > 20 else "")])
            else:
                val = None
            metrics[f"{kind}s_shared_{a}_{b}"] = metric(
                val, kind + "s", higher_is_better=False,
                description=f"{kind}s present in both {a} and {b}" + ("" if val is not None else
                                                                       " (split missing)"))
    if applicable:
        bad = [m for m in ("airports_shared_train_test", "scenarios_shared_train_test",
                           "images_shared_train_test") if metrics[m]["value"]]
        # the counts only: whether they meet the independence claim is the claims file's check
        verdict = ("No airport, scenario or image is shared between train and test."
                   if not bad else "Shared between train and test: " + ", ".join(
                       f"{m} = {metrics[m]['value']}" for m in bad) + ".")
    else:
        verdict = ("The dataset has no train and test splits "
                   f"(splits present: {', '.join(sorted(by))}), so the shared counts are null.")
    counts = [[sp, len(by[sp]["airport"]), len(by[sp]["scenario"]), len(by[sp]["image"])]
              for sp in [x for x in SPLITS if x in by] + sorted(set(by) - set(SPLITS))]
    ctx.emit(
        id="data.split_independence",
        title="Split independence: airports and approach scenarios",
        summary=(verdict + " Independence is checked on the airport (ICAO code), the approach scenario "
                 "(one scenario = one approach) and the image file; the val split is compared too."
                 + (f" Images with no airport / scenario recorded (not compared): {missing['airport']} / "
                    f"{missing['scenario']}." if missing else "")),
        objectives=["DM-06"], metrics=metrics,
        tables=[table("Shared between splits", ["splits", "kind", "shared", "examples"], rows),
                table("Distinct values per split", ["split", "airports", "scenarios", "images"], counts)],
    )


#: images of the test split whose concept maps the ``data.labels`` concept table reads
CONCEPT_SAMPLE = 16


def concept_shares(root: Path, chosen: list[Sample], legend, n_max: int = CONCEPT_SAMPLE
                   ) -> tuple[list[str], np.ndarray, int, str]:
    """Share of pixels each carried concept covers on an evenly spaced sample of the test split.

    ``legend``: :func:`evidence.data.concept_maps.read_legend` of ``root`` (None: the maps are
    derived from the labels). Returns (concept names, shares [C] float64, images read, split used);
    the split is ``test`` when it has images, else every split.
    """
    from ..data.concept_maps import BIT, concept_map_for, concept_names_for, has_pose

    pool = [s for s in chosen if s.split == "test"] or list(chosen)
    split = "test" if pool and pool[0].split == "test" else "all"
    pool = sorted(pool, key=lambda s: s.sample_id)
    picked = [pool[int(i)] for i in np.unique(np.linspace(0, len(pool) - 1, min(n_max, len(pool))).round())] \
        if pool else []
    # sky, ground and the horizon only where every image's pose gives them (as the concepts stage decides): an
    # image without one would count them absent, not unknown
    names = list(concept_names_for(legend, with_horizon=bool(chosen) and all(has_pose(s) for s in chosen)))
    counts = np.zeros(len(names))
    total = 0
    dirs = DirCache()
    for s in picked:
        bits = concept_map_for(root, s, legend, dirs)
        total += bits.size
        for k, n in enumerate(names):
            counts[k] += np.count_nonzero(bits & np.uint32(1 << BIT[n]))
    return names, counts / max(total, 1), len(picked), split


def emit_labels(ctx, cfg: DataConfig, chosen: list[Sample], concepts: dict | None = None) -> None:
    """``data.labels``: every runway label's corners against its image, and its quadrilateral's geometry.

    Counts in runway rows per domain and split (:func:`evidence.data.check.label_flags`).
    ``concepts``: ``{"source", "names", "pixel_coverage", "shares", "n_images", "split"}``
    (the per-pixel concepts the dataset carries, :func:`concept_shares`), or None.
    """
    from ..data.check import label_flags

    cells: dict[tuple[str, str], dict[str, int]] = {}
    examples = []
    for s in chosen:
        c = cells.setdefault((s.domain, s.split), defaultdict(int))
        for k, rw in enumerate(s.runways):
            f = label_flags(rw.corners, s.width, s.height)
            n_in = int(f["inside"].sum())
            c["runways"] += 1
            c["targets"] += k == 0
            c["all_inside"] += n_in == 4
            c["partly_outside"] += 0 < n_in < 4
            c["all_outside"] += n_in == 0
            c["target_not_inside"] += (k == 0 and n_in < 4)
            c["degenerate"] += f["degenerate"]
            c["self_intersecting"] += f["self_intersecting"]
            c["threshold_above_far"] += f["threshold_above_far"]
            if (f["degenerate"] or f["self_intersecting"] or f["threshold_above_far"]) and len(examples) < 20:
                what = [n for n in ("degenerate", "self_intersecting", "threshold_above_far") if f[n]]
                examples.append([rw.row_id, rw.designator, ", ".join(what)])
    keys = ["runways", "all_inside", "partly_outside", "all_outside", "target_not_inside", "degenerate",
            "self_intersecting", "threshold_above_far"]
    rows = [[d, sp] + [int(c[k]) for k in keys]
            for (d, sp), c in sorted(cells.items(), key=lambda kv: _cell_order(cfg.domains, kv[0]))]
    tot = {k: sum(int(c[k]) for c in cells.values()) for k in keys + ["targets"]}
    invalid = tot["degenerate"] + tot["self_intersecting"]
    frac_t = 1.0 - tot["target_not_inside"] / max(tot["targets"], 1)
    metrics_c, tables_c, text_c = _concept_parts(concepts)
    ctx.emit(
        id="data.labels",
        title="Label sanity: corners inside the image and runway geometry",
        summary=(f"{tot['runways']} runway labels checked. {tot['all_inside']} have all four corners inside "
                 f"the image, {tot['partly_outside']} some outside, {tot['all_outside']} all outside "
                 f"(LARDv2 allows corners outside the image; those keypoints are invisible in every crop). "
                 f"Target runways fully inside: {frac_t:.1%}. Invalid geometry (area < 1 px^2 or crossing "
                 f"sides, i.e. corners out of order): {invalid}. Threshold edge above the far edge "
                 f"(suspect ordering for a forward camera): {tot['threshold_above_far']}.{text_c}"),
        objectives=["DM-02-SL"],
        metrics={
            "n_runways": metric(tot["runways"], "rows"),
            "frac_target_all_corners_inside": metric(frac_t, "", higher_is_better=True),
            "runways_partly_outside": metric(tot["partly_outside"], "rows"),
            "runways_all_outside": metric(tot["all_outside"], "rows", higher_is_better=False),
            "invalid_geometry": metric(invalid, "rows", higher_is_better=False,
                                       description="degenerate or self-intersecting corner quadrilaterals"),
            "threshold_above_far": metric(tot["threshold_above_far"], "rows", higher_is_better=False),
            **metrics_c,
        },
        tables=[table("Label checks per domain and split", ["domain", "split"] + keys, rows,
                      note="inside = within [0, W) x [0, H); corners in geometric order TR, TL, BL, BR."),
                table("Flagged labels (first 20)", ["row", "runway", "flags"], examples)] + tables_c,
    )


def _concept_parts(concepts: dict | None) -> tuple[dict, list, str]:
    """(metrics, tables, summary sentence) of the per-pixel concepts for ``data.labels``."""
    if not concepts:
        return {}, [], ""
    from ..data.concept_maps import CONCEPT_FAMILY

    how = ("concept maps written by the generator" if concepts["source"] == "maps"
           else "derived from the labels (docs/concept-maps.md, Real LARD data)")
    text = (f" Per-pixel concepts: {len(concepts['names'])} ({how}; a pixel counts when a concept covers at "
            f"least {concepts['pixel_coverage']:.0%} of it).")
    rows = [[n, CONCEPT_FAMILY[n], f"{100 * float(v):.3f}"] for n, v in zip(concepts["names"], concepts["shares"])]
    note = (f"share of the pixels of {concepts['n_images']} images ({concepts['split']} split, evenly spaced "
            f"by row id) on which the concept's bit is set")
    return ({"n_concepts": metric(len(concepts["names"]), "concepts",
                                  description=f"per-pixel concepts the dataset carries ({concepts['source']})")},
            [table("Per-pixel concepts and the share of pixels each covers", ["concept", "family", "pixels %"],
                   rows, note=note)], text)


def emit_crops(ctx, cfg: DataConfig, chosen: list[Sample]) -> dict:
    """``data.crops``: the downscale factor of each target's BOGO crop, and the rows no crop fits.

    Returns the per domain/split statistics written to ``crop_stats.json`` (``cells``, ``settings``,
    ``totals``); scale factors are dimensionless (1 = not downscaled).
    """
    from ..data.crops import crop_possible

    cells: dict[tuple[str, str], dict[str, list]] = {}
    for s in chosen:
        c = cells.setdefault((s.domain, s.split), {"scale": [], "bogo_skip": [], "inv_skip": [],
                                                   "inv_skip_other": [], "n_inv": []})
        corners, wh = s.target.corners, (s.width, s.height)
        geom, ok_b = crop_possible(corners, wh, cfg.crop_size, cfg.margin, "bogo")
        _, ok_i = crop_possible(corners, wh, cfg.crop_size, cfg.margin, "inverse", cfg.strict)
        _, ok_o = crop_possible(corners, wh, cfg.crop_size, cfg.margin, "inverse", not cfg.strict)
        if geom is not None:
            c["scale"].append(geom.scale)
        c["bogo_skip"].append(not ok_b)
        c["inv_skip"].append(not ok_i)
        c["inv_skip_other"].append(not ok_o)
    order = sorted(cells, key=lambda k: _cell_order(cfg.domains, k))
    rows, stats = [], {"cells": [], "settings": {"size": cfg.crop_size, "margin": cfg.margin,
                                                  "strict": cfg.strict, "patch": cfg.patch}}
    all_scale, tot = [], defaultdict(int)
    for k in order:
        c = cells[k]
        sc = np.asarray(c["scale"], dtype=np.float64)
        all_scale += c["scale"]
        n = len(c["bogo_skip"])
        rec = {"domain": k[0], "split": k[1], "images": n,
               "scale_min": float(sc.min()) if sc.size else None,
               "scale_median": float(np.median(sc)) if sc.size else None,
               "scale_max": float(sc.max()) if sc.size else None,
               "frac_downscaled": float((sc < 1).mean()) if sc.size else None,
               "bogo_skipped": int(sum(c["bogo_skip"])), "inverse_skipped": int(sum(c["inv_skip"])),
               "inverse_skipped_other_mode": int(sum(c["inv_skip_other"]))}
        stats["cells"].append(rec)
        for key in ("images", "bogo_skipped", "inverse_skipped", "inverse_skipped_other_mode"):
            tot[key] += rec[key]
        rows.append([rec[x] for x in ("domain", "split", "images", "scale_min", "scale_median", "scale_max",
                                      "frac_downscaled", "bogo_skipped", "inverse_skipped",
                                      "inverse_skipped_other_mode")])
    sc = np.asarray(all_scale, dtype=np.float64)
    mode_name = "strict" if cfg.strict else "corner-only"
    other = "corner-only" if cfg.strict else "strict"
    stats["totals"] = dict(tot)
    ctx.emit(
        id="data.crops",
        title="Crop pre-processing: downscale factors and skipped inverse crops",
        summary=(f"BOGO crops of {cfg.crop_size} px with a {cfg.margin:g} px margin: the image is downscaled "
                 f"(area interpolation) only when the runway box does not fit; "
                 f"{(sc < 1).mean():.1%} of the images are, median factor {np.median(sc):.3g} "
                 f"(min {sc.min():.3g}). BOGO impossible (runway box outside the image): "
                 f"{tot['bogo_skipped']}. Inverse-BOGO ({mode_name}) impossible, rows skipped: "
                 f"{tot['inverse_skipped']} of {tot['images']}; with the {other} rule it would be "
                 f"{tot['inverse_skipped_other_mode']}. Positions are drawn uniformly from the exact "
                 f"valid set (seeded per seed, epoch and row)." if sc.size else
                 "No runway box meets its image: no crop is possible."),
        objectives=["DM-04"],
        metrics={
            "median_downscale": metric(np.median(sc) if sc.size else None, "x"),
            "min_downscale": metric(sc.min() if sc.size else None, "x"),
            "frac_downscaled": metric((sc < 1).mean() if sc.size else None, ""),
            "bogo_skipped": metric(tot["bogo_skipped"], "rows", higher_is_better=False),
            "inverse_skipped": metric(tot["inverse_skipped"], "rows", higher_is_better=False),
            "inverse_skipped_frac": metric(tot["inverse_skipped"] / max(tot["images"], 1), "",
                                           higher_is_better=False),
        },
        tables=[table("Crop statistics per domain and split",
                      ["domain", "split", "images", "scale min", "scale median", "scale max",
                       "downscaled", "BOGO skipped", f"inverse skipped ({mode_name})",
                       f"inverse skipped ({other})"], rows,
                      note="scale: downscale factor f applied to the whole image before cropping (1 = none).")],
    )
    return stats


def emit_samples(ctx, cfg: DataConfig, ds: LardDataset) -> None:
    """``data.samples``: up to ``samples_per_domain`` BOGO and inverse crops per domain, drawn as the model sees them.

    One PNG figure per domain (``figures/data_samples_<domain>.png``), corners and cue overlaid.
    """
    plt = pyplot()
    # test images first (what the model is judged on), then val and train to fill the grid
    order = {"test": 0, "val": 1, "train": 2}
    samples = sorted((s for s in ds.samples if s.domain in cfg.domains),
                     key=lambda s: order.get(s.split, 3))
    used_splits = [sp for sp in ("test", "val", "train") if any(x.split == sp for x in samples)]
    kw = dict(size=cfg.crop_size, patch=cfg.patch, margin=cfg.margin, strict=cfg.strict, seed=cfg.crop_seed,
              domains=cfg.domains)
    from ..data.crops import crop_keypoints
    from ..data.dataset import RunwayCropDataset  # torch: only when the stage runs

    bogo = RunwayCropDataset(samples, "all", mode="bogo", **kw)
    inv = RunwayCropDataset(samples, "all", mode="inverse", **kw)
    figures, shown = [], 0
    colors = {"TR": "#ff7f0e", "TL": "#ffdd00", "BL": "#00e5ff", "BR": "#ff00ff"}
    for d in cfg.domains:
        rows = []
        for name, crops in (("BOGO", bogo), ("inverse", inv)):
            idx = [i for i, s in enumerate(crops.samples) if s.domain == d][:cfg.samples_per_domain]
            rows.append((name, crops, idx))
        n = max(len(r[2]) for r in rows)
        if n == 0:
            continue
        fig, axes = plt.subplots(2, n, figsize=(2.3 * n, 5.0), squeeze=False)
        for r, (name, crops, idx) in enumerate(rows):
            for j in range(n):
                ax = axes[r][j]
                ax.set_axis_off()
                if j >= len(idx):
                    continue
                img, plan = crops.crop_uint8(idx[j])
                s = crops.samples[idx[j]]
                kp, vis = crop_keypoints(s.target.corners, plan)
                S = cfg.crop_size
                ax.imshow(img, interpolation="nearest", extent=(0, S, S, 0))
                pts = kp.astype(np.float64) * S
                ax.plot(np.r_[pts[:, 0], pts[0, 0]], np.r_[pts[:, 1], pts[0, 1]], "-", color="#00ff00",
                        lw=0.8, alpha=0.8)
                for (x, y), nm, v in zip(pts, CORNER_NAMES, vis):
                    if v:
                        ax.plot(x, y, "o", ms=3.5, color=colors[nm], mec="black", mew=0.5)
                        ax.annotate(nm, (x, y), xytext=(3, -3), textcoords="offset points", fontsize=6,
                                    color=colors[nm])
                ax.set_xlim(0, S)
                ax.set_ylim(S, 0)
                cue = s.cue or "-"
                ax.set_title(f"{name} {s.target.designator} cue {cue}\n{s.sample_id}"
                             f"\nx{plan.geometry.scale:.2f}", fontsize=6)
                shown += 1
        fig.suptitle(f"{d}: BOGO (top) and inverse-BOGO (bottom) crops", fontsize=9)
        fig.tight_layout()
        figures.append(ctx.save_figure(
            fig, f"data_samples_{d}.png",
            f"{d}: labelled {cfg.crop_size} px crops (test split first; the row id names the CSV). Top: BOGO crops with the four "
            f"corners (TR orange, TL yellow, BL cyan, BR magenta; green outline); bottom: inverse-BOGO "
            f"crops (no corner inside). The cue block is the {cfg.patch // 2} px square at the top-left "
            f"(red L, blue R, green C, none without suffix); titles give runway, cue, row id and the "
            f"downscale factor."))
    ctx.emit(
        id="data.samples",
        title="Sample crops per domain with labels and cue",
        summary=(f"{shown} crops ({', '.join(used_splits)} splits, test first) drawn with the model-input pre-processing "
                 f"(downscale, crop, cue), corners overlaid, {len(figures)} domain(s). A reviewer can check "
                 "visually that labels sit on the runway corners, that inverse crops exclude the corners "
                 "and that the cue colour matches the designator suffix."),
        objectives=["DM-02-SL", "DM-04"],
        metrics={"n_crops_shown": metric(shown, "crops")},
        figures=figures,
    )
