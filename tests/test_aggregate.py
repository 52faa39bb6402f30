"""Aggregate bundles of retraining seeds, gate checks on them, and ``run --seeds`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evidence.study.aggregate import ACROSS_SEEDS_TABLE, aggregate_runs, per_seed_only
from evidence.bundle.store import check_bundle
from evidence.cli import main
from evidence.errors import BundleError, PolicyError
from evidence.assurance.gate import run_gate
from evidence.assurance.policy import parse_checks
from evidence.runners.ooms import SWEEP_ATOMS, SWEEP_AUROC, SWEEP_LAMBDA, SWEEP_TABLE

from _seed_bundles import seed_bundle

SHARES = [0.80, 0.90, 0.70]
SWEEP_COLS = [SWEEP_LAMBDA, "lambda / n_train", SWEEP_ATOMS, SWEEP_AUROC]


def _sweep(seed: int) -> list[dict]:
    rows = [[lam, lam / 100, n + seed, auc - 0.01 * seed] for lam, n, auc in ((1, 6, 0.97), (10, 3, 0.9), (100, 0, 0.5))]
    return [{"title": SWEEP_TABLE, "columns": SWEEP_COLS, "rows": rows}]


@pytest.fixture
def seeds(tmp_path):
    """Three hand-made seed bundles: content share 0.8 / 0.9 / 0.7, one null metric in seed 2."""
    out = []
    for s, share in enumerate(SHARES):
        out.append(seed_bundle(tmp_path, s, {
            "reliance.split": {"content_share": share, "n_images": 144},
            "ksvd.fit": {"variance_explained": 0.9 + 0.01 * s, "ve_cls": None if s == 2 else 0.5},
            "ooms.frontier": {"auroc_at_lambda_ref": 0.96}}, tables={"ooms.frontier": _sweep(s)}))
    return out


def test_aggregate_of_bundles(tmp_path, seeds):
    rep = aggregate_runs(seeds, tmp_path / "agg", render=False, log=lambda m: None)
    assert rep.seeds == [0, 1, 2] and not rep.stability
    assert any("no attached dictionary" in n for n in rep.notes)  # hand-made bundles attach none
    problems, b = check_bundle(rep.bundle)  # a normal bundle: verifies and validates
    assert not problems and b.manifest["seed"] is None and b.manifest["aggregate"]["seeds"] == [0, 1, 2]
    assert "seeds.stability" not in b.items
    cs = b.items["reliance.split"]["metrics"]["content_share"]
    assert cs["value"] == pytest.approx(np.mean(SHARES))
    assert cs["aggregate"]["std"] == pytest.approx(np.std(SHARES, ddof=1))
    assert (cs["aggregate"]["min"], cs["aggregate"]["max"], cs["aggregate"]["n"]) == (0.70, 0.90, 3)
    assert cs["aggregate"]["values"] == SHARES
    table = b.items["reliance.split"]["tables"][0]
    assert table["title"] == ACROSS_SEEDS_TABLE and table["columns"][-3:] == ["seed 0", "seed 1", "seed 2"]
    ve_cls = b.items["ksvd.fit"]["metrics"]["ve_cls"]
    assert ve_cls["value"] is None and ve_cls["aggregate"]["n"] == 2  # null in one seed: no mean
    assert "null in at least one seed" in b.items["ksvd.fit"]["summary"]
    fig = b.items["ooms.frontier"]["figures"][0]
    assert fig["path"] == "figures/seeds/ooms_frontier_overlay.svg" and "faint" in fig["caption"]
    assert fig["print"]["path"] == "figures/seeds/ooms_frontier_overlay.print.png"  # its PNG copy (kept for readers without SVG)
    assert (rep.bundle / fig["print"]["path"]).is_file()
    from evidence.render import render_bundle

    assert render_bundle(rep.bundle, pdf=False, force=True).html.is_file()
    again = aggregate_runs(seeds, tmp_path / "agg2", render=False, log=lambda m: None)
    assert (again.bundle / fig["path"]).read_bytes() == (rep.bundle / fig["path"]).read_bytes()  # same bytes


def test_identifiers_are_listed_per_seed_never_averaged(tmp_path):
    """The top atom is an atom id of each seed's own dictionary: the mean of 5, 17 and 40
    (20.67) is no atom, so neither the item, its table, a check nor the dossier shows one."""
    top = [5, 17, 40]
    runs = [seed_bundle(tmp_path, s, {"reliance.split": {"content_share": share, "top_atom": t}},
                        units={"reliance.split": {"top_atom": "atom id"}}) for s, (share, t) in enumerate(zip(SHARES, top))]
    rep = aggregate_runs(runs, tmp_path / "agg", render=False, log=lambda m: None)
    problems, b = check_bundle(rep.bundle)
    assert not problems  # the schema's aggregate block holds null statistics
    it = b.items["reliance.split"]
    entry = it["metrics"]["top_atom"]
    assert entry["value"] is None and entry["unit"] == "atom id"
    assert entry["aggregate"] == {"mean": None, "std": None, "min": None, "max": None, "n": 3, "n_seeds": 3,
                                  "values": top, "per_seed": True}
    assert it["metrics"]["content_share"]["value"] == pytest.approx(np.mean(SHARES))  # quantities still averaged
    (across,) = [t for t in it["tables"] if t["title"] == ACROSS_SEEDS_TABLE]
    (row,) = [r for r in across["rows"] if r[0] == "top_atom"]
    assert row == ["top_atom", None, None, None, None, 3, *top]
    assert "top_atom (atom id)" in it["summary"] and "not averaged" in it["summary"]
    assert "null in at least one seed" not in it["summary"]
    p = tmp_path / "policy.yaml"
    p.write_text('checks:\n  - metric: reliance.split.top_atom\n    ">=": 0\n')
    (check,) = run_gate(rep.bundle, str(p), tmp_path / "j.xml").results
    assert check.value is None and check.status != "pass"  # no mean to judge
    from evidence.render import render_bundle

    html = render_bundle(rep.bundle, pdf=False, force=True).html.read_text("utf-8")
    mean, std = np.mean(top), np.std(top, ddof=1)
    assert f"{mean:.4g}" not in html and f"{std:.4g}" not in html  # 20.67, 17.79
    assert "per seed (not averaged): " + ", ".join(str(t) for t in top) in html


def test_per_seed_only_reads_the_unit():
    assert per_seed_only({"value": 3, "unit": "atom id"}) and per_seed_only({"value": 3, "unit": "lambda index"})
    assert not any(per_seed_only({"value": 3, "unit": u}) for u in ("atoms", "", "px", "ids of nothing"))
    assert not per_seed_only({"value": 3})


def test_stage_artifacts_are_found_through_their_owners(tmp_path):
    """The stages aggregate reads are the runners that write the files, at the pipeline's paths."""
    from evidence.artifacts import classes, dictionary, pool
    from evidence.artifacts.layout import artifact_file, stage_dir
    from evidence.runners.base import registry

    assert artifact_file(tmp_path, dictionary.STAGE, dictionary.FILENAME) == tmp_path / "stages/ksvd/dictionary.npy"
    assert stage_dir(tmp_path, classes.STAGE) == tmp_path / "stages" / "content_style"
    runners = registry()
    for owner in (classes, dictionary, pool):
        assert owner.STAGE in runners


