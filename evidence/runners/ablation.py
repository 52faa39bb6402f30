"""``ablation`` runner: does the keypoint head actually rely on the contentful atoms?

For the BOGO crops of one split (default the test split) the trained backbone gives the
patch tokens; every non-cue token is coded with matching pursuit at the dictionary's
``k`` (``ksvd.nnz``) and the head is fed the tokens rebuilt from (a) all atoms, (b) the
contentful atoms only, (c) the stylistic atoms only (classes from the ``content_style``
stage); the cue token is left as it is. Keypoint MAE and median error in crop px of the
original tokens and of each variant (visible keypoints, the accuracy item's definitions)
are the evidence: if the head relies on content, (b) stays close to (a) and (c)
degrades. How close is close enough is the claims file's (checks on ``rel_mae_content``
and ``rel_mae_style``); the item states the relative changes and which subset loses less.

Taking half the atoms away costs accuracy whichever half it is, so both classes are also
placed among ``ablation.n_random_splits`` random partitions of the same atoms into parts of
the two classes' sizes (the control): quantiles of the random parts' relative MAE change
and the percentile of each class among them. Where a class must fall is again the claims
file's. The numerics are :mod:`evidence.analysis.ablation`.

Artifacts: ``ablation.npz`` (keypoints of every variant [M, 4, 2], ``target``,
``visible``, ``domain``, ``variants``; ``random_first`` [R, K] bool, the first part of
every random partition, and ``random_rel_mae_first`` / ``random_rel_mae_second`` [R]),
``ablation.json`` (the accuracy table, the relative changes and the random-partition
summary). Item ``ablation.reliance``; with ``ablation.n_causal_atoms`` > 0 also item
``ablation.atoms``, the causal effect of single atoms against their reliance score
(:mod:`.ablation_atoms`, artifact ``ablation_atoms.npz``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..analysis.ablation import (ORIGINAL, RANDOM_QUANTILES, ablation_keypoints, ablation_verdict,
                                 linear_head_keypoints, non_cue_patches, random_partitions, random_split_comparison,
                                 variant_accuracy, variant_error_sums)
from ..analysis.pooling import CUE_PATCH
from ..artifacts.classes import read_classes
from ..artifacts.dictionary import read_dictionary
from ..errors import UserError
from ..sections import config_section
from . import ablation_atoms as atoms_item
from .base import Runner, metric, pyplot, register, table, threshold_key_removed

#: variant name -> its label in tables and figures
_VARIANTS = {"all": "all atoms", "content": "contentful atoms only", "style": "stylistic atoms only"}
_LABELS = {ORIGINAL: "original tokens", **_VARIANTS}
#: second seed word of the random partitions' Generator, [run.seed, this]: a stream of its own
RANDOM_SPLIT_STREAM = 0x41424C54
#: metric-name suffix of each reported quantile level
_Q_NAMES = tuple(f"q{round(q * 100):02d}" for q in RANDOM_QUANTILES)


@config_section("ablation")
@dataclass
class AblationConfig:
    split: str = field(default="test", metadata={"help": "split whose BOGO crops are evaluated"})
    batch_size: int = field(default=64, metadata={"min": 1, "max": 65_536, "help": "images per forward pass"})
    max_images: int = field(default=0, metadata={"min": 0, "max": 100_000_000,
                                                 "help": "cap on images (evenly spaced; 0 = all)"})
    # 50 partitions give 100 random subsets per class when the classes have the same size (the demo's
    # 96 + 96), a percentile to 1 %, for about 2 s of one CPU core on the demo's 4800 images
    n_random_splits: int = field(default=50, metadata={
        "min": 0, "max": 5000, "help": "random partitions of the classed atoms into parts of the content / "
                                       "style class sizes, the control both classes are placed in (0 = none)"})
    # item ablation.atoms: each atom is one more mask in the batched path (removal) and one more readout
    # (scrubbing), so 30 + 30 atoms cost about two passes of the head's readout over the split
    n_causal_atoms: int = field(default=30, metadata={
        "min": 0, "max": 10_000, "help": "atoms with the highest reliance score removed and scrubbed one at a time "
                                         "(item ablation.atoms), with as many random other classed atoms as the "
                                         "control (0 = no item)"})
    n_bootstrap: int = field(default=200, metadata={"min": 1, "max": 100_000,
                                                    "help": "bootstrap resamples behind the per-atom effects' "
                                                            "intervals"})
    level: float = field(default=0.95, metadata={"gt": 0, "lt": 1, "help": "level of the per-atom intervals"})
    resample: Literal["images", "pose", "scenario"] = field(default="images", metadata={
        "help": "bootstrap unit of the per-atom intervals (see content_style.resample)"})

    #: how much MAE a subset may lose is a claim's check (CLM-REL), never the runner's (evidence.config)
    REMOVED_KEYS = {"tolerance": threshold_key_removed("ablation.reliance.rel_mae_content (and rel_mae_style)")}


@register
class AblationRunner(Runner):
    name = "ablation"
    version = "1"
    requires = ("data", "training", "ksvd", "codes", "content_style")
    extra_sections = ("ksvd",)
    description = "ablation test of reliance: head fed content-only / style-only sparse reconstructions"
    config_class = AblationConfig
    emits = {"ablation.reliance": (
        "mae_px_original", "mae_px_all", "mae_px_content", "mae_px_style",
        "median_px_original", "median_px_all", "median_px_content", "median_px_style",
        "rel_mae_content", "rel_mae_style", "coef_share_content", "coef_share_style",
        "n_images", "n_tokens", "n_keypoints", "n_atoms_content", "n_atoms_style", "nnz",
        *(f"rel_mae_random_{q}" for q in _Q_NAMES), *(f"rel_mae_random_style_size_{q}" for q in _Q_NAMES),
        "content_only_percentile", "style_only_percentile", "n_random_splits",
        "n_random_subsets_content", "n_random_subsets_style"),
        atoms_item.ITEM: atoms_item.EMITS}

    def run(self, ctx) -> None:
        cfg: AblationConfig = ctx.section
        k = int(ctx.config.ksvd.nnz)
        D = read_dictionary(ctx.upstream("ksvd"))
        classes = read_classes(ctx.upstream("content_style"))
        if classes.n_atoms != D.shape[1]:
            raise UserError(f"stage 'content_style' classifies {classes.n_atoms} atoms but the 'ksvd' dictionary "
                            f"has {D.shape[1]}: re-run content_style on this dictionary")
        masks = {"all": np.ones(D.shape[1], bool), "content": classes.contentful, "style": classes.stylistic}
        n_c, n_s = int(classes.contentful.sum()), int(classes.stylistic.sum())
        # the classed atoms (active on content_style's stats split) are what the two classes partition;
        # the partitions keep every other atom out, as the classes do
        first, second = random_partitions(classes.active, n_c, cfg.n_random_splits, random_split_rng(ctx.seed))
        # the classes ride along in the batched path: they are placed among the random parts with the same
        # arithmetic, and they check that path against the head's own forward pass
        batched = np.vstack([classes.contentful, classes.stylistic, first, second]) if len(first) else None
        plan = None
        if cfg.n_causal_atoms:
            from ..data.dataset import stage_crop_params

            plan = atoms_item.plan_atoms(ctx, cfg.n_causal_atoms, classes, stage_crop_params(ctx.upstream("data"))[
                "domains"])
        res = self._evaluate(ctx, cfg, D, masks, k, batched, plan)
        acc = variant_accuracy(res["keypoints"], res["target"], res["visible"], res["size"])
        if not np.isfinite(acc["all"].mae_px) or acc["all"].mae_px <= 0:
            raise UserError(f"ablation.split: split {cfg.split!r} has no visible keypoint to score "
                            f"(or a perfect all-atom reconstruction error of 0)")
        # only the relative changes and which subset is closer are used: "close enough" is the claims file's
        verdict = ablation_verdict(acc["all"].mae_px, acc["content"].mae_px, acc["style"].mae_px)
        rand = None
        if batched is not None:
            mae = res["batched_sums"] / res["batched_count"]
            for j, name in enumerate(("content", "style")):
                if not np.isclose(mae[j], acc[name].mae_px, rtol=1e-5, atol=0):
                    raise RuntimeError(f"ablation: the batched random-split path gives MAE {mae[j]:.6g} px for the "
                                       f"{name} class where the head's forward pass gives {acc[name].mae_px:.6g} px; "
                                       f"it assumes head(tokens) = soft_argmax(tokens @ W.T)")
            rel = mae / acc["all"].mae_px - 1
            R = len(first)
            rand = {"first": first, "rel_first": rel[2:2 + R], "rel_second": rel[2 + R:],
                    "cmp": random_split_comparison(rel[0], rel[1], rel[2:2 + R], rel[2 + R:], n_c, n_s)}
        self._report(ctx, cfg, res, acc, verdict, classes, k, rand)
        if plan is not None:
            atoms_item.report_atoms(ctx, cfg, res, acc["all"].mae_px, plan, classes)

    def _evaluate(self, ctx, cfg: AblationConfig, D: np.ndarray, masks: dict, k: int, batched, plan=None) -> dict:
        """Keypoints of every variant over the chosen images, with targets, visibility and domains.

        ``batched`` [V, K] bool or None: atom masks evaluated through the batched linear-head path,
        of which only the summed keypoint errors are kept (``batched_sums`` [V], ``batched_count``).
        ``plan``: the per-atom item's atoms (:func:`.ablation_atoms.plan_atoms`) or None; their
        per-image errors are accumulated in ``atoms`` (an :class:`.ablation_atoms.AtomEffects`).
        """
        import torch

        from ..data.dataset import stage_crop_dataset
        from ..artifacts.checkpoint import read_model
        from ..model.head import soft_argmax
        from ..sparse import sparse_encode

        model, _ = read_model(ctx.upstream("training"), ctx.device)
        ds = stage_crop_dataset(ctx.upstream("data"), cfg.split, mode="bogo")
        if len(ds) == 0:
            raise UserError(f"ablation.split: split {cfg.split!r} has no images")
        # a cap takes evenly spaced images: CSVs are often grouped by domain
        chosen = (np.arange(len(ds)) if cfg.max_images == 0 or cfg.max_images >= len(ds) else
                  np.unique(np.linspace(0, len(ds) - 1, cfg.max_images).round().astype(int)))

        def head(tokens: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return model.head(torch.from_numpy(tokens).to(ctx.device))[0].float().cpu().numpy()

        W = model.head.W.detach().float().cpu().numpy()

        def readout(logits: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return soft_argmax(torch.from_numpy(logits).to(ctx.device), model.head.grid)[0].float().cpu().numpy()

        sums, count = (np.zeros(len(batched)), 0) if batched is not None else (None, 0)
        per_atom = atoms_item.AtomEffects(plan, D.shape[1]) if plan is not None else None
        used = np.zeros(D.shape[1], bool)

        kps: dict[str, list] = {}
        target, visible, domain = [], [], []
        coef = np.zeros(3)  # sum |x| on contentful, stylistic, all atoms
        n_tokens = 0
        starts = range(0, len(chosen), cfg.batch_size)
        for s in ctx.progress(starts, total=len(starts), desc=f"{cfg.split} batches"):
            batch = [ds[int(i)] for i in chosen[s:s + cfg.batch_size]]
            x = torch.stack([b["image"] for b in batch]).to(ctx.device)
            with torch.inference_mode():
                patches = model(x).patches.float().cpu().numpy()
            N, d = patches.shape[1:]
            Z = patches[:, non_cue_patches(N, CUE_PATCH)].reshape(-1, d)
            # the coder and backend of the codes stage (torch MP on a CUDA device, numpy on the CPU)
            idx, val = sparse_encode(Z, D, k, ctx.config.ksvd.coder, backend=ctx.config.ksvd.backend,
                                     device=ctx.device)
            a = np.abs(val.astype(np.float64))
            coef += [a[masks["content"][idx]].sum(), a[masks["style"][idx]].sum(), a.sum()]
            n_tokens += Z.shape[0]
            used[idx[val != 0]] = True
            for name, kp in ablation_keypoints(patches, idx, val, D, masks, head, cue_patch=CUE_PATCH).items():
                kps.setdefault(name, []).append(kp)
            target.append(np.stack([b["keypoints"].numpy() for b in batch]))
            visible.append(np.stack([b["visibility"].numpy() for b in batch]))
            domain.append(np.array([int(b["domain"]) for b in batch], dtype=np.int64))
            if batched is not None:
                s_b, c_b = variant_error_sums(linear_head_keypoints(patches, idx, val, D, batched, W, readout,
                                                                    cue_patch=CUE_PATCH),
                                              target[-1], visible[-1].astype(bool), ds.size)
                sums += s_b
                count += c_b
            if per_atom is not None:
                per_atom.add(patches, idx, val, D, W, readout, domain[-1], target[-1], visible[-1].astype(bool),
                             ds.size)
        return {"keypoints": {n: np.concatenate(v) for n, v in kps.items()}, "target": np.concatenate(target),
                "visible": np.concatenate(visible).astype(bool), "domain": np.concatenate(domain),
                "domains": list(ds.domains), "size": int(ds.size), "n_tokens": n_tokens,
                "coef_share": coef[:2] / coef[2] if coef[2] > 0 else np.full(2, np.nan),
                "batched_sums": sums, "batched_count": count, "used": used, "atoms": per_atom,
                "samples": [ds.samples[int(i)] for i in chosen]}

    def _report(self, ctx, cfg, res, acc, verdict, classes, k, rand) -> None:
        kp, names = res["keypoints"], list(res["keypoints"])
        n_img = int(res["target"].shape[0])
        K = classes.n_atoms
        R = cfg.n_random_splits
        random_arrays = ({"random_first": rand["first"], "random_rel_mae_first": rand["rel_first"],
                          "random_rel_mae_second": rand["rel_second"]} if rand else
                         {"random_first": np.zeros((0, K), bool), "random_rel_mae_first": np.zeros(0),
                          "random_rel_mae_second": np.zeros(0)})
        ctx.save_npz("ablation.npz", **{f"keypoints_{n}": kp[n] for n in names}, target=res["target"],
                     visible=res["visible"], domain=res["domain"], variants=np.array(names), **random_arrays)
        rows = [[_LABELS[n], acc[n].mae_px, acc[n].median_px,
                 "-" if n == ORIGINAL else acc[n].mae_px / acc["all"].mae_px - 1, acc[n].n_keypoints]
                for n in names]
        dom_rows = self._per_domain(res, names)
        share_c, share_s = (float(v) for v in res["coef_share"])
        n_c, n_s = int(classes.contentful.sum()), int(classes.stylistic.sum())
        n_unused = int((classes.active & ~res["used"]).sum())
        cmp = rand["cmp"] if rand else None
        nan3 = np.full(len(_Q_NAMES), np.nan)
        q_c, q_s = (cmp.q_content, cmp.q_style) if cmp else (nan3, nan3)
        pct_c, pct_s = (cmp.content_percentile, cmp.style_percentile) if cmp else (np.nan, np.nan)
        n_ctrl_c, n_ctrl_s = (cmp.control_content.size, cmp.control_style.size) if cmp else (0, 0)
        ctx.save_json("ablation.json", {
            "split": cfg.split, "n_images": n_img, "nnz": k,
            "relative": {"rel_mae_content": verdict.rel_content, "rel_mae_style": verdict.rel_style,
                         "closer": verdict.closer},
            "accuracy": {n: acc[n]._asdict() for n in names},
            "random_splits": {"n_random_splits": R, "seed": [int(ctx.seed), RANDOM_SPLIT_STREAM],
                              "pooled": bool(cmp.pooled) if cmp else None, "levels": list(RANDOM_QUANTILES),
                              "quantiles_content_size": q_c.tolist(), "quantiles_style_size": q_s.tolist(),
                              "content_only_percentile": pct_c, "style_only_percentile": pct_s,
                              "n_classed_atoms_unused_on_split": n_unused}})
        metrics = {
            **{f"mae_px_{n}": metric(acc[n].mae_px, "px", False, f"keypoint MAE, {_LABELS[n]}") for n in names},
            **{f"median_px_{n}": metric(acc[n].median_px, "px", False, f"median per-image error, {_LABELS[n]}")
               for n in names},
            "rel_mae_content": metric(verdict.rel_content, "", False, "MAE(content only) / MAE(all atoms) - 1"),
            "rel_mae_style": metric(verdict.rel_style, "", None, "MAE(style only) / MAE(all atoms) - 1"),
            "coef_share_content": metric(share_c, "", description="share of sum |x| on contentful atoms"),
            "coef_share_style": metric(share_s, "", description="share of sum |x| on stylistic atoms"),
            "n_images": metric(n_img, "images"), "n_tokens": metric(res["n_tokens"], "tokens"),
            "n_keypoints": metric(acc[ORIGINAL].n_keypoints, "keypoints"),
            "n_atoms_content": metric(n_c, "atoms"), "n_atoms_style": metric(n_s, "atoms"), "nnz": metric(k, ""),
            **{f"rel_mae_random_{qn}": metric(v, "", description=f"{q:.0%} quantile of MAE / MAE(all atoms) - 1 "
                                                                 f"over random subsets of {n_c} classed atoms "
                                                                 f"(the content class's size)")
               for qn, q, v in zip(_Q_NAMES, RANDOM_QUANTILES, q_c)},
            **{f"rel_mae_random_style_size_{qn}": metric(v, "", description=f"{q:.0%} quantile of MAE / MAE(all "
                                                                            f"atoms) - 1 over random subsets of "
                                                                            f"{n_s} classed atoms (the style "
                                                                            f"class's size)")
               for qn, q, v in zip(_Q_NAMES, RANDOM_QUANTILES, q_s)},
            "content_only_percentile": metric(pct_c, "%", False, "percent of the random subsets of the content "
                                                                 "class's size with a lower MAE than content "
                                                                 "only (ties count half)"),
            "style_only_percentile": metric(pct_s, "%", None, "percent of the random subsets of the style class's "
                                                              "size with a lower MAE than style only (ties count "
                                                              "half)"),
            "n_random_splits": metric(R, "partitions", description="random partitions of the classed atoms"),
            "n_random_subsets_content": metric(n_ctrl_c, "subsets", description="random subsets content only is "
                                                                                "placed among"),
            "n_random_subsets_style": metric(n_ctrl_s, "subsets", description="random subsets style only is "
                                                                              "placed among"),
        }
        tables = [table("Keypoint accuracy per token variant",
                        ["tokens fed to the head", "MAE px", "median px", "MAE vs all atoms", "keypoints scored"],
                        rows, note=f"{n_img} images of split {cfg.split!r}; errors in crop px over visible "
                                   f"keypoints; 'MAE vs all atoms' = MAE / MAE(all atoms) - 1."),
                  table("MAE px per domain and variant", ["domain", "images", *[_LABELS[n] for n in names]],
                        dom_rows)]
        figures = [ctx.save_figure(_fig_bars(names, acc), "ablation_mae.svg",
                                   "Keypoint MAE and median error (crop px) with the original patch tokens and "
                                   "with their sparse reconstructions from all, contentful-only and "
                                   "stylistic-only atoms (cue token unchanged).")]
        if cmp:
            tables.append(table(
                "Each class among random subsets of its size (MAE vs all atoms)",
                ["class", "atoms", "class value", *[f"random {q:.0%} quantile" for q in RANDOM_QUANTILES],
                 "random subsets", "percentile of the class"],
                [[_LABELS["content"], n_c, verdict.rel_content, *q_c, n_ctrl_c, pct_c],
                 [_LABELS["style"], n_s, verdict.rel_style, *q_s, n_ctrl_s, pct_s]],
                note=f"{R} random partitions of the {n_c + n_s} classed atoms into {n_c} + {n_s}; percentile = "
                     f"percent of the random subsets with a lower MAE, ties counting half."))
            figures.append(ctx.save_figure(
                _fig_random(cmp, verdict, n_c, n_s), "ablation_random.svg",
                f"Relative MAE change (MAE / MAE(all atoms) - 1) of the head fed random subsets of the classed "
                f"atoms ({R} random partitions into {n_c} + {n_s} atoms), with content only and style only "
                f"marked."))
        ctx.emit(
            id="ablation.reliance",
            title="Ablation test of reliance: the head fed content-only and style-only reconstructions",
            summary=_summary(cfg, acc, verdict, n_img, res["n_tokens"], n_c, n_s, share_c, share_s, cmp, n_unused),
            objectives=["HF-01", "LM-13", "EXP-03"],
            metrics=metrics,
            tables=tables,
            figures=figures,
            method=_method(cfg, k, ctx.seed),
        )

    @staticmethod
    def _per_domain(res, names) -> list[list]:
        rows = []
        for s, dom in enumerate(res["domains"]):
            m = res["domain"] == s
            if not m.any():
                continue
            accs = variant_accuracy({n: res["keypoints"][n][m] for n in names}, res["target"][m],
                                    res["visible"][m], res["size"])
            rows.append([dom, int(m.sum()), *[accs[n].mae_px for n in names]])
        return rows


def random_split_rng(seed: int) -> np.random.Generator:
    """The random partitions' numpy Generator: seeded with ``[seed, RANDOM_SPLIT_STREAM]``."""
    return np.random.default_rng([int(seed), RANDOM_SPLIT_STREAM])


