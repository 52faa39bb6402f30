"""``ooms`` runner: the out-of-model-scope monitor, its lambda frontier, the usual alternatives, the exportable monitor.

Samples (docs/method.md, OOMS monitor): for every row of ``ooms.split`` (default
``test``) the BOGO crop (in scope, label 1) and the inverse-BOGO crop (out of scope,
label 0); a row without an inverse crop is left out and counted, never silently. Rows
are grouped by dependence (``ooms.group_by``: the approach scenario, the camera pose
rendered in several domains, or the row alone) and whole groups, in a seeded order, are
split ``train_fraction`` / rest: both crops of a row, and every row of a group, fall on
one side, so the evaluation is out of sample for its approaches and stays exactly
stratified (one crop of each label per row). Every AUROC interval is a cluster
bootstrap over the same groups.

Features per crop: the pooled summary ``s`` (:func:`evidence.analysis.pooling.pooled_summary`),
its sparse code at the dictionary's ``k`` (``ksvd.nnz``, ``ksvd.coder``) and the binary
support ``a`` of that code; the artifact is ``ooms_features.npz``
(:mod:`evidence.artifacts.ooms_features`).

Fit: :func:`evidence.analysis.ooms.lambda_path` over ``ooms.lambdas`` plus the
reference lambda (summed BCE; ``lambda_ref_per_sample`` sets it per training sample
instead). Every lambda's monitor is scored on the evaluation part with
:mod:`evidence.analysis.monitor_score` (the code the exported monitor uses).

Content enrichment (:mod:`evidence.analysis.enrichment`): at every lambda, the contentful
share of the selected atoms among those the content/style split classifies, against the
share over all classified atoms, with a one-sided hypergeometric p-value; an empty selection
has no share (null) and p = 1.

Items: ``ooms.frontier`` (the sweep and the enrichment), ``ooms.comparison`` (Mahalanobis, k-NN cosine and
soft-argmax entropy against the atom monitor on the same split), ``ooms.monitor`` (the
monitor at the reference lambda, with what ``evidence monitor export`` needs: its atoms,
weights, intercept, the in-scope calibration scores and, in the provenance inputs, the
sha256 of the checkpoint and dictionary it belongs to).

The samples and their features are built in :mod:`evidence.runners.ooms_samples`, the
comparison item in :mod:`evidence.runners.ooms_comparison`, the figures in
:mod:`evidence.runners.ooms_figures`; the exported monitor's file is
:mod:`evidence.artifacts.monitor`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Union

import numpy as np

from ..errors import UserError
from ..sections import config_section
from .base import Runner, metric, register, table
from .ooms_comparison import emit_comparison, fmt_ci
from .ooms_figures import content_figure, frontier_figure
from .ooms_samples import extract_features

#: the paper's reference penalty, in the summed-BCE convention
DEFAULT_LAMBDA_REF = 300.0
#: provenance input labels carrying the hashes the exported monitor is bound to
CHECKPOINT_INPUT, DICTIONARY_INPUT = "monitor_checkpoint_sha256", "monitor_dictionary_sha256"
MONITOR_ITEM = "ooms.monitor"
#: table titles other modules find tables by (``evidence monitor export`` and ``evidence aggregate``):
#: cross-module contracts, so every reader imports these names, never the literal titles
ATOMS_TABLE, CALIBRATION_TABLE, SETTINGS_TABLE = "Monitor atoms", "In-scope calibration scores", "Monitor settings"
FRONTIER_ITEM = "ooms.frontier"
SWEEP_TABLE = "Lambda sweep"  #: of ``ooms.frontier``: one row per lambda
#: the sweep table's columns that ``evidence aggregate`` reads (the frontier overlay across seeds)
SWEEP_LAMBDA, SWEEP_ATOMS, SWEEP_AUROC = "lambda (summed BCE)", "atoms selected", "AUROC"
ENRICHMENT_TABLE = "Content enrichment along the sweep"  #: of ``ooms.frontier``: one row per lambda
#: the content-enrichment metrics of ``ooms.frontier`` (at the reference lambda, and the population)
ENRICHMENT_METRICS = ("content_fraction_at_lambda_ref", "content_base_rate", "content_enrichment_at_lambda_ref",
                      "content_enrichment_p_at_lambda_ref", "n_selected_classified_at_lambda_ref",
                      "n_selected_contentful_at_lambda_ref", "n_selected_unclassified_at_lambda_ref",
                      "n_classified_atoms", "n_contentful_atoms")


@config_section("ooms")
@dataclass
class OomsConfig:
    split: str = field(default="test", metadata={"help": "split whose rows give the in- and out-of-scope crops"})
    lambdas: list[float] = field(
        default_factory=lambda: [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0],
        metadata={"min": 0, "max": 1e12, "min_len": 1,
                  "help": "penalties of the sweep (summed-BCE convention); the reference lambda is added"})
    lambda_ref: float | None = field(default=None, metadata={
        "min": 0, "max": 1e12,
        "help": "reference penalty, summed BCE (default 300 unless lambda_ref_per_sample is set)"})
    lambda_ref_per_sample: float | None = field(default=None, metadata={
        "min": 0, "max": 1e6, "help": "reference penalty per training sample (lambda_ref = this x n_train)"})
    train_fraction: float = field(default=0.7, metadata={"gt": 0, "lt": 1, "help": "share of rows used to fit"})
    group_by: Literal["scenario", "pose", "row"] = field(default="scenario", metadata={
        "help": "rows that are not independent, kept on one side of the split and resampled together: "
                "'scenario' (the dataset's approach sequence; right for real LARD frames), 'pose' (one "
                "camera pose rendered in several domains), 'row' (the two crops of an image only)"})
    bootstrap: int = field(default=1000, metadata={"min": 1, "max": 1_000_000,
                                                   "help": "bootstrap resamples of every AUROC interval"})
    retention: float = field(default=0.95, metadata={"gt": 0, "lt": 1,
                                                     "help": "in-scope share kept by the reported thresholds"})
    knn_k: int = field(default=5, metadata={"min": 1, "max": 100_000, "help": "neighbours of the k-NN monitor"})
    shrinkage: Union[float, Literal["ledoit-wolf"]] = field(default="ledoit-wolf", metadata={
        "min": 0, "max": 1, "help": "Mahalanobis covariance shrinkage: 'ledoit-wolf' or a number in [0, 1]"})
    select_tol: float = field(default=1e-8, metadata={"gt": 0, "max": 1, "help": "beta above this is selected"})
    max_images: int = field(default=0, metadata={"min": 0, "max": 100_000_000,
                                                 "help": "cap on rows of the split (0 = all); 2 crops each"})
    batch_size: int = field(default=64, metadata={"min": 2, "max": 65_536, "help": "crops per forward pass"})

    def validate(self) -> list[str]:
        if self.lambda_ref is not None and self.lambda_ref_per_sample is not None:
            return ["lambda_ref_per_sample: set either lambda_ref (summed BCE) or lambda_ref_per_sample, not both"]
        return []


def _enrichment_metrics(e) -> dict:
    """The :data:`ENRICHMENT_METRICS` of one :class:`evidence.analysis.enrichment.Enrichment` (or None: all null)."""
    def v(name):
        return None if e is None else getattr(e, name)

    return {
        "content_fraction_at_lambda_ref": metric(
            v("fraction"), "", True, "share of the selected atoms the content/style split classifies that are "
                                     "contentful (null: no classified atom selected)"),
        "content_base_rate": metric(v("base_rate"), "", description="share of all classified atoms that are "
                                                                    "contentful: what a random pick gives"),
        "content_enrichment_at_lambda_ref": metric(
            v("enrichment"), "x base rate", True,
            "content fraction / base rate at the reference lambda (1 = no enrichment; null: no classified atom "
            "selected, or no contentful atom at all)"),
        "content_enrichment_p_at_lambda_ref": metric(
            v("p_value"), "", False,
            "one-sided hypergeometric P(X >= contentful selected) for as many atoms drawn at random from the "
            "classified ones (1 when none is selected)"),
        "n_selected_classified_at_lambda_ref": metric(v("n_selected"), "atoms",
                                                      description="selected atoms with a class (the draws)"),
        "n_selected_contentful_at_lambda_ref": metric(v("n_selected_contentful"), "atoms"),
        "n_selected_unclassified_at_lambda_ref": metric(
            v("n_selected_unclassified"), "atoms", description="selected atoms the split leaves unclassified "
                                                               "(inactive on its split): left out of the test"),
        "n_classified_atoms": metric(v("n_classified"), "atoms", description="active atoms of the content/style "
                                                                            "split (the population)"),
        "n_contentful_atoms": metric(v("n_contentful"), "atoms"),
    }


def _enrichment_text(e, n_selected: int, classes_note: str | None) -> str:
    """The clause of the frontier summary on content enrichment at the reference lambda."""
    if e is None:
        return f"the content fraction and its enrichment are unavailable: {classes_note}"
    if n_selected == 0:
        return ("no atom is selected, so there is no content fraction and no enrichment (the one-sided "
                "hypergeometric p is 1: an empty selection is no evidence of enrichment)")
    base = (f"a base rate of {e.n_contentful} contentful of {e.n_classified} classified atoms "
            f"({e.base_rate:.0%})" if e.base_rate is not None else "no classified atom at all")
    left = (f"; {e.n_selected_unclassified} selected atom(s) have no class and are left out"
            if e.n_selected_unclassified else "")
    if e.n_selected == 0:
        return (f"none of the {n_selected} selected atom(s) has a class in the content/style split, so there is "
                f"no content fraction and no enrichment (p = 1)")
    if e.enrichment is None:
        return (f"{e.n_selected_contentful} of the {e.n_selected} classified selected atoms are contentful against "
                f"{base}, so the enrichment is undefined (one-sided hypergeometric p = {e.p_value:.3g}){left}")
    return (f"{e.n_selected_contentful} of the {e.n_selected} classified selected atoms are contentful "
            f"({e.fraction:.0%}) against {base}: {e.enrichment:.2f} times the base rate, one-sided hypergeometric "
            f"p = {e.p_value:.3g}{left}")


@register
class OomsRunner(Runner):
    name = "ooms"
    version = "1"
    requires = ("data", "training", "ksvd", "content_style")
    description = "out-of-model-scope monitor: lambda frontier, comparison monitors, exportable monitor"
    config_class = OomsConfig
    extra_sections = ("ksvd",)  # k and the coder of the codes
    emits = {
        FRONTIER_ITEM: ("auroc_at_lambda_ref", "auroc_at_lambda_ref_low", "auroc_at_lambda_ref_high",
                          "n_selected_at_lambda_ref", *ENRICHMENT_METRICS, "lambda_ref",
                          "lambda_ref_per_sample", "n_train", "n_eval", "n_rows", "n_rows_without_inverse",
                          "n_rows_without_bogo", "best_auroc", "n_selected_at_best_auroc", "lambda_at_best_auroc",
                          "max_kkt_violation_per_sample", "n_lambdas", "n_groups_train", "n_groups_eval"),
        "ooms.comparison": ("auroc_*", "detection_rate_*", "n_eval", "n_train_in_scope", "retention"),
        MONITOR_ITEM: ("b", "k", "n_atoms", "n_selected", "lambda", "lambda_per_sample", "retention",
                       "threshold_at_retention", "detection_rate_at_retention", "auroc", "n_calibration"),
    }

    # ------------------------------------------------------------------ features
    def run(self, ctx) -> None:
        from ..artifacts.dictionary import read_dictionary
        from ..artifacts.ooms_features import write_features

        cfg: OomsConfig = ctx.section
        D = read_dictionary(ctx.upstream("ksvd"))
        k, coder = int(ctx.config.ksvd.nnz), str(ctx.config.ksvd.coder)
        if k > D.shape[1]:
            raise UserError(f"ksvd.nnz: k={k} exceeds the dictionary's K={D.shape[1]} atoms "
                            f"({ctx.upstream('ksvd')}); was the ksvd stage run with this config?")
        feats = extract_features(ctx, cfg, D, k, coder)
        write_features(ctx.out_dir, feats)
        classes, classes_note = self._classes(ctx, D.shape[1])
        fit = self._sweep(ctx, cfg, feats, classes)
        self._emit_frontier(ctx, cfg, feats, fit, classes_note)
        emit_comparison(ctx, cfg, feats, fit)
        self._emit_monitor(ctx, cfg, feats, fit, k, coder)

    @staticmethod
    def _classes(ctx, K: int):
        """Atom classes of the content_style stage, or (None, why not)."""
        try:
            from ..artifacts.classes import read_classes
        except ImportError:
            return None, "the content/style split's artifact module (evidence.artifacts.classes) is not installed"
        classes = read_classes(ctx.upstream("content_style"))
        if classes.n_atoms != K:
            raise UserError(f"{ctx.upstream('content_style')}: the content/style split has {classes.n_atoms} atoms, "
                            f"the dictionary {K}; rerun the content_style stage")
        return classes, None

    # ------------------------------------------------------------------ fit and sweep
    def _sweep(self, ctx, cfg: OomsConfig, f, classes) -> dict:
        from ..analysis.enrichment import content_enrichment
        from ..analysis.monitor_score import p_ims
        from ..analysis.ooms import lambda_path
        from ..analysis.roc import bootstrap_auroc_ci

        A = f.support()
        y = f.label.astype(bool)
        tr, ev = f.is_train, ~f.is_train
        n_train = int(tr.sum())
        if cfg.lambda_ref_per_sample is not None:
            lam_ref = cfg.lambda_ref_per_sample * n_train
            lam_src = (f"ooms.lambda_ref_per_sample = {cfg.lambda_ref_per_sample:g} per training sample x "
                       f"{n_train} training samples")
        else:
            lam_ref = cfg.lambda_ref if cfg.lambda_ref is not None else DEFAULT_LAMBDA_REF
            lam_src = (f"ooms.lambda_ref = {lam_ref:g}, summed BCE" if cfg.lambda_ref is not None
                       else f"the default {lam_ref:g}, summed BCE (ooms.lambda_ref unset)")
        lams = sorted(set(float(v) for v in cfg.lambdas) | {float(lam_ref)})
        ctx.log(f"fitting {len(lams)} penalties on {n_train} samples ({A.shape[1]} atoms)")
        path = lambda_path(A[tr], y[tr], lams, tol=cfg.select_tol)
        points = []
        for pt in path:
            atoms = np.flatnonzero(pt.info["selected"])
            p = p_ims(A[ev], atoms, pt.beta[atoms], pt.b)
            ci = bootstrap_auroc_ci(p, y[ev], B=cfg.bootstrap, seed=int(ctx.seed), groups=f.sample_group()[ev])
            enr = (content_enrichment(pt.info["selected"], classes.contentful, classes.active)
                   if classes is not None else None)
            points.append({"lam": pt.lam, "b": pt.b, "atoms": atoms, "beta": pt.beta[atoms], "ci": ci,
                           "p_eval": p, "content_fraction": None if enr is None else enr.fraction,
                           "enrichment": enr, "info": pt.info})
        ref = next(q for q in points if q["lam"] == float(lam_ref))
        return {"points": points, "ref": ref, "lam_ref": float(lam_ref), "lam_src": lam_src, "n_train": n_train,
                "n_eval": int(ev.sum()), "A": A, "y": y, "classes": classes}

    # ------------------------------------------------------------------ evidence: frontier
    def _emit_frontier(self, ctx, cfg, f, fit, classes_note) -> None:
        pts, ref, n_train, n_eval = fit["points"], fit["ref"], fit["n_train"], fit["n_eval"]
        lam_ref = fit["lam_ref"]
        classes = fit["classes"]
        best = max(pts, key=lambda q: (q["ci"].estimate, -q["atoms"].size))
        rows = [[q["lam"], q["lam"] / n_train, int(q["atoms"].size), q["ci"].estimate, q["ci"].low, q["ci"].high,
                 q["content_fraction"], q["info"]["kkt_violation_per_sample"], bool(q["info"]["success"]),
                 q["lam"] == lam_ref] for q in pts]
        labels = classes.labels() if classes is not None else None
        order = np.argsort(-ref["beta"], kind="stable")
        atom_rows = [[int(ref["atoms"][i]), float(ref["beta"][i]),
                      str(labels[ref["atoms"][i]]) if labels is not None else None] for i in order]

        figs = [frontier_figure(ctx, pts, lam_ref), content_figure(ctx, pts, lam_ref, n_train, classes_note)]
        n_ref = int(ref["atoms"].size)
        if n_ref == 0:
            ref_text = (f"At the reference lambda = {lam_ref:g} (summed BCE; {lam_ref / n_train:.4g} per training "
                        f"sample) the monitor selects no atom at this sample size ({n_train} training samples): "
                        f"the penalty outweighs what any atom gains in log-likelihood, every evaluation sample "
                        f"gets the same p_IMS and the AUROC is {fmt_ci(ref['ci'])}, no better than chance.")
        else:
            ref_text = (f"At the reference lambda = {lam_ref:g} (summed BCE; {lam_ref / n_train:.4g} per training "
                        f"sample) the monitor selects {n_ref} atom(s) and its evaluation AUROC is "
                        f"{fmt_ci(ref['ci'])}.")
        e = ref["enrichment"]
        cf_text = _enrichment_text(e, n_ref, classes_note)
        summary = (f"{f.n} crops of split {f.split!r}: the BOGO (in scope) and inverse-BOGO (out of scope) crop of "
                   f"{len(f.row_ids)} rows in {len(np.unique(f.row_group))} dependence groups (by {cfg.group_by}), whole "
                   f"groups split into {n_train} training and {n_eval} evaluation samples "
                   f"({f.n_no_inverse} row(s) without an inverse crop and {f.n_no_bogo} without a BOGO crop "
                   f"were left out). {ref_text} Along the sweep of {len(pts)} penalties the best "
                   f"evaluation AUROC (chosen on the evaluation samples, so optimistic) is {fmt_ci(best['ci'])} at lambda = {best['lam']:g} "
                   f"({best['lam'] / n_train:.4g} per sample) with {best['atoms'].size} atom(s); at the reference "
                   f"lambda {cf_text}.")
        with_atoms = [q for q in pts if q["atoms"].size]
        if with_atoms:
            top = max(with_atoms, key=lambda q: q["lam"])
            summary += (f" The largest lambda of the sweep that still selects an atom is {top['lam']:g} "
                        f"({top['lam'] / n_train:.4g} per sample; {top['atoms'].size} atom(s), AUROC "
                        f"{top['ci'].estimate:.3f}).")
        else:
            summary += " No lambda of the sweep selects an atom."
        max_kkt = max(q["info"]["kkt_violation_per_sample"] for q in pts)
        ctx.emit(
            id=FRONTIER_ITEM,
            title="Out-of-model-scope monitor: the lambda frontier",
            summary=summary,
            objectives=["EXP-05", "EXP-06", "EXP-07", "DA-02", "IMP-08"],
            metrics={
                "auroc_at_lambda_ref": metric(ref["ci"].estimate, "", True,
                                              "evaluation AUROC of the monitor at the reference lambda"),
                "auroc_at_lambda_ref_low": metric(ref["ci"].low, "", True, "bootstrap 95% interval, low end"),
                "auroc_at_lambda_ref_high": metric(ref["ci"].high, "", True, "bootstrap 95% interval, high end"),
                "n_selected_at_lambda_ref": metric(n_ref, "atoms"),
                **_enrichment_metrics(e),
                "lambda_ref": metric(lam_ref, "summed log-loss", description="reference penalty, summed BCE"),
                "lambda_ref_per_sample": metric(lam_ref / n_train, "log-loss per sample",
                                                description="lambda_ref / n_train"),
                "n_train": metric(n_train, "samples"), "n_eval": metric(n_eval, "samples"),
                "n_rows": metric(len(f.row_ids), "rows"),
                "n_groups_train": metric(len(np.unique(f.row_group[f.row[f.is_train]])), "groups",
                                         description=f"dependence groups ({cfg.group_by}) in the fitting part"),
                "n_groups_eval": metric(len(np.unique(f.row_group[f.row[~f.is_train]])), "groups",
                                        description=f"dependence groups ({cfg.group_by}) in the evaluation part"),
                "n_rows_without_inverse": metric(f.n_no_inverse, "rows"),
                "n_rows_without_bogo": metric(f.n_no_bogo, "rows"),
                "best_auroc": metric(best["ci"].estimate, "", True), "n_selected_at_best_auroc":
                    metric(int(best["atoms"].size), "atoms"), "lambda_at_best_auroc": metric(best["lam"], ""),
                "max_kkt_violation_per_sample": metric(max_kkt, "log-loss per sample per unit weight", False),
                "n_lambdas": metric(len(pts), ""),
            },
            tables=[
                table(SWEEP_TABLE, [SWEEP_LAMBDA, "lambda / n_train", SWEEP_ATOMS, SWEEP_AUROC,
                                    "95% low", "95% high", "content fraction", "KKT violation / n",
                                    "optimizer converged", "reference"], rows,
                      note="Every lambda's monitor is fitted on the training samples and scored on the evaluation "
                           "samples; the content fraction is empty where no atom is selected."),
                table("Selected atoms at the reference lambda", ["atom", "beta", "class"], atom_rows,
                      note=None if atom_rows else "No atom is selected at the reference lambda."),
                table(ENRICHMENT_TABLE, [SWEEP_LAMBDA, "lambda / n_train", SWEEP_ATOMS, "classified selected",
                                         "contentful selected", "content fraction", "base rate",
                                         "enrichment (x base rate)", "p (one-sided hypergeometric)", "reference"],
                      [[q["lam"], q["lam"] / n_train, int(q["atoms"].size)]
                       + ([None] * 6 if q["enrichment"] is None else
                          [q["enrichment"].n_selected, q["enrichment"].n_selected_contentful,
                           q["enrichment"].fraction, q["enrichment"].base_rate, q["enrichment"].enrichment,
                           q["enrichment"].p_value])
                       + [q["lam"] == lam_ref] for q in pts],
                      note=("Among the atoms the content/style split classifies (its active atoms): content "
                            "fraction = contentful selected / classified selected, base rate = contentful / "
                            "classified atoms, enrichment = their ratio, p = P(X >= contentful selected) for X "
                            "hypergeometric (as many atoms drawn at random from the classified ones); p = 1 and "
                            "no fraction where no atom is selected." if classes is not None
                            else f"Unavailable: {classes_note}.")),
            ],
            figures=figs,
            method=(f"docs/method.md, OOMS monitor. Sign-constrained L1 logistic regression (b <= 0, beta >= 0) "
                    f"on the binary support of the pooled summary's code, BCE summed over the {n_train} training "
                    f"samples, L-BFGS-B warm-started along the lambda path from the largest lambda; an atom is "
                    f"selected when beta > {cfg.select_tol:g}. AUROC from average ranks (ties one half) with a "
                    f"percentile cluster bootstrap of {cfg.bootstrap} resamples over the dependence groups "
                    f"(ooms.group_by = {cfg.group_by!r}); whole groups split {cfg.train_fraction:.0%} / "
                    f"{1 - cfg.train_fraction:.0%} with the run seed, so no group is in both parts. The 'best' "
                    f"AUROC of the sweep is chosen on the evaluation samples themselves and is therefore "
                    f"optimistic; the headline is the reference lambda, fixed in advance ({fit['lam_src']}). "
                    f"Content enrichment: the selected atoms' contentful share among the atoms the content/style "
                    f"split classifies, against that share over all classified atoms, with a one-sided "
                    f"hypergeometric test (P(X >= observed), scipy.stats.hypergeom)."),
        )

    # ------------------------------------------------------------------ evidence: the exportable monitor
    def _emit_monitor(self, ctx, cfg, f, fit, k, coder) -> None:
        from ..analysis.roc import detection_rate_at_retention
        from ..artifacts.dictionary import FILENAME as DICT_FILE
        from ..fsutil import sha256_file

        ref = fit["ref"]
        ye = fit["y"][~f.is_train]
        p = ref["p_eval"]
        det = detection_rate_at_retention(p[ye], p[~ye], cfg.retention)
        values, counts = np.unique(p[ye], return_counts=True)
        n_sel = int(ref["atoms"].size)
        hashes = {CHECKPOINT_INPUT: sha256_file(ctx.upstream("training") / "model.pt"),
                  DICTIONARY_INPUT: sha256_file(ctx.upstream("ksvd") / DICT_FILE)}
        ctx.emit(
            id=MONITOR_ITEM,
            title="Exportable runtime monitor",
            summary=(f"The atom monitor at the reference lambda = {fit['lam_ref']:g} (BCE summed over the "
                     f"{fit['n_train']} training samples; {fit['lam_ref'] / fit['n_train']:.4g} per training sample; "
                     f"{fit['lam_src']}): intercept b = {ref['b']:.4g} "
                     f"and {n_sel} selected atom(s) of K = {f.n_atoms}, on codes with k = {k} ({coder}). A crop is "
                     f"flagged out of scope when p_IMS < {det.threshold:.6g}, the threshold that keeps "
                     f"{cfg.retention:.0%} of the {int(ye.sum())} in-scope evaluation samples; it flags "
                     f"{det.detection_rate:.0%} of the {int((~ye).sum())} out-of-scope ones. "
                     + ("With no atom the monitor gives every input the same p_IMS and flags none: at this "
                        "penalty and sample size it is no monitor, and 'evidence monitor export' refuses it unless "
                        "--allow-empty. " if n_sel == 0 else "") +
                     "'evidence monitor export' writes it as monitor.json, bound by sha256 to the checkpoint and "
                     "dictionary recorded in this item's provenance."),
            objectives=["IMP-08", "EXP-08"],
            metrics={"b": metric(ref["b"], "logit"), "k": metric(k, "atoms per code"),
                     "n_atoms": metric(int(f.n_atoms), "atoms"), "n_selected": metric(n_sel, "atoms"),
                     "lambda": metric(fit["lam_ref"], "summed log-loss"),
                     "lambda_per_sample": metric(fit["lam_ref"] / fit["n_train"], "log-loss per sample"),
                     "retention": metric(cfg.retention, ""),
                     "threshold_at_retention": metric(det.threshold, "p_IMS"),
                     "detection_rate_at_retention": metric(det.detection_rate, "", True),
                     "auroc": metric(ref["ci"].estimate, "", True),
                     "n_calibration": metric(int(ye.sum()), "samples",
                                             description="in-scope evaluation samples behind the threshold")},
            tables=[table(SETTINGS_TABLE, ["setting", "value"],
                          [["coder", coder], ["k", str(k)], ["n_atoms", str(int(f.n_atoms))], ["cue_patch", "0"]],
                          note="How the monitor's input is coded: the pooled summary over the non-cue patches, "
                               "coded with k steps of the coder against the ksvd stage's dictionary."),
                    table(ATOMS_TABLE, ["atom", "beta"],
                          [[int(a), float(b)] for a, b in zip(ref["atoms"], ref["beta"])],
                          note="The monitor's logit is b + the sum of beta over the listed atoms that fire."),
                    table(CALIBRATION_TABLE, ["p_IMS", "in-scope samples"],
                          [[float(v), int(c)] for v, c in zip(values, counts)],
                          note="Distinct p_IMS of the in-scope evaluation samples (ascending); the export derives "
                               "the threshold for any retention from them.")],
            inputs=hashes,
            method=("docs/method.md, OOMS monitor. The threshold is the order statistic of the in-scope evaluation "
                    "scores that keeps the retention share (ties kept); scores computed in float64 in atom order."),
        )
