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
The numerics are :mod:`evidence.analysis.ablation`.

Artifacts: ``ablation.npz`` (keypoints of every variant [M, 4, 2], ``target``,
``visible``, ``domain``, ``variants``), ``ablation.json`` (the accuracy table and the
relative changes). Item ``ablation.reliance``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..analysis.ablation import ORIGINAL, ablation_keypoints, ablation_verdict, non_cue_patches, variant_accuracy
from ..analysis.pooling import CUE_PATCH
from ..artifacts.classes import read_classes
from ..artifacts.dictionary import read_dictionary
from ..errors import UserError
from ..sections import config_section
from .base import Runner, metric, pyplot, register, table, threshold_key_removed

#: variant name -> its label in tables and figures
_VARIANTS = {"all": "all atoms", "content": "contentful atoms only", "style": "stylistic atoms only"}
_LABELS = {ORIGINAL: "original tokens", **_VARIANTS}


@config_section("ablation")
@dataclass
class AblationConfig:
    split: str = field(default="test", metadata={"help": "split whose BOGO crops are evaluated"})
    batch_size: int = field(default=64, metadata={"min": 1, "max": 65_536, "help": "images per forward pass"})
    max_images: int = field(default=0, metadata={"min": 0, "max": 100_000_000,
                                                 "help": "cap on images (evenly spaced; 0 = all)"})

    #: how much MAE a subset may lose is a claim's check (CLM-REL), never the runner's (evidence.config)
    REMOVED_KEYS = {"tolerance": threshold_key_removed("ablation.reliance.rel_mae_content (and rel_mae_style)")}