def _summary(cfg, acc, v, n_img, n_tok, n_c, n_s, share_c, share_s, cmp, n_unused) -> str:
    a, c, s, o = (acc[n].mae_px for n in ("all", "content", "style", ORIGINAL))
    head = (f"On {n_img} images of the {cfg.split} split ({n_tok} non-cue patch tokens), the head's keypoint MAE "
            f"is {o:.2f} px with the original tokens and {a:.2f} px with their sparse reconstructions from all "
            f"atoms; from the {n_c} contentful atoms only it is {c:.2f} px ({v.rel_content:+.0%} against all "
            f"atoms) and from the {n_s} stylistic atoms only {s:.2f} px ({v.rel_style:+.0%}). ")
    # the comparison only: whether content-only stays close enough, and style-only loses enough, is the
    # claims file's checks on rel_mae_content / rel_mae_style (evidence/assurance/verdicts.py words the verdict)
    found = {
        "content": f"The content-only reconstruction loses less than the style-only one ({v.rel_content:+.0%} "
                   f"against {v.rel_style:+.0%}).",
        "style": f"The style-only reconstruction loses less than the content-only one ({v.rel_style:+.0%} "
                 f"against {v.rel_content:+.0%}).",
        "tie": "Both reconstructions lose equally.",
    }[v.closer]
    return head + found + _random_sentence(cfg, v, n_c, n_s, cmp, n_unused) + (
        f" Of the coefficient mass sum |x|, {share_c:.0%} falls on contentful and {share_s:.0%} on "
        f"stylistic atoms." if np.isfinite(share_c) else "")


