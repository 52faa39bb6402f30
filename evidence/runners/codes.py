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
from .base import Runner, metric, register, table

#: the cue patch (evidence.analysis.pooling.CUE_PATCH; imported lazily there, it pulls in torch)
CUE = 0
#: the coverage metrics of ``codes.summary`` (null when the coverage sample is empty)
COVERAGE_METRICS = ("n_coverage_rows", "n_coverage_tokens", "ve_in_scope_sample", "ve_out_of_scope",
                    "unexplained_ratio_oos_to_in_scope", "residual_energy_ratio_oos_to_in_scope",
                    "ve_min_domain", "ve_min_odd_band")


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


#: coverage groups of rows outside the named ODD distance bands
_BAND_EXTRA = ("outside the bands", "not recorded")


def _odd_bands(metas) -> tuple[np.ndarray, list[str]]:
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


def _chosen(n: int, cap: int) -> np.ndarray:
    """Indices of the images coded out of ``n``: all, or ``cap`` evenly spaced (CSVs are often grouped)."""
    if cap == 0 or cap >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(int))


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

        plan = self._coverage_plan(ctx, cfg, crops[cfg.stats_split], dataset)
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
        cov = self._coverage(ctx, model, D, k, coder, plan, crops[cfg.stats_split],
                             per_split[cfg.stats_split]["kept"], domains)
        cov["seconds"] = time.perf_counter() - t1

        codes = self._codes(per_split, cfg, row_ids, image_split, image_domain, domains, K)
        write_codes(ctx.out_dir, codes)
        stats = self._stats(per_split, cfg, image_domain, image_split, domains)
        write_atom_stats(ctx.out_dir, stats)
        self._emit(ctx, cfg, per_split, codes, stats, domains, k, coder, wall, cov)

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
        chosen = _chosen(len(ds), cfg.max_images)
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
                    track_fit=split == cfg.stats_split)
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

    # ------------------------------------------------------------------ coverage
    @staticmethod
    def _coverage_plan(ctx, cfg, ds, dataset) -> dict:
        """Rows of the statistics split for the coverage table: BOGO indices, inverse indices, counts."""
        from ..data.dataset import stage_crop_dataset

        plan = {"bogo": [], "inverse": [], "inverse_ds": None, "n_without_inverse": 0}
        if cfg.coverage_rows == 0:
            return plan
        inv = stage_crop_dataset(ctx.upstream("data"), cfg.stats_split, mode="inverse", dataset=dataset)
        inverse_of = {s.sample_id: i for i, s in enumerate(inv.samples)}
        coded = [int(i) for i in _chosen(len(ds), cfg.max_images)]
        cand = [i for i in coded if ds.samples[i].sample_id in inverse_of]
        pick = [cand[int(j)] for j in _chosen(len(cand), cfg.coverage_rows)] if cand else []
        plan.update(bogo=pick, inverse=[inverse_of[ds.samples[i].sample_id] for i in pick], inverse_ds=inv,
                    n_without_inverse=len(coded) - len(cand))
        return plan

    def _coverage(self, ctx, model, D, k, coder, plan, ds, kept, domains) -> dict:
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
        r_in = residual_sq_norms(Z_in, D, sparse_encode(Z_in, D, k, coder))
        r_out = residual_sq_norms(Z_out, D, sparse_encode(Z_out, D, k, coder))
        samples = [ds.samples[i] for i in plan["bogo"]]
        dom_index = {d: j for j, d in enumerate(domains)}
        bands, band_names = _odd_bands([s.meta for s in samples])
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

    # ------------------------------------------------------------------ evidence
    def _emit(self, ctx, cfg, per_split, codes, stats, domains, k, coder, wall, cov) -> None:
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
