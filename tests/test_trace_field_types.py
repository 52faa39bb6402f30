"""Every field of a claim, an objective, the goal and the catalogue, given a value of the
wrong type, is refused with a TraceError naming the file, the entry and the field
(never a TypeError / AttributeError: the CLI would exit 3 on it)."""

from __future__ import annotations

import copy
from importlib import resources

import pytest
import yaml

from evidence.cli import main
from evidence.errors import TraceError
from evidence.assurance.trace import trace_from_texts


def _shipped(name: str) -> dict:
    return yaml.safe_load(resources.files("evidence.requirements_trace").joinpath(name).read_text("utf-8"))


CATALOGUE = _shipped("easa_ai_cp_issue02.yaml")
CLAIMS = _shipped("claims.yaml")
CAT_TEXT = yaml.safe_dump(CATALOGUE, sort_keys=False)
CL_TEXT = yaml.safe_dump(CLAIMS, sort_keys=False)
#: the atom specification the shipped claims name (its own fields: tests/test_atom_spec.py)
SPEC_TEXT = resources.files("evidence.requirements_trace").joinpath("atom_spec.yaml").read_text("utf-8")

#: values of the wrong type for a field holding text (an id, a title, a statement...)
NOT_TEXT = [5, 2.5, True, None, [["TQ-01"]], ["TQ-01"], [], {"a": 1}, {}, ""]
#: ... for a field holding a list of ids (None alone is allowed: an empty list)
NOT_ID_LIST = [5, True, "TQ-01", {"a": 1}, [["TQ-01"]], [5], [None], [{"a": 1}], [True], [""]]
#: ... for ``checks`` (a list of check mappings; None: no checks)
NOT_CHECKS = [5, True, "x", {"a": 1}, [["x"]], [5], [None], ["metric"], [{"metric": 5, ">=": 1}],
              [{"metric": "a.b", ">=": [1]}], [{"metric": "a.b", ">=": 1, "severity": ["error"]}]]
#: ... for ``anticipated`` (true or false)
NOT_BOOL = [5, "yes", None, [True], {"a": 1}, [], 0]

CLAIM_FIELDS = {"id": NOT_TEXT, "title": NOT_TEXT, "statement": NOT_TEXT, "objectives": NOT_ID_LIST,
                "evidence": NOT_ID_LIST, "checks": NOT_CHECKS,
                # None is allowed (no specification)
                "spec": [v for v in NOT_TEXT if v is not None]}
OBJECTIVE_FIELDS = {"id": NOT_TEXT, "family": NOT_TEXT, "topic": NOT_TEXT, "phase": NOT_TEXT,
                    "anticipated": NOT_BOOL, "source": [v for v in NOT_TEXT if v is not None]}


def test_the_tables_cover_every_field_of_the_shipped_files():
    assert set(CLAIM_FIELDS) == {k for c in CLAIMS["claims"] for k in c}
    assert set(OBJECTIVE_FIELDS) == {k for o in CATALOGUE["objectives"] for k in o}


def _refused(cat: dict | str, cl: dict | str) -> str:
    cat_text = cat if isinstance(cat, str) else yaml.safe_dump(cat, sort_keys=False)
    cl_text = cl if isinstance(cl, str) else yaml.safe_dump(cl, sort_keys=False)
    with pytest.raises(TraceError) as info:  # any other exception fails the test
        trace_from_texts(cat_text, cl_text, "cat.yaml", "claims.yaml", spec_text=SPEC_TEXT)
    return str(info.value)


def _cases(fields):
    return [pytest.param(k, v, id=f"{k}={v!r}") for k, values in fields.items() for v in values]


def test_the_shipped_files_load_after_a_yaml_round_trip():
    t = trace_from_texts(CAT_TEXT, CL_TEXT, spec_text=SPEC_TEXT)
    assert len(t.claims) == len(CLAIMS["claims"]) and len(t.objectives) == len(CATALOGUE["objectives"])


@pytest.mark.parametrize("index", [0, -1])
@pytest.mark.parametrize("field, value", _cases(CLAIM_FIELDS))
def test_claim_field_of_the_wrong_type(field, value, index):
    claims = copy.deepcopy(CLAIMS)
    claim = claims["claims"][index]
    claim[field] = value
    msg = _refused(CAT_TEXT, claims)
    at = f"claims.yaml: claims[{index % len(claims['claims'])}]"
    assert msg.startswith(at), msg
    if field == "id":
        assert "id" in msg or "missing" in msg, msg
    else:
        assert f"({claim['id']})" in msg and f".{field}" in msg or "missing" in msg, msg
    if field in ("objectives", "evidence"):  # what was expected is said
        assert "list of" in msg or "expected" in msg


@pytest.mark.parametrize("field, value", _cases(OBJECTIVE_FIELDS))
def test_objective_field_of_the_wrong_type(field, value):
    cat = copy.deepcopy(CATALOGUE)
    index = 3
    obj = cat["objectives"][index]
    obj[field] = value
    msg = _refused(cat, CL_TEXT)
    assert msg.startswith(f"cat.yaml: objectives[{index}]"), msg
    assert field in msg or "missing" in msg, msg
    if field != "id":
        assert f"({obj['id']})" in msg or "missing" in msg, msg


@pytest.mark.parametrize("field, value", _cases({"id": NOT_TEXT, "statement": NOT_TEXT}))
def test_goal_field_of_the_wrong_type(field, value):
    claims = copy.deepcopy(CLAIMS)
    claims["goal"][field] = value
    msg = _refused(CAT_TEXT, claims)
    assert msg.startswith("claims.yaml: goal"), msg


@pytest.mark.parametrize("value", [5, "training", {"a": 1}, [["training"]], [5], [None], True])
def test_phases_of_the_wrong_type(value):
    cat = copy.deepcopy(CATALOGUE)
    cat["phases"] = value
    assert "cat.yaml: phases" in _refused(cat, CL_TEXT)


@pytest.mark.parametrize("field, value", [("source", 5), ("source", ["x"]), ("source", {"a": 1}),
                                          ("title", {"a": 1}), ("title", ["x"]), ("id", True), ("date", [])])
def test_catalogue_info_of_the_wrong_type(field, value):
    cat = copy.deepcopy(CATALOGUE)
    cat["catalogue"][field] = value
    assert f"cat.yaml: catalogue.{field}" in _refused(cat, CL_TEXT)


@pytest.mark.parametrize("top, value", [("claims", 5), ("claims", {"a": 1}), ("claims", [5]), ("claims", [["x"]]),
                                        ("goal", 5), ("goal", ["x"]), ("objectives", 5), ("objectives", [5]),
                                        ("catalogue", ["x"])])
def test_top_level_of_the_wrong_type(top, value):
    cat, claims = copy.deepcopy(CATALOGUE), copy.deepcopy(CLAIMS)
    (claims if top in ("claims", "goal") else cat)[top] = value
    msg = _refused(cat, claims)
    assert top in msg, msg


def test_cli_names_the_claims_file_and_field(tmp_path, capsys):
    claims = copy.deepcopy(CLAIMS)
    claims["claims"][1]["objectives"] = [["DM-01"]]
    (tmp_path / "claims.yaml").write_text(yaml.safe_dump(claims, sort_keys=False))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("trace:\n  claims: claims.yaml\n")
    assert main(["config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "claims.yaml: claims[1] (CLM-DATA).objectives[0]: expected" in err, err
    assert "Traceback" not in err
