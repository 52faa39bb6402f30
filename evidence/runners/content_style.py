"""``content_style`` runner: split the dictionary's atoms into contentful and stylistic, and test the split.

Reads ``atom_stats.npz`` and ``codes.npz`` of the ``codes`` stage
(:mod:`evidence.artifacts.codes`). The split uses the streamed per-domain activation
counts of the statistics split (``AtomStats``); its fragility is measured by
resampling that split's images with replacement within each domain, from the stored
per-token codes, and its dependence on single domains by recomputing it with each
domain left out in turn (docs/method.md, "Content vs style").

Artifacts: ``classes.npz`` (:mod:`evidence.artifacts.classes`, read by the reliance,
gallery and monitor runners) and ``bootstrap.npz`` (the median CV of every resample).
Evidence item ``content_style.split``: class counts, the threshold, the CV histogram,
the per-atom table, the atoms near the threshold, the stable fraction and, with three
or more domains, the leave-one-domain-out classes (``lodo_*`` metrics and the table of
the atoms whose class depends on one domain).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..artifacts.classes import AtomClasses, write_classes
from ..artifacts.codes import AtomStats, read_atom_stats, read_codes
from ..errors import UserError
from ..sections import config_section
from .base import Runner, metric, pyplot, register, table, threshold_key_removed
from .image_resampling import (ImageTables, bootstrap_rng, check_consistent, image_clusters, per_image_tables,
                               resample_description)


@config_section("content_style")
@dataclass
class ContentStyleConfig:
    n_bootstrap: int = field(default=200, metadata={"min": 1, "max": 100_000,
                                                    "help": "bootstrap resamples (B) of the resample unit"})
    seed_offset: int = field(default=1, metadata={"min": 0, "max": 2**31 - 1,
                                                  "help": "bootstrap stream: numpy Generator seeded with "
                                                          "[run.seed, seed_offset]"})
    near_width: float = field(default=0.05, metadata={"gt": 0, "max": 1,
                                                      "help": "relative width of the band around the threshold "
                                                              "whose atoms are reported as near it"})
    resample: Literal["images", "pose", "scenario"] = field(default="images", metadata={
        "help": "bootstrap unit: images within each domain, or whole groups of images that are not "
                "independent ('pose': one camera pose rendered in every domain; 'scenario': one approach)"})
    stable_agreement: float = field(default=0.95, metadata={"gt": 0, "max": 1,
                                                            "help": "share of resamples an atom must keep its "
                                                                    "class in to count as stable"})

    #: a threshold on the split's numbers is a claim's check, never the runner's (evidence.config)
    REMOVED_KEYS = {"stable_fraction_required": threshold_key_removed("content_style.split.stable_fraction")}


#: the bootstrap unit, as a figure caption or summary names it
_UNIT_NOUN = {"images": "images within domains", "pose": "camera poses (all domains' renderings together)",
              "scenario": "approach scenarios"}


def stats_rates(stats: AtomStats, where: str) -> np.ndarray:
    """Activation rates [K, S] of the statistics split; UserError naming a domain without tokens."""
    empty = np.flatnonzero(stats.n_tokens == 0)
    if empty.size:
        raise UserError(f"{where}: domain {str(stats.domains[empty[0]])!r} has no tokens on split "
                        f"{stats.stats_split!r}, so its activation rates are undefined; the content/style split "
                        f"needs every domain in the statistics split (codes.stats_split)")
    return stats.rates()


@register
class ContentStyleRunner(Runner):
    name = "content_style"
    version = "1"
    requires = ("data", "codes")  # data: only to group images for the bootstrap (resample)
    description = "content / style split of the atoms by cross-domain CV, with an image bootstrap of its stability"
    config_class = ContentStyleConfig
    emits = {"content_style.split": (
        "n_atoms", "n_active", "n_contentful", "n_stylistic", "n_inactive", "threshold", "threshold_ci_low",
        "threshold_ci_high", "n_near_threshold", "stable_fraction", "mean_agreement", "n_resamples",
        "n_images", "n_tokens", "min_images_per_domain", "n_count_mismatches",
        # leave one domain out (three or more domains): one lodo_flips_<domain> per domain
        "lodo_stable_fraction", "n_atoms_domain_dependent", "lodo_flips_*")}

    def run(self, ctx) -> None:
        from ..analysis.content_style import bootstrap_class_agreement, cv_split, leave_one_domain_out, near_threshold

        cfg: ContentStyleConfig = ctx.section
        codes_dir = ctx.upstream("codes")
        stats = read_atom_stats(codes_dir)
        codes = read_codes(codes_dir)
        split_name = stats.stats_split
        rates = stats_rates(stats, str(codes_dir / "atom_stats.npz"))
        tables = per_image_tables(codes, split_name)
        mismatches = check_consistent(stats, codes, tables, str(codes_dir))
        split = cv_split(rates)
        ctx.log(f"{split.active.sum()} active atoms of {rates.shape[0]}; threshold {split.threshold:.4f}; "
                f"bootstrap B={cfg.n_bootstrap} over {tables.images.size} images")
        stab = bootstrap_class_agreement(tables.counts, tables.n_patches, tables.domain, B=cfg.n_bootstrap,
                                         seed=bootstrap_rng(ctx.seed, cfg.seed_offset),
                                         min_agreement=cfg.stable_agreement,
                                         clusters=image_clusters(ctx, codes, tables, cfg.resample))
        # the bootstrap's reference split comes from the stored codes; it can differ from the
        # streamed one only through storage rounding, and then that atom's agreement is suspect
        differ = int(((stab.full.contentful != split.contentful) | (stab.full.active != split.active)).sum())
        agreement = np.where(split.active, np.nan_to_num(stab.agreement, nan=0.0), np.nan)
        # with two domains, one left out leaves one rate per atom: every CV 0, no split to compare
        lodo = leave_one_domain_out(rates) if rates.shape[1] >= 3 else None
        lodo_arrays = {} if lodo is None else dict(lodo_cv=lodo.cv, lodo_threshold=lodo.thresholds,
                                                   lodo_contentful=lodo.contentful)
        classes = AtomClasses(cv=split.cv, active=split.active, contentful=split.contentful, agreement=agreement,
                              rates=rates, threshold=split.threshold, min_agreement=cfg.stable_agreement,
                              n_resamples=cfg.n_bootstrap, stats_split=split_name, domains=stats.domains,
                              **lodo_arrays)
        write_classes(ctx.out_dir, classes)
        ctx.save_npz("bootstrap.npz", thresholds=stab.thresholds)
        near = near_threshold(split.cv, split.threshold, cfg.near_width)
        _emit(ctx, cfg, classes, stats, tables, near, stab.thresholds, mismatches, differ, lodo)


def metric_suffixes(names) -> list[str]:
    """Metric-name suffixes (``[a-z0-9_]``, evidence/bundle/schema/item.schema.json) for domain names.

    Lower-cased, every other run of characters made one ``_``; a name left empty becomes
    ``domain``, and a suffix already taken gets ``_<column index>`` so that every domain keeps its own.
    """
    out: list[str] = []
    for s, name in enumerate(names):
        base = re.sub(r"[^a-z0-9_]+", "_", str(name).lower()).strip("_") or "domain"
        out.append(base if base not in out else f"{base}_{s}")
    return out


def _emit(ctx, cfg: ContentStyleConfig, c: AtomClasses, stats: AtomStats, tables: ImageTables,
          near: np.ndarray, thresholds: np.ndarray, mismatches: int, differ: int, lodo_res=None) -> None:
    K, S = c.rates.shape
    domains = [str(s) for s in c.domains]
    n_act, n_con, n_sty = int(c.active.sum()), int(c.contentful.sum()), int(c.stylistic.sum())
    stable = c.stable
    stable_fraction = float(stable.sum() / n_act)
    mean_agree = float(np.nanmean(c.agreement))
    t_lo, t_hi = (float(v) for v in np.quantile(thresholds, [0.025, 0.975]))
    n_img, n_tok = int(stats.n_images.sum()), int(stats.n_tokens.sum())
    min_img = int(stats.n_images.min())
    labels = c.labels()

    figs = [
        ctx.save_figure(_fig_cv_hist(c, near, cfg.near_width), "cv_histogram.svg",
                        f"Cross-domain CV of the activation rates of the {n_act} active atoms (split "
                        f"{c.stats_split!r}); dashed: the median, the class threshold (contentful below, "
                        f"stylistic at or above); shaded: within {cfg.near_width:.0%} of it."),
        ctx.save_figure(_fig_agreement(c), "cv_agreement.svg",
                        f"Bootstrap class agreement of every active atom against its CV ({c.n_resamples} resamples "
                        f"of the {_UNIT_NOUN[cfg.resample]}); dotted: the stable level {c.min_agreement:.2f}, "
                        f"dashed: the threshold."),
    ]
    class_rows = []
    for name, mask in (("contentful", c.contentful), ("stylistic", c.stylistic), ("inactive", c.inactive)):
        a = c.agreement[mask]
        class_rows.append([name, int(mask.sum()), float(mask.sum() / K),
                           float(a.mean()) if mask.any() and name != "inactive" else None,
                           int(stable[mask].sum()) if name != "inactive" else None])
    size_rows = [[d, int(stats.n_images[s]), int(stats.n_tokens[s])] for s, d in enumerate(domains)]
    size_rows.append(["all", n_img, n_tok])
    atom_rows = [[j, *[float(c.rates[j, s]) for s in range(S)], float(c.cv[j]), str(labels[j]),
                  float(c.agreement[j]), bool(near[j])] for j in range(K)]

    lodo = _lodo_parts(lodo_res, c, domains, labels) if lodo_res is not None else None

    n_unstable = n_act - int(stable.sum())
    # the measurement only: whether it is enough is the claims file's check (evidence/assurance/verdicts.py)
    stability = (f"{n_unstable} active atom(s) keep their class in fewer than {c.min_agreement:.0%} of the "
                 f"resamples, at {n_img} images (as few as {min_img} in one domain).")
    summary = (
        f"Over {n_img} images ({n_tok} non-cue patch tokens) of split {c.stats_split!r} in {S} domains, "
        f"{n_act} of the {K} atoms are active: {n_con} contentful and {n_sty} stylistic, split at the median CV "
        f"{c.threshold:.4f} (95% bootstrap range of the median {t_lo:.4f} to {t_hi:.4f}); {K - n_act} atom(s) are "
        f"never active and belong to neither class. {int(near.sum())} atom(s) lie within {cfg.near_width:.0%} of "
        f"the threshold. Resampling the {_UNIT_NOUN[cfg.resample]} {c.n_resamples} times, "
        f"{stable_fraction:.1%} of the active atoms keep their class in at least {c.min_agreement:.0%} of the "
        f"resamples (mean agreement {mean_agree:.3f}); {stability}")
    if not t_lo <= c.threshold <= t_hi:
        summary += (f" The resampled medians lie {'above' if t_lo > c.threshold else 'below'} the full-sample one: "
                    f"a resample repeats some images and drops others, which spreads the per-domain rates and "
                    f"so tends to raise the CVs; each resample's classes are taken at its own median, so this shift "
                    f"alone does not flip classes.")
    summary += lodo["summary"] if lodo else (
        f" With {S} domains the leave-one-domain-out variant is not computed (one remaining domain gives every "
        f"atom the same CV, 0).")
    if mismatches or differ:
        summary += (f" The stored codes and the streamed statistics disagree on {mismatches} activation count(s) "
                    f"(coefficients rounded to zero on storage), changing the class of {differ} atom(s) in the "
                    f"bootstrap's reference split.")
    method = (
        f"Activation rate of atom j on domain s = tokens of s whose code uses j / tokens of s, over the non-cue "
        f"patch tokens of split {c.stats_split!r} (streamed counts of the codes stage). CV = population standard "
        f"deviation (ddof 0) / mean of the {S} rates. Atoms with zero rate everywhere are inactive and excluded. "
        f"Threshold = median CV over the active atoms; contentful iff CV < threshold (strict, so an atom at the "
        f"median is stylistic). Stability: {c.n_resamples} bootstrap resamples "
        f"{resample_description(cfg.resample)}, from the stored per-token codes (a repeated atom in one "
        f"code counted once); the split is recomputed in each resample (its own median) and an atom agrees when it "
        f"keeps its class (falling inactive is a disagreement). Stable = agreement >= {c.min_agreement:.2f}; "
        f"stable fraction over the active atoms. Near the threshold = |CV - threshold| <= {cfg.near_width:g} x "
        f"threshold. Seed: numpy Generator from [run seed {ctx.seed}, offset {cfg.seed_offset}]. "
        + (f"Leave one domain out: for each of the {S} domains, the same rule on the other {S - 1} domains' rates "
           f"(CV over them, threshold = median CV of the atoms active on them, contentful iff CV < threshold; an "
           f"atom inactive on them has no class, and an active atom falling inactive counts as a change); an atom "
           f"is domain-dependent when its class without some domain differs from its class on all {S}, and the "
           f"LODO stable fraction is the share of active atoms with no change. "
           if lodo else "")
        + "See docs/method.md, Content vs style.")
    ctx.emit(
        id="content_style.split",
        title="Content vs style: split of the atoms and its stability",
        summary=summary,
        objectives=["HF-01", "EXP-01", "EXP-02", "EXP-03", "LM-12"],
        metrics={
            "n_atoms": metric(K, "atoms"),
            "n_active": metric(n_act, "atoms"),
            "n_contentful": metric(n_con, "atoms"),
            "n_stylistic": metric(n_sty, "atoms"),
            "n_inactive": metric(K - n_act, "atoms", description="atoms never active on the split"),
            "threshold": metric(c.threshold, "", description="median cross-domain CV over the active atoms"),
            "threshold_ci_low": metric(t_lo, "", description="2.5th percentile of the resampled medians"),
            "threshold_ci_high": metric(t_hi, "", description="97.5th percentile of the resampled medians"),
            "n_near_threshold": metric(int(near.sum()), "atoms", higher_is_better=False,
                                       description=f"atoms with |CV - threshold| <= {cfg.near_width:g} x threshold"),
            "stable_fraction": metric(stable_fraction, "", higher_is_better=True,
                                      description=f"share of active atoms keeping their class in >= "
                                                  f"{c.min_agreement:.0%} of the resamples"),
            "mean_agreement": metric(mean_agree, "", higher_is_better=True),
            "n_resamples": metric(c.n_resamples, "resamples"),
            "n_images": metric(n_img, "images"),
            "n_tokens": metric(n_tok, "tokens"),
            "min_images_per_domain": metric(min_img, "images", higher_is_better=True),
            "n_count_mismatches": metric(mismatches, "", higher_is_better=False,
                                         description="(atom, domain) counts differing between codes and statistics"),
            **(lodo["metrics"] if lodo else {}),
        },
        tables=[
            table("Atoms per class", ["class", "atoms", "share of atoms", "mean agreement", "stable atoms"],
                  class_rows,
                  note="Each resample splits at its own median, so an atom leaving one class is matched by one "
                       "entering it: with an even number of active atoms that all stay active, the two classes "
                       "have the same mean agreement (not otherwise)."),
            table("Sample size", ["domain", "images", "tokens"], size_rows),
            table("Per-atom rates, CV and class",
                  ["atom", *[f"rate {d}" for d in domains], "CV", "class", "agreement", "near threshold"],
                  atom_rows, note="Agreement: share of bootstrap resamples in which the atom keeps its class."),
            *([lodo["table"]] if lodo else []),
        ],
        figures=figs,
        method=method,
    )


def _lodo_parts(res, c: AtomClasses, domains: list[str], labels: np.ndarray) -> dict:
    """Metrics, table and summary sentence of a :class:`~evidence.analysis.content_style.LeaveOneDomainOut`."""
    S = len(domains)
    lodo_labels = c.lodo_labels()
    changed, n_changes, flips = res.changed, res.n_changes, res.flips
    dependent = res.domain_dependent
    n_act = int(c.active.sum())
    n_dep = int(dependent.sum())
    stable = float(res.stable_fraction)
    suffixes = metric_suffixes(domains)
    metrics = {
        "lodo_stable_fraction": metric(stable, "", higher_is_better=True,
                                       description=f"share of active atoms whose class is the same with each of "
                                                   f"the {S} domains left out"),
        "n_atoms_domain_dependent": metric(n_dep, "atoms", higher_is_better=False,
                                           description="active atoms whose class changes when some one domain is "
                                                       "left out"),
        **{f"lodo_flips_{suf}": metric(int(flips[s]), "atoms", higher_is_better=False,
                                       description=f"active atoms whose class changes when domain {d!r} is left out")
           for s, (d, suf) in enumerate(zip(domains, suffixes))},
    }
    rows = [[int(j), str(labels[j]), *[str(lodo_labels[j, s]) for s in range(S)], int(n_changes[j]),
             ", ".join(d for s, d in enumerate(domains) if changed[j, s])] for j in np.flatnonzero(dependent)]
    tab = table("Atoms whose class depends on one domain",
                ["atom", "class", *[f"class without {d}" for d in domains], "changes", "changed by leaving out"],
                rows, note=f"Only the {n_dep} active atom(s) whose class differs under at least one left-out "
                           f"domain. Each left-out split has its own median, so an atom entering a class "
                           f"usually pushes another out of it.")
    per_domain = "; ".join(f"{int(flips[s])} without {d}" for s, d in enumerate(domains))
    summary = (f" Leaving each domain out in turn and splitting the other {S - 1} at their own median, "
               f"{n_act - n_dep} of the {n_act} active atoms ({stable:.1%}) keep their class every time and {n_dep} "
               f"change it at least once ({per_domain}).")
    return {"metrics": metrics, "table": tab, "summary": summary}


def _fig_cv_hist(c: AtomClasses, near: np.ndarray, width: float):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    cv = c.cv[c.active]
    bins = np.histogram_bin_edges(cv, bins=min(40, max(8, int(np.sqrt(cv.size)))))
    ax.hist(c.cv[c.contentful], bins=bins, color="C0", label=f"contentful ({int(c.contentful.sum())})")
    ax.hist(c.cv[c.stylistic], bins=bins, color="C1", label=f"stylistic ({int(c.stylistic.sum())})")
    ax.axvspan(c.threshold * (1 - width), c.threshold * (1 + width), color="0.85", zorder=0,
               label=f"within {width:.0%} ({int(near.sum())})")
    ax.axvline(c.threshold, color="k", ls="--", lw=1.2, label=f"median {c.threshold:.3f}")
    ax.set_xlabel("CV of the activation rate across domains")
    ax.set_ylabel("atoms")
    ax.legend(fontsize=7, loc="best")
    return fig


def _fig_agreement(c: AtomClasses):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    for mask, colour, name in ((c.contentful, "C0", "contentful"), (c.stylistic, "C1", "stylistic")):
        ax.scatter(c.cv[mask], c.agreement[mask], s=8, color=colour, label=name, alpha=0.7)
    ax.axhline(c.min_agreement, color="k", ls=":", lw=1)
    ax.axvline(c.threshold, color="k", ls="--", lw=1)
    ax.set_xlabel("CV of the activation rate across domains")
    ax.set_ylabel("class agreement")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, loc="lower right")
    return fig
