"""The ``qualification.summary`` item's text, tables and metrics, from the worst draw of every planted problem.

``m`` (or ``measured``) maps each reported metric to its worst draw
(:func:`evidence.runners.qualification_problems.worst`); ``n_planted`` maps an invariant
share in percent (:data:`~evidence.runners.qualification_problems.INVARIANT_SHARES`) to
the number of atoms planted invariant; ``lam_n`` is the OOMS penalty per sample.
"""

from __future__ import annotations

from .base import metric
from .qualification_problems import (ATOM_MATCH_COS, CONTROLS, CRITERIA, CV_RATE_RANGE, INVARIANT_SHARES,
                                     QualificationConfig)


def _pct(n: int, K: int) -> str:
    return f"{n} of {K} ({100 * n / K:.0f} %)"


def summary_text(cfg: QualificationConfig, m: dict, n_planted: dict, undefined: list[str]) -> str:
    """The item's summary: the measurements, the median rule's limitation, the controls and the sample sizes;
    ``undefined``: the criteria and limitations whose worst draw is NaN."""
    sizes = (f"{cfg.repeats} draw(s) of each problem: K-SVD on {cfg.ksvd_samples} samples (d = {cfg.ksvd_dim}, "
             f"K = {cfg.ksvd_atoms}, k = {cfg.ksvd_nnz}) and {cfg.ksvd_heldout} held out; the CV split on "
             f"{cfg.cv_atoms} atoms x {cfg.cv_domains} domains x {cfg.cv_patches_per_domain} patches (three "
             f"tables); reliance on {cfg.reliance_atoms} atoms, each removed from {cfg.reliance_images} images "
             f"of {cfg.reliance_grid}x{cfg.reliance_grid} patches; the OOMS fit on {cfg.ooms_samples} samples; "
             f"the AUROC on {cfg.auroc_samples} scores")
    # the measurements only: each criterion's verdict is the claims file's check on its metric
    head = (f"Worst of {cfg.repeats} draw(s) per planted problem: K-SVD recovered "
            f"{m['ksvd_atoms_recovered']:.1%} of the planted atoms with a held-out VE gap of "
            f"{m['ksvd_ve_gap']:.2g} to the true dictionary; the CV split found the invariant atoms (half of "
            f"them planted) with precision {m['cv_precision']:.3f} and recall {m['cv_recall']:.3f}; the "
            f"reliance scores rank with Spearman {m['reliance_spearman']:.4f} against the keypoint "
            f"displacement that removing each atom causes; the OOMS fit found the support with precision "
            f"{m['ooms_support_precision']:.3f} and recall {m['ooms_support_recall']:.3f} with "
            f"{cfg.ooms_negative} negative-effect feature(s) planted (KKT violation "
            f"{m['ooms_kkt_violation']:.1e} per sample, optimizer success {m['ooms_success']:.0f}); the rank "
            f"AUROC differs from the pairwise count by {m['auroc_abs_diff']:.1e}.")
    limits = (f" Limitation of the median rule: with {_pct(n_planted[25], cfg.cv_atoms)} atoms planted "
              f"invariant the split's contentful class has precision {m['cv_precision_invariant25']:.3f} "
              f"(recall {m['cv_recall_invariant25']:.3f}); with {_pct(n_planted[75], cfg.cv_atoms)} its recall "
              f"is {m['cv_recall_invariant75']:.3f} (precision {m['cv_precision_invariant75']:.3f}). The "
              f"threshold is the median CV, so about half of the active atoms are called contentful whatever "
              f"the true share: the split is right only where about half of the atoms are invariant.")
    controls = (f" Controls, wrong analyses on the same problems (the draw most favourable to them): a median "
                f"split on the std alone gets precision {m['cv_precision_std_rule']:.3f} and recall "
                f"{m['cv_recall_std_rule']:.3f}, on max/min {m['cv_precision_maxmin_rule']:.3f} and "
                f"{m['cv_recall_maxmin_rule']:.3f}; E|x_j| without the head ranks with Spearman "
                f"{m['reliance_spearman_headless']:.3f} against the ablation; an L1 fit without the sign "
                f"constraints selects the support with precision "
                f"{m['ooms_support_precision_unconstrained']:.3f}.")
    if undefined:
        head += (f" Undefined (null, a draw gave NaN, so the measurement did not come back): "
                 f"{', '.join(undefined)}.")
    return f"{head}{limits}{controls} Sample sizes: {sizes}."


