from dataclasses import dataclass, field

import pytest

from evidence.config import config_from_dict, load_config, parse_section
from evidence.errors import ConfigError


@dataclass
class OomsLike:
    lambdas: list[float] = field(default_factory=lambda: [1.0], metadata={"gt": 0})
    n_seeds: int = field(default=1, metadata={"min": 1})
    mode: str = field(default="mp", metadata={"choices": ["mp", "omp"]})
    strict: bool = False


def test_negative_list_entry_names_index_and_expectation():
    with pytest.raises(ConfigError) as e:
        parse_section(OomsLike, {"lambdas": [1, 10, -3]}, "ooms")
    assert "ooms.lambdas[2]: expected a positive number, got -3" in str(e.value)


def test_misspelt_key_gets_did_you_mean():
    with pytest.raises(ConfigError) as e:
        parse_section(OomsLike, {"lamdbas": [1]}, "ooms")
    assert "ooms.lamdbas: unknown key (did you mean 'lambdas'?)" in str(e.value)


@pytest.mark.parametrize("data, expected", [
    ({"n_seeds": "3"}, "ooms.n_seeds: expected an integer >= 1, got '3'"),
    ({"n_seeds": 0}, "ooms.n_seeds: expected an integer >= 1, got 0"),
    ({"n_seeds": 2.5}, "ooms.n_seeds: expected an integer >= 1, got 2.5"),
    ({"strict": "yes"}, "ooms.strict: expected true or false, got 'yes'"),
    ({"mode": "lasso"}, "ooms.mode: expected one of 'mp', 'omp', got 'lasso'"),
    ({"lambdas": 3}, "ooms.lambdas: expected a list, got 3"),
    ({"lambdas": [float("nan")]}, "ooms.lambdas[0]: expected a positive number, got nan"),
])
def test_wrong_types_and_ranges(data, expected):
    with pytest.raises(ConfigError) as e:
        parse_section(OomsLike, data, "ooms")
    assert expected in str(e.value)


def test_all_errors_reported_together():
    with pytest.raises(ConfigError) as e:
        parse_section(OomsLike, {"n_seeds": 0, "strict": 1}, "ooms")
    assert "ooms.n_seeds" in str(e.value) and "ooms.strict" in str(e.value)


def test_valid_section_and_defaults():
    s = parse_section(OomsLike, {"lambdas": [3, 30.5]}, "ooms")
    assert s.lambdas == [3.0, 30.5] and s.n_seeds == 1 and s.mode == "mp"


def test_unknown_section_and_unknown_runner():
    with pytest.raises(ConfigError) as e:
        config_from_dict({"projct": {}})
    assert "projct: unknown section (did you mean 'project'?)" in str(e.value)
    with pytest.raises(ConfigError) as e:
        config_from_dict({"run": {"stages": ["provenanse"]}})
    assert "run.stages: unknown runner 'provenanse' (did you mean 'provenance'?)" in str(e.value)


def test_load_config_file_errors_name_the_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("run:\n  seed: -1\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and "run.seed: expected an integer >= 0 and <= 4294967295, got -1" in str(e.value)
    p.write_text("run: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


def test_config_hash_stable_and_sensitive():
    a = config_from_dict({"run": {"seed": 1}})
    b = config_from_dict({"run": {"seed": 1, "device": "auto"}})  # default spelled out
    c = config_from_dict({"run": {"seed": 2}})
    assert a.sha256() == b.sha256() != c.sha256()


def test_demo_config_is_valid():
    cfg = load_config("configs/demo.yaml")
    assert "provenance" in cfg.run.stages


def test_falsy_section_is_an_error_not_defaults():
    with pytest.raises(ConfigError, match=r"run: expected a mapping, got 0"):
        config_from_dict({"run": 0})
    assert config_from_dict({"run": None}).run.seed == 0  # an empty section is fine
