"""Verdicts come from the claims file (or the gate policy) alone (issue 21).

A bundle whose ``trace/claims.yaml`` moves two thresholds (CLM-DICT's VE check to 0.999,
CLM-REL's content share to 0.10) must be judged by those thresholds everywhere a verdict
is stated: the dossier's item sections and executive summary, ``summary`` (text and
Markdown), ``gate``'s JUnit report and the GSN export of ``argument``; and no runner text
may state a claim's threshold of its own.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from conftest import make_item
from evidence.bundle.store import write_bundle
from evidence.cli import main
from evidence.assurance.trace import load_trace, trace_from_texts

RUNNERS = Path(__file__).resolve().parents[1] / "evidence" / "runners"
VE_OLD = '- metric: ksvd.fit.variance_explained\n        ">=": 0.90\n        source: paper (VE > 0.90)'
VE_NEW = '- metric: ksvd.fit.variance_explained\n        ">=": 0.999\n        source: reviewer (stricter VE)'
REL_OLD = '- metric: reliance.split.content_share\n        ">=": 0.75\n        source: paper (content share 0.82 +- 0.05)'
REL_NEW = '- metric: reliance.split.content_share\n        ">=": 0.10\n        source: reviewer (lenient share)'
#: what the runners used to say of a claim's threshold (content_style, reliance, ksvd, ooms)
OLD_PHRASES = ("meets the project's requirement", "does NOT meet", "that claim CLM-REL asks for",
               "the paper's threshold", "The claim's check asks", "This meets")

VE_SENTENCE = ("ksvd.fit.variance_explained = 0.986, >= 0.999 required by CLM-DICT (reviewer (stricter VE)): NOT met; "
               "against its control ksvd.fit.ve_pca_k = 0.917")
REL_SENTENCE = ("reliance.split.content_share = 0.5, >= 0.1 required by CLM-REL (reviewer (lenient share)): met; "
                "against its control reliance.split.content_share_null_mean = 0.45")


def custom_trace():
    base = load_trace()
    assert VE_OLD in base.claims_text and REL_OLD in base.claims_text  # the built-in file still reads so
    text = base.claims_text.replace(VE_OLD, VE_NEW).replace(REL_OLD, REL_NEW)
    return trace_from_texts(base.catalogue_text, text, "catalogue", "custom claims")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """VE 0.986 (passes the built-in 0.90, fails the custom 0.999) and content share 0.5 (the reverse)."""
    tmp = tmp_path_factory.mktemp("custom_claims")
    trace = custom_trace()
    items = [
        make_item("ksvd.fit", {"variance_explained": 0.986, "ve_gain_over_pca": 0.8, "ve_min_domain": 0.95, "ve_pca_k": 0.917,
                               "n_heldout_tokens": 5000}, claims=["CLM-DICT"],
                  objectives=["EXP-03"], summary="On 5000 held-out tokens the dictionary explains 0.986 of the variance."),
        make_item("reliance.split", {"content_share": 0.5, "content_share_p": 0.01, "content_share_null_mean": 0.45,
                                       "n_images": 400}, claims=["CLM-REL"], objectives=["HF-01"],
                  summary="The head places a share 0.500 of its reliance on the contentful atoms."),
        make_item("ablation.reliance", {"rel_mae_content": 0.05, "rel_mae_style": 0.5, "content_only_percentile": 1.0,
                                         "style_only_percentile": 99.0}, claims=["CLM-REL"],
                  objectives=["HF-01"]),
        make_item("ablation.atoms", {"effect_spearman_with_score": 0.8, "effect_top_atom_ci_low": 0.5,
                                     "effect_median_random_px": 0.01}, claims=["CLM-REL"], objectives=["HF-01"]),
    ]
    root = write_bundle(tmp / "bundle", items, {it["id"]: tmp for it in items}, trace, "0" * 64, 0)
    assert "0.999" in (root / "trace" / "claims.yaml").read_text()  # the bundle carries the custom file
    assert main(["render", str(root), "--no-pdf"]) == 0
    return root


def _run(capsys, *args):
    capsys.readouterr()
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().out


def _exec_row(html: str, claim: str) -> str:
    rows = re.findall(r'<tbody class="exec-claim">(.*?)</tbody>', html, re.S)
    (row,) = [r for r in rows if f'href="#claim-{claim.lower()}"' in r]
    return row


def _item_section(html: str, item_id: str) -> str:
    m = re.search(rf'<article class="item" id="item-{item_id.replace(".", "-")}">(.*?)</article>', html, re.S)
    assert m, item_id
    return m.group(1)


def test_dossier_follows_the_custom_claims(bundle):
    html = (bundle / "dossier.html").read_text()
    esc = lambda s: s.replace(">", "&gt;")  # noqa: E731 (the template escapes the comparator)
    # the executive summary: verdict, bound and sentence of the custom file
    dict_row, rel_row = _exec_row(html, "CLM-DICT"), _exec_row(html, "CLM-REL")
    assert 'verdict-fail">fail<' in dict_row and "&gt;= 0.999" in dict_row and esc(VE_SENTENCE) in dict_row
    assert 'verdict-pass">pass<' in rel_row and "&gt;= 0.1" in rel_row and esc(REL_SENTENCE) in rel_row
    # the control column: what the headline number would be by a baseline or by chance, same bundle
    assert re.search(r'<td class="num">0\.917<br><span class="desc">ve_\u200bpca_\u200bk</span></td>', dict_row)
    assert re.search(r'<td class="num">0\.45<br><span class="desc">content_\u200bshare_\u200bnull_\u200bmean', rel_row)
    # beside each item's summary
    assert esc(VE_SENTENCE) in _item_section(html, "ksvd.fit")
    assert esc(REL_SENTENCE) in _item_section(html, "reliance.split")
    # the built-in thresholds appear nowhere, and no runner phrasing of a verdict either
    # the VE check's old threshold nowhere (CLM-DICT's per-domain check keeps its own 0.90)
    assert not re.search(r"variance_explained &gt;= 0\.9(?![0-9])|variance_explained = 0\.986, &gt;= 0\.9 required", html)
    assert "&gt;= 0.75" not in html
    for phrase in OLD_PHRASES:
        assert phrase not in html, phrase


def test_summary_text_and_markdown_follow_the_custom_claims(bundle, capsys):
    rc, text = _run(capsys, "summary", bundle)
    assert rc == 0 and re.search(r"CLM-DICT\s+FAIL", text) and re.search(r"CLM-REL\s+PASS", text)
    assert VE_SENTENCE in text and "0.75" not in text
    rc, md = _run(capsys, "summary", bundle, "--md")
    assert rc == 0
    assert re.search(r"\| \[CLM-DICT\]\([^)]*\) \| [^|]* \| FAIL \|", md)
    assert re.search(r"\| \[CLM-REL\]\([^)]*\) \| [^|]* \| PASS \|", md)
    assert "| `ksvd.fit.variance_explained` | 0.986 | >= 0.999 |" in md
    assert VE_SENTENCE.replace(">", "&gt;") in md
    assert "reliance.split.content_share" not in md  # it passes: not listed


def test_gsn_export_follows_the_custom_claims(bundle, tmp_path, capsys):
    out = tmp_path / "argument.gsn.yaml"
    rc, _ = _run(capsys, "argument", bundle, "--out", out)
    assert rc == 0
    gsn = yaml.safe_load(out.read_text())
    assert "[verdict: fail]" in gsn["G-CLM-DICT"]["text"] and VE_SENTENCE in gsn["G-CLM-DICT"]["text"]
    assert "[verdict: pass]" in gsn["G-CLM-REL"]["text"] and REL_SENTENCE in gsn["G-CLM-REL"]["text"]
    assert "0.75" not in out.read_text()


def test_gate_junit_follows_the_custom_claims(bundle, tmp_path, capsys):
    junit = tmp_path / "junit.xml"
    rc, out = _run(capsys, "gate", bundle, "--junit", junit)
    assert rc == 1  # CLM-DICT's error check fails at 0.999
    assert VE_SENTENCE in out
    cases = {c.get("name"): c for c in ET.parse(junit).findall(".//testcase")}
    ve = cases["ksvd.fit.variance_explained >= 0.999"]
    props = {p.get("name"): p.get("value") for p in ve.find("properties")}
    assert props["threshold"] == "0.999" and props["verdict"] == "not met" and props["claims"] == "CLM-DICT"
    assert props["control"] == "ksvd.fit.ve_pca_k" and props["control_value"] == "0.917"
    assert ve.find("failure").get("message") == VE_SENTENCE
    rel = cases["reliance.split.content_share >= 0.1"]
    assert rel.find("failure") is None and rel.find("system-out").text == REL_SENTENCE
    assert not any(n.startswith(("ksvd.fit.variance_explained >= 0.9 ", "reliance.split.content_share >= 0.75"))
                   for n in cases)


def test_a_policy_check_no_claim_declares_is_said_to_be_the_policys(bundle, tmp_path, capsys):
    policy = tmp_path / "policy.yaml"
    policy.write_text("checks:\n  - metric: ksvd.fit.n_heldout_tokens\n    \">=\": 10000\n")
    junit = tmp_path / "j.xml"
    rc, out = _run(capsys, "gate", bundle, "--policy", policy, "--junit", junit)
    # the check is on an item CLM-DICT cites, so it speaks for that claim
    assert rc == 1 and "ksvd.fit.n_heldout_tokens = 5000, >= 10000 required by CLM-DICT: NOT met" in out


def test_no_runner_states_a_claims_threshold_or_verdict():
    """The wording the runners used to judge their own numbers is gone from their sources, and no
    config section keeps a threshold of a claim."""
    from evidence.config import describe_sections, registered_sections

    for path in sorted(RUNNERS.glob("*.py")):
        src = path.read_text()
        for phrase in OLD_PHRASES + ("config_trace", "load_trace", "default_checks"):
            assert phrase not in src, f"{path.name}: {phrase!r}"
    for name, cls in registered_sections().items():
        for f in cls.__dataclass_fields__.values():
            assert "claims.yaml" not in str(f.metadata.get("help", "")), f"{name}.{f.name}"
    listing = describe_sections()
    for key in ("stable_fraction_required", "share_required", "ve_threshold"):
        assert key not in listing, key


def test_one_comparator_table():
    """policy.COMPARATORS is the only table of comparisons: the runners keep none of their own."""
    for path in sorted(RUNNERS.glob("*.py")):
        src = path.read_text()
        assert "operator.ge" not in src and '">=": value' not in src, path.name


def test_a_check_quotes_its_control_from_the_same_bundle():
    """claims.yaml's `control` puts the chance / baseline value beside the number in every sentence."""
    from evidence.assurance.policy import evaluate, parse_checks
    from evidence.assurance.verdicts import check_sentence

    (check,) = parse_checks([{"metric": "ksvd.fit.variance_explained", ">=": 0.9, "control": "ksvd.fit.ve_pca_k"}],
                            "test")
    metrics = {"ksvd.fit": {"variance_explained": {"value": 0.986}, "ve_pca_k": {"value": 0.917}}}
    (r,) = evaluate([check], metrics)
    assert r.status == "pass" and r.control_value == 0.917
    assert check_sentence(r, ["CLM-DICT"]).endswith(": met; against its control ksvd.fit.ve_pca_k = 0.917")
    del metrics["ksvd.fit"]["ve_pca_k"]
    (r,) = evaluate([check], metrics)
    assert check_sentence(r, ["CLM-DICT"]).endswith("; its control ksvd.fit.ve_pca_k is not a metric of ksvd.fit")
    # the built-in claims name a control for the headline numbers, and every one is emitted (test_contracts)
    controls = {c.metric: c.control for c in load_trace().default_checks() if c.control}
    assert controls["ksvd.fit.variance_explained"] == "ksvd.fit.ve_pca_k"
    assert controls["reliance.split.content_share"] == "reliance.split.content_share_null_mean"
    with pytest.raises(Exception, match=r"control: expected '<item-id>.<metric>'"):
        parse_checks([{"metric": "a.b", ">=": 1, "control": "nodot"}], "test")


def test_a_control_is_its_own_unit_and_the_mean_over_seeds():
    """The control keeps its unit, is the seeds' mean on an aggregate bundle (not the check's statistic),
    and a missing checked metric still quotes the control that is there."""
    from evidence.assurance.policy import evaluate, parse_checks
    from evidence.assurance.verdicts import check_sentence

    (check,) = parse_checks([{"metric": "a.b.x", ">=": 1, "aggregate": "min", "control": "a.b.p"}], "test")
    agg = lambda vals: {"value": None, "aggregate": {"mean": sum(vals) / len(vals), "min": min(vals),  # noqa: E731
                                                     "max": max(vals), "n": len(vals), "n_seeds": len(vals)}}
    metrics = {"a.b": {"x": {**agg([2.0, 3.0, 4.0]), "unit": "px"}, "p": agg([0.5, 0.7, 0.9])}}
    (r,) = evaluate([check], metrics)
    assert r.control_value == pytest.approx(0.7) and r.control_unit == ""
    assert check_sentence(r).endswith("against its control a.b.p (mean over 3 seeds) = 0.7")
    del metrics["a.b"]["x"]
    (r,) = evaluate([check], metrics)
    assert r.status == "missing" and r.control_value == pytest.approx(0.7)
