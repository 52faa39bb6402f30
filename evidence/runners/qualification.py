"""``qualification`` runner: every analysis re-run on planted ground truth, inside every run.

The dossier's measurements come from tools whose output nobody checks by hand (K-SVD,
the content/style split, the reliance score, the OOMS fit, the AUROC). This stage
calibrates those instruments first: each one is fed a small synthetic problem whose
answer is known by construction, and the item reports how well the answer comes back, as
numbers. The acceptance criteria are checks in ``claims.yaml`` (claim CLM-TQ in the
built-in file) on those numbers, evaluated by the gate policy like every other check
(:mod:`evidence.policy`, :mod:`evidence.verdicts`): the runner states no threshold and no
pass or fail. The idea follows tool qualification as DO-330
describes it (a tool whose output is not verified must itself be verified); it is a
calibration in that spirit, not a claim of DO-330 compliance.

The planted problems are independent of the model and data: the stage requires no other
stage and runs in a few seconds. They are drawn from the section's own ``seed`` (not
``run.seed``), so every run of every seed calibrates on the same problems. Each problem
is drawn ``repeats`` times and the worst repeat is reported.

Artifacts: ``qualification.json`` (every repeat's measurements). Evidence item
``qualification.summary``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import ConfigError
from ..sections import config_section
from .base import Runner, metric, register, table

#: |cos| at which a learned atom counts as the planted one
ATOM_MATCH_COS = 0.99

#: the recovery metrics a claim's checks judge (the acceptance criteria), each with its direction:
#: True when higher is better. Their thresholds are in claims.yaml alone; a test checks that
#: every one has a check there and that the check's direction agrees.
CRITERIA: dict[str, bool] = {
    "ksvd_atoms_recovered": True,
    "ksvd_ve_gap": False,
    "cv_precision": True,
    "cv_recall": True,
    "reliance_spearman": True,
    "ooms_support_precision": True,
    "ooms_support_recall": True,
    "ooms_kkt_violation": False,
    "ooms_success": True,
    "auroc_abs_diff": False,
}

_OTHER_METRICS = ("n_repeats", "ksvd_n_samples", "cv_n_patches", "reliance_n_images", "ooms_n_samples",
                 "auroc_n_samples", "ksvd_ve", "ksvd_oracle_ve", "reliance_max_rel_error",
                 "ooms_lambda_per_sample")


@config_section("qualification")
@dataclass
class QualificationConfig:
    seed: int = field(default=0, metadata={"min": 0, "max": 2**31 - 1,
                                           "help": "seed of the planted problems (independent of run.seed, so "
                                                   "every run calibrates on the same problems)"})
    repeats: int = field(default=3, metadata={"min": 1, "max": 100,
                                              "help": "independent draws of every planted problem; the worst "
                                                      "is reported"})
    ksvd_samples: int = field(default=12000, metadata={"min": 100, "max": 10_000_000,
                                                       "help": "training samples of the planted dictionary problem"})
    ksvd_heldout: int = field(default=2000, metadata={"min": 10, "max": 10_000_000,
                                                      "help": "held-out samples the VE is measured on"})
    ksvd_dim: int = field(default=32, metadata={"min": 2, "max": 100_000, "help": "sample dimension d"})
    ksvd_atoms: int = field(default=64, metadata={"min": 2, "max": 100_000, "help": "planted atoms K"})
    ksvd_nnz: int = field(default=3, metadata={"min": 1, "max": 1000, "help": "non-zeros per planted code k"})
    ksvd_epochs: int = field(default=5, metadata={"min": 1, "max": 1000, "help": "K-SVD epochs"})
    ksvd_batch_size: int = field(default=1000, metadata={"min": 1, "max": 10_000_000, "help": "K-SVD minibatch"})
    ksvd_noise: float = field(default=0.02, metadata={"min": 0, "max": 10,
                                                      "help": "per-coordinate std of the additive noise"})
    cv_atoms: int = field(default=64, metadata={"min": 4, "max": 100_000,
                                                "help": "atoms of the planted rates; half are domain-invariant"})
    cv_domains: int = field(default=4, metadata={"min": 2, "max": 1000, "help": "domains of the planted rates"})
    cv_patches_per_domain: int = field(default=2000, metadata={"min": 10, "max": 100_000_000,
                                                               "help": "patches per domain the counts are drawn "
                                                                       "from (binomial sampling noise)"})
    reliance_dim: int = field(default=32, metadata={"min": 5, "max": 100_000, "help": "token dimension d"})
    reliance_atoms: int = field(default=64, metadata={"min": 2, "max": 100_000, "help": "atoms K"})
    reliance_images: int = field(default=200, metadata={"min": 1, "max": 10_000_000,
                                                        "help": "images whose sums of |x_j| estimate E|x_j|"})
    reliance_patches: int = field(default=63, metadata={"min": 1, "max": 100_000, "help": "patches per image"})
    ooms_samples: int = field(default=2000, metadata={"min": 10, "max": 10_000_000,
                                                      "help": "samples of the planted logistic problem"})
    ooms_features: int = field(default=40, metadata={"min": 2, "max": 100_000, "help": "binary features (atoms)"})
    ooms_support: int = field(default=4, metadata={"min": 1, "max": 100_000,
                                                   "help": "features that carry the label"})
    ooms_lambda: float = field(default=40.0, metadata={"min": 0, "max": 1e12,
                                                       "help": "L1 penalty (summed-BCE convention) of the fit"})
    auroc_samples: int = field(default=2000, metadata={"min": 2, "max": 20_000,
                                                       "help": "scores compared with the pairwise count "
                                                               "(O(n^2) memory)"})
    auroc_levels: int = field(default=50, metadata={"min": 2, "max": 1_000_000,
                                                    "help": "distinct score values, so that ties are frequent"})


def check_sizes(cfg: QualificationConfig) -> None:
    """ConfigError naming the fields when the planted problems' sizes contradict each other."""
    for small, large in (("ksvd_nnz", "ksvd_atoms"), ("ooms_support", "ooms_features")):
        if getattr(cfg, small) > getattr(cfg, large):
            raise ConfigError(f"qualification.{small} = {getattr(cfg, small)} exceeds qualification.{large} = "
                              f"{getattr(cfg, large)}: a planted problem cannot use more atoms than it has")


