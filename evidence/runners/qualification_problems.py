"""The planted problems of the ``qualification`` stage: its settings, each analysis on its problem, the worst draw.

Each ``qualify_*`` function draws one planted problem from an int seed, runs the analysis
the other stages run (and, where one exists, a plausible wrong analysis as a control)
and returns its measurements. :data:`CRITERIA`, :data:`LIMITATIONS` and :data:`CONTROLS`
name the metrics the stage reports; :func:`worst` picks the least favourable draw.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import ConfigError
from ..sections import config_section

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


def problem_seed(base: int, analysis: int, repeat: int) -> int:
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
ANALYSES: tuple[tuple[str, Callable[[QualificationConfig, int], dict]], ...] = (
    ("ksvd", qualify_ksvd), ("cv_split", qualify_cv_split), ("reliance", qualify_reliance),
    ("ooms", qualify_ooms), ("auroc", qualify_auroc),
)
#: metrics whose worst repeat is the largest: the criteria where lower is better, the score
#: error, and the controls (the draw most favourable to the wrong analysis)
_WORST_IS_MAX = ({m for m, higher in CRITERIA.items() if not higher} | {"reliance_max_rel_error"}
                 | set(CONTROLS))
REPORTED = (*CRITERIA, *LIMITATIONS, *CONTROLS, "reliance_max_rel_error")


def worst(values: list[float], name: str) -> float:
    """The least favourable of a metric's repeats (largest for errors and controls, smallest otherwise; NaN wins)."""
    arr = np.asarray(values, dtype=np.float64)
    if np.isnan(arr).any():
        return float("nan")
    return float(arr.max() if name in _WORST_IS_MAX else arr.min())
