"""The atom specification: parsed into checks of the claim that names it, refused field by field,
carried in a bundle, and counted requirement by requirement from the policy's verdicts."""

import shutil

import pytest

from evidence.assurance.atom_spec import parse_atom_spec
from evidence.assurance.trace import load_trace, read_trace_file, trace_from_texts
from evidence.assurance.verdicts import MET, NOT_EVALUATED, NOT_MET, claim_verdicts, requirement_verdicts
from evidence.bundle.store import read_bundle
from evidence.errors import BundleError, TraceError

from conftest import bundle_from, make_item

SPEC = """
specification: {title: T, item: concepts.labels}
requirements:
  - {id: R-1, statement: corners, represented: [corners, edge_lines], min_iou: 0.1}
  - {id: R-2, statement: share, reliance_share: runway, min_share: 0.5}
  - {id: R-3, statement: top, top_causal: 10, max_style_atoms: 0}
"""


def test_the_shipped_specification_is_the_checks_of_its_claim():
    trace = load_trace()
    spec = trace.spec
    assert spec is not None and spec.item == "concepts.labels"
    assert [r.id for r in spec.requirements] == ["AS-1", "AS-2", "AS-3"]
    claim = trace.claims["CLM-SPEC"]
    names = [c.name for c in claim.checks]
    assert names == ["concepts.labels.contentful_iou_corners >= 0.1", "concepts.labels.contentful_iou_edge_lines >= 0.1",
                     "concepts.labels.contentful_iou_threshold_bars >= 0.1",
                     "concepts.labels.runway_reliance_share >= 0.5", "concepts.labels.top_causal_n == 10",
                     "concepts.labels.n_style_in_top_causal <= 0"]
    assert all(c.claim == "CLM-SPEC" and c.source.startswith("atom specification AS-") for c in claim.checks)
    assert claim.checks[0].control == "concepts.labels.iou_null_corners"
    assert claim.checks[3].control == "concepts.labels.runway_reliance_share_null"
    assert trace.spec_text == read_trace_file("builtin:atom_spec.yaml")[0]


@pytest.mark.parametrize("text, match", [
    ("requirements: []\nspecification: {title: T, item: concepts.labels}", "the list is empty"),
    ("specification: {title: T}\nrequirements: [{id: A, statement: s, top_causal: 1, max_style_atoms: 0}]",
     "specification.item"),
    ("specification: {title: T, item: x.y, colour: red}\nrequirements: []", "unknown key"),
    ("specification: {title: T, item: x.y}\nrequirements: [{statement: s, top_causal: 1, max_style_atoms: 0}]",
     r"requirements\[0\]\.id"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, top_causal: 1, max_style_atoms: 0}]",
     r"\(A\)\.statement"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s}]", "exactly one of"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, top_causal: 1, "
     "max_style_atoms: 0, min_share: 0.5}]", r"unknown key\(s\) \['min_share'\]"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, top_causal: 1}]",
     r"missing field\(s\) \['max_style_atoms'\]"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, represented: [c], min_iou: 1.5}]",
     r"\(A\)\.min_iou: expected a number in \[0, 1\]"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, represented: [C-1], min_iou: 0.1}]",
     r"represented\[0\]: expected a concept name"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, represented: [c, c], min_iou: 0.1}]",
     "listed twice"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, top_causal: true, "
     "max_style_atoms: 0}]", r"top_causal: expected an integer"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, top_causal: 2.5, "
     "max_style_atoms: 0}]", r"top_causal: expected an integer"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, reliance_share: runway, "
     "min_share: 0.5, severity: fatal}]", r"severity"),
    ("specification: {title: T, item: x.y}\nrequirements: [{id: A, statement: s, top_causal: 1, max_style_atoms: 0},"
     " {id: A, statement: t, top_causal: 2, max_style_atoms: 0}]", "duplicate requirement id"),
])
def test_a_bad_field_is_refused_by_name(text, match):
    with pytest.raises(TraceError, match=match) as e:
        parse_atom_spec(text, "spec.yaml", "CLM-X")
    assert str(e.value).startswith("spec.yaml")


def _texts():
    cat = read_trace_file("builtin:easa_ai_cp_issue02.yaml")[0]
    claims = read_trace_file("builtin:claims.yaml")[0]
    return cat, claims