def _seed(base: int, analysis: int, repeat: int) -> int:
    """An int seed per (analysis, repeat), independent streams from one section seed."""
    return int(np.random.SeedSequence([base, analysis, repeat]).generate_state(1)[0])


def qualify_ksvd(cfg: QualificationConfig, seed: int) -> dict:
    """K-SVD on a planted dictionary: share of atoms recovered and the VE gap to the true dictionary."""
    from ..sparse import KSVD, atom_recovery, matching_pursuit, planted_problem, variance_explained

    train = planted_problem(cfg.ksvd_samples, cfg.ksvd_dim, cfg.ksvd_atoms, cfg.ksvd_nnz,
                            noise_std=cfg.ksvd_noise, seed=seed)
    held = planted_problem(cfg.ksvd_heldout, cfg.ksvd_dim, cfg.ksvd_atoms, cfg.ksvd_nnz,
                           noise_std=cfg.ksvd_noise, seed=seed + 1, D=train.D)
    model = KSVD(n_atoms=cfg.ksvd_atoms, nnz=cfg.ksvd_nnz, batch_size=cfg.ksvd_batch_size,
                 epochs=cfg.ksvd_epochs, coder="mp", seed=seed).fit(train.Z)
    recovered, best = atom_recovery(train.D, model.dictionary_, ATOM_MATCH_COS)
    # the oracle codes the held-out set with the true dictionary and the same coder at the
    # same k, so the gap measures the learning alone, not matching pursuit's own error
    oracle = variance_explained(held.Z, train.D, matching_pursuit(held.Z, train.D, cfg.ksvd_nnz))
    ve = model.score(held.Z)
    return {"ksvd_atoms_recovered": recovered, "ksvd_ve": ve, "ksvd_oracle_ve": oracle,
            "ksvd_ve_gap": oracle - ve, "ksvd_min_best_cos": float(best.min())}


