import xml.etree.ElementTree as ET

import pytest

from conftest import bundle_from, make_item
from evidence.cli import main
from evidence.errors import PolicyError
from evidence.assurance.policy import Check, evaluate, load_policy, parse_checks

# (comparator, threshold) -> expected pass for value below / at / above the threshold
TRUTH = {">=": (False, True, True), ">": (False, False, True), "<=": (True, True, False),
         "<": (True, False, False), "==": (False, True, False)}


@pytest.mark.parametrize("op", sorted(TRUTH))
def test_every_comparator_below_at_above(op):
    thr = 0.9
    for value, expected in zip((0.89, 0.9, 0.91), TRUTH[op]):
        [r] = evaluate([Check("ksvd.fit.ve", op, thr)], {"ksvd.fit": {"ve": {"value": value}}})
        assert (r.status == "pass") is expected, (op, value)
        assert f"= {value}" in r.message and f"{op} 0.9" in r.message


def test_missing_item_metric_and_null_fail():
    checks = [Check("a.b.m", ">=", 1), Check("a.c.m", ">=", 1), Check("a.c.n", ">=", 1)]
    metrics = {"a.c": {"n": {"value": None}}}
    rs = evaluate(checks, metrics)
    assert [r.status for r in rs] == ["missing"] * 3
    assert "not in the bundle" in rs[0].message and "no metric 'm'" in rs[1].message
    assert "null" in rs[2].message
    assert all(r.blocking for r in rs)


def test_warning_does_not_block():
    [r] = evaluate([Check("a.b.m", ">=", 1, severity="warning")], {"a.b": {"m": {"value": 0}}})
    assert r.failed and not r.blocking


def _policy(tmp_path, text):
    p = tmp_path / "policy.yaml"
    p.write_text(text)
    return p


def test_policy_errors_name_line(tmp_path):
    p = _policy(tmp_path, "checks:\n  - metric: a.b.c\n    '>=': 1\n  - metric: a.b.d\n    '=>': 2\n")
    with pytest.raises(PolicyError, match=r"checks\[1\] \(line 4\): unknown key\(s\) \['=>'\]"):
        load_policy(p)
    p = _policy(tmp_path, "checks:\n  - metric: nodot\n    '>=': 1\n")
    with pytest.raises(PolicyError, match=r"checks\[0\] \(line 2\)\.metric: expected '<item-id>.<metric>'"):
        load_policy(p)
    p = _policy(tmp_path, "checks:\n  - metric: a.b\n    '>=': high\n")
    with pytest.raises(PolicyError, match=r"expected a finite number, got 'high'"):
        load_policy(p)
    with pytest.raises(PolicyError, match="severity: expected 'error' or 'warning'"):
        parse_checks([{"metric": "a.b", ">=": 1, "severity": "fatal"}], "p")


def _gate_bundle(tmp_path, ve, share):
    return bundle_from(tmp_path, [
        make_item("ksvd.fit", {"variance_explained": ve}, claims=["CLM-DICT"], objectives=["EXP-03"]),
        make_item("reliance.split", {"content_share": share}, claims=["CLM-REL"], objectives=["HF-01"]),
    ])


POLICY = """checks:
  - metric: ksvd.fit.variance_explained
    ">=": 0.90
  - metric: reliance.split.content_share
    ">=": 0.75
    severity: warning
"""


def test_gate_exit_codes_and_junit(tmp_path, capsys):
    policy = _policy(tmp_path, POLICY)
    root = _gate_bundle(tmp_path, 0.95, 0.5)
    assert main(["gate", str(root), "--policy", str(policy)]) == 0  # only the warning fails
    out = capsys.readouterr().out
    assert "WARN" in out and "1 passed, 0 failed, 1 warnings" in out
    tree = ET.parse(root / "junit.xml")
    cases = tree.findall(".//testcase")
    assert len(cases) == 2
    assert cases[0].get("name") == "ksvd.fit.variance_explained >= 0.9"
    assert cases[0].find("failure") is None
    assert "0.95" in cases[0].find("system-out").text and ">= 0.9" in cases[0].find("system-out").text
    assert "WARNING" in cases[1].find("system-out").text
    assert main(["verify", str(root)]) == 0  # junit.xml was recorded in the manifest

    root2 = _gate_bundle(tmp_path / "b", 0.85, 0.9)
    assert main(["gate", str(root2), "--policy", str(policy)]) == 1
    suite = ET.parse(root2 / "junit.xml").getroot().find("testsuite")
    assert suite.get("failures") == "1" and suite.get("tests") == "2"
    fail = suite.find("testcase/failure")
    assert "0.85" in fail.get("message") and ">= 0.9" in fail.get("message")
    props = {p.get("name"): p.get("value") for p in suite.find("testcase/properties")}
    assert props["value"] == "0.85" and props["threshold"] == "0.9"


def test_gate_exit_2_on_unreadable(tmp_path, capsys):
    root = _gate_bundle(tmp_path, 0.95, 0.9)
    bad = _policy(tmp_path, "checks: [\n")
    assert main(["gate", str(root), "--policy", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert main(["gate", str(tmp_path / "missing-bundle")]) == 2
    assert main(["gate", str(root), "--policy", str(tmp_path / "nope.yaml")]) == 2


def test_default_policy_is_claims_thresholds(tmp_path):
    root = _gate_bundle(tmp_path, 0.95, 0.9)
    # default checks include OOMS / keypoint checks whose items are absent: gate fails honestly
    assert main(["gate", str(root)]) == 1
    names = [c.get("name") for c in ET.parse(root / "junit.xml").findall(".//testcase")]
    assert "ksvd.fit.variance_explained >= 0.9" in names
    assert "reliance.split.content_share >= 0.75" in names
    assert "ooms.frontier.auroc_at_lambda_ref >= 0.95" in names


def test_empty_policy_and_duplicate_keys_refused(tmp_path):
    with pytest.raises(PolicyError, match="the list is empty"):
        load_policy(_policy(tmp_path, "checks: []\n"))
    with pytest.raises(PolicyError, match=r"duplicate key '>='"):
        load_policy(_policy(tmp_path, "checks:\n  - metric: a.b.c\n    '>=': 1\n    '>=': 0\n"))