def _random_sentence(cfg, v, n_c, n_s, cmp, n_unused) -> str:
    """The random-partition control as numbers: its spread and each class's place in it (no verdict)."""
    if cmp is None:
        return (" No random-partition control was run (ablation.n_random_splits = 0), so its quantiles and "
                "the classes' percentiles are null.")

    def q(qs) -> str:
        return "/".join(f"{x:+.0%}" for x in qs)

    lv = "/".join(f"{x:.0%}" for x in RANDOM_QUANTILES)
    if cmp.pooled:
        spread = (f" Random subsets of {n_c} of the {n_c + n_s} classed atoms ({cmp.control_content.size}: both "
                  f"parts of {cfg.n_random_splits} random partitions) change the MAE by {q(cmp.q_content)} ({lv} "
                  f"quantiles)")
    else:
        spread = (f" Random subsets of the classes' sizes ({cfg.n_random_splits} random partitions of the "
                  f"{n_c + n_s} classed atoms into {n_c} + {n_s}) change the MAE by {q(cmp.q_content)} at {n_c} "
                  f"atoms and {q(cmp.q_style)} at {n_s} atoms ({lv} quantiles)")
    unused = (f" {n_unused} of the classed atoms are never used by this split's codes; they fall in the random "
              f"parts as in the classes." if n_unused else "")
    return (f"{spread}; {cmp.content_percentile:.1f}% of those of the content class's size have a lower MAE than "
            f"content only ({v.rel_content:+.0%}) and {cmp.style_percentile:.1f}% of those of the style class's "
            f"size a lower MAE than style only ({v.rel_style:+.0%}).{unused}")


