"""The qualification runner: every analysis recovers its planted answer, and a broken one is caught."""

from __future__ import annotations

import pytest

from evidence.analysis import content_style
from evidence.errors import ConfigError
from evidence.runners.qualification import CONTROLS, CRITERIA, LIMITATIONS, QualificationRunner
from evidence.assurance.trace import load_trace, trace_from_texts
from evidence.assurance.verdicts import FAIL, PASS, WARNING, claim_verdicts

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
    """The CLM-TQ verdict and its failed error-severity check names, as the dossier and the gate
    compute them (the warnings on the median rule's limitation are tested on their own)."""
    verdicts, _ = claim_verdicts(load_trace(), {ITEM: item["metrics"]})
    (v,) = [v for v in verdicts if v.claim.id == "CLM-TQ"]
    return v.verdict, sorted(r.check.metric_name for r in v.results if r.blocking)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("qual"))


def test_every_analysis_passes_its_check_at_the_defaults(default_run):
    ctx, item = default_run
    assert _verdict(item) == (WARNING, [])  # every criterion met; the median rule's limitation warns
    m = {k: v["value"] for k, v in item["metrics"].items()}
    # the planted answers come back, on problems that the controls (wrong analyses) miss
    assert m["cv_precision"] > 0.93 and m["cv_recall"] > 0.93
    assert max(m["cv_precision_maxmin_rule"], m["cv_recall_maxmin_rule"]) < m["cv_precision"] - 0.05
    assert max(m["cv_precision_std_rule"], m["cv_recall_std_rule"]) < 0.7
    assert m["reliance_spearman"] > 0.95 and m["reliance_spearman_headless"] < m["reliance_spearman"] - 0.1
    assert m["ooms_support_precision"] == m["ooms_support_recall"] == 1.0
    # 2 negative features planted next to 4 positive ones: the unconstrained fit selects 6
    assert m["ooms_support_precision_unconstrained"] == pytest.approx(4 / 6)
    assert m["reliance_max_rel_error"] < 1e-12 and m["auroc_abs_diff"] < 1e-12
    assert 0.9 < m["ksvd_ve"] <= m["ksvd_oracle_ve"] + 1e-9
    rows = item["tables"][0]["rows"]
    assert [r[0] for r in rows] == ["K-SVD", "content/style CV split", "content/style CV split, 25 % invariant",
                                    "content/style CV split, 75 % invariant", "head reliance",
                                    "OOMS L1 logistic fit", "AUROC"]
    # every criterion and limitation metric is named in the table, every control in the controls table,
    # and no table states a threshold or a result
    assert sorted(n for r in rows for n in r[-1].split(", ")) == sorted([*CRITERIA, *LIMITATIONS])
    assert sorted(n for r in item["tables"][1]["rows"] for n in r[-1].split(", ")) == sorted(CONTROLS)
    assert item["tables"][0]["columns"] == ["analysis", "planted truth", "measured recovery", "metrics"]
    _no_verdict(item)
    assert "TQ-01" in item["objectives"] and "not a claim of DO-330 compliance" in item["method"]
    assert "3 draw(s)" in item["summary"] and "12000 samples" in item["summary"]
    assert (ctx.out_dir / "qualification.json").is_file()


def test_the_median_rule_limitation_is_measured_and_stated(default_run):
    """25 % / 75 % invariant: the median threshold calls about K/2 atoms contentful, so precision is
    near (K/4)/(K/2) = 0.5 and recall near (K/2)/(3K/4) = 2/3; the summary says so in numbers."""
    _, item = default_run
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert m["cv_precision_invariant25"] == pytest.approx(0.5, abs=0.02) and m["cv_recall_invariant25"] > 0.95
    assert m["cv_recall_invariant75"] == pytest.approx(2 / 3, abs=0.02) and m["cv_precision_invariant75"] > 0.95
    assert (f"256 of 1024 (25 %) atoms planted invariant the split's contentful class has precision "
            f"{m['cv_precision_invariant25']:.3f}") in item["summary"]
    assert f"768 of 1024 (75 %) its recall is {m['cv_recall_invariant75']:.3f}" in item["summary"]
    assert "256 and 768 invariant atoms" in item["method"] and "0.22" in item["method"]


