"""Nothing the user made is lost or silently replaced by a rerun, a stage subset, an aggregate or a
second render; outputs stay out of the bundle; the dossier states no hash of itself."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from evidence.cli import main
from evidence.config import load_config
from evidence.pipeline.seed_runs import run_seeds
from evidence.pipeline.stages import run_pipeline


def _config(tmp_path, stages=("provenance",)) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text("run: {seed: 0, stages: [%s], device: cpu}\n" % ", ".join(stages))
    return p


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_a_rerun_with_nothing_changed_keeps_the_bundle_with_its_report_and_signature(tmp_path):
    cfg = _config(tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--no-render"]) == 0
    assert main(["keygen", "--out", str(tmp_path / "k")]) == 0
    assert main(["sign", str(out / "bundle"), "--key", str(tmp_path / "k")]) == 0
    main(["gate", str(out / "bundle")])  # exit 1: most claims are not evidenced by provenance alone
    before = {p.name: _sha(p) for p in (out / "bundle").iterdir() if p.is_file()}
    assert {"signature.json", "junit.xml"} <= set(before)
    assert main(["run", str(cfg), "--out", str(out), "--no-render"]) == 0
    after = {p.name: _sha(p) for p in (out / "bundle").iterdir() if p.is_file()}
    assert after == before
    assert main(["verify", str(out / "bundle"), "--pubkey", str(tmp_path / "k.pub")]) == 0


def test_a_stage_subset_never_replaces_the_full_bundle(tmp_path):
    cfg = load_config(_config(tmp_path, ("qualification", "provenance")))
    out = tmp_path / "run"
    bundle, _ = run_pipeline(cfg, out, render=False, quiet=True)
    items = sorted(p.name for p in (bundle / "items").iterdir())
    keys = (out / "run.json").read_text()
    run_pipeline(cfg, out, render=False, quiet=True, stages=["qualification"])  # what `evidence train` does
    assert sorted(p.name for p in (bundle / "items").iterdir()) == items
    assert '"provenance"' in (out / "run.json").read_text() and len(keys) > 0


def test_aggregate_never_replaces_a_folder_holding_its_inputs(tmp_path):
    cfg = load_config(_config(tmp_path))
    study = tmp_path / "study"
    run_seeds(cfg, [0, 1], study, render=False, quiet=True)
    (study / "NOTES.txt").write_text("mine")
    rc = main(["aggregate", str(study / "seed-0"), str(study / "seed-1"), "--out", str(study), "--force",
               "--no-render"])
    assert rc == 2 and (study / "NOTES.txt").is_file() and (study / "seed-0").is_dir()
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.txt").write_text("keep")
    rc = main(["aggregate", str(study / "seed-0"), str(study / "seed-1"), "--out", str(other), "--force",
               "--no-render"])
    assert rc == 2 and (other / "x.txt").read_text() == "keep"


def test_seeds_are_all_checked_before_the_first_runs(tmp_path):
    out = tmp_path / "s"
    assert main(["run", str(_config(tmp_path)), "--seeds", "0", "99999999999", "--out", str(out)]) == 2
    assert not (out / "seed-0").exists()


def test_reports_and_archives_are_refused_inside_the_bundle(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(_config(tmp_path)), "--out", str(out), "--no-render"]) == 0
    b = out / "bundle"
    assert main(["gate", str(b), "--junit", str(b / "ci-report.xml")]) == 2
    assert main(["gate", str(b), "--junit", str(b / "manifest.json"), "--force"]) == 2
    assert main(["pack", str(b), "--out", str(b / "handover.tar.gz")]) == 2
    assert "inside the bundle" in capsys.readouterr().err
    assert main(["verify", str(b)]) == 0


def test_an_unwritable_output_is_bad_input_not_a_bug(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(_config(tmp_path)), "--out", str(out), "--no-render"]) == 0
    assert main(["pack", str(out / "bundle"), "--out", "/proc/evidence-test.tar.gz"]) == 2
    assert "/proc/evidence-test.tar.gz" in capsys.readouterr().err


def test_the_dossier_renders_to_the_same_bytes_again(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(_config(tmp_path)), "--out", str(out), "--no-pdf"]) == 0
    first = _sha(out / "bundle" / "dossier.html")
    assert main(["render", str(out / "bundle"), "--force", "--no-pdf"]) == 0
    assert _sha(out / "bundle" / "dossier.html") == first


def test_a_second_render_waits_for_a_live_one_instead_of_deleting_its_scratch(tmp_path):
    import json
    import os
    import socket
    import subprocess
    import sys

    out = tmp_path / "run"
    assert main(["run", str(_config(tmp_path)), "--out", str(out), "--no-pdf"]) == 0
    b = out / "bundle"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        scratch = b / ".render-live"
        scratch.mkdir()
        (scratch / "owner.json").write_text(json.dumps({"pid": live.pid, "host": socket.gethostname()}))
        assert main(["render", str(b), "--force", "--no-pdf"]) == 2
        assert scratch.is_dir()  # left to its owner
    finally:
        live.kill()
        live.wait()
    (scratch / "owner.json").write_text(json.dumps({"pid": live.pid, "host": socket.gethostname()}))
    assert main(["render", str(b), "--force", "--no-pdf"]) == 0  # its owner is dead: cleaned up
    assert not scratch.exists() and os.listdir(b)


def test_stage_timings_are_printed_and_recorded(tmp_path, capsys):
    import json

    cfg = _config(tmp_path, ("qualification", "provenance"))
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--no-render"]) == 0
    err = capsys.readouterr().err
    assert "stage timings: qualification" in err and "provenance" in err.split("stage timings:")[1]
    timings = json.loads((out / "bundle" / "manifest.json").read_text())["stage_timings"]
    assert [t["stage"] for t in timings] == ["qualification", "provenance"]
    assert all(isinstance(t["seconds"], float) and not t["cached"] for t in timings)
    assert timings[0]["seconds"] > 0  # the planted K-SVD fits take measurable time
