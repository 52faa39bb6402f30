"""``evidence run --seeds ... --jobs N``: seeds side by side in their own processes.

The oracle is the sequential run (``--jobs 1``, one process): the same seeds with two
jobs must give the same bytes of every stage artifact and bundle figure, and the same
value of every metric except the wall-clock ones (seconds and throughputs, which differ
between any two runs).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from evidence.cli import main
from evidence.pipeline import parallel

SMALL = """\
run:
  seed: 0
  stages: [data, training]
  device: cpu
  threads: 1
data: {source: synth, images_per_domain: 3, synth_size: [64, 48], crop_size: 32, patch: 8, margin: 4,
       samples_per_domain: 1}
model: {embed_dim: 16, depth: 1, num_heads: 2}
training: {epochs: 1, warmup_epochs: 0, batch_size: 8, curve_eval_samples: 8}
"""
PROVENANCE_ONLY = "run:\n  seed: 0\n  stages: [provenance]\n  device: cpu\n"
#: units of wall-clock measurements: their values differ between any two runs
TIME_UNITS = {"s", "img/s", "tokens/s"}


def _files(root: Path) -> dict[str, bytes]:
    """Every non-JSON file under ``root`` (arrays, checkpoints, figures, images) by relative path."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.suffix != ".json"}


def _metrics(bundle: Path) -> dict[str, dict]:
    """item id -> {metric: value} of the bundle, wall-clock metrics left out."""
    out = {}
    for p in sorted((bundle / "items").glob("*.json")):
        item = json.loads(p.read_text())
        out[item["id"]] = {k: m["value"] for k, m in item["metrics"].items() if m.get("unit") not in TIME_UNITS}
    return out


def test_two_jobs_give_the_sequential_results(tmp_path, capsys):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(SMALL)
    seconds = {}
    for jobs in (1, 2):
        t0 = time.monotonic()
        assert main(["run", str(cfg), "--seeds", "0", "1", "--out", str(tmp_path / f"j{jobs}"), "--no-render",
                     "--jobs", str(jobs)]) == 0
        seconds[jobs] = time.monotonic() - t0
    err = capsys.readouterr().err
    assert "[seed 1] [2/2] training: running" in err  # each seed's progress, prefixed
    for seed in (0, 1):
        a, b = tmp_path / "j1" / f"seed-{seed}", tmp_path / "j2" / f"seed-{seed}"
        fa, fb = _files(a / "stages"), _files(b / "stages")
        assert "training/model.pt" in fa and fa == fb
        assert _files(a / "bundle") == _files(b / "bundle")
        ma = _metrics(a / "bundle")
        assert ma == _metrics(b / "bundle") and ma["training.curve"]["final_train_loss"] is not None
        man = json.loads((b / "bundle" / "manifest.json").read_text())
        assert man["seed"] == seed
    assert _metrics(tmp_path / "j1" / "aggregate") == _metrics(tmp_path / "j2" / "aggregate")
    # the data stage ran once, in the parent, and was shared: the seeds' images are one set of files
    d0, d1 = (tmp_path / "j2" / f"seed-{s}" / "stages" / "data" / "dataset.json" for s in (0, 1))
    assert d0.stat().st_ino == d1.stat().st_ino
    assert (tmp_path / "j2" / "logs" / "seed-1.log").read_text().count("training: done") == 1
    print(f"--jobs 1: {seconds[1]:.1f} s, --jobs 2: {seconds[2]:.1f} s")  # shown with pytest -s


def test_cpu_shares_are_disjoint_and_cover_the_cpus():
    for n_cpus in range(1, 13):
        cpus = list(range(100, 100 + n_cpus))  # ids need not start at 0
        for jobs in range(1, 9):
            shares = parallel.cpu_shares(cpus, jobs)
            assert len(shares) == jobs and all(shares)
            per = max(1, n_cpus // jobs)
            assert all(len(s) == per for s in shares)
            distinct = {tuple(s) for s in shares}
            if jobs <= n_cpus:  # each job its own CPUs
                assert len(distinct) == jobs
                assert not set().union(*map(set, shares)) - set(cpus)
                assert sum(map(len, shares)) <= n_cpus
            else:  # more jobs than CPUs: one CPU each, round-robin
                assert [s[0] for s in shares] == [cpus[j % n_cpus] for j in range(jobs)]
    with pytest.raises(ValueError):
        parallel.cpu_shares([], 2)


def test_gpus_round_robin_only_when_there_are_several(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 3)
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    assert parallel.cuda_devices("auto") == ["0", "1", "2"] == parallel.cuda_devices("cuda")
    assert parallel.cuda_devices("cpu") == [] and parallel.cuda_devices("cuda:1") == []  # pinned by the config
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "4,6,7")  # the parent's restriction is kept
    gpus = parallel.cuda_devices("auto")
    assert gpus == ["4", "6", "7"]
    shares = [[0], [1], [2], [3]]
    envs = [parallel.slot_env(slot, shares, gpus, base={}) for slot in range(4)]
    assert [e["CUDA_VISIBLE_DEVICES"] for e in envs] == ["4", "6", "7", "4"]
    assert [e[parallel.CPUS_ENV] for e in envs] == ["0", "1", "2", "3"]
    assert all(e["OMP_NUM_THREADS"] == "1" for e in envs)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert parallel.cuda_devices("auto") == []
    assert "CUDA_VISIBLE_DEVICES" not in parallel.slot_env(0, shares, [], base={})


def test_jobs_flags_are_checked(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(PROVENANCE_ONLY)
    out = str(tmp_path / "o")
    assert main(["run", str(cfg), "--out", out, "--jobs", "2"]) == 2
    assert "--jobs: only with --seeds" in capsys.readouterr().err
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", out, "--jobs", "0"]) == 2
    assert "--jobs 0: expected an integer in [1, 256]" in capsys.readouterr().err
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", out, "--mem", "8"]) == 2
    assert "--mem: only with --executor" in capsys.readouterr().err
