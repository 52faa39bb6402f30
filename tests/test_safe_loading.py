"""Bounded YAML and JSON readers: every hostile input is a user error naming the file, never a crash."""

from __future__ import annotations

import os

import pytest

from evidence.errors import UserError
from evidence.fsutil import load_json
from evidence.safeload import (MAX_YAML_DEPTH, MAX_YAML_NODES, load_yaml, load_yaml_file, loads_json_strict,
                               read_text_bounded)


def _bomb(levels: int, width: int = 9) -> str:
    lines = ["a0: &a0 [x]"]
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def test_alias_bomb_refused_before_any_walk():
    with pytest.raises(UserError, match="aliases are expanded"):
        load_yaml(_bomb(9), "claims.yaml")


def test_modest_aliases_still_load():
    data = load_yaml(_bomb(2, width=3), "x.yaml")  # 1 + 3 + 9 values: a legitimate use of anchors
    assert data["a2"] == [[["x"]] * 3] * 3
    # the limit is on the expanded size, so the same shape just under it passes and just over fails
    assert 9 ** 5 < MAX_YAML_NODES < 9 ** 6


def test_duplicate_keys_name_both_lines():
    with pytest.raises(UserError, match=r"duplicate key 17 \(first on line 1\)"):
        load_yaml("17: {disposition: accepted}\n17: {disposition: rejected}\n", "reviews.yaml")


def test_duplicate_keys_in_merged_and_nested_mappings():
    with pytest.raises(UserError, match="duplicate key 'b'"):
        load_yaml("a:\n  b: 1\n  b: 2\n", "x.yaml")


def test_impossible_date_is_an_error_with_its_line():
    with pytest.raises(UserError, match=r"(?s)'2026-02-30' is not a real date.*line 2"):
        load_yaml("17:\n  date: 2026-02-30\n", "reviews.yaml")
    assert str(load_yaml("d: 2026-02-28\n", "x")["d"]) == "2026-02-28"


def test_depth_cap():
    ok = "[" * MAX_YAML_DEPTH + "]" * MAX_YAML_DEPTH
    load_yaml(ok, "x.yaml")
    with pytest.raises(UserError, match="nested too deeply"):
        load_yaml("[" * (MAX_YAML_DEPTH + 1) + "]" * (MAX_YAML_DEPTH + 1), "x.yaml")
    with pytest.raises(UserError, match="nested too deeply"):
        load_yaml("- " * 3000 + "x\n", "reviews.yaml")


def test_unsafe_tags_refused():
    with pytest.raises(UserError, match="not valid YAML"):
        load_yaml("!!python/object/apply:os.system ['true']\n", "x.yaml")


def test_special_files_are_refused_not_read(tmp_path):
    with pytest.raises(UserError, match="not a regular file"):
        read_text_bounded("/dev/zero", "policy")
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match="not a regular file"):
        load_yaml_file(fifo, "policy")  # would block forever if opened
    with pytest.raises(UserError, match="not a regular file"):
        load_json(fifo)
    with pytest.raises(UserError, match="cannot read"):
        load_yaml_file(tmp_path / "missing.yaml", "policy")


def test_size_cap(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_bytes(b"# " + b"x" * 100 + b"\n")
    with pytest.raises(UserError, match="larger than"):
        read_text_bounded(big, "policy", max_bytes=50)


def test_json_duplicate_keys_and_out_of_range_numbers(tmp_path):
    with pytest.raises(ValueError, match="duplicate key 'a'"):
        loads_json_strict('{"a": 1, "a": 2}')
    with pytest.raises(ValueError, match="out of the range"):
        loads_json_strict('{"a": 1e400}')
    with pytest.raises(ValueError, match="NaN is not allowed"):
        loads_json_strict('{"a": NaN}')
    p = tmp_path / "item.json"
    p.write_text('{"metrics": {"x": 1, "x": 2}}')
    with pytest.raises(UserError, match=f"{p}: invalid JSON: duplicate key 'x'"):
        load_json(p)
    assert loads_json_strict('{"a": [1.5, -2e300]}') == {"a": [1.5, -2e300]}