def recovery_rows(cfg: QualificationConfig, m: dict, n_planted: dict) -> list[list]:
    """Rows of the recovery table: per analysis its planted truth, the measured recovery and its metrics."""
    leak = f"{cfg.cv_leak_min:g}-{cfg.cv_leak_max:g}"
    cv_truth = (f"atoms with one rate on all {cfg.cv_domains} domains (relative jitter {cfg.cv_noise:g}), the "
                f"rest at their rate on a home domain and {leak} of it elsewhere")
    rows = [
        ["K-SVD", f"random unit dictionary, {cfg.ksvd_atoms} atoms in d = {cfg.ksvd_dim}, {cfg.ksvd_nnz}-sparse "
                  f"codes, noise std {cfg.ksvd_noise:g}",
         f"{m['ksvd_atoms_recovered']:.1%} of atoms at |cos| >= {ATOM_MATCH_COS:g}; held-out VE "
         f"{m['ksvd_ve']:.4f} vs {m['ksvd_oracle_ve']:.4f} with the true dictionary",
         "ksvd_atoms_recovered, ksvd_ve_gap"],
        ["content/style CV split", f"{cfg.cv_atoms // 2} of {cfg.cv_atoms} {cv_truth}",
         f"contentful precision {m['cv_precision']:.3f}, recall {m['cv_recall']:.3f}", "cv_precision, cv_recall"],
    ]
    for p in INVARIANT_SHARES:
        rows.append([f"content/style CV split, {p} % invariant", f"{n_planted[p]} of {cfg.cv_atoms} {cv_truth}",
                     f"contentful precision {m[f'cv_precision_invariant{p}']:.3f}, recall "
                     f"{m[f'cv_recall_invariant{p}']:.3f}",
                     f"cv_precision_invariant{p}, cv_recall_invariant{p}"])
    rows += [
        ["head reliance", f"soft-argmax head over {cfg.reliance_grid}x{cfg.reliance_grid} patches, "
                          f"{cfg.reliance_atoms} atoms; truth: the keypoint displacement when an atom is "
                          f"removed",
         f"Spearman {m['reliance_spearman']:.4f} with the ablation effects; relative error of the scores "
         f"{m['reliance_max_rel_error']:.1e} against ||W d_j|| E|x_j| known by construction",
         "reliance_spearman, reliance_max_rel_error"],
        ["OOMS L1 logistic fit", f"{cfg.ooms_support} of {cfg.ooms_features} binary features raise the label, "
                                 f"{cfg.ooms_negative} lower it",
         f"support precision {m['ooms_support_precision']:.3f}, recall {m['ooms_support_recall']:.3f}; KKT "
         f"violation per sample {m['ooms_kkt_violation']:.1e}; optimizer success {m['ooms_success']:.0f}",
         "ooms_support_precision, ooms_support_recall, ooms_kkt_violation, ooms_success"],
        ["AUROC", f"independent pairwise count on {cfg.auroc_samples} scores with {cfg.auroc_levels} levels",
         f"|difference| {m['auroc_abs_diff']:.1e}", "auroc_abs_diff"],
    ]
    return rows

