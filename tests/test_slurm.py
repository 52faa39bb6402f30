"""``evidence run --seeds ... --executor slurm|local``: seeds through submitit.

Slurm is played by a fake ``sbatch`` first on ``PATH`` (and an ``srun``, which submitit
looks for to know it is on a cluster): it records its arguments and the script it was
given and answers as sbatch does (``Submitted batch job <id>``, parsed by submitit's
``SlurmExecutor._get_job_id_from_submission_command``). The pickled jobs it was handed are
then run here, in order, as the nodes would: they must give the seeds' runs and the
aggregate. ``--executor local`` runs the same jobs through submitit's ``LocalExecutor``.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path

import pytest

from evidence.cli import main
from test_seed_jobs import PROVENANCE_ONLY

FIRST_JOB = 4100

SBATCH = f"""#!/bin/sh
# a stand-in for sbatch: records what it was asked, answers with a job id
rec="$FAKE_SLURM_RECORD"
n=$(cat "$rec/count" 2>/dev/null || echo 0); n=$((n + 1)); echo "$n" > "$rec/count"
printf '%s\\n' "$@" > "$rec/args-$n"
for a in "$@"; do last="$a"; done
cp "$last" "$rec/script-$n"
if [ -n "$FAKE_SBATCH_REFUSE" ] && [ "$n" -ge "$FAKE_SBATCH_REFUSE" ]; then
  echo "sbatch: error: invalid partition specified: nowhere" >&2; exit 1
fi
echo "Submitted batch job $(({FIRST_JOB - 1} + n))"
"""


@pytest.fixture
def fake_slurm(tmp_path, monkeypatch):
    """A folder of fake ``sbatch``/``srun`` first on PATH; returns the folder where sbatch records."""
    bin_dir, rec = tmp_path / "bin", tmp_path / "sbatch-record"
    bin_dir.mkdir()
    rec.mkdir()
    for name, text in (("sbatch", SBATCH), ("srun", "#!/bin/sh\necho 'srun: not on a node' >&2\nexit 1\n")):
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755 | stat.S_IXUSR)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("FAKE_SLURM_RECORD", str(rec))
    return rec


def _sbatch_flags(script: str) -> dict[str, str]:
    return dict(re.findall(r"^#SBATCH --([\w-]+)(?:=(.*))?$", script, re.M))


def test_slurm_submits_one_array_and_an_aggregate_after_it(tmp_path, fake_slurm, capsys):
    from submitit.core.utils import DelayedSubmission

    cfg = tmp_path / "c.yaml"
    cfg.write_text(PROVENANCE_ONLY)
    out = tmp_path / "study"
    assert main(["run", str(cfg), "--seeds", "3", "5", "7", "--out", str(out), "--no-render", "--executor", "slurm",
                 "--partition", "gpu", "--account", "lab", "--time", "90", "--gpus-per-task", "2",
                 "--cpus-per-task", "6", "--mem", "24", "--jobs", "2"]) == 0
    printed = capsys.readouterr().out
    assert (fake_slurm / "count").read_text().strip() == "2"  # two submissions: the array, the aggregate
    array, agg = str(FIRST_JOB), str(FIRST_JOB + 1)
    assert f"job array {array} (3 tasks: seed 3 = {array}_0, 5 = {array}_1, 7 = {array}_2)" in printed
    assert f"aggregate: job {agg}" in printed and f"squeue -j {array},{agg}" in printed
    seeds_flags = _sbatch_flags((fake_slurm / "script-1").read_text())
    assert seeds_flags["array"] == "0-2%2"  # three seeds, at most --jobs 2 at once
    assert {k: seeds_flags[k] for k in ("partition", "account", "time", "gpus-per-task", "cpus-per-task", "mem",
                                        "job-name")} == {
        "partition": "gpu", "account": "lab", "time": "90", "gpus-per-task": "2", "cpus-per-task": "6",
        "mem": "24GB", "job-name": "evidence-seeds"}
    assert "dependency" not in seeds_flags
    agg_flags = _sbatch_flags((fake_slurm / "script-2").read_text())
    assert agg_flags["dependency"] == f"afterok:{array}" and "array" not in agg_flags
    assert "gpus-per-task" not in agg_flags and agg_flags["job-name"] == "evidence-aggregate"
    (script_arg,) = (fake_slurm / "args-1").read_text().split()  # `sbatch FILE`: everything is in the file
    assert script_arg.endswith(".sh") and str(out / "slurm") in script_arg
    assert not (out / "seed-3").exists()  # nothing ran here: the call returned at once

    # what each array task and the aggregate job would run on a node
    tasks = [DelayedSubmission.load(out / "slurm" / f"{array}_{i}" / f"{array}_{i}_submitted.pkl") for i in range(3)]
    assert [t.args[1] for t in tasks] == [3, 5, 7] and {t.args[2] for t in tasks} == {str(out)}
    for t in tasks:
        assert t.result()["seed"] in (3, 5, 7)
    aggregate = DelayedSubmission.load(out / "slurm" / agg / f"{agg}_submitted.pkl")
    bundle = Path(aggregate.result())
    assert bundle == out / "aggregate"
    assert json.loads((bundle / "manifest.json").read_text())["aggregate"]["seeds"] == [3, 5, 7]


DATA = """\
run:
  seed: 0
  stages: [provenance, data]
  device: cpu
  threads: 1
data: {source: synth, images_per_domain: 3, synth_size: [64, 48], crop_size: 32, patch: 8, margin: 4,
       samples_per_domain: 1}
