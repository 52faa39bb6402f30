"""Every field of every registered config section refuses an invalid value, naming ``section.field``.

The invalid values are generated from each field's declared type and metadata (``min`` /
``max`` / ``gt`` / ``lt`` bounds, ``min_len``, ``choices``, ``typing.Literal``): just below
a lower bound, just above an upper one, the value an exclusive bound excludes, a value of
the wrong type, a string that is none of the choices. So a bound declared in metadata but
not enforced fails here, and so does a new numeric field declared without bounds.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import pytest
import yaml

from evidence.cli import main
from evidence.config import config_from_dict, registered_sections
from evidence.errors import ConfigError, UserError

#: numeric fields without a declared lower and upper bound, and why that is right
UNBOUNDED = {
    "data.images_per_split": "a mapping; DataConfig.validate() bounds every count to 1..100000",
    "gallery.atoms": "atom ids; GalleryConfig.validate() requires integers >= 0 (the dictionary size is not known yet)",
}

NOT_A_CHOICE = "no-such-choice"
#: a value no scalar or list field accepts
A_MAPPING = {"not": "a value of this type"}


def _fields():
    for section, cls in sorted(registered_sections().items()):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            yield section, f.name, hints[f.name], dict(f.metadata)


def _members(tp) -> tuple[list[Any], bool]:
    """The non-None members of a union (or ``[tp]``) and whether None is allowed."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = get_args(tp)
        return [a for a in args if a is not type(None)], type(None) in args
    return [tp], False


def _bound_violations(tp, meta) -> list[tuple[str, Any]]:
    """Numbers outside the declared bounds of an int / float."""
    out = []
    step = 1 if tp is int else 0.5
    if "min" in meta:
        out.append(("below min", tp(meta["min"] - step)))
    if "max" in meta:
        out.append(("above max", tp(meta["max"] + step)))
    if "gt" in meta:
        out.append(("equal to the exclusive lower bound", tp(meta["gt"])))
    if "lt" in meta:
        out.append(("equal to the exclusive upper bound", tp(meta["lt"])))
    return out


def invalid_values(tp, meta: dict) -> list[tuple[str, Any]]:
    """``(why, value)`` pairs the config must refuse for a field of type ``tp`` with ``meta``."""
    members, _ = _members(tp)
    if len(members) > 1:
        # a union: only what every member refuses (each member's type errors may suit another)
        out = [c for m in members for c in invalid_values(m, meta) if c[0] != "wrong type"]
        return out + [("wrong type", A_MAPPING)]
    (tp,) = members
    origin = get_origin(tp)
    if origin is Literal:
        return [("not one of the choices", NOT_A_CHOICE), ("wrong type", A_MAPPING)]
    if origin in (list, tuple):
        (item,) = get_args(tp)[:1] or (Any,)
        out = [("wrong type", "not a list")]
        out += [(f"entry {why}", [v]) for why, v in invalid_values(item, meta)]
        if meta.get("min_len", 0) >= 1:
            out.append(("too few entries", []))
        return out
    if origin is dict:
        _, val = get_args(tp)
        # the config passes no metadata to a mapping's values: only their type is declared
        return [("wrong type", ["not", "a mapping"])] + [
            (f"value {why}", {"key": v}) for why, v in invalid_values(val, {}) if why == "wrong type"]
    if tp is bool:
        return [("wrong type", "yes"), ("wrong type", 1)]
    if tp is int:
        return _bound_violations(int, meta) + [("wrong type", "7"), ("wrong type", 1.5), ("wrong type", True)]
    if tp is float:
        return _bound_violations(float, meta) + [("wrong type", "0.5"), ("wrong type", True),
                                                 ("wrong type", float("nan"))]
    if tp is str:
        out = [("wrong type", 5), ("wrong type", ["a"])]
        if "choices" in meta:
            out.append(("not one of the choices", NOT_A_CHOICE))
        return out
    if tp is Path:
        return [("wrong type", 5)]
    raise AssertionError(f"no invalid values known for type {tp!r}: extend invalid_values()")


def _is_numeric(tp) -> bool:
    members, _ = _members(tp)
    for m in members:
        origin = get_origin(m)
        if origin in (list, tuple, dict):
            m = get_args(m)[-1] if origin is dict else get_args(m)[0]
        if m in (int, float):
            return True
    return False


CASES = [pytest.param(section, name, value, id=f"{section}.{name}: {why}")
         for section, name, tp, meta in _fields() for why, value in invalid_values(tp, meta)]


def test_every_section_and_field_is_covered():
    fields = list(_fields())
    assert len(registered_sections()) >= 15 and len(fields) > 100
    covered = {(c.values[0], c.values[1]) for c in CASES}
    assert covered == {(s, n) for s, n, _, _ in fields}


@pytest.mark.parametrize("section, name, value", CASES)
def test_an_invalid_value_is_refused_naming_the_field(section, name, value):
    with pytest.raises(ConfigError) as e:
        config_from_dict({section: {name: value}})
    assert isinstance(e.value, UserError)  # the CLI exits 2
    assert f"{section}.{name}" in str(e.value), str(e.value)


def test_numeric_fields_declare_both_bounds():
    missing = []
    for section, name, tp, meta in _fields():
        key = f"{section}.{name}"
        if not _is_numeric(tp) or key in UNBOUNDED:
            continue
        if not ({"min", "gt"} & set(meta)) or not ({"max", "lt"} & set(meta)):
            missing.append(key)
    assert missing == [], f"declare min/gt and max/lt (or list the field in UNBOUNDED with a reason): {missing}"
    assert set(UNBOUNDED) <= {f"{s}.{n}" for s, n, _, _ in _fields()}  # no stale exception


def test_the_defaults_validate_and_survive_a_round_trip():
    cfg = config_from_dict({})
    again = config_from_dict(cfg.to_dict())  # every default written out explicitly
    assert again.sha256() == cfg.sha256()
    assert set(cfg.to_dict()) == set(registered_sections())


def test_the_cli_exits_2_naming_the_field(tmp_path, capsys):
    # one invalid value per section through `evidence config FILE`, the way a user meets it
    seen = set()
    for section, name, value in (c.values for c in CASES):
        if section in seen:
            continue
        seen.add(section)
        path = tmp_path / f"{section}.yaml"
        path.write_text(yaml.safe_dump({section: {name: value}}))
        assert main(["config", str(path)]) == 2
        assert f"{section}.{name}" in capsys.readouterr().err
    assert main(["config", str(Path(__file__).resolve().parents[1] / "configs" / "demo.yaml")]) == 0
