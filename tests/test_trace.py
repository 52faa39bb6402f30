import pytest

from evidence.errors import TraceError
from evidence.assurance.trace import load_trace, trace_from_texts
from evidence.assurance.verdicts import FAIL, NOT_EVIDENCED, PASS, WARNING, claim_verdicts

PAPER_CITED = ["EXP-05", "EXP-06", "EXP-07", "HF-01", "HF-03", "HF-05"]
LISTED = PAPER_CITED + ["DA-02", "DA-03", "DM-01", "DM-02-SL", "DM-04", "DM-06", "DM-07", "DM-08", "LM-01",
                        "LM-02", "LM-05", "LM-07-SL", "LM-09", "LM-11", "LM-12", "LM-13", "LM-15", "IMP-08",
                        "IMP-09", "IMP-10", "EXP-01", "EXP-02", "EXP-03", "EXP-04", "EXP-08", "EXP-09",
                        "CM-01", "QA-01"]


def test_builtin_catalogue_covers_shared_list_and_flags():
    t = load_trace()
    assert set(LISTED) <= set(t.objectives)
    assert {o for o, v in t.objectives.items() if v.anticipated} == {"EXP-05", "EXP-06", "EXP-07", "HF-05"}
    assert "Issue 02" in t.catalogue_info["source"]
    # every paper-cited objective is traced by some claim
    cited = {o for c in t.claims.values() for o in c.objectives}
    assert set(PAPER_CITED) <= cited


def test_claims_have_paper_thresholds():
    t = load_trace()
    thr = {c.metric: (c.op, c.threshold) for c in t.default_checks()}
    assert thr["ksvd.fit.variance_explained"] == (">=", 0.90)
    assert thr["reliance.split.content_share"] == (">=", 0.75)
    assert thr["ooms.frontier.auroc_at_lambda_ref"] == (">=", 0.95)


CAT = """catalogue: {source: test}
objectives:
  - {id: A-01, family: A, topic: t, phase: p}
"""


def test_claim_citing_unknown_objective_fails():
    claims = """goal: {id: G, statement: s}
claims:
  - {id: C1, title: t, statement: s, objectives: [A-01, B-02], evidence: [x.y]}
"""
    with pytest.raises(TraceError, match=r"claims\[0\] \(C1\)\.objectives\[1\]: unknown objective id 'B-02'"):
        trace_from_texts(CAT, claims)


def test_duplicate_and_missing_fields():
    with pytest.raises(TraceError, match="duplicate objective id 'A-01'"):
        trace_from_texts(CAT + "  - {id: A-01, family: A, topic: t, phase: p}\n",
                         "goal: {id: G, statement: s}\nclaims: []\n")
    with pytest.raises(TraceError, match=r"missing field\(s\) \['evidence'\]"):
        trace_from_texts(CAT, "goal: {id: G, statement: s}\nclaims:\n  - {id: C, title: t, statement: s, objectives: []}\n")


def test_user_catalogue_file(tmp_path):
    (tmp_path / "cat.yaml").write_text(CAT)
    (tmp_path / "claims.yaml").write_text(
        "goal: {id: G, statement: s}\nclaims:\n  - {id: C1, title: t, statement: s, objectives: [A-01], evidence: []}\n")
    t = load_trace("cat.yaml", "claims.yaml", base=tmp_path)
    assert list(t.objectives) == ["A-01"] and list(t.claims) == ["C1"]


def test_claim_verdicts():
    t = load_trace()
    metrics = {"ksvd.fit": {"variance_explained": {"value": 0.95}, "ve_gain_over_pca": {"value": 0.8},
                            "ve_min_domain": {"value": 0.93}},
               "embeddings.pool": {}, "codes.summary": {"ve_min_odd_band": {"value": 0.92}},
               "reliance.split": {"content_share": {"value": 0.5}},
               "ablation.reliance": {"rel_mae_content": {"value": 0.05}, "rel_mae_style": {"value": 0.5}},
               "seeds.stability": {"content_share_std": {"value": 0.2}},
               "ooms.frontier": {}}
    verdicts = {v.claim.id: v.verdict for v in claim_verdicts(t, metrics)[0]}
    assert verdicts["CLM-DICT"] == PASS
    assert verdicts["CLM-REL"] == FAIL
    assert verdicts["CLM-SEED"] == WARNING  # warning-severity threshold missed
    assert verdicts["CLM-OOMS"] == NOT_EVIDENCED  # item present, metric absent
    assert verdicts["CLM-KP"] == NOT_EVIDENCED  # no item at all
    del metrics["embeddings.pool"]
    verdicts = {v.claim.id: v.verdict for v in claim_verdicts(t, metrics)[0]}
    assert verdicts["CLM-DICT"] == WARNING  # checks pass, but a cited item is missing
