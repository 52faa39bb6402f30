"""The qualification runner: every analysis recovers its planted answer, and a broken one is caught."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import rankdata

from evidence.analysis import content_style, ooms, reliance, roc
from evidence.errors import ConfigError
from evidence.runners.qualification import CRITERIA, QualificationRunner
from evidence.trace import load_trace
from evidence.verdicts import FAIL, PASS, claim_verdicts

from conftest import stage_context

ITEM = "qualification.summary"


def _run(tmp_path, name="qualification", run_seed=None, **section):
    ctx = stage_context(tmp_path, "qualification",
                        {"run": {"stages": ["qualification"]}, "qualification": section}, name=name, seed=run_seed)
    ctx.out_dir.mkdir(parents=True)
    QualificationRunner().run(ctx)
    (item,) = ctx.items
    return ctx, item


def _verdict(item):
    """The CLM-TQ verdict and its failed check names, as the dossier and the gate compute them."""
    verdicts, _ = claim_verdicts(load_trace(), {ITEM: item["metrics"]})
    (v,) = [v for v in verdicts if v.claim.id == "CLM-TQ"]
    return v.verdict, sorted(r.check.metric_name for r in v.results if r.failed)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("qual"))


def test_every_analysis_passes_its_check_at_the_defaults(default_run):
    ctx, item = default_run
    assert _verdict(item) == (PASS, [])
    m = {k: v["value"] for k, v in item["metrics"].items()}
    # the planted answers come back well inside the criteria, not just across them
    assert m["cv_precision"] == m["cv_recall"] == 1.0
    assert m["ooms_support_precision"] == m["ooms_support_recall"] == 1.0
    assert m["reliance_max_rel_error"] < 1e-12 and m["auroc_abs_diff"] < 1e-12
    assert 0.9 < m["ksvd_ve"] <= m["ksvd_oracle_ve"] + 1e-9
    rows = item["tables"][0]["rows"]
    assert [r[0] for r in rows] == ["K-SVD", "content/style CV split", "head reliance", "OOMS L1 logistic fit",
                                    "AUROC"]
    # every criterion metric is named in the table, and the table states no threshold and no result
    assert sorted(n for r in rows for n in r[-1].split(", ")) == sorted(CRITERIA)
    assert item["tables"][0]["columns"] == ["analysis", "planted truth", "measured recovery", "metrics"]
    _no_verdict(item)
    assert "TQ-01" in item["objectives"] and "not a claim of DO-330 compliance" in item["method"]
    assert "3 draw(s)" in item["summary"] and "12000 samples" in item["summary"]
    assert (ctx.out_dir / "qualification.json").is_file()


def test_claim_checks_are_the_acceptance_criteria():
    """Every criterion metric the runner reports has a CLM-TQ check whose direction agrees; the
    thresholds are in claims.yaml alone."""
    (claim,) = [c for c in load_trace().claims.values() if c.id == "CLM-TQ"]
    assert list(claim.evidence) == [ITEM] and list(claim.objectives) == ["TQ-01"]
    assert {c.metric_name for c in claim.checks} == set(CRITERIA)
    assert all((c.op in (">=", ">")) == CRITERIA[c.metric_name] for c in claim.checks)
    assert all(c.source == "project requirement (tool qualification)" for c in claim.checks)


def _no_verdict(item):
    """The item states measurements; whether they meet the criteria is the claims file's verdict."""
    text = item["summary"] + " ".join(str(c) for t in item["tables"] for r in t["rows"] for c in r)
    for phrase in ("criteria failed", "criteria met", "FAIL", "pass", "accept"):
        assert phrase not in text, phrase
    assert all("accept" not in (m.get("description") or "") for m in item["metrics"].values())


def test_a_custom_claims_file_changes_the_verdict_not_the_item(tmp_path, default_run):
    """A stricter criterion in claims.yaml fails the claim on the same item, which needs no re-run."""
    from evidence.trace import trace_from_texts

    _, item = default_run
    base = load_trace()
    strict = trace_from_texts(base.catalogue_text, base.claims_text.replace(
        '- metric: qualification.summary.ksvd_ve_gap\n        "<=": 0.02',
        '- metric: qualification.summary.ksvd_ve_gap\n        "<=": -1.0'))
    verdicts, _ = claim_verdicts(strict, {ITEM: item["metrics"]})
    (v,) = [v for v in verdicts if v.claim.id == "CLM-TQ"]
    assert v.verdict == FAIL and [r.check.metric_name for r in v.results if r.failed] == ["ksvd_ve_gap"]
    assert any("<= -1 required by CLM-TQ" in s for s in v.reasons)


def _inverted_split(rates):
    s = _real_cv_split(rates)
    return s._replace(contentful=s.stylistic, stylistic=s.contentful)


def _ordinal_auroc(scores, labels):
    # a plausible bug: ranks without averaging over ties
    y = np.asarray(labels, bool)
    r = rankdata(scores, method="ordinal")
    n_pos = y.sum()
    return float((r[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * (y.size - n_pos)))


def _headless_norms(W, D):
    # a plausible bug: the atom norms instead of the head's response to them
    return np.linalg.norm(np.asarray(D, float), axis=0)


def _unconstrained_tolerance(A, y, lam, **kw):
    b, beta, info = _real_fit(A, y, lam, **kw)
    info = dict(info, selected=np.ones_like(info["selected"]))  # every feature reported selected
    return b, beta, info


_real_cv_split = content_style.cv_split
_real_fit = ooms.fit_constrained_l1_logreg


@pytest.mark.parametrize("module, attr, fake, caught", [
    (content_style, "cv_split", _inverted_split, ["cv_precision", "cv_recall"]),
    (roc, "auroc", _ordinal_auroc, ["auroc_abs_diff"]),
    (reliance, "head_norms", _headless_norms, ["reliance_spearman"]),
    (ooms, "fit_constrained_l1_logreg", _unconstrained_tolerance, ["ooms_support_precision"]),
])
def test_a_broken_analysis_fails_its_check(tmp_path, monkeypatch, module, attr, fake, caught):
    """The instrument check can fail: a deliberately broken analysis shows up as a failed claim."""
    monkeypatch.setattr(module, attr, fake)
    _, item = _run(tmp_path, repeats=1)
    assert _verdict(item) == (FAIL, caught)
    assert "n_criteria_failed" not in item["metrics"]
    _no_verdict(item)


def test_same_section_same_bytes_whatever_the_run_seed(tmp_path):
    a, _ = _run(tmp_path, "a", run_seed=0, repeats=1)
    b, _ = _run(tmp_path, "b", run_seed=7, repeats=1)
    c, _ = _run(tmp_path, "c", run_seed=0, repeats=1, seed=1)
    read = [(x.out_dir / "qualification.json").read_bytes() for x in (a, b, c)]
    assert read[0] == read[1] and read[0] != read[2]


def test_contradictory_sizes_are_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"qualification.ooms_support = 50 exceeds qualification.ooms_features = 40"):
        _run(tmp_path, ooms_support=50)
