"""Per-split image counts of the generator (``data.images_per_split``): the airports stay cut by
the fractions, the other splits' items stay the same, and bad values are refused by name."""

from __future__ import annotations

import json

import pytest

from evidence.config import config_from_dict
from evidence.data.synth import (DOMAINS, SPLITS, check_images_per_split, generate_dataset, plan_dataset,
                                 split_counts)
from evidence.errors import ConfigError, UserError

# the demo's cut: 600 x [0.28, 0.12, 0.60] = 168 / 72 / 360 images per domain (exact, no remainders)
N, SEED, SIZE, FR = 600, 0, (64, 64), (0.28, 0.12, 0.60)


def _by_split(specs):
    out = {s: [] for s in SPLITS}
    for sp in specs:
        out[sp.split].append(sp)
    return out


def test_counts_are_the_ones_asked_for_and_the_rest_keep_their_share():
    assert split_counts(N, FR) == [168, 72, 360]  # hand-computed: 0.28 / 0.12 / 0.60 of 600
    assert split_counts(N, FR, {"test": 1800}) == [168, 72, 1800]
    assert split_counts(N, FR, {"val": 5, "train": 7}) == [7, 5, 360]
    specs, _ = plan_dataset(N, SEED, SIZE, FR, {"test": 1800, "val": 10})
    got = _by_split(specs)
    for s, n in zip(SPLITS, (168, 10, 1800)):
        for d in DOMAINS:
            assert sum(sp.domain == d for sp in got[s]) == n
        assert sorted(sp.index for sp in got[s] if sp.domain == DOMAINS[0]) == list(range(n))


def test_train_split_is_unchanged_when_only_the_evaluation_grows():
    base, assign0 = plan_dataset(N, SEED, SIZE, FR)
    more, assign1 = plan_dataset(N, SEED, SIZE, FR, {"test": 1800})
    assert assign1 == assign0  # the airports are cut by the fractions alone
    b, m = _by_split(base), _by_split(more)
    # every field of every train and val item (poses, styles, scenario names) is the same
    assert m["train"] == b["train"] and m["val"] == b["val"]
    # the first 360 test poses are the old test images; only the scenario counts grow
    old = [(s.domain, s.index, s.airport, s.runway, s.pose_entropy, s.style_entropy) for s in b["test"]]
    new = {(s.domain, s.index, s.airport, s.runway, s.pose_entropy, s.style_entropy) for s in m["test"]}
    assert set(old) <= new
    # naming a split with its own share changes nothing at all
    assert plan_dataset(N, SEED, SIZE, FR, {"train": 168, "test": 360})[0] == base


def test_airports_stay_disjoint_and_a_large_split_visits_all_of_its_airports():
    specs, assign = plan_dataset(N, SEED, SIZE, FR, {"test": 1800, "train": 20})
    got = _by_split(specs)
    sets = {s: set(assign[s]) for s in SPLITS}
    assert not (sets["train"] & sets["val"] or sets["train"] & sets["test"] or sets["val"] & sets["test"])
    assert sum(len(v) for v in sets.values()) == 59
    for s in SPLITS:
        assert {sp.airport for sp in got[s]} <= sets[s]
    # round robin: 1800 images over the test airports reach every one of them, evenly (+-1 visit)
    visits = [sum(sp.airport == a and sp.domain == DOMAINS[0] for sp in got["test"]) for a in assign["test"]]
    assert min(visits) >= 1 and max(visits) - min(visits) <= 1
    uuids = {(sp.style_entropy) for sp in specs}
    assert len(uuids) == len(specs)


@pytest.mark.parametrize("bad, words", [
    ({"tst": 3}, "unknown split 'tst'"),
    ({"test": 0}, "images_per_split.test: expected a positive integer"),
    ({"val": -4}, "images_per_split.val: expected a positive integer"),
    ({"test": True}, "images_per_split.test"),
    ({"test": 2.5}, "images_per_split.test"),
    ({"test": "5"}, "images_per_split.test"),
    ([("test", 5)], "images_per_split: expected a mapping"),
])
def test_bad_counts_name_the_field(bad, words):
    with pytest.raises(UserError, match="images_per_split") as e:
        plan_dataset(6, 0, (64, 64), images_per_split=bad)
    assert words in str(e.value)
    with pytest.raises(UserError):
        check_images_per_split(bad)


def test_summary_records_the_override_and_only_then(tmp_path):
    s = generate_dataset(tmp_path / "a", 3, 1, (48, 40), images_per_split={"test": 2})
    assert {d: s["counts"]["test"][d] for d in DOMAINS} == {d: 2 for d in DOMAINS}
    assert all(s["counts"][sp][d] == 1 for sp in ("train", "val") for d in DOMAINS)
    on_disk = json.loads((tmp_path / "a" / "synth_summary.json").read_text())
    assert on_disk["images_per_split"] == {"test": 2} and on_disk["rows"]["test"] >= 8
    plain = generate_dataset(tmp_path / "b", 3, 1, (48, 40))
    assert "images_per_split" not in plain
    assert "images_per_split" not in json.loads((tmp_path / "b" / "synth_summary.json").read_text())
    # a bad override is refused before an existing dataset is touched
    with pytest.raises(UserError, match="images_per_split"):
        generate_dataset(tmp_path / "b", 3, 1, (48, 40), images_per_split={"tset": 2}, force=True)
    assert (tmp_path / "b" / "synth_summary.json").is_file()


def _cfg(value):
    return config_from_dict({"run": {"stages": ["data"]}, "data": {"images_per_split": value}})


def test_config_key_is_validated_and_enters_the_data_section_hash():
    assert _cfg({"test": 1800}).data.images_per_split == {"test": 1800}
    assert _cfg({}).data.images_per_split == {}
    for bad, words in [({"tests": 5}, "data.images_per_split.tests: unknown split"),
                       ({"test": 0}, "data.images_per_split.test: expected an integer from 1"),
                       ({"test": 100_001}, "data.images_per_split.test: expected an integer from 1"),
                       ({"test": 1.5}, "data.images_per_split.test: expected an integer"),
                       ([1], "data.images_per_split: expected a mapping")]:
        with pytest.raises(ConfigError) as e:
            _cfg(bad)
        assert words in str(e.value)
    # the data stage's cache key holds the section hash: a new count regenerates the data
    hashes = {_cfg(v).section_sha256("data") for v in ({}, {"test": 1800}, {"test": 1200})}
    assert len(hashes) == 3


def test_cli_option(tmp_path, capsys):
    from evidence.cli import main

    out = tmp_path / "s"
    assert main(["data", "synth", "--out", str(out), "--images-per-domain", "3", "--seed", "0", "--size", "48x40",
                 "--images-per-split", "test=2"]) == 0
    assert json.loads((out / "synth_summary.json").read_text())["images_per_split"] == {"test": 2}
    capsys.readouterr()
    for bad, words in [("test:2", "expected SPLIT=N"), ("test=x", "expected SPLIT=N"),
                       ("tests=2", "unknown split 'tests'"), ("test=0", "expected a positive integer")]:
        rc = main(["data", "synth", "--out", str(tmp_path / "t"), "--images-per-domain", "3", "--seed", "0",
                   "--images-per-split", bad])
        err = capsys.readouterr().err
        assert rc == 2 and words in err and "images_per_split" in err.replace("-", "_"), err
        assert not (tmp_path / "t").exists()
