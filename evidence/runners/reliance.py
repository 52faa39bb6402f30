"""``reliance`` runner: how much of the keypoint head's reliance falls on contentful atoms.

Reads the head ``W`` [4, d] of the trained model (``training``), the dictionary ``D``
[d, K] (``ksvd``), the per-atom mean |x_j| over the statistics split and the stored
codes (``codes``), and the atom classes (``content_style``). Atom j's reliance score is
``||W d_j||_2 * E|x_j|`` and the content share is the contentful atoms' part of the total
(docs/method.md, "Head reliance"). The share's interval resamples the images (or
whole groups of them, ``resample``) and recomputes the content/style split in every
resample. The share is set against what random class labels of the same sizes would
give (closed-form mean and sd, a seeded permutation p-value), against the share with
one top atom's class flipped, and its bootstrap distribution is kept and drawn.

Artifacts: ``reliance.npz`` (scores, norms, mean |x|, rank order, cumulative share,
bootstrap shares, permuted shares, the flipped-class shares of the top atoms and their
class in every resample). Evidence item ``reliance.split``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np

from ..artifacts.classes import AtomClasses
from ..artifacts.codes import AtomStats, read_codes
from ..errors import ArtifactError
from ..sections import config_section
from .base import Runner, metric, pyplot, register, table, threshold_key_removed
from .image_resampling import bootstrap_rng, check_consistent, image_clusters, per_image_tables, resample_description
from .reliance_inputs import read_reliance_inputs

if TYPE_CHECKING:
    from ..analysis.reliance import PermutationTest

_COLOURS = {"contentful": "C0", "stylistic": "C1", "inactive": "0.6"}


@config_section("reliance")
@dataclass
class RelianceConfig:
    n_bootstrap: int = field(default=200, metadata={"min": 1, "max": 100_000,
                                                    "help": "bootstrap resamples (B) of the resample unit"})
    seed_offset: int = field(default=2, metadata={"min": 0, "max": 2**31 - 1,
                                                  "help": "bootstrap stream: numpy Generator seeded with "
                                                          "[run.seed, seed_offset]"})
    level: float = field(default=0.95, metadata={"gt": 0, "lt": 1, "help": "level of the percentile interval"})
    resample: Literal["images", "pose", "scenario"] = field(default="images", metadata={
        "help": "bootstrap unit (see content_style.resample)"})
    top_n: int = field(default=20, metadata={"min": 1, "max": 100_000, "help": "atoms in the top-atoms table"})
    n_permutations: int = field(default=9999, metadata={
        "min": 1, "max": 1_000_000,
        "help": "random class assignments (same class sizes, over the active atoms) behind the share's "
                "permutation p-value; p resolves to 1 / (1 + n_permutations)"})
    permutation_seed_offset: int = field(default=3, metadata={"min": 0, "max": 2**31 - 1,
                                                              "help": "permutation stream: numpy Generator seeded "
                                                                      "with [run.seed, permutation_seed_offset]"})
    flip_top_n: int = field(default=10, metadata={"min": 1, "max": 100_000,
                                                  "help": "top atoms by score whose class is flipped one at a "
                                                          "time (the share's leave-one-atom-out range)"})

    #: a threshold on the content share is a claim's check, never the runner's (evidence.config)
    REMOVED_KEYS = {"share_required": threshold_key_removed("reliance.split.content_share")}


@register
class RelianceRunner(Runner):
    name = "reliance"
    version = "1"
    requires = ("data", "training", "ksvd", "codes", "content_style")
    description = "head reliance per atom (||W d_j|| E|x_j|) and the share carried by contentful atoms"
    config_class = RelianceConfig
    emits = {"reliance.split": (
        "content_share", "content_share_ci_low", "content_share_ci_high", "content_share_fixed_split_ci_low",
        "content_share_fixed_split_ci_high", "style_share", "n_contentful", "n_stylistic", "n_inactive",
        "top_atom_share", "n_atoms_half", "n_atoms_90", "n_resamples", "n_images", "n_tokens",
        "content_share_null_mean", "content_share_null_sd", "content_share_p", "n_permutations", "top_atom",
        "top_atom_agreement", "top_atom_content_fraction", "content_share_loo_min", "content_share_loo_max",
        "n_loo_atoms", "bootstrap_frac_below_midpoint", "bootstrap_largest_gap")}

    def run(self, ctx) -> None:
        from ..analysis.reliance import (bootstrap_content_share, content_share, content_share_null_mean,
                                         content_share_null_sd, content_share_permutation_test, cumulative_reliance,
                                         flipped_shares, head_norms, reliance_scores, sample_spread)

        cfg: RelianceConfig = ctx.section
        codes_dir = ctx.upstream("codes")
        W, D, stats, classes = read_reliance_inputs(ctx)
        if stats.n_tokens.sum() == 0:
            raise ArtifactError(f"{codes_dir}: the statistics split {stats.stats_split!r} has no tokens")
        mean_abs = stats.mean_abs()
        norms = head_norms(W, D)
        scores = reliance_scores(W, D, mean_abs)
        share = content_share(scores, classes.contentful)
        order, cum = cumulative_reliance(scores)
        # the CV split classifies the active atoms only, so the null shuffles the labels over them
        null = Null(content_share_null_mean(scores, classes.contentful, classes.active),
                    content_share_null_sd(scores, classes.contentful, classes.active),
                    content_share_permutation_test(scores, classes.contentful, classes.active,
                                                   n_permutations=cfg.n_permutations,
                                                   seed=bootstrap_rng(ctx.seed, cfg.permutation_seed_offset)))
        flips = flipped_shares(scores, classes.contentful, classes.active, cfg.flip_top_n)

        codes = read_codes(codes_dir)
        tables = per_image_tables(codes, stats.stats_split)
        check_consistent(stats, codes, tables, str(codes_dir))
        ctx.log(f"content share {share:.4f}; bootstrap B={cfg.n_bootstrap} over {tables.images.size} images")
        common = dict(B=cfg.n_bootstrap, level=cfg.level, clusters=image_clusters(ctx, codes, tables, cfg.resample))
        boot = bootstrap_content_share(tables.abs_sums, tables.n_patches, tables.domain, norms,
                                       counts=tables.counts, seed=bootstrap_rng(ctx.seed, cfg.seed_offset),
                                       track=flips.atoms, **common)
        # same resamples (same seed), split held fixed: separates the split's fragility from E|x|'s noise
        fixed = bootstrap_content_share(tables.abs_sums, tables.n_patches, tables.domain, norms,
                                        contentful=classes.contentful,
                                        seed=bootstrap_rng(ctx.seed, cfg.seed_offset), **common)
        ctx.save_npz("reliance.npz", scores=scores, norms=norms, mean_abs=mean_abs, order=order, cumulative=cum,
                     bootstrap_shares=boot.samples, bootstrap_shares_fixed_split=fixed.samples,
                     permutation_shares=null.test.samples, flip_atoms=flips.atoms, flip_shares=flips.flipped,
                     bootstrap_flip_atoms_contentful=boot.tracked)
        _emit(ctx, cfg, classes, stats, scores, norms, mean_abs, share, order, cum, boot, fixed, null, flips,
              sample_spread(boot.samples))


class Null(NamedTuple):
    """The content share under random class labels: closed-form mean and sd, and the permutation test."""

    mean: float
    sd: float
    test: PermutationTest


def _emit(ctx, cfg: RelianceConfig, c: AtomClasses, stats: AtomStats, scores, norms, mean_abs, share, order, cum,
          boot, fixed, null: Null, flips, spread) -> None:
    K = scores.size
    total = float(scores.sum())
    labels = c.labels()
    n_img, n_tok = int(stats.n_images.sum()), int(stats.n_tokens.sum())
    n_half = int(np.searchsorted(cum, 0.5 - 1e-12) + 1)
    n_90 = int(np.searchsorted(cum, 0.9 - 1e-12) + 1)
    pct = f"{cfg.level:.0%}"

    class_rows = []
    for name, mask, lo, hi in (("contentful", c.contentful, boot.low, boot.high),
                               ("stylistic", c.stylistic, 1 - boot.high, 1 - boot.low),
                               ("inactive", c.inactive, None, None)):
        n = int(mask.sum())
        class_rows.append([name, n, float(scores[mask].sum() / total), lo, hi,
                           float(scores[mask].mean()) if n else None])
    class_rows.append(["all", K, 1.0, None, None, float(scores.mean())])
    rank_of = np.empty(K, dtype=np.int64)
    rank_of[order] = np.arange(1, K + 1)
    rates = stats.counts.sum(1) / stats.n_tokens.sum()
    top_rows = [[int(rank_of[j]), int(j), str(labels[j]), float(scores[j]), float(scores[j] / total),
                 float(cum[rank_of[j] - 1]), float(norms[j]), float(mean_abs[j]), float(rates[j]), float(c.cv[j]),
                 float(c.agreement[j])] for j in order[:cfg.top_n]]
    top_labels = labels[order[:cfg.top_n]]
    in_resamples = boot.tracked.mean(0)
    loo_rows = [[int(rank_of[j]), int(j), str(labels[j]), float(v), float(f), float(c.cv[j]), float(c.agreement[j]),
                 float(r)] for j, v, f, r in zip(flips.atoms, flips.score_share, flips.flipped, in_resamples)]
    top = int(order[0])
    # the top atom scores > 0, so it is active and the first of the flipped atoms
    top_frac = float(in_resamples[0]) if flips.atoms[0] == top else None
    # the observed share belongs to the range: when every flip falls on one side of it, a check that the
    # share passes is still decided by one atom if a flipped share fails it
    loo_min, loo_max = float(min(share, flips.flipped.min())), float(max(share, flips.flipped.max()))

    summary = (
        f"Over {n_img} images ({n_tok} non-cue patch tokens) of split {c.stats_split!r}, the keypoint head places "
        f"a share {share:.3f} of its total reliance score on the {int(c.contentful.sum())} contentful atoms "
        f"({pct} bootstrap interval {boot.low:.3f} to {boot.high:.3f}, the content/style split recomputed in each "
        f"of {boot.samples.size} resamples; {fixed.low:.3f} to {fixed.high:.3f} with the split held fixed) and "
        f"{1 - share:.3f} on the {int(c.stylistic.sum())} stylistic atoms. The top atom ({int(order[0])}) carries "
        f"{scores[order[0]] / total:.1%} of the total; {n_half} atoms carry half of it and {n_90} carry 90%; "
        f"{int((top_labels == 'contentful').sum())} of the top {top_labels.size} atoms are contentful. The score "
        f"is a linear proxy (head alignment times mean coefficient); the ablation item tests reliance directly. "
        + _chance_text(c, share, null, flips, boot, spread, int(order[0])))
    method = (
        f"Score of atom j = ||W d_j||_2 x E|x_j|: W the head's [4, d] weight (bias-free), d_j the unit-norm "
        f"dictionary atom, E|x_j| the mean |coefficient| over all non-cue patch tokens of split {c.stats_split!r}, "
        f"tokens where the atom is unused counting as 0 (streamed sums of the codes stage). Content share = sum of "
        f"the contentful atoms' scores / sum of all scores, with the classes of the content_style stage (inactive "
        f"atoms score 0). Interval: {boot.samples.size} bootstrap resamples {resample_description(cfg.resample)}, "
        f"E|x_j| and the content/style split (median CV, strict <) "
        f"recomputed from the resampled images' stored codes, head and dictionary fixed; {pct} percentile interval. "
        f"So the interval includes the split's own fragility; the fixed-split interval (same resamples) shows the "
        f"part due to E|x_j| alone. Seed: numpy Generator from [run seed {ctx.seed}, offset {cfg.seed_offset}]. "
        f"Chance level: the {null.test.n_contentful} contentful labels placed on {null.test.n_contentful} of the "
        f"{null.test.n_eligible} active atoms (the atoms the split classifies) uniformly at random; its mean "
        f"(n_contentful / n_active x the active atoms' part of the total) and sd (sampling without replacement: "
        f"sqrt(n_c (A - n_c) / (A - 1) x var(v)), v the active atoms' parts of the total) are exact; p = (1 + number "
        f"of assignments with a share >= the observed one) / (1 + {null.test.n_permutations}) over "
        f"{null.test.n_permutations} seeded uniform shuffles (numpy Generator from [run seed {ctx.seed}, offset "
        f"{cfg.permutation_seed_offset}]), one-sided. Leave-one-atom-out: the share with the class of one of the "
        f"{flips.atoms.size} highest-scoring active atoms flipped (contentful to stylistic or back), one atom at a "
        f"time, the others as classified; the range is the smallest and largest of these shares and the share as "
        f"classified. Bootstrap "
        f"distribution: every resampled share is kept (reliance.npz) and drawn; midpoint = (smallest + largest) / 2, "
        f"gap = the widest difference between two consecutive sorted resampled shares. "
        f"See docs/method.md, Head reliance.")
    if abs(boot.estimate - share) > 1e-6:
        method += (f" The share recomputed from the stored codes is {boot.estimate:.6f} (storage rounding of the "
                   f"coefficients), against {share:.6f} from the streamed statistics.")
    figs = [ctx.save_figure(_fig_cumulative(scores, order, labels, share, cfg.top_n), "reliance_cumulative.svg",
                            f"Cumulative share of the head's reliance against the atoms ranked by score, stacked by "
                            f"class (contentful / stylistic); the line on top is the total. Markers: the class of "
                            f"each of the top {min(cfg.top_n, K)} atoms."),
            ctx.save_figure(_fig_distribution(share, boot, fixed, null, spread), "reliance_distribution.svg",
                            f"Top: the content share in each of the {boot.samples.size} bootstrap resamples, the "
                            f"split recomputed (filled) and held fixed (outline). Bottom: the share under each of "
                            f"{null.test.n_permutations} random class assignments of the same sizes. Solid line: "
                            f"the observed share; dotted: the chance mean; dashed: the {pct} bootstrap interval.")]
    ctx.emit(
        id="reliance.split",
        title="Head reliance: share on contentful atoms",
        summary=summary,
        objectives=["HF-01", "EXP-03", "LM-12", "LM-13"],
        metrics={
            "content_share": metric(share, "", higher_is_better=True,
                                    description="share of the total reliance score on contentful atoms"),
            "content_share_ci_low": metric(boot.low, "", description=f"{pct} bootstrap interval, split recomputed"),
            "content_share_ci_high": metric(boot.high, "", description=f"{pct} bootstrap interval, split recomputed"),
            "content_share_fixed_split_ci_low": metric(fixed.low, "", description="same, split held fixed"),
            "content_share_fixed_split_ci_high": metric(fixed.high, "", description="same, split held fixed"),
            "style_share": metric(1 - share, "", higher_is_better=False),
            "n_contentful": metric(int(c.contentful.sum()), "atoms"),
            "n_stylistic": metric(int(c.stylistic.sum()), "atoms"),
            "n_inactive": metric(int(c.inactive.sum()), "atoms"),
            "top_atom_share": metric(float(scores[order[0]] / total), ""),
            "n_atoms_half": metric(n_half, "atoms", description="fewest atoms carrying half of the total score"),
            "n_atoms_90": metric(n_90, "atoms", description="fewest atoms carrying 90% of the total score"),
            "n_resamples": metric(int(boot.samples.size), "resamples"),
            "n_images": metric(n_img, "images"),
            "n_tokens": metric(n_tok, "tokens"),
            "content_share_null_mean": metric(null.mean, "", description="expected share with the class labels "
                                              "placed on the active atoms at random (same class sizes)"),
            "content_share_null_sd": metric(null.sd, "", description="sd of the share under that null"),
            "content_share_p": metric(null.test.p_value, "", higher_is_better=False,
                                      description="one-sided permutation p-value: P(share >= observed) under "
                                                  "random labels, (1 + count) / (1 + permutations)"),
            "n_permutations": metric(null.test.n_permutations, "permutations"),
            "top_atom": metric(top, "atom id", description="the atom with the highest score (column of D)"),
            "top_atom_agreement": metric(float(c.agreement[top]), "", description=(
                f"share of the content_style stage's {c.n_resamples} resamples in which the top atom keeps its "
                f"class")),
            "top_atom_content_fraction": metric(top_frac, "", description=(
                "share of this stage's bootstrap resamples in which the top atom is contentful")),
            "content_share_loo_min": metric(loo_min, "", description=(
                f"lowest share, as classified or with one of the top {flips.atoms.size} active atoms' class "
                f"flipped")),
            "content_share_loo_max": metric(loo_max, "", description=(
                f"highest share, as classified or with one of the top {flips.atoms.size} active atoms' class "
                f"flipped")),
            "n_loo_atoms": metric(int(flips.atoms.size), "atoms", description="atoms flipped one at a time"),
            "bootstrap_frac_below_midpoint": metric(spread.frac_below_midpoint, "", description=(
                "share of the resampled shares below the middle of their range")),
            "bootstrap_largest_gap": metric(spread.gap, "", description=(
                "widest gap between consecutive sorted resampled shares")),
        },
        tables=[
            table("Reliance by class (layout of the paper's Table II)",
                  ["class", "atoms", "share of reliance", f"{pct} low", f"{pct} high", "mean score"], class_rows,
                  note="Interval: bootstrap over images with the split recomputed; the stylistic interval is the "
                       "complement of the contentful one (the two shares add to 1)."),
            table(f"Top {len(top_rows)} atoms by reliance score",
                  ["rank", "atom", "class", "score", "share", "cumulative", "||W d_j||", "E|x_j|", "activation rate",
                   "CV", "agreement"], top_rows,
                  note="Activation rate over all domains; agreement: the class's bootstrap agreement "
                       "(content_style stage)."),
            table(f"The share with one atom's class flipped (top {flips.atoms.size} active atoms)",
                  ["rank", "atom", "class", "share of score", "share if flipped", "CV", "agreement",
                   "contentful in resamples"], loo_rows,
                  note=f"Share if flipped: the content share with this atom alone moved to the other class. "
                       f"Agreement: share of the content_style stage's {c.n_resamples} resamples keeping the atom's "
                       f"class; contentful in resamples: share of this stage's {boot.samples.size} resamples in "
                       f"which it is contentful (CV threshold {c.threshold:.4f})."),
        ],
        figures=figs,
        method=method,
    )


def _fmt_p(p: float) -> str:
    return f"{p:.4f}" if p >= 1e-3 else f"{p:.2e}"


def _chance_text(c: AtomClasses, share: float, null: Null, flips, boot, spread, top: int) -> str:
    """Summary sentences: the share against chance, against one atom's class, and its bootstrap distribution."""
    t = null.test
    lo, hi = int(np.argmin(flips.flipped)), int(np.argmax(flips.flipped))
    text = (
        f"With the {t.n_contentful} contentful labels placed on {t.n_contentful} of the {t.n_eligible} active atoms "
        f"at random, the share would be {null.mean:.3f} on average (sd {null.sd:.3f}); of {t.n_permutations} random "
        f"assignments, a share at least {share:.3f} has one-sided p = {_fmt_p(t.p_value)}. Atom {top} is "
        f"{c.labels()[top]} (CV {c.cv[top]:.4f}, threshold "
        f"{c.threshold:.4f}; it keeps its class in {c.agreement[top]:.1%} of the content_style stage's "
        f"{c.n_resamples} resamples). Flipping the class of one of the top {flips.atoms.size} active atoms alone "
        f"moves the share to between {flips.flipped[lo]:.3f} (atom {int(flips.atoms[lo])}) and "
        f"{flips.flipped[hi]:.3f} (atom {int(flips.atoms[hi])}). Of the {boot.samples.size} resampled shares, "
        f"{spread.frac_below_midpoint:.1%} lie below the midpoint {spread.midpoint:.3f} of their range "
        f"{spread.low:.3f} to {spread.high:.3f}; the widest gap between two consecutive ones is {spread.gap:.3f} "
        f"(from {spread.gap_low:.3f} to {spread.gap_high:.3f}, {spread.frac_below_gap:.1%} of the resamples below "
        f"it).")
    if flips.atoms[0] == top:
        with_top = boot.tracked[:, 0]
        if 0 < with_top.sum() < with_top.size:
            a, b = boot.samples[~with_top], boot.samples[with_top]
            text += (f" In the {a.size} resamples where atom {top} is not contentful the share lies between "
                     f"{a.min():.3f} and {a.max():.3f}; in the {b.size} where it is, between {b.min():.3f} and "
                     f"{b.max():.3f}.")
        else:
            text += f" Atom {top} is {'contentful' if with_top.all() else 'not contentful'} in every resample."
    return text