def _policy(tmp_path, agg: str | None) -> str:
    line = f"\n    aggregate: {agg}" if agg else ""
    p = tmp_path / f"policy-{agg}.yaml"
    p.write_text(f'checks:\n  - metric: reliance.split.content_share\n    ">=": 0.75{line}\n')
    return str(p)


def test_gate_on_the_worst_seed_fails_when_one_seed_fails(tmp_path, seeds):
    agg = aggregate_runs(seeds, tmp_path / "agg", render=False, log=lambda m: None).bundle
    (mean,) = run_gate(agg, _policy(tmp_path, None), tmp_path / "j1.xml").results
    assert mean.status == "pass" and "mean over 3 seeds; the check names no aggregate" in mean.message
    (worst,) = run_gate(agg, _policy(tmp_path, "min"), tmp_path / "j2.xml").results
    assert worst.status == "fail" and worst.value == 0.70 and "the worst seed" in worst.message
    (best,) = run_gate(agg, _policy(tmp_path, "max"), tmp_path / "j3.xml").results
    assert best.status == "pass" and best.value == 0.90
    # every seed passing passes the worst-seed check too
    ok = aggregate_runs([seed_bundle(tmp_path, s, {"reliance.split": {"content_share": v}}, name=f"ok{s}")
                         for s, v in enumerate([0.8, 0.85])], tmp_path / "agg-ok", render=False, log=lambda m: None)
    assert run_gate(ok.bundle, _policy(tmp_path, "min"), tmp_path / "j4.xml").exit_code == 0
    # on a single run the statistic is the value itself; std has no meaning there
    (single,) = run_gate(seeds[2], _policy(tmp_path, "min"), tmp_path / "j5.xml").results
    assert single.status == "fail" and "single run" in single.message


