"""One run per output folder (OUT/.lock) and a rerun never deletes files a user put in OUT/bundle."""

import json
import os
import shutil
import socket
import subprocess
import sys

import pytest

from evidence.cli import main
from evidence.config import config_from_dict
from evidence.errors import UserError
from evidence.pipeline.stages import run_pipeline
from evidence.pipeline.runlock import LOCK_FILE, acquire, release
from evidence.runners.base import Runner, register

SEEN = {}


@register
class _LockWatchingRunner(Runner):
    """Test runner: records the lock it sees while running; interrupts when told to."""

    name = "test_lock_watch"

    def run(self, ctx):
        lock = ctx.out_dir.parent.parent / LOCK_FILE
        SEEN["lock"] = json.loads(lock.read_text()) if lock.is_file() else None
        if SEEN.get("interrupt"):
            raise KeyboardInterrupt


def _cfg(stages=("provenance",)):
    return config_from_dict({"run": {"seed": 0, "stages": list(stages), "device": "cpu"}})


def _write_lock(out, pid, host=None):
    out.mkdir(parents=True, exist_ok=True)
    (out / LOCK_FILE).write_text(json.dumps({"pid": pid, "host": host or socket.gethostname(),
                                             "started": "2026-01-01T00:00:00+00:00"}))


def test_lock_held_during_the_run_and_released_after_it(tmp_path):
    out = tmp_path / "run"
    SEEN.clear()
    run_pipeline(_cfg(("test_lock_watch",)), out, render=False, quiet=True)
    assert SEEN["lock"]["pid"] == os.getpid() and SEEN["lock"]["host"] == socket.gethostname()
    assert not (out / LOCK_FILE).exists()


def test_lock_released_on_interrupt(tmp_path):
    out = tmp_path / "run"
    SEEN.clear()
    SEEN["interrupt"] = True
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(_cfg(("test_lock_watch",)), out, render=False, quiet=True)
    assert SEEN["lock"]["pid"] == os.getpid()
    assert not (out / LOCK_FILE).exists()
    SEEN["interrupt"] = False
    run_pipeline(_cfg(("test_lock_watch",)), out, render=False, quiet=True)  # resumes, no stale lock


def test_second_run_on_a_live_lock_fails_at_once_naming_the_holder(tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        out = tmp_path / "run"
        _write_lock(out, holder.pid)
        cfg_path = tmp_path / "c.yaml"
        cfg_path.write_text("run:\n  seed: 0\n  stages: [provenance]\n  device: cpu\n")
        assert main(["run", str(cfg_path), "--out", str(out), "--no-render", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"pid {holder.pid} on {socket.gethostname()}" in err and "since 2026-01-01" in err
        assert not (out / "stages").exists()  # nothing of the run was started
        assert json.loads((out / LOCK_FILE).read_text())["pid"] == holder.pid  # the holder's lock kept
    finally:
        holder.kill()
        holder.wait()


def test_stale_lock_of_a_dead_process_is_reported_and_taken_over(tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # reaped: its pid no longer exists
    out = tmp_path / "run"
    _write_lock(out, dead.pid)
    run_pipeline(_cfg(), out, render=False, quiet=True)
    err = capsys.readouterr().err
    assert "taking over" in err and f"pid {dead.pid}" in err
    assert not (out / LOCK_FILE).exists()
    assert (out / "bundle" / "manifest.json").is_file()


def test_lock_of_another_host_is_respected(tmp_path):
    out = tmp_path / "run"
    _write_lock(out, 1, host="build-07.elsewhere")
    with pytest.raises(UserError, match=r"pid 1 on build-07.elsewhere.*delete .*\.lock"):
        run_pipeline(_cfg(), out, render=False, quiet=True)


def test_unreadable_lock_is_respected(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / LOCK_FILE).write_bytes(b"\xff\x00")
    with pytest.raises(UserError, match="cannot be read"):
        run_pipeline(_cfg(), out, render=False, quiet=True)


def test_acquire_is_exclusive_and_release_only_removes_its_own_lock(tmp_path):
    mine = acquire(tmp_path)
    with pytest.raises(UserError, match=f"pid {os.getpid()}"):
        acquire(tmp_path)
    other = dict(mine, pid=mine["pid"] + 1)
    release(tmp_path, other)
    assert (tmp_path / LOCK_FILE).exists()
    release(tmp_path, mine)
    assert not (tmp_path / LOCK_FILE).exists()


def test_rerun_keeps_files_the_bundle_does_not_list(tmp_path, capsys):
    out = tmp_path / "run"
    cfg = _cfg(("provenance", "test_lock_watch"))
    run_pipeline(cfg, out, render=True, pdf=False, quiet=True)
    assert main(["gate", str(out / "bundle")]) in (0, 1)  # junit.xml recorded in the manifest
    run_pipeline(cfg, out, render=True, pdf=False, quiet=True)  # its own dossier and junit: fine
    note = out / "bundle" / "figures" / "my-notes.txt"
    note.parent.mkdir(exist_ok=True)
    note.write_text("keep me")
    SEEN.clear()
    shutil.rmtree(out / "stages" / "test_lock_watch")  # so the stage would run if the rerun started
    with pytest.raises(UserError, match=r"1 file\(s\) the bundle does not list: figures/my-notes.txt.*--force"):
        run_pipeline(cfg, out, render=False, quiet=True)
    assert "lock" not in SEEN  # refused before any stage ran 
    assert note.read_text() == "keep me"
    run_pipeline(cfg, out, render=False, quiet=True, force=True)
    assert not note.exists()
