import json

import pytest

from evidence.cli import main
from evidence.config import config_from_dict
from evidence.errors import UserError
from evidence.pipeline.stages import run_pipeline
from evidence.runners.base import Runner, metric, register

CALLS = {"n": 0, "fail": False}


@register
class _CountingRunner(Runner):
    """Test runner: counts its runs and can be told to crash midway."""

    name = "test_counting"
    requires = ("provenance",)
    emits = {"test_counting.out": ("n",)}

    def run(self, ctx):
        CALLS["n"] += 1
        (ctx.work_dir / "progress.txt").write_text("half")
        (ctx.out_dir / "artifact.txt").write_text("x")
        if CALLS["fail"]:
            raise KeyboardInterrupt  # as if the user pressed ctrl-c
        assert (ctx.upstream("provenance") / "stage.json").is_file()
        ctx.emit(id="test_counting.out", title="t", summary="s", objectives=["QA-01"],
                 metrics={"n": metric(CALLS["n"])})


def _cfg(seed=0, stages=("provenance", "test_counting")):
    return config_from_dict({"run": {"seed": seed, "stages": list(stages), "device": "cpu"}})


def test_cached_rerun_and_invalidation(tmp_path):
    CALLS.update(n=0, fail=False)
    out = tmp_path / "run"
    bundle, st = run_pipeline(_cfg(), out, render=False, quiet=True)
    assert [s.cached for s in st] == [False, False] and CALLS["n"] == 1
    bundle, st = run_pipeline(_cfg(), out, render=False, quiet=True)
    assert [s.cached for s in st] == [True, True] and CALLS["n"] == 1
    items = sorted(p.name for p in (bundle / "items").glob("*.json"))
    assert items == ["provenance.config.json", "provenance.environment.json", "test_counting.out.json"]
    # another seed is another config: refused without force, then every stage re-runs
    with pytest.raises(UserError, match="another config"):
        run_pipeline(_cfg(seed=1), out, render=False, quiet=True)
    _, st = run_pipeline(_cfg(seed=1), out, render=False, quiet=True, force=True)
    assert [s.cached for s in st] == [False, False] and CALLS["n"] == 2


def test_interrupted_stage_resumes(tmp_path):
    CALLS.update(n=0, fail=True)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(_cfg(), out, render=False, quiet=True)
    assert (out / "stages" / "provenance" / "stage.json").is_file()  # finished stage kept
    assert not (out / "stages" / "test_counting").exists()  # unfinished stage not committed
    CALLS["fail"] = False
    _, st = run_pipeline(_cfg(), out, render=False, quiet=True)
    assert [s.cached for s in st] == [True, False]
    work = list((out / "work").glob("test_counting-*"))
    assert work and (work[0] / "progress.txt").read_text() == "half"  # scratch survived


def test_stage_order_checked():
    with pytest.raises(UserError, match="needs \\['provenance'\\] earlier"):
        run_pipeline(_cfg(stages=("test_counting",)), "/nonexistent/never-written", render=False, quiet=True)


def test_foreign_folder_refused(tmp_path):
    (tmp_path / "x.txt").write_text("mine")
    with pytest.raises(UserError, match="not an evidence run folder"):
        run_pipeline(_cfg(), tmp_path, render=False, quiet=True)


def test_cli_run_provenance_only_renders_thin_dossier(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("run:\n  stages: [provenance]\n  device: cpu\n")
    assert main(["run", str(cfg), "--out", str(tmp_path / "r"), "--no-pdf", "--quiet"]) == 0
    html = (tmp_path / "r" / "bundle" / "dossier.html").read_text()
    assert "not evidenced" in html and "Objectives without evidence" in html
    env = json.loads((tmp_path / "r" / "bundle" / "items" / "provenance.environment.json").read_text())
    assert env["provenance"]["software"]["torch"]
    assert main(["verify", str(tmp_path / "r" / "bundle")]) == 0


def test_cli_bad_config_exit_2(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("run:\n  stages: [provenance]\n  seeed: 1\n")
    assert main(["run", str(cfg), "--out", str(tmp_path / "r")]) == 2
    assert "run.seeed: unknown key (did you mean 'seed'?)" in capsys.readouterr().err


def test_stage_subset_keeps_config_and_cache(tmp_path):
    """`evidence train` runs a subset; a later full run of the same config reuses it."""
    CALLS.update(n=0, fail=False)
    out = tmp_path / "run"
    _, st = run_pipeline(_cfg(), out, render=False, quiet=True, stages=["provenance"])
    assert [s.name for s in st] == ["provenance"]
    _, st = run_pipeline(_cfg(), out, render=False, quiet=True)  # no --force needed
    assert [(s.name, s.cached) for s in st] == [("provenance", True), ("test_counting", False)]


def test_figures_are_byte_identical_across_runs(tmp_path):
    import matplotlib.pyplot as plt

    from evidence.runners.base import StageContext

    shas = []
    for i in range(2):
        out = tmp_path / f"s{i}"
        out.mkdir()
        ctx = StageContext(runner="x", config=_cfg(), seed=0, out_dir=out, work_dir=out, upstream_dirs={},
                           input_hashes={}, provenance_base={})
        fig, ax = plt.subplots()
        ax.plot([0, 1, 2], [1, 0, 1])
        ax.set_title("same figure")
        entry = ctx.save_figure(fig, "f.svg", "c")
        shas.append((entry["sha256"], entry["print"]["sha256"]))  # the SVG and its PNG copy for the PDF
    assert shas[0] == shas[1]


@register
class _FirstRunner(Runner):
    """Test runner with no upstream stage; crashes while CALLS["fail_first"] is set."""

    name = "test_first"

    def run(self, ctx):
        if CALLS.get("fail_first"):
            raise KeyboardInterrupt


def test_interrupted_first_stage_resumes_without_force(tmp_path):
    cfg = _cfg(stages=("test_first",))
    out = tmp_path / "run"
    CALLS["fail_first"] = True
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(cfg, out, render=False, quiet=True)
    assert not (out / "stages" / "test_first").exists()
    CALLS["fail_first"] = False
    _, st = run_pipeline(cfg, out, render=False, quiet=True)  # the same command, no --force
    assert [s.cached for s in st] == [False]
