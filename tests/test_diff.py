"""``evidence diff`` on hand-made bundles with known values."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evidence.cli import main
from evidence.study.diff import diff_bundles, to_json

from _seed_bundles import seed_bundle


@pytest.fixture
def two(tmp_path):
    controls = {"ve_gain_over_pca": 0.8, "ve_min_domain": 0.93}  # CLM-DICT's other checks, met in both
    a = seed_bundle(tmp_path, 0, {"ksvd.fit": {"variance_explained": 0.95, "n_atoms": 192, **controls},
                                  "training.accuracy": {"median_ratio_to_baseline": 0.2}})
    b = seed_bundle(tmp_path, 1, {"ksvd.fit": {"variance_explained": 0.85, "n_atoms": 192, **controls}})
    return a, b


def test_two_bundles_change_percent_verdict_and_missing_item(two, capsys):
    a, b = two
    d = diff_bundles([str(a), str(b)])
    (row,) = [r for r in d.rows if r.changed]
    assert row.address == "ksvd.fit.variance_explained" and row.values == [0.95, 0.85]
    j = to_json(d)
    (m,) = j["metrics"]
    assert m["change"] == pytest.approx(-0.10) and m["change_percent"] == pytest.approx(-100 * 0.10 / 0.95)
    assert d.missing == {"training.accuracy": [str(b)]}
    changed = {v.claim: v.verdicts for v in d.changed_verdicts}
    assert changed["CLM-DICT"] == ["warning", "fail"]  # embeddings.pool, also cited, is absent
    assert changed["CLM-KP"] == ["warning", "not evidenced"]  # its checked item is gone
    assert d.exit_code == 1
    assert "same config apart from the seed" in d.notes[0]

    assert main(["diff", str(a), str(b)]) == 1
    out = capsys.readouterr().out
    assert "! CLM-DICT" in out and "CHANGED" in out and "-10.5%" in out
    assert "item training.accuracy: not in" in out
    assert "n_atoms" not in out  # unchanged: only with --all
    assert main(["diff", str(a), str(b), "--all"]) == 1
    assert "ksvd.fit.n_atoms" in capsys.readouterr().out
    assert main(["diff", str(a), str(b), "--md"]) == 1
    md = capsys.readouterr().out
    assert "| **CLM-DICT** | **warning** | **fail** |" in md and "| **ksvd.fit.variance_explained** | 0.95 | 0.85 |" in md
    assert main(["diff", str(a), str(b), "--json", "--precision", "3"]) == 1
    assert json.loads(capsys.readouterr().out)["changed_verdicts"] == len(d.changed_verdicts)


def test_unchanged_verdicts_exit_0(tmp_path, capsys):
    a = seed_bundle(tmp_path, 0, {"ksvd.fit": {"variance_explained": 0.95}})
    b = seed_bundle(tmp_path, 1, {"ksvd.fit": {"variance_explained": 0.93}})
    assert main(["diff", str(a), str(b)]) == 0
    assert "no verdict changed" in capsys.readouterr().out


def test_three_bundles_mean_std_n_exact(tmp_path, capsys):
    vals = [0.90, 0.92, 0.97]
    controls = {"ve_gain_over_pca": 0.8, "ve_min_domain": 0.93}
    paths = [str(seed_bundle(tmp_path, s, {"ksvd.fit": {"variance_explained": v, **controls}}))
             for s, v in enumerate(vals)]
    paths.append(str(seed_bundle(tmp_path, 3, {"ksvd.fit": {"variance_explained": None, **controls}})))
    (m,) = to_json(diff_bundles(paths))["metrics"]
    mean = sum(vals) / 3
    std = (sum((v - mean) ** 2 for v in vals) / 2) ** 0.5  # sample std, by hand
    assert m["mean"] == pytest.approx(mean, abs=1e-15) and m["std"] == pytest.approx(std, abs=1e-15)
    assert (m["n"], m["min"], m["max"]) == (3, 0.90, 0.97)
    assert main(["diff", *paths, "--precision", "3"]) == 1  # the null seed is 'not evidenced'
    out = capsys.readouterr().out
    assert f"{mean:.3g} +- {std:.3g}" in out and "3/4" in out
    assert np.isclose(std, np.std(vals, ddof=1))


def test_three_bundles_print_the_paper_table_layout(tmp_path, capsys):
    shares = [0.8, 0.85, 0.9]
    paths = [str(seed_bundle(tmp_path, s, {"reliance.split": {"content_share": v, "style_share": 1 - v}}))
             for s, v in enumerate(shares)]
    assert main(["diff", *paths, "--md"]) == 0
    out = capsys.readouterr().out
    assert "**Table II: head reliance by class**" in out and "Table I:" not in out  # no accuracy items
    assert f"| 0.85 +- {np.std(shares, ddof=1):.4g} (n=3) | 0.15 +- " in out


def test_schema_version_mismatch_is_a_clear_error(two, capsys):
    a, b = two
    man = json.loads((b / "manifest.json").read_text())
    man["schema_version"] = 2
    (b / "manifest.json").write_text(json.dumps(man))
    assert main(["diff", str(a), str(b)]) == 2
    err = capsys.readouterr().err
    assert "schema_version" in err and "reads version 1 only" in err and str(b) in err


def test_config_mismatch_is_reported(tmp_path):
    a = seed_bundle(tmp_path, 0, {"ksvd.fit": {"variance_explained": 0.95}})
    b = seed_bundle(tmp_path, 1, {"ksvd.fit": {"variance_explained": 0.95}}, config="d" * 64)
    d = diff_bundles([str(a), str(b)])
    assert "different configs" in d.notes[0] and d.exit_code == 0


def test_unverified_bundle_refused_unless_no_verify(two, capsys):
    a, b = two
    p = b / "items" / "ksvd.fit.json"
    p.write_text(p.read_text().replace("0.85", "0.99"))
    assert main(["diff", str(a), str(b)]) == 2
    assert "does not verify" in capsys.readouterr().err
    d = diff_bundles([str(a), str(b)], no_verify=True)
    assert any("UNVERIFIED" in n for n in d.notes)
    assert main(["diff", str(a), str(tmp_path_missing := b.parent / "nope")]) == 2
    assert f"{tmp_path_missing}: not found" in capsys.readouterr().err


def test_identifiers_are_listed_per_bundle_never_averaged(tmp_path, capsys):
    """Atom 17 of one dictionary is not atom 17 of another: three bundles list the top atoms, no mean."""
    from _seed_bundles import seed_bundle as sb

    paths = []
    for s, atom in enumerate((5, 17, 40)):
        root = sb(tmp_path, s, {"reliance.split": {"top_atom": atom, "content_share": 0.5 + s / 10}},
                  units={"reliance.split": {"top_atom": "atom id"}})
        paths.append(str(root))
    rows = {m["metric"]: m for m in to_json(diff_bundles(paths), show_all=True)["metrics"]}
    assert rows["top_atom"]["per_seed"] is True and "mean" not in rows["top_atom"]
    assert rows["content_share"]["mean"] == pytest.approx(0.6)
    main(["diff", *paths, "--all"])
    out = capsys.readouterr().out
    assert "per bundle: 5, 17, 40" in out and "20.67" not in out


def test_two_bundles_do_not_difference_an_identifier(tmp_path, capsys):
    a = seed_bundle(tmp_path, 0, {"reliance.split": {"top_atom": 3}}, units={"reliance.split": {"top_atom": "atom id"}})
    b = seed_bundle(tmp_path, 1, {"reliance.split": {"top_atom": 17}}, units={"reliance.split": {"top_atom": "atom id"}})
    (m,) = [m for m in to_json(diff_bundles([str(a), str(b)]))["metrics"] if m["metric"] == "top_atom"]
    assert m["per_seed"] is True and "change" not in m and m["values"] == [3, 17]
    main(["diff", str(a), str(b)])
    out = capsys.readouterr().out
    assert "+14" not in out and "467" not in out
