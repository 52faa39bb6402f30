"""``qualification`` runner: every analysis re-run on planted ground truth, inside every run.

The dossier's measurements come from tools whose output nobody checks by hand (K-SVD,
the content/style split, the reliance score, the OOMS fit, the AUROC). This stage
calibrates those instruments first: each one is fed a small synthetic problem whose
answer is known by construction, and the item reports how well the answer comes back, as
numbers. The acceptance criteria are checks in ``claims.yaml`` (claim CLM-TQ in the
built-in file) on those numbers, evaluated by the gate policy like every other check
(:mod:`evidence.assurance.policy`, :mod:`evidence.assurance.verdicts`): the runner states no threshold and no
pass or fail. The idea follows tool qualification as DO-330
describes it (a tool whose output is not verified must itself be verified); it is a
calibration in that spirit, not a claim of DO-330 compliance.

The planted problems are hard enough that a plausible wrong analysis misses the answer (a
split on the std alone or on max/min, a reliance score without the head, an L1 fit without
its sign constraints): the stage computes those wrong answers too, as controls, so the
dossier shows that each problem tells a right analysis from a wrong one. The truth of the
reliance problem is what removing each atom does to the head's keypoints, not the
reliance formula. Two more CV problems plant 25 % and 75 % of the atoms invariant, where
the median threshold of the split cannot be right (it puts about half of the active atoms
on each side): their precision and recall are reported as a known limitation of the rule.

The planted problems are independent of the model and data: the stage requires no other
stage and runs in a few seconds. They are drawn from the section's own ``seed`` (not
``run.seed``), so every run of every seed calibrates on the same problems. Each problem
is drawn ``repeats`` times and the worst repeat is reported.

The planted problems, the section and the worst-draw rule are
:mod:`evidence.runners.qualification_problems`; the item's text, tables and metrics
:mod:`evidence.runners.qualification_report`.

Artifacts: ``qualification.json`` (every repeat's measurements). Evidence item
``qualification.summary``; its metrics are the criteria (:data:`CRITERIA`), the median
rule's limitation (:data:`LIMITATIONS`) and the controls (:data:`CONTROLS`).
"""

from __future__ import annotations

import math
import time

from .base import Runner, register, table
from .qualification_problems import (ANALYSES, CONTROLS, CRITERIA, INVARIANT_SHARES, LIMITATIONS, REPORTED,
                                     QualificationConfig, check_sizes, problem_seed, worst)
from .qualification_report import control_rows, method_text, recovery_rows, summary_metrics, summary_text

_OTHER_METRICS = ("n_repeats", "ksvd_n_samples", "cv_n_patches", "cv_n_atoms", "reliance_n_images",
                  "ooms_n_samples", "auroc_n_samples", "ksvd_ve", "ksvd_oracle_ve", "reliance_max_rel_error",
                  "ooms_lambda_per_sample")


@register
class QualificationRunner(Runner):
    name = "qualification"
    version = "2"
    description = "each analysis re-run on planted ground truth (tool qualification in the spirit of DO-330)"
    config_class = QualificationConfig
    # the planted problems come from the section's own seed: retraining seeds share one calibration
    seed_independent = True
    emits = {"qualification.summary": tuple(CRITERIA) + tuple(LIMITATIONS) + tuple(CONTROLS) + _OTHER_METRICS}

    def run(self, ctx):
        cfg: QualificationConfig = ctx.section
        check_sizes(cfg)
        runs: dict[str, list[dict]] = {}
        for a, (name, fn) in enumerate(ANALYSES):
            t0 = time.perf_counter()
            runs[name] = [fn(cfg, problem_seed(cfg.seed, a, r)) for r in range(cfg.repeats)]
            ctx.log(f"{name}: {cfg.repeats} planted draw(s) in {time.perf_counter() - t0:.2f} s")
        measured = {m: worst([rep[m] for reps in runs.values() for rep in reps if m in rep], m)
                    for m in REPORTED}
        # the VE pair shown is the repeat with the worst gap, so it matches the gap reported
        gap_rep = max(runs["ksvd"], key=lambda rep: rep["ksvd_ve_gap"])
        measured["ksvd_ve"], measured["ksvd_oracle_ve"] = gap_rep["ksvd_ve"], gap_rep["ksvd_oracle_ve"]
        undefined = [m for m in (*CRITERIA, *LIMITATIONS) if not math.isfinite(measured[m])]
        ctx.save_json("qualification.json", {"config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
                                             "repeats": runs,
                                             "worst": {k: (v if math.isfinite(v) else None)
                                                       for k, v in measured.items()}})
        n_planted = {p: runs["cv_split"][0][f"cv_n_planted_invariant{p}"] for p in INVARIANT_SHARES}
        rep_rows = [[name, r + 1, "; ".join(f"{k} = {v:.6g}" for k, v in rep.items())]
                    for name, reps in runs.items() for r, rep in enumerate(reps)]
        lam_n = cfg.ooms_lambda / cfg.ooms_samples
        ctx.emit(
            id="qualification.summary",
            title="Tool qualification: the analyses on planted ground truth",
            summary=summary_text(cfg, measured, n_planted, undefined),
            objectives=["TQ-01", "QA-01"],
            metrics=summary_metrics(cfg, measured, lam_n),
            tables=[
                table("Recovery of the planted answers",
                      ["analysis", "planted truth", "measured recovery", "metrics"], recovery_rows(cfg, measured,
                                                                                                n_planted),
                      note=f"Worst of {cfg.repeats} independent draw(s) per problem. The acceptance criteria are "
                           f"the gate checks on these metrics (the claims file in the bundle, or a gate policy). "
                           f"The 25 % and 75 % rows show what the median threshold of the split gets when the "
                           f"invariant share is not one half."),
                table("Controls: wrong analyses on the same planted problems",
                      ["analysis", "wrong variant", "measured", "metrics"], control_rows(measured),
                      note=f"Most favourable of {cfg.repeats} draw(s) to the wrong variant. Each planted problem "
                           f"is meant to tell the analysis from its wrong variant."),
                table("Every draw", ["analysis", "draw", "measurements"], rep_rows),
            ],
            method=method_text(cfg, lam_n, n_planted),
        )