def qualify_cv_split(cfg: QualificationConfig, seed: int) -> dict:
    """CV split of sampled counts with half the atoms planted domain-invariant: precision and recall."""
    from ..analysis import content_style, qualification

    # the median split puts half of the active atoms on each side, so planting K // 2
    # invariant atoms is the case in which a perfect answer exists
    planted = qualification.planted_cv_rates(cfg.cv_atoms, cfg.cv_domains, cfg.cv_atoms // 2, seed)
    n_patches = np.full(cfg.cv_domains, cfg.cv_patches_per_domain)
    counts = qualification.sample_counts(planted.rates, n_patches, seed + 1)
    split = content_style.cv_split(content_style.activation_rates(counts, n_patches))
    precision, recall = qualification.precision_recall(split.contentful, planted.content)
    return {"cv_precision": precision, "cv_recall": recall, "cv_n_planted": int(planted.content.sum())}


def qualify_reliance(cfg: QualificationConfig, seed: int) -> dict:
    """Reliance scores of a planted head, with E|x_j| estimated from sampled per-image sums."""
    from ..analysis import qualification, reliance

    planted = qualification.planted_reliance_problem(cfg.reliance_dim, cfg.reliance_atoms, seed)
    rng = np.random.default_rng(seed + 1)
    n_p = np.full(cfg.reliance_images, cfg.reliance_patches)
    # per-image sums of |x_j| scatter around n_patches * E|x_j| (gamma, relative std 0.5), so
    # the estimate goes through mean_abs_per_atom with sampling noise as on real codes
    shape = 4.0
    noise = rng.gamma(shape, 1 / shape, size=(n_p.size, planted.D.shape[1]))
    abs_sums = n_p[:, None] * planted.mean_abs[None, :] * noise
    est = reliance.reliance_scores(planted.W, planted.D, reliance.mean_abs_per_atom(abs_sums, n_p))
    exact = reliance.reliance_scores(planted.W, planted.D, planted.mean_abs)
    rel_err = float(np.max(np.abs(exact - planted.true_scores) / planted.true_scores))
    return {"reliance_spearman": qualification.spearman(est, planted.true_scores),
            "reliance_max_rel_error": rel_err}


def qualify_ooms(cfg: QualificationConfig, seed: int) -> dict:
    """Sign-constrained L1 logistic fit on a planted sparse signal: support recovered, KKT, success."""
    from ..analysis import ooms, qualification

    planted = qualification.planted_logreg(cfg.ooms_samples, cfg.ooms_features, cfg.ooms_support, seed)
    _, _, info = ooms.fit_constrained_l1_logreg(planted.A, planted.y, cfg.ooms_lambda)
    precision, recall = qualification.precision_recall(info["selected"], planted.support)
    return {"ooms_support_precision": precision, "ooms_support_recall": recall,
            "ooms_kkt_violation": info["kkt_violation_per_sample"], "ooms_success": float(info["success"]),
            "ooms_n_selected": info["n_selected"]}


def qualify_auroc(cfg: QualificationConfig, seed: int) -> dict:
    """Rank-based AUROC against the pairwise count on informative scores with many ties."""
    from ..analysis import qualification, roc

    rng = np.random.default_rng(seed)
    y = rng.random(cfg.auroc_samples) < 0.4
    y[:2] = [True, False]  # both classes, whatever the draw
    # positives drawn a little higher, on a coarse grid: an AUROC away from 1/2 and many ties
    raw = rng.standard_normal(cfg.auroc_samples) + 0.8 * y
    scores = np.floor((raw - raw.min()) / (np.ptp(raw) + 1e-12) * (cfg.auroc_levels - 1)) / cfg.auroc_levels
    a, b = roc.auroc(scores, y), qualification.auroc_pairwise(scores, y)
    return {"auroc_abs_diff": abs(a - b), "auroc": a, "auroc_pairwise": b}


#: (name, planted-problem function) in the order the stage runs and reports them
_ANALYSES: tuple[tuple[str, Callable[[QualificationConfig, int], dict]], ...] = (
    ("ksvd", qualify_ksvd), ("cv_split", qualify_cv_split), ("reliance", qualify_reliance),
    ("ooms", qualify_ooms), ("auroc", qualify_auroc),
)
#: metrics whose worst repeat is the largest: the criteria where lower is better, and the score error
_WORST_IS_MAX = {m for m, higher in CRITERIA.items() if not higher} | {"reliance_max_rel_error"}


def worst(values: list[float], name: str) -> float:
    """The least favourable of a metric's repeats (largest for errors, smallest otherwise; NaN wins)."""
    arr = np.asarray(values, dtype=np.float64)
    if np.isnan(arr).any():
        return float("nan")
    return float(arr.max() if name in _WORST_IS_MAX else arr.min())


@register
class QualificationRunner(Runner):
    name = "qualification"
    version = "1"
    description = "each analysis re-run on planted ground truth (tool qualification in the spirit of DO-330)"
    config_class = QualificationConfig
    # the planted problems come from the section's own seed: retraining seeds share one calibration
    seed_independent = True
    emits = {"qualification.summary": tuple(CRITERIA) + _OTHER_METRICS}

    def run(self, ctx):
        cfg: QualificationConfig = ctx.section
        check_sizes(cfg)
        runs: dict[str, list[dict]] = {}
        for a, (name, fn) in enumerate(_ANALYSES):
            t0 = time.perf_counter()
            runs[name] = [fn(cfg, _seed(cfg.seed, a, r)) for r in range(cfg.repeats)]
            ctx.log(f"{name}: {cfg.repeats} planted draw(s) in {time.perf_counter() - t0:.2f} s")
        measured = {m: worst([rep[m] for reps in runs.values() for rep in reps if m in rep], m)
                    for m in (*CRITERIA, "reliance_max_rel_error", "ksvd_ve", "ksvd_oracle_ve")}
        # the VE pair shown is the repeat with the worst gap, so it matches the gap reported
        gap_rep = max(runs["ksvd"], key=lambda rep: rep["ksvd_ve_gap"])
        measured["ksvd_ve"], measured["ksvd_oracle_ve"] = gap_rep["ksvd_ve"], gap_rep["ksvd_oracle_ve"]
        undefined = [m for m in CRITERIA if not math.isfinite(measured[m])]
        ctx.save_json("qualification.json", {"config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
                                             "repeats": runs,
                                             "worst": {k: (v if math.isfinite(v) else None)
                                                       for k, v in measured.items()}})
        rows = self._rows(cfg, measured)
        rep_rows = [[name, r + 1, "; ".join(f"{k} = {v:.6g}" for k, v in rep.items())]
                    for name, reps in runs.items() for r, rep in enumerate(reps)]
        lam_n = cfg.ooms_lambda / cfg.ooms_samples
        sizes = (f"{cfg.repeats} draw(s) of each problem: K-SVD on {cfg.ksvd_samples} samples (d = {cfg.ksvd_dim}, "
                 f"K = {cfg.ksvd_atoms}, k = {cfg.ksvd_nnz}) and {cfg.ksvd_heldout} held out; the CV split on "
                 f"{cfg.cv_atoms} atoms x {cfg.cv_domains} domains x {cfg.cv_patches_per_domain} patches; reliance "
                 f"on {cfg.reliance_atoms} atoms from {cfg.reliance_images} images; the OOMS fit on "
                 f"{cfg.ooms_samples} samples; the AUROC on {cfg.auroc_samples} scores")
        m = measured
        # the measurements only: each criterion's verdict is the claims file's check on its metric
        head = (f"Worst of {cfg.repeats} draw(s) per planted problem: K-SVD recovered "
                f"{m['ksvd_atoms_recovered']:.1%} of the planted atoms with a held-out VE gap of "
                f"{m['ksvd_ve_gap']:.2g} to the true dictionary; the CV split found the invariant atoms with "
                f"precision {m['cv_precision']:.3f} and recall {m['cv_recall']:.3f}; the reliance scores rank "
                f"with Spearman {m['reliance_spearman']:.4f} against the planted ones; the OOMS fit found the "
                f"support with precision {m['ooms_support_precision']:.3f} and recall "
                f"{m['ooms_support_recall']:.3f} (KKT violation {m['ooms_kkt_violation']:.1e} per sample, "
                f"optimizer success {m['ooms_success']:.0f}); the rank AUROC differs from the pairwise count by "
                f"{m['auroc_abs_diff']:.1e}.")
        if undefined:
            head += (f" Undefined (null, a draw gave NaN, so the measurement did not come back): "
                     f"{', '.join(undefined)}.")
        ctx.emit(
            id="qualification.summary",
            title="Tool qualification: the analyses on planted ground truth",
            summary=f"{head} Sample sizes: {sizes}.",
            objectives=["TQ-01", "QA-01"],
            metrics=self._metrics(cfg, measured, lam_n),
            tables=[
                table("Recovery of the planted answers",
                      ["analysis", "planted truth", "measured recovery", "metrics"], rows,
                      note=f"Worst of {cfg.repeats} independent draw(s) per problem. The acceptance criteria are "
                           f"the gate checks on these metrics (the claims file in the bundle, or a gate policy)."),
                table("Every draw", ["analysis", "draw", "measurements"], rep_rows),
            ],
            method=self._method(cfg, lam_n),
        )

    @staticmethod
    def _rows(cfg: QualificationConfig, m: dict) -> list[list]:
        return [
            ["K-SVD", f"random unit dictionary, {cfg.ksvd_atoms} atoms in d = {cfg.ksvd_dim}, {cfg.ksvd_nnz}-sparse "
                      f"codes, noise std {cfg.ksvd_noise:g}",
             f"{m['ksvd_atoms_recovered']:.1%} of atoms at |cos| >= {ATOM_MATCH_COS:g}; held-out VE "
             f"{m['ksvd_ve']:.4f} vs {m['ksvd_oracle_ve']:.4f} with the true dictionary",
             "ksvd_atoms_recovered, ksvd_ve_gap"],
            ["content/style CV split", f"{cfg.cv_atoms // 2} of {cfg.cv_atoms} atoms with one rate on all "
                                       f"{cfg.cv_domains} domains, the rest tied to a home domain",
             f"contentful precision {m['cv_precision']:.3f}, recall {m['cv_recall']:.3f}", "cv_precision, cv_recall"],
            ["head reliance", f"head with ||W d_j|| known by construction, {cfg.reliance_atoms} atoms",
             f"Spearman {m['reliance_spearman']:.4f} with the true scores (E|x| estimated); exact-input relative "
             f"error {m['reliance_max_rel_error']:.1e}", "reliance_spearman"],
            ["OOMS L1 logistic fit", f"{cfg.ooms_support} of {cfg.ooms_features} binary features carry the label",
             f"support precision {m['ooms_support_precision']:.3f}, recall {m['ooms_support_recall']:.3f}; KKT "
             f"violation per sample {m['ooms_kkt_violation']:.1e}; optimizer success {m['ooms_success']:.0f}",
             "ooms_support_precision, ooms_support_recall, ooms_kkt_violation, ooms_success"],
            ["AUROC", f"independent pairwise count on {cfg.auroc_samples} scores with {cfg.auroc_levels} levels",
             f"|difference| {m['auroc_abs_diff']:.1e}", "auroc_abs_diff"],
        ]

    @staticmethod
    def _metrics(cfg: QualificationConfig, m: dict, lam_n: float) -> dict:
        def crit(name: str, unit: str, desc: str) -> dict:
            return metric(m[name], unit, higher_is_better=CRITERIA[name], description=desc)

        return {
            "ksvd_atoms_recovered": crit("ksvd_atoms_recovered", "",
                                         f"share of planted atoms matched by a learned atom at |cos| >= "
                                         f"{ATOM_MATCH_COS:g}"),
            "ksvd_ve_gap": crit("ksvd_ve_gap", "", "held-out VE of the true dictionary minus the learned one's, "
                                                   "both coded by matching pursuit at the same k"),
            "ksvd_ve": metric(m["ksvd_ve"], "", True, "held-out VE of the learned dictionary"),
            "ksvd_oracle_ve": metric(m["ksvd_oracle_ve"], "", None, "held-out VE of the true dictionary"),
            "cv_precision": crit("cv_precision", "", "share of atoms called contentful that were planted invariant"),
            "cv_recall": crit("cv_recall", "", "share of planted invariant atoms called contentful"),
            "reliance_spearman": crit("reliance_spearman", "", "rank correlation of the reliance scores with the "
                                                               "planted ones"),
            "reliance_max_rel_error": metric(m["reliance_max_rel_error"], "", False,
                                             "largest relative error of the scores given the exact E|x|"),
            "ooms_support_precision": crit("ooms_support_precision", "", "selected features that carry the label"),
            "ooms_support_recall": crit("ooms_support_recall", "", "label-carrying features selected"),
            "ooms_kkt_violation": crit("ooms_kkt_violation", "per sample",
                                       "largest projected-gradient entry at the fit, divided by the sample count"),
            "ooms_success": crit("ooms_success", "", "1 when the optimizer reported convergence on every draw"),
            "ooms_lambda_per_sample": metric(lam_n, "", None, "L1 penalty of the fit divided by its sample count"),
            "auroc_abs_diff": crit("auroc_abs_diff", "", "|rank-based AUROC - pairwise count|"),
            "n_repeats": metric(cfg.repeats, "draws"),
            "ksvd_n_samples": metric(cfg.ksvd_samples, "samples"),
            "cv_n_patches": metric(cfg.cv_patches_per_domain * cfg.cv_domains, "patches"),
            "reliance_n_images": metric(cfg.reliance_images, "images"),
            "ooms_n_samples": metric(cfg.ooms_samples, "samples"),
            "auroc_n_samples": metric(cfg.auroc_samples, "scores"),
        }

    @staticmethod
    def _method(cfg: QualificationConfig, lam_n: float) -> str:
        return (
            "Before its measurements on the model are read, each analysis is run on a small synthetic problem "
            "whose answer is planted, with the same code the other stages call. K-SVD learns a dictionary from "
            "sparse combinations of a random one plus noise; a planted atom counts as recovered when a learned "
            f"atom has |cos| >= {ATOM_MATCH_COS:g} with it, and the held-out VE is compared with that of the true "
            "dictionary under the same coder (the oracle). The content/style split gets activation counts drawn "
            "binomially from planted rates in which half the atoms fire equally on every domain and the others "
            "mostly on one home domain; half, because the median threshold puts half of the active atoms on each "
            "side. Reliance gets a head whose rows are orthogonal and atoms built with a known projection on them, "
            "so every atom's score is known without the formula under test; E|x_j| is estimated from noisy "
            "per-image sums. The OOMS fit gets binary features of which a few carry a logistic label "
            f"(lambda {cfg.ooms_lambda:g}, {lam_n:.3g} per sample). The AUROC is compared with an independent "
            "count over every positive-negative pair on coarsely rounded scores, so that ties are exercised. Each "
            f"problem is drawn {cfg.repeats} time(s) from the section's seed and the worst draw is reported. This "
            "is a calibration of the instrument in the spirit of DO-330 tool qualification (a tool whose output "
            "is not checked by hand is itself verified), not a claim of DO-330 compliance; it shows the analyses "
            "can find a structure that is there, not that the model has it."
        )
