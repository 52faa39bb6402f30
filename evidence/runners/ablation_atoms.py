"""Item ``ablation.atoms`` of the ``ablation`` runner: the causal effect of single atoms on keypoint error.

The reliance score ``||W d_j|| E|x_j|`` of the ``reliance`` stage is a proxy for how much
the head depends on atom j. Here it is tested atom by atom on the ablation stage's own
coded tokens: the ``ablation.n_causal_atoms`` atoms with the highest score, and as many
seeded random other classed atoms (the control), are each (a) removed from every code and
(b) scrubbed: their coefficient in every non-cue token of an image of domain s is replaced
by their mean coefficient over the domain other than s where they are least active, from
the codes stage's stored codes of its statistics split. The change in mean visible-keypoint
error against the all-atom reconstruction, per corner and overall, with a bootstrap
interval over images (or poses, scenarios: ``ablation.resample``), is the effect. The item
reports the rank correlation of score and effect and the content share of the positive
effects beside that of the score over the same atoms; what correlation is enough is the
claims file's. Numerics: :mod:`evidence.analysis.causal`. No runner is registered here.

Artifact: ``ablation_atoms.npz``, owned by :mod:`evidence.artifacts.causal_effects` (its writer and
checked reader; the arrays are listed there).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..analysis.ablation import linear_head_keypoints
from ..analysis.causal import (CausalEffects, causal_effects, control_atoms, corner_errors, domain_mean_coefficients,
                               positive_share, removal_masks, replaced_atom_keypoints, scrub_reference_domains,
                               spearman, top_atoms)
from ..analysis.pooling import CUE_PATCH
from ..artifacts.causal_effects import CausalEffectsFile, write_causal_effects
from ..errors import UserError
from .base import metric, pyplot, table
from .image_resampling import bootstrap_rng, resample_description

#: second seed words of the control atoms' and the bootstrap's Generators, [run.seed, this]
CONTROL_ATOM_STREAM = 0x43415553
ATOM_BOOTSTRAP_STREAM = 0x43424F54

ITEM = "ablation.atoms"
EMITS = ("effect_spearman_with_score", "scrub_spearman_with_score", "effect_top_atom_px",
         "effect_top_atom_ci_low", "effect_top_atom_ci_high", "effect_median_random_px", "effect_content_share",
         "score_content_share_measured", "n_causal_atoms", "n_random_atoms", "top_atom", "n_images",
         "n_resamples")
_COLOURS = {"contentful": "C0", "stylistic": "C1", "inactive": "0.5"}


class AtomPlan(NamedTuple):
    """The atoms measured and how each is scrubbed.

    atoms [V] int64: the top atoms by score (highest first), then the control atoms
    (ascending); random [V] bool: a control atom; scores [K]: the reliance score of every
    atom; rank [K] int64: 1 for the highest score; scrub_values [V, S]: the coefficient an
    atom is given in images of domain s; scrub_reference [V, S] int64: the domain it comes
    from; domains [S]: domain names; stats_split: the split the means were taken on.
    """

    atoms: np.ndarray
    random: np.ndarray
    scores: np.ndarray
    rank: np.ndarray
    scrub_values: np.ndarray
    scrub_reference: np.ndarray
    domains: list
    stats_split: str


def plan_atoms(ctx, n: int, classes, domains: list) -> AtomPlan:
    """Top-``n`` atoms by the reliance score, ``n`` control atoms and their scrubbing values, from the stages."""
    from ..analysis.reliance import reliance_scores
    from ..artifacts.codes import read_codes
    from .reliance_inputs import read_reliance_inputs

    # the reliance stage's score, from its own inputs and function (no owner reads reliance.npz yet)
    W, D, stats, _ = read_reliance_inputs(ctx)
    scores = reliance_scores(W, D, stats.mean_abs())
    K = scores.size
    top = top_atoms(scores, n)
    picked = np.zeros(K, bool)
    picked[top] = True
    ctrl = control_atoms(classes.active, picked, top.size, np.random.default_rng([int(ctx.seed), CONTROL_ATOM_STREAM]))
    atoms = np.concatenate([top, ctrl])
    rank = np.empty(K, np.int64)
    rank[np.argsort(-scores, kind="stable")] = np.arange(1, K + 1)

    codes = read_codes(ctx.upstream("codes"))
    if [str(s) for s in codes.domains] != [str(s) for s in domains]:
        raise UserError(f"ablation.n_causal_atoms: the codes stage lists domains {codes.domains.tolist()}, the "
                        f"ablation split {list(domains)}: re-run the codes stage on this dataset")
    if len(domains) < 2:
        raise UserError(f"ablation.n_causal_atoms: scrubbing replaces an atom's coefficient by its mean over "
                        f"another domain, and the dataset has {len(domains)}; set ablation.n_causal_atoms: 0")
    tok = codes.image_mask(stats.stats_split)[codes.image]
    mean, rate = domain_mean_coefficients(codes.idx[tok], codes.val[tok], codes.image_domain[codes.image[tok]].astype(
        np.int64), K, len(domains))
    ref = scrub_reference_domains(rate)[atoms]  # [V, S]
    values = np.where(ref >= 0, mean[atoms[:, None], np.maximum(ref, 0)], 0.0)
    return AtomPlan(atoms, np.arange(atoms.size) >= top.size, scores, rank, values, ref, list(domains),
                    stats.stats_split)


class AtomEffects:
    """Per-image, per-corner errors of every atom's removal and scrubbing, accumulated batch by batch."""

    def __init__(self, plan: AtomPlan, n_atoms: int):
        self.plan = plan
        # row 0 keeps every atom: the reference, and a check of this path against the head's forward pass
        self.masks = np.vstack([np.ones((1, n_atoms), bool), removal_masks(n_atoms, plan.atoms)])
        self.ref, self.removal, self.scrub = [], [], []

    def add(self, patches, idx, val, D, W, readout, domain, target, visible, size) -> None:
        """One batch: ``patches`` [B, N, d], its non-cue codes, ``domain`` [B] int, targets and visibility."""
        kp = linear_head_keypoints(patches, idx, val, D, self.masks, W, readout, cue_patch=CUE_PATCH)
        err = corner_errors(kp, target, visible, size)
        self.ref.append(err[0])
        self.removal.append(err[1:])
        kp_s = replaced_atom_keypoints(patches, idx, val, D, W, self.plan.atoms, self.plan.scrub_values[:, domain],
                                       readout, cue_patch=CUE_PATCH)
        self.scrub.append(corner_errors(kp_s, target, visible, size))

    def errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(reference [M, n_kp], removal [V, M, n_kp], scrub [V, M, n_kp]) errors in px, 0 where not visible."""
        return np.concatenate(self.ref), np.concatenate(self.removal, axis=1), np.concatenate(self.scrub, axis=1)


def bootstrap_weights(cfg, samples, domain: np.ndarray, n_domains: int, seed: int) -> np.ndarray:
    """Bootstrap multiplicities [R, M] of the evaluated images: within domains, or whole poses / scenarios."""
    from ..analysis.resampling import resample_weights
    from ..data.groups import dependence_groups

    clusters = None if cfg.resample == "images" else dependence_groups(samples, cfg.resample)
    return resample_weights(domain, n_domains, cfg.n_bootstrap, bootstrap_rng(seed, ATOM_BOOTSTRAP_STREAM), clusters)


def report_atoms(ctx, cfg, res: dict, mae_forward: float, plan: AtomPlan, classes) -> None:
    """Effects and intervals from the errors accumulated in ``res["atoms"]``, then :func:`emit_atoms`.

    ``res``: the ablation runner's evaluation (``atoms``, ``visible``, ``domain``, ``domains``,
    ``samples``); ``mae_forward``: the all-atom MAE of the head's own forward pass, in px.
    """
    from ..data.lard import CORNER_NAMES

    ref, removal, scrub = res["atoms"].errors()
    vis = res["visible"]
    mae = float(ref.sum() / vis.sum())
    if not np.isclose(mae, mae_forward, rtol=1e-5, atol=0):
        raise RuntimeError(f"ablation: the batched per-atom path gives MAE {mae:.6g} px for all atoms where the "
                           f"head's forward pass gives {mae_forward:.6g} px; it assumes head(tokens) = "
                           f"soft_argmax(tokens @ W.T)")
    w = bootstrap_weights(cfg, res["samples"], res["domain"], len(res["domains"]), ctx.seed)
    eff = [causal_effects(e, ref, vis, w, cfg.level) for e in (removal, scrub)]
    n_kp = vis.shape[1]
    corners = CORNER_NAMES if n_kp == len(CORNER_NAMES) else tuple(f"keypoint {i}" for i in range(n_kp))
    emit_atoms(ctx, cfg, plan, classes, *eff, int(vis.shape[0]), mae, corners)


def emit_atoms(ctx, cfg, plan: AtomPlan, classes, removal: CausalEffects, scrub: CausalEffects, n_images: int,
               mae_all: float, corner_names) -> None:
    """Save ``ablation_atoms.npz`` and emit item ``ablation.atoms`` (numbers and method, no verdict)."""
    a, rnd = plan.atoms, plan.random
    s = plan.scores[a]
    cls = np.where(classes.contentful[a], "contentful", np.where(classes.stylistic[a], "stylistic", "inactive"))
    n_top, n_rand = int((~rnd).sum()), int(rnd.sum())
    rho = spearman(s, removal.effect)
    rho_s = spearman(s, scrub.effect)
    eff_share = positive_share(removal.effect, classes.contentful[a])
    score_share = float(s[classes.contentful[a]].sum() / s.sum()) if s.sum() > 0 else float("nan")
    top_eff, top_ci = (removal.effect[0], removal.ci[0]) if n_top else (np.nan, np.full(2, np.nan))
    med_rand = float(np.median(removal.effect[rnd])) if n_rand else float("nan")
    write_causal_effects(ctx.out_dir, CausalEffectsFile(
        atoms=a, random=rnd, scores=plan.scores, removal_effect=removal.effect, removal_ci=removal.ci,
        removal_per_corner=removal.per_corner, removal_samples=removal.samples, scrub_effect=scrub.effect,
        scrub_ci=scrub.ci, scrub_per_corner=scrub.per_corner, scrub_samples=scrub.samples,
        scrub_values=plan.scrub_values, scrub_reference=plan.scrub_reference))
    R = int(removal.samples.shape[0])
    lv = f"{removal.level:.0%}"
    metrics = {
        "effect_spearman_with_score": metric(rho, "", None, f"Spearman rank correlation of the reliance score and "
                                             f"the removal effect over the {a.size} atoms measured"),
        "scrub_spearman_with_score": metric(rho_s, "", None, "Spearman rank correlation of the reliance score and "
                                            "the scrubbing effect over the same atoms"),
        "effect_top_atom_px": metric(top_eff, "px", None, "change in keypoint MAE when the atom with the highest "
                                     "score is removed (vs the all-atom reconstruction)"),
        "effect_top_atom_ci_low": metric(top_ci[0], "px", None, f"{lv} bootstrap interval of effect_top_atom_px, low"),
        "effect_top_atom_ci_high": metric(top_ci[1], "px", None, f"{lv} bootstrap interval of effect_top_atom_px, "
                                                                 f"high"),
        "effect_median_random_px": metric(med_rand, "px", None, "median removal effect over the random control atoms"),
        "effect_content_share": metric(eff_share, "", None, "share of the positive removal effects (sum over the "
                                       "atoms measured) that falls on contentful atoms"),
        "score_content_share_measured": metric(score_share, "", None, "share of the reliance score summed over the "
                                               "same atoms that falls on contentful atoms"),
        "n_causal_atoms": metric(n_top, "atoms", description="top atoms by reliance score measured"),
        "n_random_atoms": metric(n_rand, "atoms", description="random control atoms measured"),
        "top_atom": metric(int(a[0]) if n_top else None, "atom id", description="the atom with the highest score"),
        "n_images": metric(n_images, "images"),
        "n_resamples": metric(R, "resamples"),
    }
    rows = []
    for v in range(a.size):
        refs = sorted({plan.domains[r] for r in plan.scrub_reference[v] if r >= 0})
        rows.append([int(a[v]), cls[v], "random" if rnd[v] else "top", int(plan.rank[a[v]]), float(s[v]),
                     removal.effect[v], removal.ci[v, 0], removal.ci[v, 1], scrub.effect[v], scrub.ci[v, 0],
                     scrub.ci[v, 1], ", ".join(refs), *removal.per_corner[v]])
    tables = [table("Causal effect of single atoms (removal and scrubbing) against their reliance score",
                    ["atom", "class", "selected as", "score rank", "score", "removal effect px", f"removal {lv} low",
                     f"removal {lv} high", "scrub effect px", f"scrub {lv} low", f"scrub {lv} high",
                     "scrub reference domains", *[f"removal {c} px" for c in corner_names]], rows,
                    note=f"Effect = keypoint MAE of the head with the atom removed (or scrubbed) minus the MAE of "
                         f"the all-atom reconstruction ({mae_all:.3f} px), over the visible keypoints of {n_images} "
                         f"images; intervals from {R} bootstrap resamples; per-corner columns are the removal "
                         f"effect over that corner's visible keypoints.")]
    figures = [ctx.save_figure(_fig_effects(s, removal, cls, rnd), "ablation_atoms.svg",
                               f"Change in keypoint MAE (crop px) when one atom is removed from the codes, against "
                               f"its reliance score (log scale): the top {n_top} atoms by score and {n_rand} random "
                               f"control atoms (open markers), coloured by class, with {lv} bootstrap intervals.")]
    ctx.emit(id=ITEM, title="Per-atom causal effects: removing or scrubbing one atom, against its reliance score",
             summary=_summary(cfg, plan, n_top, n_rand, n_images, rho, rho_s, top_eff, top_ci, med_rand, eff_share,
                              score_share, lv),
             objectives=["HF-01", "LM-13", "EXP-03"], metrics=metrics, tables=tables, figures=figures,
             method=_method(cfg, plan, ctx.seed, removal.level))


def _summary(cfg, plan, n_top, n_rand, n_img, rho, rho_s, top_eff, top_ci, med_rand, eff_share, score_share,
             lv) -> str:
    top = (f"Removing the atom with the highest score (atom {int(plan.atoms[0])}) changes the keypoint MAE by "
           f"{top_eff:+.3f} px ({lv} interval {top_ci[0]:+.3f} to {top_ci[1]:+.3f})" if n_top else "")
    rand = f"; the median random atom by {med_rand:+.3f} px" if n_rand else "; no random control atom was left"
    share = (f" Of the positive removal effects, {eff_share:.0%} fall on contentful atoms; of the score summed over "
             f"the same atoms, {score_share:.0%}." if np.isfinite(eff_share) and np.isfinite(score_share) else
             " No removal effect is positive, so their content share is null.")
    return (f"On {n_img} images of the {cfg.split} split, each of the {n_top} atoms with the highest reliance score "
            f"and {n_rand} random other classed atoms was removed from the codes, and scrubbed, one at a time. "
            f"Spearman's rank correlation between the score and the removal effect is {rho:.2f} (scrubbing: "
            f"{rho_s:.2f}). {top}{rand}.{share}")


def _method(cfg, plan, seed, level) -> str:
    return (f"Atoms: the {cfg.n_causal_atoms} (ablation.n_causal_atoms) highest reliance scores ||W d_j|| E|x_j| "
            f"(the reliance stage's score, from the head, the dictionary and the codes stage's statistics of split "
            f"{plan.stats_split!r}; ties broken by the lower atom id), and as many other classed atoms (contentful "
            f"or stylistic) drawn uniformly without replacement by a numpy Generator seeded with [run seed "
            f"{int(seed)}, {CONTROL_ATOM_STREAM:#x}]. Removal: the atom's coefficient set to 0 in every code of the "
            f"split's non-cue tokens (matching pursuit with the dictionary's k, as for the class ablation). "
            f"Scrubbing: in every non-cue token of an image of domain s the atom's coefficient is replaced by its "
            f"mean coefficient (signed, tokens not using it counting 0) over all tokens of the reference domain on "
            f"the codes stage's stored codes of split {plan.stats_split!r}, the reference being the domain other "
            f"than s where the atom is least often active (ties: the first in the dataset's domain order). The head "
            f"(soft-argmax over W z) is fed the rebuilt tokens through its logits, the sparse product of the codes "
            f"with W D (checked against the head's forward pass on the all-atom reconstruction); the cue token is "
            f"unchanged. Effect = keypoint MAE with the intervention minus the MAE of the all-atom reconstruction, "
            f"over visible keypoints in crop px, per corner and overall. Interval: {level:.0%} percentile interval "
            f"over {cfg.n_bootstrap} bootstrap resamples (ablation.n_bootstrap) {resample_description(cfg.resample)}, "
            f"a numpy Generator seeded with [run seed {int(seed)}, {ATOM_BOOTSTRAP_STREAM:#x}]. Rank correlation: "
            f"Spearman (Pearson's r of mid-ranks) of score and effect over every atom measured. Content share of "
            f"the effects: the contentful atoms' part of the sum of the positive removal effects; beside it the "
            f"contentful atoms' part of the score summed over the same atoms. "
            f"See docs/method.md, Reliance ablation.")


def _fig_effects(scores, removal: CausalEffects, cls, rnd):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ok = scores > 0  # log-x: an atom with score 0 has no place on the axis
    for name, colour in _COLOURS.items():
        for is_rand, face in ((False, colour), (True, "none")):
            m = ok & (cls == name) & (rnd == is_rand)
            if not m.any():
                continue
            err = np.abs(removal.ci[m] - removal.effect[m, None]).T
            ax.errorbar(scores[m], removal.effect[m], yerr=np.where(np.isfinite(err), err, 0), fmt="o", ms=4,
                        mfc=face, mec=colour, ecolor=colour, elinewidth=0.6, capsize=0,
                        label=f"{name}, {'random control' if is_rand else 'top by score'}")
    ax.set_xscale("log")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("reliance score ||W d_j|| E|x_j| (log scale)")
    ax.set_ylabel("MAE change when removed (crop px)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return fig
