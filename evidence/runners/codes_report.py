"""The ``codes.summary`` evidence item: sizes, activity, variance explained, throughput and coverage.

Built from the streamed encoders of every split (``per_split``), the stored codes and
statistics, and the coverage table (:mod:`evidence.runners.codes_coverage`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..artifacts.codes import AtomStats, Codes
from .base import metric, table
from .codes_coverage import CUE

if TYPE_CHECKING:
    from .codes import CodesConfig


def emit_summary(ctx, cfg: CodesConfig, per_split: dict, codes: Codes, stats: AtomStats, domains: list[str], k: int,
                 coder: str, wall: float, cov: dict) -> None:
    """Emit ``codes.summary`` for the stream of every split (``per_split``: the runner's encoder, images,
    patches per image and forward seconds of each), the stored ``codes`` and ``stats``, the stream's
    ``wall`` seconds and the coverage table ``cov`` (:func:`evidence.runners.codes_coverage.coverage_table`)."""
    K = codes.n_atoms
    active = stats.counts.sum(axis=1) > 0
    ve = per_split[cfg.stats_split]["enc"].variance_explained()
    n_tok = codes.n_tokens
    tok_dom = codes.token_domain()
    rows = []
    for split in cfg.splits:
        tmask = codes.for_split(split)
        imask = codes.image_mask(split)
        for d, name in enumerate(domains):
            rows.append([split, name, int((imask & (codes.image_domain == d)).sum()),
                         int((tmask & (tok_dom == d)).sum())])
    forward_s = sum(p["forward_s"] for p in per_split.values())
    codes_mb = (codes.idx.nbytes + codes.val.nbytes + codes.image.nbytes + codes.patch.nbytes) / 2 ** 20
    n_stats = int(stats.n_tokens.sum())
    n_gallery = int(codes.for_split(cfg.gallery_split).sum())
    tps = n_tok / wall if wall > 0 else float("nan")
    ve_text = f"{ve:.3f}" if np.isfinite(ve) else "undefined (the tokens have no variance)"
    fmt = (lambda v: f"{v:.3f}" if v is not None and np.isfinite(v) else "undefined")
    if cov["rows"]:
        cov_text = (f" Coverage, on {cov['n_rows']} rows of the {cfg.stats_split} split with both crops: the "
                    f"dictionary explains {fmt(cov['ve_in'])} of the variance of their BOGO (in-scope) tokens "
                    f"and {fmt(cov['ve_out'])} of their inverse-BOGO (out-of-scope) tokens, which leave "
                    f"{fmt(cov['ratio'])} times the in-scope share unexplained (mean residual energy "
                    f"{fmt(cov['energy_ratio'])} times); the lowest in-scope VE is {fmt(cov['ve_min_domain'])} "
                    f"over domains and {fmt(cov['ve_min_odd_band'])} over the ODD distance bands.")
    elif cfg.coverage_rows == 0:
        cov_text = " No coverage table: codes.coverage_rows is 0."
    else:
        cov_text = (f" No coverage table: no coded row of the {cfg.stats_split} split has an inverse crop "
                    f"({cov['n_without_inverse']} without one).")
    ctx.emit(
        id="codes.summary",
        title="Sparse codes of the patch tokens",
        summary=(f"{codes.n_images} BOGO crops of split(s) {', '.join(cfg.splits)} passed through the trained "
                 f"model; all {n_tok} non-cue patch tokens ({per_split[cfg.splits[0]]['n_patch']} per image, "
                 f"the cue patch excluded) were coded with k={k} of K={K} atoms. On the {cfg.stats_split} "
                 f"split ({int(stats.n_images.sum())} images, {n_stats} tokens) {int(active.sum())} atoms "
                 f"({active.mean():.1%}) are active at least once and the codes explain a variance "
                 f"fraction of {ve_text} of the tokens. Top-{cfg.n_viz} coefficients per atom are from the "
                 f"{cfg.gallery_split} split ({n_gallery} tokens).{cov_text}"),
        objectives=["EXP-03", "HF-01"],
        metrics={
            "n_images": metric(codes.n_images, "images"),
            "n_tokens": metric(n_tok, "tokens"),
            "n_images_stats": metric(int(stats.n_images.sum()), "images",
                                     description=f"images of the statistics split {cfg.stats_split!r}"),
            "n_tokens_stats": metric(n_stats, "tokens",
                                     description=f"coded tokens of the statistics split {cfg.stats_split!r}"),
            "n_tokens_gallery": metric(n_gallery, "tokens",
                                       description=f"coded tokens of the top-k split {cfg.gallery_split!r}"),
            "n_atoms": metric(K, "atoms"),
            "nnz": metric(k, "atoms", description="non-zeros per code"),
            "active_atom_fraction": metric(float(active.mean()), "", higher_is_better=True,
                                           description="share of atoms with x_j != 0 on at least one "
                                                       "token of the statistics split"),
            "n_inactive_atoms": metric(int((~active).sum()), "atoms", higher_is_better=False),
            "variance_explained": metric(ve, "", higher_is_better=True,
                                         description="1 - sum ||z - Dx||^2 / sum ||z - mean z||^2 over the "
                                                     "coded tokens of the statistics split"),
            "tokens_per_s": metric(tps, "tokens/s", higher_is_better=True,
                                   description="coded tokens per second of wall time, crop loading and "
                                               "model forward included"),
            "codes_mb": metric(codes_mb, "MiB", description="in-memory size of the codes with their "
                                                            "image and patch indices"),
            "n_coverage_rows": metric(cov["n_rows"], "rows", description=(
                f"rows of {cfg.stats_split!r} whose BOGO and inverse crops give the coverage table")),
            "n_coverage_tokens": metric(cov.get("n_tokens"), "tokens",
                                        description="non-cue patch tokens per crop kind in the coverage table"),
            "ve_in_scope_sample": metric(cov.get("ve_in"), "", higher_is_better=True, description=(
                "VE of the coverage rows' BOGO (in-scope) tokens about their own mean")),
            "ve_out_of_scope": metric(cov.get("ve_out"), "", description=(
                "VE of the coverage rows' inverse-BOGO (out-of-scope) tokens about their own mean")),
            "unexplained_ratio_oos_to_in_scope": metric(cov.get("ratio"), "", description=(
                "(1 - ve_out_of_scope) / (1 - ve_in_scope_sample)")),
            "residual_energy_ratio_oos_to_in_scope": metric(cov.get("energy_ratio"), "", description=(
                "mean ||z - Dx||^2 / ||z||^2 of the out-of-scope tokens over that of the in-scope tokens")),
            "ve_min_domain": metric(cov.get("ve_min_domain"), "", higher_is_better=True, description=(
                "lowest in-scope VE over the domains of the coverage rows")),
            "ve_min_odd_band": metric(cov.get("ve_min_odd_band"), "", higher_is_better=True, description=(
                "lowest in-scope VE over the ODD distance bands of the coverage rows (rows outside the "
                "bands or without a distance left out)")),
        },
        tables=[
            table("Coded images and tokens per split and domain", ["split", "domain", "images", "tokens"],
                  rows),
            table("Timing", ["part", "seconds"],
                  [["whole stream (loading, forward, coding)", round(wall, 3)],
                   ["model forward", round(forward_s, 3)],
                   ["coverage table (inverse crops: loading, forward; coding both crop kinds)",
                    round(cov["seconds"], 3)]],
                  note=f"{tps:.0f} tokens/s on {ctx.device}; timings vary between machines and runs."),
            *([table("Coverage: in-scope (BOGO) vs out-of-scope (inverse-BOGO) tokens",
                     ["grouping", "group", "rows", "tokens per crop kind", "VE in scope", "VE out of scope",
                      "unexplained ratio (out / in)"], cov["rows"],
                     note=(f"{cov['n_rows']} rows of the {cfg.stats_split} split, evenly spaced among the "
                           f"coded rows with an inverse crop ({cov['n_without_inverse']} coded row(s) have "
                           f"none); both crops of a row, every non-cue patch token. VE about each group's own "
                           f"mean; unexplained ratio (1 - VE out) / (1 - VE in). ODD bands: the LARDv2 default "
                           f"approach ODD's along-track distance from the threshold ({cov['n_unbanded']} "
                           f"row(s) outside the bands or without a distance)."))]
              if cov["rows"] else []),
        ],
        method=(f"Every patch token except the cue patch (patch {CUE}) of every coded image is encoded with "
                f"{'matching pursuit' if coder == 'mp' else 'orthogonal matching pursuit'} at k={k}, the "
                f"coder and sparsity of the ksvd stage, against its dictionary, streamed batch by batch with "
                f"one encoder per split, so tokens are never held beyond a batch. Counts (x_j != 0) and sums "
                f"of |x_j| are per domain over the {cfg.stats_split} split and use the float32 coefficients; "
                f"the top-{cfg.n_viz} per atom rank the {cfg.gallery_split} split's coefficients by "
                f"{'signed value' if cfg.top_by == 'value' else 'magnitude'}, ties to the earlier token. "
                f"Codes are stored with {cfg.value_dtype} coefficients. The variance explained is computed "
                f"from running float64 sums of ||z||^2, z and ||z - Dx||^2. Coverage: up to "
                f"{cfg.coverage_rows} rows of the {cfg.stats_split} split, evenly spaced among the coded rows "
                f"that also have an inverse-BOGO crop (epoch 0); the BOGO tokens are those of the stream, the "
                f"inverse crops are forwarded once more, and both are coded with the same coder and k, in "
                f"float32, and not stored. VE = 1 - sum ||z - Dx||^2 / sum ||z - mean z||^2 per set, each "
                f"about its own mean; the residual energy ratio compares the mean of ||z - Dx||^2 / ||z||^2 "
                f"(docs/method.md, \"Dictionary against baselines and coverage\")."),
    )
