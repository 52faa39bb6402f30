"""The coverage table of the ``codes`` stage: how well the dictionary explains in-scope and out-of-scope tokens.

On ``codes.coverage_rows`` evenly spaced rows of the statistics split that also have an
inverse-BOGO crop, the non-cue patch tokens of both crops are coded with the ksvd stage's
coder and ``k`` and their variance explained is compared, overall, per domain and per
LARDv2 ODD distance band (docs/method.md, "Dictionary against baselines and coverage").
The BOGO tokens are those the stream kept; the inverse crops are forwarded here. Also
the choice of the coded images, which the stream and the coverage rows share.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .codes import CodesConfig


#: the cue patch (evidence.analysis.pooling.CUE_PATCH; imported lazily there, it pulls in torch)
CUE = 0
#: the coverage metrics of ``codes.summary`` (null when the coverage sample is empty)
COVERAGE_METRICS = ("n_coverage_rows", "n_coverage_tokens", "ve_in_scope_sample", "ve_out_of_scope",
                    "unexplained_ratio_oos_to_in_scope", "residual_energy_ratio_oos_to_in_scope",
                    "ve_min_domain", "ve_min_odd_band")

#: coverage groups of rows outside the named ODD distance bands
_BAND_EXTRA = ("outside the bands", "not recorded")


def odd_bands(metas) -> tuple[np.ndarray, list[str]]:
    """ODD distance band of each row [n] and the band names (the LARDv2 default ODD's, near to far, then
    :data:`_BAND_EXTRA`), from the CSV's ``along_track_distance`` (nautical miles, as in LARD)."""
    from ..data.synth.odd import ODD_BANDS
    from ..data.synth.writer import NM_M

    bands = sorted(ODD_BANDS, key=lambda b: b.distance[0])
    names = [f"{b.name} ({b.distance[0]:.0f}-{b.distance[1]:.0f} m)" for b in bands] + list(_BAND_EXTRA)
    out = np.empty(len(metas), dtype=np.int64)
    for i, m in enumerate(metas):
        try:
            x = float(str(m.get("along_track_distance", "")).strip()) * NM_M
        except ValueError:
            x = float("nan")
        if not np.isfinite(x):
            out[i] = len(bands) + 1
            continue
        # half-open [lo, hi) so a shared edge belongs to the farther band; the farthest band keeps its hi
        hit = [j for j, b in enumerate(bands)
               if b.distance[0] <= x < b.distance[1] or (j == len(bands) - 1 and x == b.distance[1])]
        out[i] = hit[0] if hit else len(bands)
    return out, names


def _ratio(a: float, b: float) -> float:
    return float(a) / float(b) if np.isfinite(a) and np.isfinite(b) and b > 0 else float("nan")


def chosen_images(n: int, cap: int) -> np.ndarray:
    """Indices of the images coded out of ``n``: all, or ``cap`` evenly spaced (CSVs are often grouped)."""
    if cap == 0 or cap >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(int))


def coverage_plan(ctx, cfg: CodesConfig, ds, dataset) -> dict:
    """Rows of the statistics split for the coverage table: BOGO indices, inverse indices, counts."""
    from ..data.dataset import stage_crop_dataset

    plan = {"bogo": [], "inverse": [], "inverse_ds": None, "n_without_inverse": 0}
    if cfg.coverage_rows == 0:
        return plan
    inv = stage_crop_dataset(ctx.upstream("data"), cfg.stats_split, mode="inverse", dataset=dataset)
    inverse_of = {s.sample_id: i for i, s in enumerate(inv.samples)}
    coded = [int(i) for i in chosen_images(len(ds), cfg.max_images)]
    cand = [i for i in coded if ds.samples[i].sample_id in inverse_of]
    pick = [cand[int(j)] for j in chosen_images(len(cand), cfg.coverage_rows)] if cand else []
    plan.update(bogo=pick, inverse=[inverse_of[ds.samples[i].sample_id] for i in pick], inverse_ds=inv,
                n_without_inverse=len(coded) - len(cand))
    return plan

def coverage_table(ctx, model, D, k, coder, plan, ds, kept, domains) -> dict:
    """VE of the coverage rows' in-scope and out-of-scope tokens, overall, per domain and per ODD band."""
    import torch

    from ..analysis.dictionary_controls import (grouped_variance_explained, residual_energy_ratio,
                                                unexplained_fraction)
    from ..sparse import residual_sq_norms, sparse_encode

    cfg: CodesConfig = ctx.section
    out = {"n_rows": len(plan["bogo"]), "n_without_inverse": plan["n_without_inverse"], "rows": []}
    if not plan["bogo"]:
        return out
    inv = plan["inverse_ds"]
    z_out = []
    starts = range(0, len(plan["inverse"]), cfg.batch_size)
    for s in ctx.progress(starts, total=len(starts), desc="coverage inverse batches"):
        batch = [inv[i] for i in plan["inverse"][s:s + cfg.batch_size]]
        x = torch.stack([b["image"] for b in batch]).to(ctx.device)
        with torch.inference_mode():
            z_out.append(model(x).patches[:, CUE + 1:, :].float().cpu().numpy())
    Z_out = np.concatenate(z_out)
    Z_in = np.stack([kept[i] for i in plan["bogo"]])
    R, P, dim = Z_in.shape
    Z_in, Z_out = Z_in.reshape(R * P, dim), Z_out.reshape(R * P, dim)
    # the stream kept no per-token residuals: these few tokens are coded again, same coder and k
    kw = {"backend": ctx.config.ksvd.backend, "device": ctx.device}  # as the stream coded them
    r_in = residual_sq_norms(Z_in, D, sparse_encode(Z_in, D, k, coder, **kw))
    r_out = residual_sq_norms(Z_out, D, sparse_encode(Z_out, D, k, coder, **kw))
    samples = [ds.samples[i] for i in plan["bogo"]]
    dom_index = {d: j for j, d in enumerate(domains)}
    bands, band_names = odd_bands([s.meta for s in samples])
    groupings = (("domain", np.repeat([dom_index[s.domain] for s in samples], P), list(domains)),
                 ("ODD distance band", np.repeat(bands, P), band_names))
    u_in, u_out = unexplained_fraction(Z_in, r_in), unexplained_fraction(Z_out, r_out)
    e_in, e_out = residual_energy_ratio(Z_in, r_in), residual_energy_ratio(Z_out, r_out)
    rows = [["all", "all", R, R * P, 1 - u_in, 1 - u_out, _ratio(u_out, u_in)]]
    mins = {}
    for grouping, gid, names in groupings:
        ve_in, n_in = grouped_variance_explained(Z_in, r_in, gid, len(names))
        ve_out, _ = grouped_variance_explained(Z_out, r_out, gid, len(names))
        for g, name in enumerate(names):
            if n_in[g]:
                rows.append([grouping, name, int(n_in[g]) // P, int(n_in[g]), ve_in[g], ve_out[g],
                             _ratio(1 - ve_out[g], 1 - ve_in[g])])
        named = ve_in[:len(names) - len(_BAND_EXTRA)] if grouping != "domain" else ve_in
        named = named[np.isfinite(named)]
        mins[grouping] = float(named.min()) if named.size else float("nan")
    out.update(rows=rows, n_tokens=R * P, ve_in=1 - u_in, ve_out=1 - u_out, ratio=_ratio(u_out, u_in),
               energy_ratio=_ratio(e_out, e_in), ve_min_domain=mins["domain"],
               ve_min_odd_band=mins["ODD distance band"], n_unbanded=int(np.isin(
                   bands, np.arange(len(band_names) - len(_BAND_EXTRA), len(band_names))).sum()))
    return out