def control_rows(m: dict) -> list[list]:
    """Rows of the controls table: per wrong analysis what it measured on the same planted problem."""
    return [
        ["content/style CV split", "median split on the std alone",
         f"precision {m['cv_precision_std_rule']:.3f}, recall {m['cv_recall_std_rule']:.3f}",
         "cv_precision_std_rule, cv_recall_std_rule"],
        ["content/style CV split", "median split on max/min",
         f"precision {m['cv_precision_maxmin_rule']:.3f}, recall {m['cv_recall_maxmin_rule']:.3f}",
         "cv_precision_maxmin_rule, cv_recall_maxmin_rule"],
        ["head reliance", "E|x_j| alone, without ||W d_j||",
         f"Spearman {m['reliance_spearman_headless']:.4f}", "reliance_spearman_headless"],
        ["OOMS L1 logistic fit", "L1 fit without the sign constraints",
         f"support precision {m['ooms_support_precision_unconstrained']:.3f}",
         "ooms_support_precision_unconstrained"],
    ]

def summary_metrics(cfg: QualificationConfig, m: dict, lam_n: float) -> dict:
    """The item's metrics: the criteria, the limitations, the controls and the sample sizes, with units."""
    def crit(name: str, unit: str, desc: str) -> dict:
        return metric(m[name], unit, higher_is_better=CRITERIA[name], description=desc)

    out = {
        "ksvd_atoms_recovered": crit("ksvd_atoms_recovered", "",
                                     f"share of planted atoms matched by a learned atom at |cos| >= "
                                     f"{ATOM_MATCH_COS:g}"),
        "ksvd_ve_gap": crit("ksvd_ve_gap", "", "held-out VE of the true dictionary minus the learned one's, "
                                               "both coded by matching pursuit at the same k"),
        "ksvd_ve": metric(m["ksvd_ve"], "", True, "held-out VE of the learned dictionary"),
        "ksvd_oracle_ve": metric(m["ksvd_oracle_ve"], "", None, "held-out VE of the true dictionary"),
        "cv_precision": crit("cv_precision", "", "share of atoms called contentful that were planted invariant "
                                                 "(half of the atoms planted invariant)"),
        "cv_recall": crit("cv_recall", "", "share of planted invariant atoms called contentful (half of the "
                                           "atoms planted invariant)"),
        "reliance_spearman": crit("reliance_spearman", "", "rank correlation of the reliance scores with the "
                                                           "mean keypoint displacement caused by removing "
                                                           "each atom"),
        "reliance_max_rel_error": metric(m["reliance_max_rel_error"], "", False,
                                         "largest relative error of the scores against ||W d_j|| (known by "
                                         "construction) x E|x_j| counted from the codes"),
        "ooms_support_precision": crit("ooms_support_precision", "", "selected features that raise the label"),
        "ooms_support_recall": crit("ooms_support_recall", "", "label-raising features selected"),
        "ooms_kkt_violation": crit("ooms_kkt_violation", "per sample",
                                   "largest projected-gradient entry at the fit, divided by the sample count"),
        "ooms_success": crit("ooms_success", "", "1 when the optimizer reported convergence on every draw"),
        "ooms_lambda_per_sample": metric(lam_n, "", None, "L1 penalty of the fit divided by its sample count"),
        "auroc_abs_diff": crit("auroc_abs_diff", "", "|rank-based AUROC - pairwise count|"),
        "n_repeats": metric(cfg.repeats, "draws"),
        "ksvd_n_samples": metric(cfg.ksvd_samples, "samples"),
        "cv_n_patches": metric(cfg.cv_patches_per_domain * cfg.cv_domains, "patches"),
        "cv_n_atoms": metric(cfg.cv_atoms, "atoms"),
        "reliance_n_images": metric(cfg.reliance_images, "images"),
        "ooms_n_samples": metric(cfg.ooms_samples, "samples"),
        "auroc_n_samples": metric(cfg.auroc_samples, "scores"),
    }
    for p in INVARIANT_SHARES:
        out[f"cv_precision_invariant{p}"] = metric(
            m[f"cv_precision_invariant{p}"], "", True,
            f"share of atoms called contentful that were planted invariant, {p} % of the atoms planted "
            f"invariant (the median rule calls about half contentful)")
        out[f"cv_recall_invariant{p}"] = metric(
            m[f"cv_recall_invariant{p}"], "", True,
            f"share of planted invariant atoms called contentful, {p} % of the atoms planted invariant")
    for name, desc in CONTROLS.items():
        out[name] = metric(m[name], "", None, f"control: {desc}; the draw most favourable to it")
    return out

