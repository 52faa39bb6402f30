"""The ``ooms`` stage's figures: the lambda frontier, the content fraction along it, the monitors' ROC curves.

Each function draws one figure from numbers the runner has already computed and saves
it through the stage context (:meth:`evidence.runners.base.StageContext.save_figure`),
returning the figure entry of an item.
"""

from __future__ import annotations

import numpy as np

from .base import pyplot


def frontier_figure(ctx, pts, lam_ref: float) -> dict:
    """Evaluation AUROC against atoms selected, one point per lambda of ``pts`` (the sweep's points)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    n = np.array([q["atoms"].size for q in pts])
    a = np.array([q["ci"].estimate for q in pts])
    lo = np.array([q["ci"].low for q in pts])
    hi = np.array([q["ci"].high for q in pts])
    ax.errorbar(n, a, yerr=[a - lo, hi - a], fmt="o-", color="#1f4e79", capsize=3, lw=1.2, ms=4,
                label="evaluation AUROC (95% bootstrap)")
    r = [q["lam"] for q in pts].index(lam_ref)
    ax.plot([n[r]], [a[r]], "s", color="#c0392b", ms=8, label=f"reference lambda = {lam_ref:g}")
    ax.axhline(0.5, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("atoms selected")
    ax.set_ylabel("AUROC")
    ax.set_ylim(0.4, 1.01)
    ax.legend(fontsize=8, loc="lower right")
    return ctx.save_figure(fig, "ooms_frontier.svg",
                           "Evaluation AUROC of the atom monitor against the number of atoms it selects, one "
                           "point per lambda of the sweep; bars are 95% bootstrap intervals.")


def content_figure(ctx, pts, lam_ref: float, n_train: int, classes_note: str | None) -> dict:
    """Content fraction of the selected atoms and -log10 of its enrichment p against lambda (log axis)."""
    plt = pyplot()
    fig, (ax, axp) = plt.subplots(2, 1, figsize=(5.5, 4.8), sharex=True, height_ratios=(3, 2))
    lam = np.array([q["lam"] for q in pts])
    enr = [q["enrichment"] for q in pts]
    cf = np.array([np.nan if e is None or e.fraction is None else e.fraction for e in enr])
    pv = np.array([np.nan if e is None else e.p_value for e in enr])
    pos = lam > 0  # a log axis has no place for lambda = 0
    ax.plot(lam[pos], cf[pos], "o-", color="#2e7d32", ms=4, label="selected atoms")
    base = next((e.base_rate for e in enr if e is not None and e.base_rate is not None), None)
    if base is not None:
        ax.axhline(base, color="0.45", lw=1, ls=":", label=f"base rate (all classified atoms) = {base:.2f}")
    ax.set_xscale("log")
    for a in (ax, axp):
        a.axvline(lam_ref, color="#c0392b", lw=1, ls="--")
    ax.plot([], [], color="#c0392b", lw=1, ls="--", label=f"reference lambda = {lam_ref:g}")
    ax.set_ylabel("content fraction")
    ax.set_ylim(-0.02, 1.02)
    top = ax.secondary_xaxis("top", functions=(lambda v: v / n_train, lambda v: v * n_train))
    top.set_xlabel("lambda / n_train")
    # plain '%g' tick labels: the default log labels are mathtext, which costs seconds per figure
    from matplotlib.ticker import FuncFormatter, NullFormatter

    for a in (axp.xaxis, top.xaxis):
        a.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        a.set_minor_formatter(NullFormatter())
    ax.legend(fontsize=7)
    # -log10 p on a linear axis: a log-scaled p axis would add mathtext tick labels
    with np.errstate(divide="ignore"):
        axp.plot(lam[pos], -np.log10(np.maximum(pv[pos], 1e-300)), "o-", color="#6a1b9a", ms=4)
    axp.set_ylim(bottom=0)
    axp.set_ylabel("-log10 enrichment p")
    axp.set_xlabel("lambda (summed BCE)")
    cap = ("Top: share of the selected atoms that are contentful (among those the content/style split "
           "classifies) against lambda, and the share over all classified atoms (the base rate); no point where "
           "no atom is selected. Bottom: -log10 of the one-sided hypergeometric p-value of that share "
           "(P(X >= observed) for as many atoms drawn at random from the classified ones; p = 1, so 0, where "
           "none is selected).")
    if classes_note:
        cap += f" Empty: {classes_note}."
    return ctx.save_figure(fig, "ooms_content_fraction.svg", cap)


def roc_figure(ctx, curves) -> dict:
    """ROC curves of the monitors: ``curves`` of ``(key, label, fpr [m], tpr [m], auroc)``, the atom monitor's
    key ``"atom"`` drawn heavier."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 4.2))
    for key, label, fpr, tpr, auc in curves:
        # out-of-scope flagged (x) against in-scope kept (y): the ROC with in scope as the positive class
        ax.plot(fpr, tpr, lw=2.2 if key == "atom" else 1.3, label=f"{label}: {auc:.3f}")
    ax.plot([0, 1], [0, 1], color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("out-of-scope samples accepted (false positive rate)")
    ax.set_ylabel("in-scope samples accepted (true positive rate)")
    ax.legend(fontsize=7, loc="lower right")
    return ctx.save_figure(fig, "ooms_roc.svg",
                           "ROC curves of every monitor on the same evaluation samples (in scope = positive; "
                           "AUROC in the legend).")