def test_policy_aggregate_key_is_validated():
    (c,) = parse_checks([{"metric": "a.b.c", ">=": 1, "aggregate": "std"}], "p.yaml")
    assert c.aggregate == "std" and c.name == "a.b.c [std] >= 1"
    with pytest.raises(PolicyError, match=r"p.yaml\[0\].aggregate: expected one of mean, min, max, std"):
        parse_checks([{"metric": "a.b.c", ">=": 1, "aggregate": "median"}], "p.yaml")


def test_config_mismatch_duplicates_and_aggregates_are_refused(tmp_path, seeds, capsys):
    other = seed_bundle(tmp_path, 5, {"reliance.split": {"content_share": 0.8}}, config="d" * 64)
    with pytest.raises(BundleError, match="different configs .*--allow-config-mismatch"):
        aggregate_runs([*seeds, other], tmp_path / "x", render=False, log=lambda m: None)
    rep = aggregate_runs([*seeds, other], tmp_path / "x", allow_config_mismatch=True, render=False,
                         log=lambda m: None)
    assert json.loads((rep.bundle / "manifest.json").read_text())["aggregate"]["config_mismatch_allowed"]
    dup = seed_bundle(tmp_path, 1, {"reliance.split": {"content_share": 0.8}}, name="dup")
    assert main(["aggregate", str(seeds[0]), str(seeds[1]), str(dup), "--out", str(tmp_path / "y"),
                 "--no-render"]) == 2
    assert "seed 1 appears twice" in capsys.readouterr().err
    assert main(["aggregate", str(seeds[0]), str(rep.bundle), "--out", str(tmp_path / "z"), "--no-render"]) == 2
    assert "has no seed" in capsys.readouterr().err
    with pytest.raises(Exception, match="already exists"):
        aggregate_runs(seeds, rep.bundle, allow_config_mismatch=True, render=False, log=lambda m: None)


# ----------------------------------------------------------------------------- end to end

TINY = {
    "run": {"seed": 0, "stages": ["data", "training", "embeddings", "ksvd", "codes", "content_style", "reliance"],
            "device": "cpu", "threads": 1},
    "data": {"source": "synth", "images_per_domain": 4, "synth_size": [96, 64], "crop_size": 32, "patch": 8,
             "margin": 4, "samples_per_domain": 1},
    "model": {"embed_dim": 16, "depth": 1, "num_heads": 2},
    "training": {"epochs": 1, "warmup_epochs": 0, "batch_size": 8, "curve_eval_samples": 8},
    "embeddings": {"splits": ["train", "val", "test"]},
    "ksvd": {"n_atoms": 16, "nnz": 3, "batch_size": 256, "epochs": 1},
    "content_style": {"n_bootstrap": 5}, "reliance": {"n_bootstrap": 5},
}