def _method(cfg, k, seed) -> str:
    control = (
        f"Control: {cfg.n_random_splits} random partitions (ablation.n_random_splits) of the classed atoms "
        f"(contentful and stylistic, i.e. the atoms used on the content_style stage's stats split; unclassed "
        f"atoms are in neither part, as in the classes) into a part of the contentful class's size and the "
        f"rest, drawn uniformly by a numpy Generator seeded with [run seed {int(seed)}, "
        f"{RANDOM_SPLIT_STREAM:#x}]. "
        f"Each part is fed to the head like a class, on the same images; its logits are computed as the "
        f"sparse product of the codes with W D restricted to the part (equal to the head's forward pass on "
        f"the rebuilt tokens, which the run checks on both classes). A class is placed among the random "
        f"subsets of its own size: the first parts for content and the second for style, or both parts of "
        f"every partition for both classes when the two classes have the same size. Percentile of a class = "
        f"100 x (subsets with a lower relative MAE + half those with an equal one) / subsets; quantiles "
        f"{', '.join(f'{q:g}' for q in RANDOM_QUANTILES)} by linear interpolation between order statistics "
        f"(numpy 'linear'). " if cfg.n_random_splits else
        "No random-partition control (ablation.n_random_splits = 0). ")
    return (f"Patch tokens of the trained backbone on BOGO crops of the {cfg.split} split; every non-cue token coded "
            f"by matching pursuit with k = {k} against the K-SVD dictionary (the coder of the codes stage), then "
            f"rebuilt keeping only the atoms of one class (contentful / stylistic from the content_style stage; "
            f"inactive atoms are in neither class, only in 'all atoms'). The cue token (patch 0) is passed through "
            f"unchanged so that the head still knows which runway to locate. The head (soft-argmax over W z) is "
            f"applied unchanged; nothing is retrained. MAE = mean error over visible keypoints, median = median "
            f"over images of their mean visible-keypoint error, both in crop px. Relative change of a subset = "
            f"its MAE / the all-atoms MAE - 1; the reference is the all-atoms reconstruction, not the original "
            f"tokens, so that the reconstruction error itself is not counted against either class. {control}See "
            f"docs/method.md, head reliance.")