def test_warning_checks_on_the_limitation_show_it_without_failing_the_claim(default_run):
    """The built-in claims check the limitation at warning severity: the dossier shows it, the gate passes."""
    _, item = default_run
    verdicts, _ = claim_verdicts(load_trace(), {ITEM: item["metrics"]})
    (v,) = [v for v in verdicts if v.claim.id == "CLM-TQ"]
    assert v.verdict == WARNING
    assert sorted(r.check.metric_name for r in v.results if r.failed) == ["cv_precision_invariant25",
                                                                          "cv_recall_invariant75"]
    assert all(r.check.severity == "warning" for r in v.results if r.failed)


def test_claim_checks_are_the_acceptance_criteria():
    """Every criterion metric the runner reports has a CLM-TQ check whose direction agrees; the
    thresholds are in claims.yaml alone."""
    (claim,) = [c for c in load_trace().claims.values() if c.id == "CLM-TQ"]
    assert list(claim.evidence) == [ITEM] and list(claim.objectives) == ["TQ-01"]
    errors = [c for c in claim.checks if c.severity == "error"]
    assert {c.metric_name for c in errors} == set(CRITERIA)
    assert all((c.op in (">=", ">")) == CRITERIA[c.metric_name] for c in errors)
    # warnings may show the median rule's limitation or a control; never an error check on them
    directions = {**CRITERIA, **LIMITATIONS}
    assert all(c.metric_name in {*directions, *CONTROLS, "reliance_max_rel_error"}
               for c in claim.checks if c.severity == "warning")
    assert all(c.source.startswith("project requirement (tool qualification") for c in claim.checks)


def _no_verdict(item):
    """The item states measurements; whether they meet the criteria is the claims file's verdict."""
    text = item["summary"] + " ".join(str(c) for t in item["tables"] for r in t["rows"] for c in r)
    for phrase in ("criteria failed", "criteria met", "FAIL", "pass", "accept"):
        assert phrase not in text, phrase
    assert all("accept" not in (m.get("description") or "") for m in item["metrics"].values())


def test_a_custom_claims_file_changes_the_verdict_not_the_item(tmp_path, default_run):
    """A stricter criterion in claims.yaml fails the claim on the same item, which needs no re-run."""
    from evidence.assurance.trace import trace_from_texts

    _, item = default_run
    base = load_trace()
    strict = trace_from_texts(base.catalogue_text, base.claims_text.replace(
        '- metric: qualification.summary.ksvd_ve_gap\n        "<=": 0.02',
        '- metric: qualification.summary.ksvd_ve_gap\n        "<=": -1.0'), spec_text=base.spec_text)
    verdicts, _ = claim_verdicts(strict, {ITEM: item["metrics"]})
    (v,) = [v for v in verdicts if v.claim.id == "CLM-TQ"]
    assert v.verdict == FAIL and [r.check.metric_name for r in v.results if r.blocking] == ["ksvd_ve_gap"]
    assert any("<= -1 required by CLM-TQ" in s for s in v.reasons)


def _inverted_split(rates):
    s = _real_cv_split(rates)
    return s._replace(contentful=s.stylistic, stylistic=s.contentful)


_real_cv_split = content_style.cv_split


def test_a_broken_analysis_fails_the_claim(tmp_path, monkeypatch):
    """End to end: a deliberately broken analysis shows up as a failed claim, naming its criteria
    (every criterion's own mutation: tests/test_qualification_mutations.py)."""
    monkeypatch.setattr(content_style, "cv_split", _inverted_split)
    _, item = _run(tmp_path, repeats=1)
    assert _verdict(item) == (FAIL, ["cv_precision", "cv_recall"])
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
    with pytest.raises(ConfigError, match=r"ooms_support \+ ooms_negative = 42 exceeds qualification.ooms_features"):
        _run(tmp_path, "b", ooms_negative=38)
    with pytest.raises(ConfigError, match=r"qualification.reliance_nnz = 70 exceeds qualification.reliance_atoms"):
        _run(tmp_path, "c", reliance_nnz=70)
    with pytest.raises(ConfigError, match=r"cv_leak_min = 0.6 exceeds qualification.cv_leak_max = 0.55"):
        _run(tmp_path, "d", cv_leak_min=0.6)
