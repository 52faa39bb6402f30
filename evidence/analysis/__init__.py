"""Pure numerics of the representation analyses (arrays in, arrays out; no I/O).

Names are imported on first use (PEP 562), so importing one module of this package
(as every runner module does) does not pull in scipy.stats, numba or torch for the
others; ``evidence config`` and ``evidence runners`` stay fast.
"""

from __future__ import annotations

import importlib

from ..validation import AnalysisInputError

#: public name -> defining module (relative to this package)
_EXPORTS = {
    **{n: "content_style" for n in ("CVSplit", "SplitStability", "activation_rates", "bootstrap_class_agreement",
                                    "cv_split", "domain_rates", "near_threshold", "per_image_matrix")},
    **{n: "monitors" for n in ("KNNCosineMonitor", "MahalanobisMonitor", "ledoit_wolf_shrinkage",
                               "softargmax_entropy")},
    **{n: "ooms" for n in ("PathPoint", "fit_constrained_l1_logreg", "kkt_violation", "lambda_path",
                           "predict_proba")},
    **{n: "qualification" for n in ("PlantedLogreg", "PlantedRates", "PlantedReliance", "auroc_pairwise",
                                    "planted_cv_rates", "planted_logreg", "planted_reliance_problem",
                                    "precision_recall", "sample_counts", "spearman")},
    **{n: "reliance" for n in ("ShareInterval", "bootstrap_content_share", "content_share", "cumulative_reliance",
                               "head_norms", "mean_abs_per_atom", "reconstruct", "reliance_scores")},
    **{n: "roc" for n in ("AurocInterval", "RetentionPoint", "auroc", "bootstrap_auroc_ci",
                          "detection_rate_at_retention", "roc_curve")},
}

__all__ = sorted([*_EXPORTS, "AnalysisInputError"])


def __getattr__(name: str):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
