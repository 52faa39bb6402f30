"""The exported monitor's file (``evidence.artifacts.monitor``): round trip, schema, checks, deterministic bytes.

Oracles: a monitor written out by hand as the expected file text (the bytes are the
format), every field of the shipped schema walked and given a value of the wrong type
(the list of fields comes from the schema itself, so a field added later is covered),
and semantic problems planted one at a time.
"""

from __future__ import annotations

import fnmatch
import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

from evidence.artifacts.monitor import (Monitor, MonitorFileError, check_monitor, load_schema, monitor_bytes,
                                        read_monitor, write_monitor)
from evidence.cli import main
from evidence.errors import UserError

ROOT = Path(__file__).resolve().parent.parent
SHA_A, SHA_B = "a" * 64, "0123456789abcdef" * 4
SOURCE = {"bundle_id": "ev-0123456789abcdef", "item": "ooms.monitor", "config_sha256": "c" * 64, "verified": True,
          "signature": "unsigned", "signer": None, "signer_trusted": False}


def _monitor(**kw) -> Monitor:
    base = dict(model_checkpoint_sha256=SHA_A, dictionary_sha256=SHA_B, k=2, n_atoms=10, coder="mp",
                atoms=(7, 1), beta=(1.5, 0.25), b=-1.25, retention=0.95, threshold=0.5, lam=300.0,
                lambda_per_sample=0.0045, source=dict(SOURCE))
    return Monitor(**{**base, **kw})


#: the file of ``_monitor()``, written out by hand: sorted keys, 2-space indent, trailing newline
EXPECTED = """{
  "atoms": [
    7,
    1
  ],
  "b": -1.25,
  "beta": [
    1.5,
    0.25
  ],
  "coder": "mp",
  "dictionary_sha256": "%s",
  "format": "evidence-ooms-monitor",
  "format_version": 1,
  "input": {
    "cue_patch": 0,
    "normalization": "imagenet"
  },
  "k": 2,
  "lambda": 300.0,
  "lambda_per_sample": 0.0045,
  "model_checkpoint_sha256": "%s",
  "n_atoms": 10,
  "retention": 0.95,
  "source": {
    "bundle_id": "ev-0123456789abcdef",
    "config_sha256": "%s",
    "item": "ooms.monitor",
    "signature": "unsigned",
    "signer": null,
    "signer_trusted": false,
    "verified": true
  },
  "threshold": 0.5
}
""" % (SHA_B, SHA_A, "c" * 64)


def test_round_trip_and_the_bytes_are_the_format(tmp_path):
    m = _monitor()
    path = write_monitor(tmp_path / "monitor.json", m)
    assert path.read_text("ascii") == EXPECTED
    back = read_monitor(path)
    assert back == m and back.atoms == (7, 1) and back.lam == 300.0 and back.n_selected == 2
    assert back.atom_array().dtype.kind == "i" and back.beta_array().tolist() == [1.5, 0.25]
    # without a source (it is optional) the rest reads back the same
    bare = write_monitor(tmp_path / "bare.json", replace(m, source=None))
    assert read_monitor(bare) == replace(m, source=None) and "source" not in json.loads(bare.read_text())


def test_same_monitor_same_bytes(tmp_path):
    import numpy as np

    m = _monitor()
    a, b = write_monitor(tmp_path / "a.json", m), write_monitor(tmp_path / "b.json", m)
    assert a.read_bytes() == b.read_bytes() == monitor_bytes(m)
    # read back and written again; the same values given as numpy scalars and dicts in another order
    c = write_monitor(tmp_path / "c.json", read_monitor(a))
    same = _monitor(k=np.int64(2), atoms=(np.int64(7), np.int64(1)), beta=(np.float64(1.5), np.float32(0.25)),
                    input={"cue_patch": 0, "normalization": "imagenet"}, source=dict(reversed(SOURCE.items())))
    d = write_monitor(tmp_path / "d.json", same)
    assert c.read_bytes() == d.read_bytes() == a.read_bytes()
    assert monitor_bytes(_monitor(b=-1.0)) != monitor_bytes(m)


def test_the_schema_and_the_dataclass_have_the_same_fields():
    schema = load_schema()
    doc = _monitor().to_json()
    assert set(schema["properties"]) == set(doc)
    for name in ("input", "source"):
        assert set(schema["properties"][name]["properties"]) == set(doc[name])
    assert set(schema["required"]) == set(doc) - {"source"}


def _wrong_type(node: dict):
    """A value of the wrong JSON type for schema ``node``."""
    if "const" in node:
        return "x" if not isinstance(node["const"], str) else 5
    if "enum" in node:
        return 5
    t = node["type"]
    t = t[0] if isinstance(t, list) else t
    return {"string": 5, "integer": "x", "number": "x", "array": "x", "object": [], "boolean": "yes"}[t]


def _fields(schema: dict, prefix=()):
    """(path, subschema) of every field of the schema, nested objects and array items included."""
    for name, node in schema["properties"].items():
        path = (*prefix, name)
        yield path, node
        if node.get("type") == "object":
            yield from _fields(node, path)
        if node.get("type") == "array":
            yield (*path, 0), node["items"]


