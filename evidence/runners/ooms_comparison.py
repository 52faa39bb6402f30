"""The ``ooms.comparison`` item: the atom monitor against the usual out-of-model-scope monitors.

On the evaluation samples of the ``ooms`` stage's grouped split: the Mahalanobis
distance and the k-NN cosine distance of the pooled summary (fitted on the in-scope
training samples only) and the head's soft-argmax entropy (no fit), each with the same
AUROC and cluster bootstrap as the atom monitor, a paired bootstrap of each difference
and the out-of-scope share flagged at the configured in-scope retention
(docs/method.md, OOMS monitor: the baseline monitors).
"""

from __future__ import annotations

import numpy as np

from .base import metric, table
from .ooms_figures import roc_figure


def fmt_ci(ci) -> str:
    """``estimate [low, high]`` of an interval, three decimals."""
    return f"{ci.estimate:.3f} [{ci.low:.3f}, {ci.high:.3f}]"


def emit_comparison(ctx, cfg, f, fit) -> None:
    """Emit ``ooms.comparison``: the atom monitor at the reference lambda against the baseline monitors.

    ``cfg`` the ``ooms`` section, ``f`` the stage's :class:`evidence.artifacts.ooms_features.OomsFeatures`,
    ``fit`` the runner's sweep (its ``"ref"`` point holds the atom monitor's evaluation scores).
    Every monitor is scored on the same evaluation samples with the same cluster bootstrap.
    """
    from ..analysis.monitors import KNNCosineMonitor, MahalanobisMonitor
    from ..analysis.roc import (bootstrap_auroc_ci, bootstrap_auroc_difference, detection_rate_at_retention,
                                roc_curve)

    y = fit["y"]
    ev = ~f.is_train
    train_in = f.is_train & y
    s = f.s.astype(np.float64)
    n_in = int(train_in.sum())
    k_nn = min(cfg.knn_k, n_in)
    maha = MahalanobisMonitor(cfg.shrinkage).fit(s[train_in])
    scores = {
        "atom": ("atom monitor (lambda_ref)", fit["ref"]["p_eval"]),
        "mahalanobis": ("Mahalanobis distance of s", maha.score(s[ev])),
        "knn": ("k-NN cosine distance of s", KNNCosineMonitor(k_nn).fit(s[train_in]).score(s[ev])),
        "entropy": ("soft-argmax entropy", f.entropy_score[ev]),
    }
    ye = y[ev]
    rows, metrics, cis, curves = [], {}, {}, []
    for key, (label, sc) in scores.items():
        ci = bootstrap_auroc_ci(sc, ye, B=cfg.bootstrap, seed=int(ctx.seed), groups=f.sample_group()[ev])
        det = detection_rate_at_retention(sc[ye], sc[~ye], cfg.retention)
        cis[key] = ci
        rows.append([label, ci.estimate, ci.low, ci.high, det.detection_rate,
                     f"shrinkage {maha.shrinkage_:.3g}" if key == "mahalanobis" else
                     f"k = {k_nn}" if key == "knn" else f"{int(fit['ref']['atoms'].size)} atom(s)"
                     if key == "atom" else "no fit"])
        metrics[f"auroc_{key}"] = metric(ci.estimate, "", True, f"evaluation AUROC, {label}")
        metrics[f"auroc_{key}_low"] = metric(ci.low, "", True, "bootstrap 95% interval, low end")
        metrics[f"auroc_{key}_high"] = metric(ci.high, "", True, "bootstrap 95% interval, high end")
        metrics[f"detection_rate_{key}"] = metric(
            det.detection_rate, "", True, f"out-of-scope share flagged at {cfg.retention:.0%} in-scope retention")
        fpr, tpr, _ = roc_curve(sc, ye)
        curves.append((key, label, fpr, tpr, ci.estimate))
    fig_entry = roc_figure(ctx, curves)
    atom = cis["atom"]
    verdicts = []
    for key in ("mahalanobis", "knn", "entropy"):
        o = cis[key]
        name = scores[key][0]
        # a paired bootstrap of the difference on the same draws: overlapping marginal
        # intervals alone would not tell two monitors apart
        d = bootstrap_auroc_difference(scores["atom"][1], scores[key][1], ye, B=cfg.bootstrap,
                                       seed=int(ctx.seed), groups=f.sample_group()[ev])
        metrics[f"auroc_diff_{key}"] = metric(d.estimate, "", True, f"AUROC(atom monitor) - AUROC({name})")
        metrics[f"auroc_diff_{key}_ci_low"] = metric(d.low, "", True, "paired bootstrap 95% interval, low end")
        metrics[f"auroc_diff_{key}_ci_high"] = metric(d.high, "", True, "paired bootstrap 95% interval, high end")
        gap = f"difference {d.estimate:+.3f} [{d.low:+.3f}, {d.high:+.3f}]"
        if d.low > 0:
            verdicts.append(f"better than {name} ({o.estimate:.3f}; {gap})")
        elif d.high < 0:
            verdicts.append(f"worse than {name} ({o.estimate:.3f}; {gap})")
        else:
            verdicts.append(f"not distinguishable from {name} ({o.estimate:.3f}; {gap} includes 0)")
    n_ref = int(fit["ref"]["atoms"].size)
    summary = (f"On the same {int(ev.sum())} evaluation samples ({int(ye.sum())} in scope, {int((~ye).sum())} out "
               f"of scope; the distance monitors fitted on the {n_in} in-scope training samples) the atom monitor "
               f"at the reference lambda ({n_ref} atom(s)) has AUROC {fmt_ci(atom)}: it is "
               + "; ".join(verdicts) + f". At {cfg.retention:.0%} in-scope retention it flags "
               f"{rows[0][4]:.0%} of the out-of-scope samples, against "
               + ", ".join(f"{r[4]:.0%} ({r[0]})" for r in rows[1:]) + ".")
    metrics.update(n_eval=metric(int(ev.sum()), "samples"), n_train_in_scope=metric(n_in, "samples"),
                   retention=metric(cfg.retention, ""))
    ctx.emit(
        id="ooms.comparison",
        title="Out-of-model-scope monitors compared",
        summary=summary,
        objectives=["EXP-05", "EXP-06", "EXP-07", "DA-02", "IMP-08"],
        metrics=metrics,
        tables=[table("Monitors on the evaluation samples",
                      ["monitor", "AUROC", "95% low", "95% high",
                       f"out-of-scope detected at {cfg.retention:.0%} retention", "setting"], rows,
                      note="Scores oriented so that higher means more in scope (distances and entropy negated); "
                           "the threshold keeps the given share of the in-scope evaluation samples.")],
        figures=[fig_entry],
        method=(f"docs/method.md, OOMS monitor (baseline monitors). Mahalanobis distance with "
                f"{'Ledoit-Wolf' if cfg.shrinkage == 'ledoit-wolf' else 'fixed'} shrinkage and the mean cosine "
                f"distance to the {k_nn} nearest neighbours (k = min(ooms.knn_k, in-scope training samples)), "
                f"both of the pooled summary s and fitted on in-scope training samples only; the entropy of the "
                f"head's soft-argmax weights needs no fit. Same AUROC and bootstrap ({cfg.bootstrap} "
                f"resamples) for all."),
    )