"""


def test_seed_independent_stages_run_once_in_a_job_ahead_of_the_array(tmp_path, fake_slurm, capsys):
    from submitit.core.utils import DelayedSubmission

    cfg = tmp_path / "c.yaml"
    cfg.write_text(DATA)
    out = tmp_path / "study"
    assert main(["run", str(cfg), "--seeds", "3", "5", "--out", str(out), "--no-render", "--executor", "slurm",
                 "--gpus-per-task", "1"]) == 0
    printed = capsys.readouterr().out
    assert (fake_slurm / "count").read_text().strip() == "3"  # the shared stages, the array, the aggregate
    shared, array, agg = (str(FIRST_JOB + i) for i in range(3))
    assert f"shared stages: job {shared} (data, once, in {out}/seed-3" in printed
    assert f"squeue -j {shared},{array},{agg}" in printed
    sh_flags = _sbatch_flags((fake_slurm / "script-1").read_text())
    assert sh_flags["job-name"] == "evidence-shared" and "gpus-per-task" not in sh_flags  # device: cpu
    assert "array" not in sh_flags and "dependency" not in sh_flags
    seeds_flags = _sbatch_flags((fake_slurm / "script-2").read_text())
    assert seeds_flags["dependency"] == f"afterok:{shared}" and seeds_flags["array"] == "0-1%2"
    assert _sbatch_flags((fake_slurm / "script-3").read_text())["dependency"] == f"afterok:{array}"

    # the nodes, in the order the dependencies allow: the data once, then the seeds link it
    assert DelayedSubmission.load(out / "slurm" / shared / f"{shared}_submitted.pkl").result() == ["data"]
    data3 = out / "seed-3" / "stages" / "data" / "dataset.json"
    assert data3.is_file() and not (out / "seed-5").exists()
    for i in range(2):
        DelayedSubmission.load(out / "slurm" / f"{array}_{i}" / f"{array}_{i}_submitted.pkl").result()
    assert "seed 5: stage 'data' shared with seed 3" in capsys.readouterr().err
    data5 = out / "seed-5" / "stages" / "data" / "dataset.json"
    assert data5.read_bytes() == data3.read_bytes() and data5.stat().st_ino == data3.stat().st_ino  # linked
    bundle = Path(DelayedSubmission.load(out / "slurm" / agg / f"{agg}_submitted.pkl").result())
    assert json.loads((bundle / "manifest.json").read_text())["aggregate"]["seeds"] == [3, 5]


def test_the_shared_job_runs_where_the_seeds_run(tmp_path, fake_slurm, monkeypatch, capsys):
    # a stage's key holds the device it resolved: with device auto (cuda on the GPU nodes) the data
    # must be generated on a GPU node too, or the seeds would not find it under their keys
    cfg = tmp_path / "c.yaml"
    cfg.write_text(DATA.replace("device: cpu", "device: auto"))
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", str(tmp_path / "s"), "--no-render",
                 "--executor", "slurm", "--gpus-per-task", "2"]) == 0
    flags = [_sbatch_flags((fake_slurm / f"script-{n}").read_text()) for n in (1, 2)]
    assert flags[0]["job-name"] == "evidence-shared" and flags[0]["gpus-per-task"] == "2" == flags[1]["gpus-per-task"]
    assert "scancel what is pending" in capsys.readouterr().out

    monkeypatch.setenv("FAKE_SBATCH_REFUSE", "5")  # submission 4 (the shared job) goes in, 5 (the array) not
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", str(tmp_path / "t"), "--executor", "slurm"]) == 2
    err = capsys.readouterr().err
    assert f"job {FIRST_JOB + 3}, the shared stages, was submitted before: scancel {FIRST_JOB + 3}" in err


def test_slurm_refusals_are_reported(tmp_path, fake_slurm, monkeypatch, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(PROVENANCE_ONLY)
    base = ["run", str(cfg), "--seeds", "0", "1", "--out", str(tmp_path / "s"), "--executor", "slurm"]
    assert main(base + ["--time", "0"]) == 2
    assert "--time 0: expected wall-clock limit of one seed's task, minutes in [1, 20160]" in capsys.readouterr().err
    assert main(base + ["--partition", "a b"]) == 2
    assert "partition 'a b'" in capsys.readouterr().err
    assert not (fake_slurm / "count").exists()  # refused before anything was submitted
    monkeypatch.setenv("FAKE_SBATCH_REFUSE", "1")
    assert main(base) == 2
    assert "sbatch refused the submission: sbatch: error: invalid partition" in capsys.readouterr().err
    monkeypatch.setenv("FAKE_SBATCH_REFUSE", "3")  # submission 2 (the array) goes in, 3 (the aggregate) not
    assert main(base + ["--force"]) == 2
    err = capsys.readouterr().err
    assert "submitted as job array" in err and "evidence aggregate" in err
    monkeypatch.setenv("PATH", "/nonexistent")  # no srun: not a cluster
    assert main(base) == 2
    assert 'Could not detect "srun"' in capsys.readouterr().err


def test_local_executor_runs_the_same_jobs_here(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(DATA)
    out = tmp_path / "study"
    assert main(["run", str(cfg), "--seeds", "0", "1", "--out", str(out), "--no-render", "--executor", "local",
                 "--quiet"]) == 0
    assert "(aggregate of 2 seeds, local jobs" in capsys.readouterr().out
    man = json.loads((out / "aggregate" / "manifest.json").read_text())
    assert man["aggregate"]["seeds"] == [0, 1]
    assert all((out / f"seed-{s}" / "bundle" / "manifest.json").is_file() for s in (0, 1))
    d0, d1 = (out / f"seed-{s}" / "stages" / "data" / "dataset.json" for s in (0, 1))
    assert d0.stat().st_ino == d1.stat().st_ino  # generated once, by the job ahead of the seeds
