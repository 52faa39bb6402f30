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

Artifacts: ``qualification.json`` (every repeat's measurements). Evidence item
``qualification.summary``; its metrics are the criteria (:data:`CRITERIA`), the median
rule's limitation (:data:`LIMITATIONS`) and the controls (:data:`CONTROLS`).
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
    "reliance_max_rel_error": False,
}

#: the CV split on planted shares of invariant atoms other than one half (percent in the
#: metric names): the median threshold cannot recover them, so these metrics show a
#: limitation of the rule, not of its code. Direction as in CRITERIA; worst draw reported.
INVARIANT_SHARES: tuple[int, ...] = (25, 75)
LIMITATIONS: dict[str, bool] = {f"cv_{m}_invariant{p}": True for p in INVARIANT_SHARES
                                for m in ("precision", "recall")}

#: wrong analyses on the same planted problems, each meant to miss the answer: they show
#: that the problem tells the right analysis from the wrong one. The draw most favourable
#: to the wrong analysis is reported (the largest value).
CONTROLS: dict[str, str] = {
    "cv_precision_std_rule": "share of the atoms called contentful by a median split on the std alone that "
                             "were planted invariant (balanced problem)",
    "cv_recall_std_rule": "share of the planted invariant atoms a median split on the std alone calls "
                          "contentful (balanced problem)",
    "cv_precision_maxmin_rule": "share of the atoms called contentful by a median split on max/min that were "
                                "planted invariant (balanced problem)",
    "cv_recall_maxmin_rule": "share of the planted invariant atoms a median split on max/min calls "
                             "contentful (balanced problem)",
    "reliance_spearman_headless": "rank correlation of E|x_j| alone (the score without the head's response) "
                                  "with the ablation effect",
    "ooms_support_precision_unconstrained": "selected features that raise the label, for an L1 fit without "
                                            "the sign constraints",
}

#: rate range of the planted CV problems (log-uniform base rates, more than a decade)
CV_RATE_RANGE = (0.01, 0.3)