def test_run_seeds_shares_the_data_stage_and_resumes(tmp_path, monkeypatch, one_thread):
    from evidence.pipeline import seed_runs, stage_keys
    from evidence.config import config_from_dict
    from evidence.runners.data import DataRunner

    monkeypatch.setattr(stage_keys, "code_version", lambda: "test")  # others' commits must not re-key stages
    calls = []
    real = DataRunner.run
    monkeypatch.setattr(DataRunner, "run", lambda self, ctx: (calls.append(ctx.seed), real(self, ctx))[1])
    cfg = config_from_dict(TINY)
    agg, runs = seed_runs.run_seeds(cfg, [0, 1], tmp_path / "study", render=False, quiet=True)
    assert calls == [0]  # the data stage ran once, for the first seed
    s0, s1 = (tmp_path / "study" / f"seed-{s}" for s in (0, 1))
    d0, d1 = json.loads((s0 / "run.json").read_text()), json.loads((s1 / "run.json").read_text())
    assert d0["stages"]["data"] == d1["stages"]["data"] and d0["stages"]["training"] != d1["stages"]["training"]
    assert [s.cached for s in runs[1].statuses][:2] == [True, False]
    ds = json.loads((s1 / "stages" / "data" / "dataset.json").read_text())
    assert (s1 / "stages" / "data" / ds["root"]).is_dir()  # the relative dataset root still resolves
    problems, b = check_bundle(agg)
    assert not problems and set(b.manifest["aggregate"]["seeds"]) == {0, 1}
    st = b.items["seeds.stability"]["metrics"]
    assert st["n_pairs"]["value"] == 1 and 0 < st["matched_similarity_mean"]["value"] <= 1
    assert st["content_share_std"]["value"] is not None
    assert st["n_alignment_tokens"]["value"] > 0 and st["aligned_matched_similarity_median"]["value"] is not None
    assert b.items["data.composition"]["metrics"]["n_images"]["aggregate"]["std"] == 0  # same data
    # resumable: finished seeds are kept as they are
    _, again = seed_runs.run_seeds(cfg, [0, 1], tmp_path / "study", render=False, quiet=True)
    assert [r.skipped for r in again] == [True, True] and calls == [0]
    # the aggregate reads the bundles alone: stages changed after assembly change nothing
    stab = b.items["seeds.stability"]
    (s1 / "stages" / "ksvd" / "dictionary.npy").write_bytes((s0 / "stages" / "ksvd" / "dictionary.npy").read_bytes())
    rep = aggregate_runs([s0, s1], tmp_path / "later", render=False, log=lambda m: None)
    _, later = check_bundle(rep.bundle)
    assert rep.stability and later.items["seeds.stability"]["metrics"] == stab["metrics"]
    assert later.items["seeds.stability"]["tables"] == stab["tables"]


def test_run_seed_overrides_run_seed(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("run:\n  seed: 0\n  stages: [provenance]\n  device: cpu\n")
    assert main(["run", str(cfg), "--seed", "7", "--out", str(tmp_path / "r"), "--no-render", "--quiet"]) == 0
    man = json.loads((tmp_path / "r" / "bundle" / "manifest.json").read_text())
    assert man["seed"] == 7 and len(man["config_sha256_without_seed"]) == 64


def test_run_seeds_command_line(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("run:\n  seed: 0\n  stages: [provenance]\n  device: cpu\n")
    out = tmp_path / "study"
    assert main(["run", str(cfg), "--seeds", "0", "--out", str(out), "--no-render", "--quiet"]) == 2
    assert "at least two different seeds" in capsys.readouterr().err
    assert main(["run", str(cfg), "--seeds", "1", "0", "--out", str(out), "--no-render", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "aggregate of 2 seeds" in printed and (out / "seed-1" / "bundle").is_dir()
    man = json.loads((out / "aggregate" / "manifest.json").read_text())
    assert man["aggregate"]["seeds"] == [0, 1]
    assert any("seeds.stability not computed" in n for n in man["aggregate"]["notes"])  # no ksvd stage
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", str(out / "seed-0"), "--quiet"]) == 2
    assert "holds a single run" in capsys.readouterr().err