def _fig_bars(names, acc):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    x = np.arange(len(names))
    mae = [acc[n].mae_px for n in names]
    med = [acc[n].median_px for n in names]
    ax.bar(x - 0.2, mae, 0.4, label="MAE", color="C0")
    ax.bar(x + 0.2, med, 0.4, label="median", color="C1")
    for xi, m in zip(x, mae):
        ax.annotate(f"{m:.1f}", (xi - 0.2, m), ha="center", va="bottom", fontsize=7)
    ax.axhline(acc["all"].mae_px, color="k", ls="--", lw=0.8, label="MAE, all atoms")
    ax.set_xticks(x, [_LABELS[n].replace(" only", "\nonly") for n in names], fontsize=8)
    ax.set_ylabel("keypoint error (crop px)")
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    return fig


def _fig_random(cmp, v, n_c, n_s):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 3.0))
    # equal class sizes share one control (both parts of every partition); otherwise the style-sized
    # subsets are drawn as an outline over the content-sized ones
    ctrls = [(cmp.control_content, f"random subsets of {n_c} atoms" + (" (both parts)" if cmp.pooled else ""),
              "stepfilled")]
    if not cmp.pooled:
        ctrls.append((cmp.control_style, f"random subsets of {n_s} atoms", "step"))
    bins = np.histogram_bin_edges(np.concatenate([c for c, _, _ in ctrls] + [[v.rel_content, v.rel_style]]), 30)
    for c, label, kind in ctrls:
        ax.hist(c, bins=bins, color="0.6", edgecolor="0.25", label=label, histtype=kind)
    for x, label, colour in ((v.rel_content, f"content only (percentile {cmp.content_percentile:.1f})", "C0"),
                             (v.rel_style, f"style only (percentile {cmp.style_percentile:.1f})", "C3")):
        ax.axvline(x, color=colour, lw=1.6, label=label)
    for x in cmp.q_content:
        ax.axvline(x, color="0.3", ls=":", lw=0.8)
    ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda x, _: f"{x:+.0%}"))
    ax.set_xlabel("MAE / MAE(all atoms) - 1  (dotted: 5 / 50 / 95 % quantiles" +
                  (")" if cmp.pooled else f", {n_c}-atom subsets)"))
    ax.set_ylabel("random subsets")
    ax.legend(fontsize=7)
    ax.grid(axis="x", alpha=0.3)
    return fig