def _dotted(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


FIELDS = list(_fields(load_schema()))


def test_every_field_is_walked():
    names = {_dotted(p) for p, _ in FIELDS}
    assert {"k", "b", "atoms[0]", "beta[0]", "input.cue_patch", "source.signer_trusted", "format_version"} <= names
    assert len(FIELDS) == 16 + 2 + 2 + 7  # top level (source included), atoms and beta items, input, source


@pytest.mark.parametrize("path", [p for p, _ in FIELDS], ids=[_dotted(p) for p, _ in FIELDS])
def test_a_field_of_the_wrong_type_is_refused_naming_file_and_field(tmp_path, path):
    node = dict(FIELDS)[path]
    doc = _monitor().to_json()
    parent = doc
    for p in path[:-1]:
        parent = parent[p]
    parent[path[-1]] = _wrong_type(node)
    f = tmp_path / "monitor.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(MonitorFileError) as e:
        read_monitor(f)
    assert isinstance(e.value, UserError)
    assert f"{f}: {_dotted(path)}: expected " in str(e.value), str(e.value)


def test_integers_that_are_not_and_booleans_that_are_numbers_are_refused(tmp_path):
    f = tmp_path / "m.json"
    for field, value in (("k", 1.5), ("n_atoms", True), ("b", False), ("atoms", [1, 1]), ("beta", [True, 0.5])):
        doc = _monitor().to_json()
        doc[field] = value
        f.write_text(json.dumps(doc))
        with pytest.raises(MonitorFileError, match=rf"{f}: {field}(\[\d\])?: expected"):
            read_monitor(f)


def test_missing_and_unknown_fields_are_named(tmp_path):
    f = tmp_path / "m.json"
    doc = _monitor().to_json()
    del doc["threshold"], doc["input"]["cue_patch"]
    doc["thresold"] = 0.5
    f.write_text(json.dumps(doc))
    with pytest.raises(MonitorFileError) as e:
        read_monitor(f)
    msg = str(e.value)
    assert f"{f}: threshold: missing; expected a p_IMS threshold in [0, 1]" in msg
    assert f"{f}: input.cue_patch: missing" in msg and f"{f}: thresold: not a field of the format" in msg
    f.write_text("[1, 2]")
    with pytest.raises(MonitorFileError, match=r"\(top level\): expected a JSON object"):
        read_monitor(f)
    f.write_text("{not json")
    with pytest.raises(UserError, match="invalid JSON"):
        read_monitor(f)


@pytest.mark.parametrize("change, message", [
    ({"atoms": (7, 10)}, "atoms[1]: expected an atom index in [0, n_atoms = 10), got 10"),
    ({"k": 11}, "k: expected an integer in [1, n_atoms = 10], got 11"),
    ({"beta": (1.5,)}, "beta: expected 2 weight(s), one per atom, got 1"),
    ({"b": -math.inf}, "b: expected a finite number, got -inf"),
    ({"beta": (math.nan, 1.0)}, "beta[0]: expected a finite weight, got nan"),
    ({"retention": 1.0}, "retention: expected a share strictly between 0 and 1, got 1.0"),
    ({"b": 0.5}, "b: expected an intercept <= 0 (logit), got 0.5"),
    ({"coder": "lasso"}, "coder: expected 'mp' or 'omp', got \"lasso\""),
    ({"model_checkpoint_sha256": "A" * 64}, "model_checkpoint_sha256: expected a sha256"),
])
def test_what_the_format_refuses_is_never_written(tmp_path, change, message):
    bad = replace(_monitor(), **change)
    with pytest.raises(MonitorFileError) as e:
        write_monitor(tmp_path / "m.json", bad)
    assert f"{tmp_path / 'm.json'}: {message}" in str(e.value)
    assert not (tmp_path / "m.json").exists()
    with pytest.raises(MonitorFileError, match="where: "):
        check_monitor(bad, "where")


def test_a_monitor_with_no_atom_is_a_valid_file(tmp_path):
    empty = _monitor(atoms=(), beta=(), b=0.0)
    assert read_monitor(write_monitor(tmp_path / "m.json", empty)).n_selected == 0


def test_monitor_score_refuses_a_bad_file_with_exit_2_before_the_checkpoint(tmp_path, capsys):
    doc = _monitor().to_json()
    doc["atoms"] = [3, 12]
    f = tmp_path / "monitor.json"
    f.write_text(json.dumps(doc))
    (tmp_path / "x.png").write_bytes(b"")
    rc = main(["monitor", "score", "--monitor", str(f), "--checkpoint", str(tmp_path / "absent.pt"),
               str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert rc == 2 and f"{f}: atoms[1]: expected an atom index in [0, n_atoms = 10), got 12" in err
    assert "Traceback" not in err and "absent.pt" not in err


def test_the_schema_ships_in_the_wheel():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    rel = "schema/monitor.schema.json"
    assert (ROOT / "evidence" / "artifacts" / rel).is_file()
    assert any(fnmatch.fnmatch(rel, pat) for pat in data.get("evidence.artifacts", [])), \
        "add schema/*.json to [tool.setuptools.package-data] evidence.artifacts"