def method_text(cfg: QualificationConfig, lam_n: float, n_planted: dict) -> str:
    """The method paragraph, built from the section that ran."""
    lo, hi = CV_RATE_RANGE
    return (
        "Before its measurements on the model are read, each analysis is run on a small synthetic problem "
        "whose answer is planted, with the same code the other stages call, and, where a plausible wrong "
        "analysis exists, that wrong analysis is run on the same problem as a control. K-SVD learns a "
        "dictionary from sparse combinations of a random one plus noise; a planted atom counts as recovered "
        f"when a learned atom has |cos| >= {ATOM_MATCH_COS:g} with it, and the held-out VE is compared with "
        "that of the true dictionary under the same coder (the oracle). The content/style split gets "
        f"activation counts drawn binomially ({cfg.cv_patches_per_domain} patches per domain) from planted "
        f"rates of {cfg.cv_atoms} atoms on {cfg.cv_domains} domains, base rates log-uniform in [{lo:g}, {hi:g}]: "
        f"an invariant atom has its base rate on every domain with a relative Gaussian jitter of "
        f"{cfg.cv_noise:g}, a domain-specific atom its base rate on a home domain and a fraction drawn in "
        f"[{cfg.cv_leak_min:g}, {cfg.cv_leak_max:g}] of it elsewhere. With these settings the noisiest "
        "invariant atoms come close to the mildest specific ones, so that a median split on the std alone "
        "(which follows the base rate) or on max/min (which follows one extreme domain) is the control. The "
        f"criteria come from the table with {cfg.cv_atoms // 2} atoms invariant; two more tables plant "
        f"{n_planted[25]} and {n_planted[75]} invariant atoms: the median threshold calls about half of the "
        f"active atoms ({cfg.cv_atoms // 2}) contentful whatever the true share, so at most {n_planted[25]} of "
        f"them can be right in the first (precision near {n_planted[25] / (cfg.cv_atoms // 2):.2f}) and at most "
        f"{cfg.cv_atoms // 2} of the {n_planted[75]} invariant atoms can be found in the second (recall near "
        f"{(cfg.cv_atoms // 2) / n_planted[75]:.2f}). Reliance gets a soft-argmax head like the model's (W [4, d] "
        f"with orthogonal rows, d = {cfg.reliance_dim}, no bias; softmax over the "
        f"{cfg.reliance_grid}x{cfg.reliance_grid} patches, keypoints the weighted patch centres) over tokens "
        f"that are sparse codes ({cfg.reliance_nnz} of {cfg.reliance_atoms} atoms per non-cue token, signed "
        f"coefficients, firing rates spread over {cfg.reliance_rate_decades:g} decades, the atoms' head "
        f"responses ||W d_j|| over more than a decade) of {cfg.reliance_images} images; the truth is "
        "measured, not computed by the formula: each atom is removed from every code and the mean keypoint "
        "displacement over the images and corners is the atom's importance, which the reliance score "
        "(||W d_j|| E|x_j|, computed through the reliance stage's own functions) must rank, and the score "
        "without the head's response is the control. The OOMS fit gets binary features of which "
        f"{cfg.ooms_support} raise and {cfg.ooms_negative} lower a logistic label: the sign-constrained fit "
        "must keep the negative ones at zero, where the control, an L1 fit without the sign constraints, "
        f"selects them (lambda {cfg.ooms_lambda:g}, {lam_n:.3g} per sample). The AUROC is compared with an "
        "independent count over every positive-negative pair on coarsely rounded scores, so that ties are "
        f"exercised. Each problem is drawn {cfg.repeats} time(s) from the section's seed and the worst draw is "
        "reported (for a control, the draw most favourable to it). This is a calibration of the instrument "
        "in the spirit of DO-330 tool qualification (a tool whose output is not checked by hand is itself "
        "verified), not a claim of DO-330 compliance; it shows the analyses can find a structure that is "
        "there, not that the model has it."
    )
