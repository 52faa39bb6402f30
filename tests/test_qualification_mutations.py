"""Every CLM-TQ criterion can fail: each analysis, broken on purpose, misses the check on its metric.

For every acceptance criterion of the qualification stage there is at least one mutation
here: a plausible bug put into the analysis with ``monkeypatch`` (the CV rule reversed, a
split on the std alone, K-SVD without its dictionary update, the reliance score without the
head, the OOMS fit without its sign constraints, AUROC labels flipped...). The planted
problem of that analysis is then drawn as the stage draws it (its first repeat at the default
section) and the metric must miss the check's value in ``claims.yaml``, read through the
project's trace loader. A criterion whose planted problem a broken analysis still solves
would be no criterion. The unbroken analysis meets every check on the same draw, so the
failure is the mutation's.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import rankdata

from evidence.analysis import content_style, ooms, qualification, reliance, roc
from evidence.assurance.policy import passes
from evidence.runners import qualification_problems as problems
from evidence.sparse import KSVD
from evidence.assurance.trace import load_trace


def _checks() -> dict[str, list]:
    """metric name -> the error-severity CLM-TQ checks on it (the acceptance criteria)."""
    (claim,) = [c for c in load_trace().claims.values() if c.id == "CLM-TQ"]
    out: dict[str, list] = {}
    for c in claim.checks:
        if c.severity == "error":
            out.setdefault(c.metric_name, []).append(c)
    return out


def _draw(step: str) -> dict:
    """The first repeat of one planted problem, as the stage draws it at the default section."""
    names = [n for n, _ in problems.ANALYSES]
    a = names.index(step)
    cfg = problems.QualificationConfig()
    return problems.ANALYSES[a][1](cfg, problems.problem_seed(cfg.seed, a, 0))


def _misses(value: float, metric: str) -> bool:
    checks = _checks().get(metric)
    if not checks:
        pytest.skip(f"no CLM-TQ check on {metric} in claims.yaml yet")
    return any(not passes(c.op, value, c.threshold) for c in checks)


# ---------------------------------------------------------------------------- the mutations

def _skip_ksvd_update(monkeypatch):
    # the dictionary stays at its initialisation (data rows): coding without learning
    def step(self, Zb, zss, D, k, reseed_counts):
        return np.ascontiguousarray(D), {"ve": float("nan"), "n_unused": 0, "n_duplicate": 0, "n_reseeded": 0}
    monkeypatch.setattr(KSVD, "_step", step)


def _reverse_cv_rule(monkeypatch):
    real = content_style.cv_split

    def split(rates):
        s = real(rates)
        return s._replace(contentful=s.stylistic, stylistic=s.contentful)
    monkeypatch.setattr(content_style, "cv_split", split)


def _std_instead_of_cv(monkeypatch):
    monkeypatch.setattr(content_style, "_cv", lambda r: r.std(-1))


def _max_min_instead_of_cv(monkeypatch):
    def max_min(r):
        with np.errstate(divide="ignore", invalid="ignore"):
            return r.max(-1) / r.min(-1)
    monkeypatch.setattr(content_style, "_cv", max_min)


def _headless_norms(monkeypatch):
    # the atoms' own norms instead of the head's response to them
    monkeypatch.setattr(reliance, "head_norms", lambda W, D: np.linalg.norm(np.asarray(D, float), axis=0))


def _sum_instead_of_product(monkeypatch):
    # ||W d_j|| + E|x_j|: both factors still in, their product lost
    real = reliance.head_norms

    def scores(W, D, mean_abs):
        return real(W, D) + np.asarray(mean_abs, float)
    monkeypatch.setattr(reliance, "reliance_scores", scores)


def _sum_instead_of_mean(monkeypatch):
    # summed |x_j| instead of its mean over the patches: the ranks survive, the scale does not
    monkeypatch.setattr(reliance, "mean_abs_per_atom", lambda abs_sums, n_patches: np.asarray(abs_sums.sum(0)).ravel())


def _drop_sign_constraints(monkeypatch):
    real = ooms.fit_constrained_l1_logreg

    def fit(A, y, lam, **kw):
        _, _, info = real(A, y, lam, **kw)
        b, beta, selected = qualification.unconstrained_l1_logreg(A, y, lam, tol=info["tol"])
        return b, beta, dict(info, selected=selected, n_selected=int(selected.sum()))
    monkeypatch.setattr(ooms, "fit_constrained_l1_logreg", fit)


def _penalty_times_n(monkeypatch):
    # lambda read as per-sample and multiplied by n once more: nothing survives the penalty
    real = ooms.fit_constrained_l1_logreg
    monkeypatch.setattr(ooms, "fit_constrained_l1_logreg", lambda A, y, lam, **kw: real(A, y, lam * len(y), **kw))


def _stop_optimizer_early(monkeypatch):
    real = ooms.minimize

    def minimize(*args, options=None, **kw):
        return real(*args, options=dict(options or {}, maxiter=2), **kw)
    monkeypatch.setattr(ooms, "minimize", minimize)


def _flip_auroc_labels(monkeypatch):
    real = roc._auc_from_ranks
    monkeypatch.setattr(roc, "_auc_from_ranks", lambda ranks, y: real(ranks, ~np.asarray(y, bool)))


def _ordinal_ranks(monkeypatch):
    # ranks without averaging over ties
    monkeypatch.setattr(roc, "rankdata", lambda s: rankdata(s, method="ordinal"))


#: (mutation, planted problem it is drawn on, the criteria it must fail)
MUTATIONS = [
    (_skip_ksvd_update, "ksvd", ["ksvd_atoms_recovered", "ksvd_ve_gap"]),
    (_reverse_cv_rule, "cv_split", ["cv_precision", "cv_recall"]),
    (_std_instead_of_cv, "cv_split", ["cv_precision", "cv_recall"]),
    (_max_min_instead_of_cv, "cv_split", ["cv_precision", "cv_recall"]),
    (_headless_norms, "reliance", ["reliance_spearman"]),
    (_sum_instead_of_product, "reliance", ["reliance_spearman"]),
    (_sum_instead_of_mean, "reliance", ["reliance_max_rel_error"]),
    (_drop_sign_constraints, "ooms", ["ooms_support_precision"]),
    (_penalty_times_n, "ooms", ["ooms_support_recall"]),
    (_stop_optimizer_early, "ooms", ["ooms_kkt_violation", "ooms_success"]),
    (_flip_auroc_labels, "auroc", ["auroc_abs_diff"]),
    (_ordinal_ranks, "auroc", ["auroc_abs_diff"]),
]


def test_every_criterion_has_a_mutation_that_fails_it():
    covered = {m for _, _, metrics in MUTATIONS for m in metrics}
    assert set(_checks()) <= covered, sorted(set(_checks()) - covered)
    assert set(_checks()) == set(problems.CRITERIA)


@pytest.mark.parametrize("step", sorted({s for _, s, _ in MUTATIONS} - {"ksvd"}))
def test_the_unbroken_analysis_meets_its_checks_on_the_same_draw(step):
    rep = _draw(step)
    for metric in (m for m in _checks() if m in rep):
        assert not _misses(rep[metric], metric), (metric, rep[metric])


@pytest.mark.parametrize("mutate, step, metrics", MUTATIONS, ids=[m[0].__name__.lstrip("_") for m in MUTATIONS])
def test_a_mutation_fails_its_criteria(monkeypatch, mutate, step, metrics):
    mutate(monkeypatch)
    rep = _draw(step)
    for metric in metrics:
        assert _misses(rep[metric], metric), (metric, rep[metric])