@register
class AblationRunner(Runner):
    name = "ablation"
    version = "1"
    requires = ("data", "training", "ksvd", "content_style")
    extra_sections = ("ksvd",)
    description = "ablation test of reliance: head fed content-only / style-only sparse reconstructions"
    config_class = AblationConfig
    emits = {"ablation.reliance": (
        "mae_px_original", "mae_px_all", "mae_px_content", "mae_px_style",
        "median_px_original", "median_px_all", "median_px_content", "median_px_style",
        "rel_mae_content", "rel_mae_style", "coef_share_content", "coef_share_style",
        "n_images", "n_tokens", "n_keypoints", "n_atoms_content", "n_atoms_style", "nnz")}

    def run(self, ctx) -> None:
        cfg: AblationConfig = ctx.section
        k = int(ctx.config.ksvd.nnz)
        D = read_dictionary(ctx.upstream("ksvd"))
        classes = read_classes(ctx.upstream("content_style"))
        if classes.n_atoms != D.shape[1]:
            raise UserError(f"stage 'content_style' classifies {classes.n_atoms} atoms but the 'ksvd' dictionary "
                            f"has {D.shape[1]}: re-run content_style on this dictionary")
        masks = {"all": np.ones(D.shape[1], bool), "content": classes.contentful, "style": classes.stylistic}
        res = self._evaluate(ctx, cfg, D, masks, k)
        acc = variant_accuracy(res["keypoints"], res["target"], res["visible"], res["size"])
        if not np.isfinite(acc["all"].mae_px) or acc["all"].mae_px <= 0:
            raise UserError(f"ablation.split: split {cfg.split!r} has no visible keypoint to score "
                            f"(or a perfect all-atom reconstruction error of 0)")
        # only the relative changes and which subset is closer are used: "close enough" is the claims file's
        verdict = ablation_verdict(acc["all"].mae_px, acc["content"].mae_px, acc["style"].mae_px)
        self._report(ctx, cfg, res, acc, verdict, classes, k)

    def _evaluate(self, ctx, cfg: AblationConfig, D: np.ndarray, masks: dict, k: int) -> dict:
        """Keypoints of every variant over the chosen images, with targets, visibility and domains."""
        import torch

        from ..data.dataset import stage_crop_dataset
        from ..model import load_trained
        from ..sparse import sparse_encode

        model, _ = load_trained(ctx.upstream("training") / "model.pt", map_location=ctx.device)
        model.to(ctx.device).eval()
        ds = stage_crop_dataset(ctx.upstream("data"), cfg.split, mode="bogo")
        if len(ds) == 0:
            raise UserError(f"ablation.split: split {cfg.split!r} has no images")
        # a cap takes evenly spaced images: CSVs are often grouped by domain
        chosen = (np.arange(len(ds)) if cfg.max_images == 0 or cfg.max_images >= len(ds) else
                  np.unique(np.linspace(0, len(ds) - 1, cfg.max_images).round().astype(int)))

        def head(tokens: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return model.head(torch.from_numpy(tokens).to(ctx.device))[0].float().cpu().numpy()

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
            idx, val = sparse_encode(Z, D, k, ctx.config.ksvd.coder)  # the coder of the codes stage
            a = np.abs(val.astype(np.float64))
            coef += [a[masks["content"][idx]].sum(), a[masks["style"][idx]].sum(), a.sum()]
            n_tokens += Z.shape[0]
            for name, kp in ablation_keypoints(patches, idx, val, D, masks, head, cue_patch=CUE_PATCH).items():
                kps.setdefault(name, []).append(kp)
            target.append(np.stack([b["keypoints"].numpy() for b in batch]))
            visible.append(np.stack([b["visibility"].numpy() for b in batch]))
            domain.append(np.array([int(b["domain"]) for b in batch], dtype=np.int64))
        return {"keypoints": {n: np.concatenate(v) for n, v in kps.items()}, "target": np.concatenate(target),
                "visible": np.concatenate(visible).astype(bool), "domain": np.concatenate(domain),
                "domains": list(ds.domains), "size": int(ds.size), "n_tokens": n_tokens,
                "coef_share": coef[:2] / coef[2] if coef[2] > 0 else np.full(2, np.nan)}

    def _report(self, ctx, cfg, res, acc, verdict, classes, k) -> None:
        kp, names = res["keypoints"], list(res["keypoints"])
        n_img = int(res["target"].shape[0])
        ctx.save_npz("ablation.npz", **{f"keypoints_{n}": kp[n] for n in names}, target=res["target"],
                     visible=res["visible"], domain=res["domain"], variants=np.array(names))
        rows = [[_LABELS[n], acc[n].mae_px, acc[n].median_px,
                 "-" if n == ORIGINAL else acc[n].mae_px / acc["all"].mae_px - 1, acc[n].n_keypoints]
                for n in names]
        dom_rows = self._per_domain(res, names)
        ctx.save_json("ablation.json", {"split": cfg.split, "n_images": n_img, "nnz": k,
                                        "relative": {"rel_mae_content": verdict.rel_content,
                                                     "rel_mae_style": verdict.rel_style, "closer": verdict.closer},
                                        "accuracy": {n: acc[n]._asdict() for n in names}})
        share_c, share_s = (float(v) for v in res["coef_share"])
        n_c, n_s = int(classes.contentful.sum()), int(classes.stylistic.sum())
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
        }
        fig = _fig_bars(names, acc)
        ctx.emit(
            id="ablation.reliance",
            title="Ablation test of reliance: the head fed content-only and style-only reconstructions",
            summary=_summary(cfg, acc, verdict, n_img, res["n_tokens"], n_c, n_s, share_c, share_s),
            objectives=["HF-01", "LM-13", "EXP-03"],
            metrics=metrics,
            tables=[table("Keypoint accuracy per token variant",
                          ["tokens fed to the head", "MAE px", "median px", "MAE vs all atoms", "keypoints scored"],
                          rows, note=f"{n_img} images of split {cfg.split!r}; errors in crop px over visible "
                                     f"keypoints; 'MAE vs all atoms' = MAE / MAE(all atoms) - 1."),
                    table("MAE px per domain and variant", ["domain", "images", *[_LABELS[n] for n in names]],
                          dom_rows)],
            figures=[ctx.save_figure(fig, "ablation_mae.svg",
                                     "Keypoint MAE and median error (crop px) with the original patch tokens and "
                                     "with their sparse reconstructions from all, contentful-only and "
                                     "stylistic-only atoms (cue token unchanged).")],
            method=_method(cfg, k),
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


def _summary(cfg, acc, v, n_img, n_tok, n_c, n_s, share_c, share_s) -> str:
    a, c, s, o = (acc[n].mae_px for n in ("all", "content", "style", ORIGINAL))
    head = (f"On {n_img} images of the {cfg.split} split ({n_tok} non-cue patch tokens), the head's keypoint MAE "
            f"is {o:.2f} px with the original tokens and {a:.2f} px with their sparse reconstructions from all "
            f"atoms; from the {n_c} contentful atoms only it is {c:.2f} px ({v.rel_content:+.0%} against all "
            f"atoms) and from the {n_s} stylistic atoms only {s:.2f} px ({v.rel_style:+.0%}). ")
    # the comparison only: whether content-only stays close enough, and style-only loses enough, is the
    # claims file's checks on rel_mae_content / rel_mae_style (evidence/verdicts.py words the verdict)
    found = {
        "content": f"The content-only reconstruction loses less than the style-only one ({v.rel_content:+.0%} "
                   f"against {v.rel_style:+.0%}).",
        "style": f"The style-only reconstruction loses less than the content-only one ({v.rel_style:+.0%} "
                 f"against {v.rel_content:+.0%}).",
        "tie": "Both reconstructions lose equally.",
    }[v.closer]
    mass = (f" Of the coefficient mass sum |x|, {share_c:.0%} falls on contentful and {share_s:.0%} on "
            f"stylistic atoms." if np.isfinite(share_c) else "")
    return head + found + mass


def _method(cfg, k) -> str:
    return (f"Patch tokens of the trained backbone on BOGO crops of the {cfg.split} split; every non-cue token coded "
            f"by matching pursuit with k = {k} against the K-SVD dictionary (the coder of the codes stage), then "
            f"rebuilt keeping only the atoms of one class (contentful / stylistic from the content_style stage; "
            f"inactive atoms are in neither class, only in 'all atoms'). The cue token (patch 0) is passed through "
            f"unchanged so that the head still knows which runway to locate. The head (soft-argmax over W z) is "
            f"applied unchanged; nothing is retrained. MAE = mean error over visible keypoints, median = median "
            f"over images of their mean visible-keypoint error, both in crop px. Relative change of a subset = "
            f"its MAE / the all-atoms MAE - 1; the reference is the all-atoms reconstruction, not the original "
            f"tokens, so that the reconstruction error itself is not counted against either class. See "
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