def _fig_distribution(share, boot, fixed, null: Null, spread):
    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 4.2), sharex=True)
    lo = min(spread.low, float(fixed.samples.min()), float(null.test.samples.min()))
    hi = max(spread.high, float(fixed.samples.max()), float(null.test.samples.max()))
    bins = np.linspace(lo, hi, 61) if hi > lo else 10
    top.hist(boot.samples, bins=bins, color=_COLOURS["contentful"], alpha=0.6, label="split recomputed")
    top.hist(fixed.samples, bins=bins, histtype="step", color="k", lw=0.8, label="split held fixed")
    top.set_ylabel("bootstrap resamples")
    bottom.hist(null.test.samples, bins=bins, color="0.6", alpha=0.8, label="random class labels")
    bottom.set_ylabel("assignments")
    bottom.set_xlabel("content share")
    for ax in (top, bottom):
        ax.axvline(share, color="k", lw=1.2, label=f"observed {share:.3f}")
        ax.axvline(null.mean, color="C3", ls=":", lw=1.2, label=f"chance mean {null.mean:.3f}")
        ax.axvline(boot.low, color=_COLOURS["contentful"], ls="--", lw=1,
                   label=f"{boot.level:.0%} interval {boot.low:.3f} to {boot.high:.3f}")
        ax.axvline(boot.high, color=_COLOURS["contentful"], ls="--", lw=1)
    # one legend for both panels, where the bootstrap panel is empty (the null spreads over the whole axis)
    handles, names = top.get_legend_handles_labels()
    null_handle = bottom.get_legend_handles_labels()[0][0]
    top.legend(handles[:2] + [null_handle] + handles[2:], names[:2] + ["random class labels"] + names[2:],
               fontsize=6.5, loc="upper right" if share < (lo + hi) / 2 else "upper left")
    return fig


def _fig_cumulative(scores, order, labels, share, top_n):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    s = scores[order] / scores.sum()
    lab = labels[order]
    rank = np.arange(1, s.size + 1)
    content = np.cumsum(np.where(lab == "contentful", s, 0.0))
    style = np.cumsum(np.where(lab == "stylistic", s, 0.0))
    ax.stackplot(rank, content, style, colors=[_COLOURS["contentful"], _COLOURS["stylistic"]], alpha=0.55,
                 labels=["contentful", "stylistic"], step="post")
    ax.step(rank, content + style, where="post", color="k", lw=1, label="total")
    n = min(top_n, s.size)
    ax.scatter(rank[:n], (content + style)[:n], c=[_COLOURS[str(v)] for v in lab[:n]], s=14, zorder=3,
               edgecolors="k", linewidths=0.4)
    ax.axhline(share, color=_COLOURS["contentful"], ls="--", lw=1, label=f"content share {share:.3f}")
    ax.set_xscale("log")
    ax.set_xlabel("atoms ranked by reliance score")
    ax.set_ylabel("cumulative share of reliance")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7, loc="upper left")
    return fig