_OTHER_METRICS = ("n_repeats", "ksvd_n_samples", "cv_n_patches", "cv_n_atoms", "reliance_n_images",
                  "ooms_n_samples", "auroc_n_samples", "ksvd_ve", "ksvd_oracle_ve", "reliance_max_rel_error",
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
    cv_atoms: int = field(default=1024, metadata={"min": 8, "max": 1_000_000,
                                                  "help": "atoms of each planted rate table (half, 25 % and 75 % "
                                                          "domain-invariant); many, so that the share of misplaced "
                                                          "atoms varies little between draws"})
    cv_domains: int = field(default=4, metadata={"min": 2, "max": 1000, "help": "domains of the planted rates"})
    cv_patches_per_domain: int = field(default=100_000, metadata={"min": 10, "max": 100_000_000,
                                                                  "help": "patches per domain the counts are drawn "
                                                                          "from (binomial sampling noise)"})
    cv_noise: float = field(default=0.22, metadata={"min": 0, "max": 0.5,
                                                    "help": "relative std of an invariant atom's rate across "
                                                            "domains (Gaussian jitter of its one rate)"})
    cv_leak_min: float = field(default=0.3, metadata={"min": 0, "max": 0.99,
                                                      "help": "lowest rate of a domain-specific atom off its home "
                                                              "domain, as a fraction of its home rate"})
    cv_leak_max: float = field(default=0.55, metadata={"min": 0, "max": 0.99,
                                                       "help": "highest such fraction (each atom draws its own "
                                                               "between the two)"})
    reliance_dim: int = field(default=32, metadata={"min": 5, "max": 100_000, "help": "token dimension d"})
    reliance_atoms: int = field(default=64, metadata={"min": 2, "max": 100_000, "help": "atoms K"})
    reliance_images: int = field(default=100, metadata={"min": 1, "max": 1_000_000,
                                                        "help": "images of the planted head problem (each atom is "
                                                                "ablated on all of them)"})
    reliance_grid: int = field(default=8, metadata={"min": 2, "max": 64,
                                                    "help": "patch grid side G (G*G patches, one the cue patch)"})
    reliance_nnz: int = field(default=3, metadata={"min": 1, "max": 1000, "help": "atoms per token code k"})
    reliance_rate_decades: float = field(default=2.0, metadata={"min": 0, "max": 6,
                                                                "help": "spread of the atoms' firing rates, in "
                                                                        "decades (log-uniform weights)"})
    ooms_samples: int = field(default=2000, metadata={"min": 10, "max": 10_000_000,
                                                      "help": "samples of the planted logistic problem"})
    ooms_features: int = field(default=40, metadata={"min": 2, "max": 100_000, "help": "binary features (atoms)"})
    ooms_support: int = field(default=4, metadata={"min": 1, "max": 100_000,
                                                   "help": "features that raise the label (weight > 0)"})
    ooms_negative: int = field(default=2, metadata={"min": 0, "max": 100_000,
                                                    "help": "features that lower it (weight < 0): the sign "
                                                            "constraint must keep them out"})
    ooms_lambda: float = field(default=40.0, metadata={"min": 0, "max": 1e12,
                                                       "help": "L1 penalty (summed-BCE convention) of the fit"})
    auroc_samples: int = field(default=2000, metadata={"min": 2, "max": 20_000,
                                                       "help": "scores compared with the pairwise count "
                                                               "(O(n^2) memory)"})
    auroc_levels: int = field(default=50, metadata={"min": 2, "max": 1_000_000,
                                                    "help": "distinct score values, so that ties are frequent"})


def check_sizes(cfg: QualificationConfig) -> None:
    """ConfigError naming the fields when the planted problems' sizes contradict each other."""
    for small, large in (("ksvd_nnz", "ksvd_atoms"), ("ooms_support", "ooms_features"),
                         ("reliance_nnz", "reliance_atoms")):
        if getattr(cfg, small) > getattr(cfg, large):
            raise ConfigError(f"qualification.{small} = {getattr(cfg, small)} exceeds qualification.{large} = "
                              f"{getattr(cfg, large)}: a planted problem cannot use more atoms than it has")
    if cfg.ooms_support + cfg.ooms_negative > cfg.ooms_features:
        raise ConfigError(f"qualification.ooms_support + ooms_negative = {cfg.ooms_support + cfg.ooms_negative} "
                          f"exceeds qualification.ooms_features = {cfg.ooms_features}: every feature with an "
                          f"effect is a distinct feature")
    if cfg.cv_leak_min > cfg.cv_leak_max:
        raise ConfigError(f"qualification.cv_leak_min = {cfg.cv_leak_min:g} exceeds qualification.cv_leak_max = "
                          f"{cfg.cv_leak_max:g}: expected a range low <= high")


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
    """The CV split of sampled counts on three planted shares of invariant atoms, and two wrong rules.

    Half invariant: the criteria (``cv_precision``, ``cv_recall``) and the controls (a median
    split on the std alone and on max/min, same rates). 25 % and 75 % invariant: the median
    rule's limitation.
    """
    from ..analysis import content_style, qualification

    n_patches = np.full(cfg.cv_domains, cfg.cv_patches_per_domain)
    out: dict = {}
    for i, percent in enumerate((50, *INVARIANT_SHARES)):
        n_content = cfg.cv_atoms // 2 if percent == 50 else round(cfg.cv_atoms * percent / 100)
        planted = qualification.planted_cv_rates(cfg.cv_atoms, cfg.cv_domains, n_content, seed + 2 * i,
                                                 rate_range=CV_RATE_RANGE, noise=cfg.cv_noise,
                                                 leak=(cfg.cv_leak_min, cfg.cv_leak_max))
        counts = qualification.sample_counts(planted.rates, n_patches, seed + 2 * i + 1)
        rates = content_style.activation_rates(counts, n_patches)
        split = content_style.cv_split(rates)
        precision, recall = qualification.precision_recall(split.contentful, planted.content)
        if percent == 50:
            out.update(cv_precision=precision, cv_recall=recall, cv_n_planted=int(planted.content.sum()))
            for kind in ("std", "maxmin"):
                wrong = qualification.median_split(qualification.dispersion(rates, kind), split.active)
                p, r = qualification.precision_recall(wrong, planted.content)
                out[f"cv_precision_{kind}_rule"], out[f"cv_recall_{kind}_rule"] = p, r
        else:
            out.update({f"cv_precision_invariant{percent}": precision, f"cv_recall_invariant{percent}": recall,
                        f"cv_n_planted_invariant{percent}": int(planted.content.sum())})
    return out


def qualify_reliance(cfg: QualificationConfig, seed: int) -> dict:
    """Reliance scores of a planted soft-argmax head against what removing each atom does to its keypoints."""
    from ..analysis import content_style, qualification, reliance
    from ..analysis.pooling import CUE_PATCH

    ph = qualification.planted_head_problem(cfg.reliance_images, cfg.reliance_grid, cfg.reliance_dim,
                                            cfg.reliance_atoms, cfg.reliance_nnz, seed,
                                            rate_decades=cfg.reliance_rate_decades, cue_patch=CUE_PATCH)
    effects = qualification.atom_ablation_effects(ph.W, ph.D, ph.idx, ph.val, ph.n_images, ph.grid, ph.cue_patch)
    # the score through the path the reliance stage takes: per-image sums of |x| over the
    # streamed code entries, E|x_j| over every non-cue patch, then ||W d_j|| E|x_j|
    per_image = ph.grid * ph.grid - 1
    image_ids = np.repeat(np.arange(ph.n_images), per_image * ph.idx.shape[1])
    abs_sums = content_style.per_image_matrix(image_ids, ph.idx.ravel(), ph.n_images, ph.D.shape[1],
                                              values=np.abs(ph.val).ravel())
    mean_abs = reliance.mean_abs_per_atom(abs_sums, np.full(ph.n_images, per_image))
    scores = reliance.reliance_scores(ph.W, ph.D, mean_abs)
    # the formula's arithmetic against ||W d_j|| known by construction and E|x_j| counted directly
    exact = ph.norms * np.bincount(ph.idx.ravel(), weights=np.abs(ph.val).ravel(),
                                   minlength=ph.D.shape[1]) / ph.idx.shape[0]
    used = exact > 0
    rel_err = float(np.max(np.abs(scores[used] - exact[used]) / exact[used])) if used.any() else float("nan")
    return {"reliance_spearman": qualification.spearman(scores, effects),
            "reliance_spearman_headless": qualification.spearman(mean_abs, effects),
            "reliance_max_rel_error": rel_err, "reliance_max_effect": float(effects.max())}


def qualify_ooms(cfg: QualificationConfig, seed: int) -> dict:
    """Sign-constrained L1 logistic fit on a planted sparse signal with negative effects, and the unconstrained fit."""
    from ..analysis import ooms, qualification

    planted = qualification.planted_logreg(cfg.ooms_samples, cfg.ooms_features, cfg.ooms_support, seed,
                                           n_negative=cfg.ooms_negative)
    _, _, info = ooms.fit_constrained_l1_logreg(planted.A, planted.y, cfg.ooms_lambda)
    precision, recall = qualification.precision_recall(info["selected"], planted.support)
    _, _, free = qualification.unconstrained_l1_logreg(planted.A, planted.y, cfg.ooms_lambda, tol=info["tol"])
    return {"ooms_support_precision": precision, "ooms_support_recall": recall,
            "ooms_kkt_violation": info["kkt_violation_per_sample"], "ooms_success": float(info["success"]),
            "ooms_n_selected": info["n_selected"],
            "ooms_n_negative_selected": int((info["selected"] & planted.negative).sum()),
            "ooms_support_precision_unconstrained": qualification.precision_recall(free, planted.support)[0]}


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
#: metrics whose worst repeat is the largest: the criteria where lower is better, the score
#: error, and the controls (the draw most favourable to the wrong analysis)
_WORST_IS_MAX = ({m for m, higher in CRITERIA.items() if not higher} | {"reliance_max_rel_error"}
                 | set(CONTROLS))
_REPORTED = (*CRITERIA, *LIMITATIONS, *CONTROLS, "reliance_max_rel_error")


def worst(values: list[float], name: str) -> float:
    """The least favourable of a metric's repeats (largest for errors and controls, smallest otherwise; NaN wins)."""
    arr = np.asarray(values, dtype=np.float64)
    if np.isnan(arr).any():
        return float("nan")
    return float(arr.max() if name in _WORST_IS_MAX else arr.min())


def _pct(n: int, K: int) -> str:
    return f"{n} of {K} ({100 * n / K:.0f} %)"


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
        for a, (name, fn) in enumerate(_ANALYSES):
            t0 = time.perf_counter()
            runs[name] = [fn(cfg, _seed(cfg.seed, a, r)) for r in range(cfg.repeats)]
            ctx.log(f"{name}: {cfg.repeats} planted draw(s) in {time.perf_counter() - t0:.2f} s")
        measured = {m: worst([rep[m] for reps in runs.values() for rep in reps if m in rep], m)
                    for m in _REPORTED}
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
        sizes = (f"{cfg.repeats} draw(s) of each problem: K-SVD on {cfg.ksvd_samples} samples (d = {cfg.ksvd_dim}, "
                 f"K = {cfg.ksvd_atoms}, k = {cfg.ksvd_nnz}) and {cfg.ksvd_heldout} held out; the CV split on "
                 f"{cfg.cv_atoms} atoms x {cfg.cv_domains} domains x {cfg.cv_patches_per_domain} patches (three "
                 f"tables); reliance on {cfg.reliance_atoms} atoms, each removed from {cfg.reliance_images} images "
                 f"of {cfg.reliance_grid}x{cfg.reliance_grid} patches; the OOMS fit on {cfg.ooms_samples} samples; "
                 f"the AUROC on {cfg.auroc_samples} scores")
        m = measured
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
        ctx.emit(
            id="qualification.summary",
            title="Tool qualification: the analyses on planted ground truth",
            summary=f"{head}{limits}{controls} Sample sizes: {sizes}.",
            objectives=["TQ-01", "QA-01"],
            metrics=self._metrics(cfg, measured, lam_n),
            tables=[
                table("Recovery of the planted answers",
                      ["analysis", "planted truth", "measured recovery", "metrics"], self._rows(cfg, measured,
                                                                                                n_planted),
                      note=f"Worst of {cfg.repeats} independent draw(s) per problem. The acceptance criteria are "
                           f"the gate checks on these metrics (the claims file in the bundle, or a gate policy). "
                           f"The 25 % and 75 % rows show what the median threshold of the split gets when the "
                           f"invariant share is not one half."),
                table("Controls: wrong analyses on the same planted problems",
                      ["analysis", "wrong variant", "measured", "metrics"], self._control_rows(measured),
                      note=f"Most favourable of {cfg.repeats} draw(s) to the wrong variant. Each planted problem "
                           f"is meant to tell the analysis from its wrong variant."),
                table("Every draw", ["analysis", "draw", "measurements"], rep_rows),
            ],
            method=self._method(cfg, lam_n, n_planted),
        )

    @staticmethod
    def _rows(cfg: QualificationConfig, m: dict, n_planted: dict) -> list[list]:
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

    @staticmethod
    def _control_rows(m: dict) -> list[list]:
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

    @staticmethod
    def _metrics(cfg: QualificationConfig, m: dict, lam_n: float) -> dict:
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

    @staticmethod
    def _method(cfg: QualificationConfig, lam_n: float, n_planted: dict) -> str:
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
