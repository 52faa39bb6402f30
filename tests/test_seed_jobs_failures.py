"""``evidence run --seeds ... --jobs N`` when a seed fails or the run is interrupted.

A failed seed is named with its exit code and log while the others finish; ctrl-c (or a
scheduler's SIGTERM) stops every seed's process; the same command then resumes.
"""

from __future__ import annotations

import json
import time

from evidence.cli import main

from test_seed_jobs import PROVENANCE_ONLY, SMALL


def test_failed_seed_is_reported_the_others_finish_and_a_rerun_resumes(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(PROVENANCE_ONLY)
    out = tmp_path / "study"
    foreign = out / "seed-1"  # another config's run folder: the seed's own process refuses it
    foreign.mkdir(parents=True)
    (foreign / "run.json").write_text(json.dumps({"config_sha256": "f" * 64, "stages": {}}))
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", str(out), "--no-render", "--jobs", "2",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    log = out / "logs" / "seed-1.log"
    assert f"seed 1 failed (exit code 2; log {log})" in err and "1 of 2 seeds" in err
    assert "holds a run of another config" in log.read_text()
    assert (out / "seed-0" / "bundle").is_dir()  # the other seed finished
    assert not (out / "aggregate").exists()
    (foreign / "run.json").unlink()
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", str(out), "--no-render", "--jobs", "2"]) == 0
    captured = capsys.readouterr()
    assert "[seed 0] == seed 0 (1/2): finished earlier, kept" in captured.err
    assert "run.threads is 0 (torch's default), so each seed runs" in captured.err  # results depend on it
    assert "(seed 0: finished earlier, kept)" in captured.out and "(seed 1: 1 stages: 1 run, 0 cached)" in captured.out
    assert json.loads((out / "aggregate" / "manifest.json").read_text())["aggregate"]["seeds"] == [0, 1]


def test_interrupt_stops_every_seed_and_keeps_finished_stages(tmp_path):
    import signal
    import subprocess
    import sys

    from evidence.pipeline.runlock import pid_alive

    cfg = tmp_path / "long.yaml"
    # far longer than the test waits: the seeds are surely still training when the signal comes (400 epochs
    # of this tiny set could finish first on a fast or lightly loaded machine, and the run then exits 0)
    cfg.write_text(SMALL.replace("epochs: 1,", "epochs: 100000,"))
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "evidence", "run", str(cfg), "--seeds", "0", "1", "--out", str(out), "--no-render",
           "--jobs", "2", "--quiet"]
    # as a terminal's ctrl-c would find it: a shell's background job (CI run with `&`) starts with SIGINT
    # ignored, and a Python started so never turns SIGINT into KeyboardInterrupt
    parent = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    locks = [out / f"seed-{s}" / ".lock" for s in (0, 1)]
    deadline = time.monotonic() + 120
    pids: set[int] = set()
    while time.monotonic() < deadline and len(pids) < 2:  # both seeds' own processes hold their run folder
        for lock in locks:
            try:
                pids.add(int(json.loads(lock.read_text())["pid"]))
            except (OSError, ValueError, KeyError):
                pass
        pids.discard(parent.pid)  # the parent holds seed-0 while it runs the shared data stage
        time.sleep(0.2)
    assert len(pids) == 2
    t_sig = time.monotonic()
    parent.send_signal(signal.SIGINT)  # the parent only, as SIGTERM from a scheduler would be
    assert parent.wait(timeout=60) == 130
    print(f"stopped {time.monotonic() - t_sig:.1f} s after the signal")
    assert not any(pid_alive(p) for p in pids)  # no seed left running
    assert not any(lock.exists() for lock in locks)
    assert (out / "seed-1" / "stages" / "data").is_dir()  # finished stages are kept for the rerun