def test_a_named_specification_must_be_given_and_a_given_one_must_be_named():
    cat, claims = _texts()
    # a built-in specification is found; one named by a path must be given
    assert trace_from_texts(cat, claims).spec.requirements[0].id == "AS-1"
    by_path = claims.replace("spec: builtin:atom_spec.yaml", "spec: my_spec.yaml")
    with pytest.raises(TraceError, match="CLM-SPEC names the atom specification 'my_spec.yaml'"):
        trace_from_texts(cat, by_path)
    unnamed = claims.replace("    spec: builtin:atom_spec.yaml\n", "")
    assert unnamed != claims
    with pytest.raises(TraceError, match="no claim of claims names it"):
        trace_from_texts(cat, unnamed, spec_text=SPEC)
    assert trace_from_texts(cat, unnamed).spec is None
    twice = claims.replace("  - id: CLM-CM\n", "  - id: CLM-CM\n    spec: builtin:atom_spec.yaml\n")
    with pytest.raises(TraceError, match="already names the atom specification"):
        trace_from_texts(cat, twice, spec_text=SPEC)


def _metrics(**values):
    return {"concepts.labels": {k: {"value": v, "unit": ""} for k, v in values.items()}}


def test_requirements_follow_their_checks():
    cat, claims = _texts()
    trace = trace_from_texts(cat, claims, spec_text=SPEC)
    metrics = _metrics(contentful_iou_corners=0.3, contentful_iou_edge_lines=0.05, runway_reliance_share=0.6,
                       runway_reliance_share_null=0.4, top_causal_n=10)
    verdicts, _ = claim_verdicts(trace, metrics)
    owner = next(v for v in verdicts if v.claim.id == "CLM-SPEC")
    got = {r.requirement.id: r.verdict for r in requirement_verdicts(trace.spec, owner.checks)}
    # one concept below its IoU; R-2 met; R-3: the count is missing, nothing failed
    assert got == {"R-1": NOT_MET, "R-2": MET, "R-3": NOT_EVALUATED}
    assert owner.verdict == "fail"
    metrics["concepts.labels"]["contentful_iou_edge_lines"]["value"] = 0.2
    metrics["concepts.labels"]["n_style_in_top_causal"] = {"value": 0, "unit": "atoms"}
    verdicts, _ = claim_verdicts(trace, metrics)
    owner = next(v for v in verdicts if v.claim.id == "CLM-SPEC")
    assert {r.verdict for r in requirement_verdicts(trace.spec, owner.checks)} == {MET}
    # measured on 20 atoms where the requirement speaks of 10: not met, whatever the count
    metrics["concepts.labels"]["top_causal_n"]["value"] = 20
    verdicts, _ = claim_verdicts(trace, metrics)
    owner = next(v for v in verdicts if v.claim.id == "CLM-SPEC")
    assert requirement_verdicts(trace.spec, owner.checks)[2].verdict == NOT_MET


def test_a_bundle_carries_its_specification(tmp_path):
    root = bundle_from(tmp_path, [make_item("provenance.config", {"x": 1})])
    assert (root / "trace" / "atom_spec.yaml").read_text("utf-8") == load_trace().spec_text
    b = read_bundle(root)
    assert b.trace.spec is not None and [r.id for r in b.trace.spec.requirements] == ["AS-1", "AS-2", "AS-3"]
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    (copy / "trace" / "atom_spec.yaml").unlink()
    with pytest.raises(BundleError, match="atom_spec.yaml: missing"):
        read_bundle(copy)


def test_an_item_two_claims_cite_is_printed_once(tmp_path):
    """ablation.atoms supports CLM-REL and CLM-SPEC: shown under the first, linked from the second (one id)."""
    import re as _re

    from evidence.render.context import build_context
    from evidence.render import render_html

    items = [make_item("ablation.atoms", {"effect_spearman_with_score": 0.7}, objectives=["HF-01"]),
             make_item("concepts.labels", {"runway_reliance_share": 0.6, "runway_reliance_share_null": 0.1},
                       objectives=["EXP-03"])]
    b = read_bundle(bundle_from(tmp_path, items))
    ctx = build_context(b, embed=True)
    sections = {c["id"]: c for c in ctx["claims"]}
    assert [it["id"] for it in sections["CLM-REL"]["evidence_items"]] == ["ablation.atoms"]
    assert "ablation.atoms" not in [it["id"] for it in sections["CLM-SPEC"]["evidence_items"]]
    assert [e["item"]["id"] for e in sections["CLM-SPEC"]["evidence_elsewhere"]] == ["ablation.atoms"]
    html = render_html(b, embed=True, media="screen", ctx=ctx)
    ids = _re.findall(r'id="([^"]+)"', html)
    assert ids and len(ids) == len(set(ids))
