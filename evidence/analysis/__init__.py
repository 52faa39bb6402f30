"""Pure numerics of the representation analyses (arrays in, arrays out; no I/O)."""

from ._checks import AnalysisInputError
from .content_style import (CVSplit, SplitStability, activation_rates, bootstrap_class_agreement, cv_split,
                            domain_rates, near_threshold, per_image_matrix)
from .monitors import KNNCosineMonitor, MahalanobisMonitor, ledoit_wolf_shrinkage, softargmax_entropy
from .ooms import PathPoint, fit_constrained_l1_logreg, kkt_violation, lambda_path, predict_proba
from .qualification import (PlantedLogreg, PlantedRates, PlantedReliance, auroc_pairwise, planted_cv_rates,
                            planted_logreg, planted_reliance_problem, precision_recall, sample_counts, spearman)
from .reliance import (ShareInterval, bootstrap_content_share, content_share, cumulative_reliance, head_norms,
                       mean_abs_per_atom, reconstruct, reliance_scores)
from .roc import AurocInterval, RetentionPoint, auroc, bootstrap_auroc_ci, detection_rate_at_retention, roc_curve

__all__ = [
    "AnalysisInputError", "CVSplit", "SplitStability", "activation_rates", "bootstrap_class_agreement",
    "cv_split", "domain_rates", "near_threshold", "per_image_matrix",
    "ShareInterval", "bootstrap_content_share", "content_share", "cumulative_reliance", "head_norms",
    "mean_abs_per_atom", "reconstruct", "reliance_scores",
    "KNNCosineMonitor", "MahalanobisMonitor", "ledoit_wolf_shrinkage", "softargmax_entropy",
    "PathPoint", "fit_constrained_l1_logreg", "kkt_violation", "lambda_path", "predict_proba",
    "PlantedLogreg", "PlantedRates", "PlantedReliance", "auroc_pairwise", "planted_cv_rates", "planted_logreg",
    "planted_reliance_problem", "precision_recall", "sample_counts", "spearman",
    "AurocInterval", "RetentionPoint", "auroc", "bootstrap_auroc_ci", "detection_rate_at_retention", "roc_curve",
]
