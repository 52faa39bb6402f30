"""Seeds on a cluster: one Slurm job array over the seeds, then the aggregate (submitit).

:func:`submit_seeds` hands the seeds of ``evidence run --seeds ... --executor slurm`` to
submitit's ``SlurmExecutor``: first, where the plan has seed-independent stages (``data``),
one job that runs them in the first seed's folder (with a seed's resources, GPUs included
unless ``run.device`` is cpu: the stage keys hold the device); then the seeds as one job array
(``map_array``: one task per seed, each a :func:`run_one_seed` on its node, starting only
after that job succeeded, so no task generates the data again); then the aggregate as a job
that starts only after every task succeeded (``--dependency=afterok:<array id>``). It
returns without waiting: the login node that submitted them keeps nothing running.
``--executor local`` goes through the same code with submitit's ``LocalExecutor``
(processes on this machine); that executor knows no dependencies, so there the call waits
for each job before it submits the next.

submitit's folder (``OUT/slurm``: the pickled jobs, their results and logs) and ``OUT``
itself must be on a file system the nodes share, as for any submitit job.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..config import Config
from ..errors import UserError

EXECUTORS = ("local", "slurm")
#: submitit's own folder under OUT: job pickles, results and the tasks' logs
JOBS_DIR = "slurm"


def _bounds(lo: float, hi: float, help: str) -> dict:
    return {"min": lo, "max": hi, "help": help}


@dataclass(frozen=True)
class Resources:
    """What one seed's task asks the scheduler for (the aggregate asks for the CPUs and memory, no GPU).

    Kept out of the config on purpose: where a seed runs is not part of the experiment,
    so it must not change the config's hash or any stage key.
    """

    partition: str | None = None
    account: str | None = None
    time_min: int = field(default=720, metadata=_bounds(1, 20160, "wall-clock limit of one seed's task, minutes"))
    gpus_per_task: int = field(default=1, metadata=_bounds(0, 16, "GPUs per seed"))
    cpus_per_task: int = field(default=8, metadata=_bounds(1, 256, "CPU cores per seed"))
    mem_gb: int = field(default=32, metadata=_bounds(1, 4096, "memory per seed, GB"))
    parallel: int | None = field(default=None, metadata=_bounds(1, 1024, "array tasks running at once"))

    def checked(self) -> "Resources":
        """Itself, after refusing a value out of its bounds (UserError naming the field)."""
        import dataclasses

        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if "min" in f.metadata and v is not None and not f.metadata["min"] <= v <= f.metadata["max"]:
                raise UserError(f"{f.name} {v}: expected {f.metadata['help']} in "
                                f"[{f.metadata['min']}, {f.metadata['max']}]")
        for name in ("partition", "account"):
            v = getattr(self, name)
            if v is not None and (not v or any(c.isspace() or c in ",;'\"" for c in v)):
                raise UserError(f"{name} {v!r}: expected a Slurm {name} name")
        return self


@dataclass
class Submission:
    """The jobs :func:`submit_seeds` submitted."""

    executor: str
    folder: Path  #: submitit's folder (pickles, logs)
    seed_jobs: list[str]  #: one job id per seed, in the order of the seeds (Slurm: ``<array>_<task>``)
    array_id: str | None  #: the Slurm array's job id (None for the local executor)
    aggregate_job: str
    aggregate: Path | None = None  #: the aggregate bundle, when the call waited for it (local)
    shared_job: str | None = None  #: the job running the seed-independent stages first (None: the plan has none)
    shared_stages: tuple[str, ...] = ()  #: the stages that job runs


def seed_task(config: Config, seed: int, out: str, first_seed: int, force: bool, render: bool, pdf: bool) -> dict:
    """One array task: seed ``seed`` of ``config`` in ``OUT/seed-<seed>`` (runs on the node)."""
    from .seed_runs import run_one_seed

    r = run_one_seed(config, seed, out, first_seed, force=force, render=render, pdf=pdf)
    return {"seed": r.seed, "run_dir": str(r.run_dir), "skipped": r.skipped}


def shared_task(config: Config, first_seed: int, out: str, force: bool) -> list[str]:
    """The job ahead of the array: the plan's seed-independent stages in ``OUT/seed-<first_seed>``.

    Returns the names of the stages it ran (or found finished). The array's tasks then link
    them into their own folders (:func:`evidence.pipeline.seed_runs.share_stages`).
    """
    from .seed_runs import run_shared_stages

    return run_shared_stages(config, first_seed, out, force, log=lambda m: print(m, file=sys.stderr, flush=True))


def aggregate_task(seeds: list[int], out: str, force: bool, render: bool, pdf: bool) -> str:
    """The job after the array: the aggregate bundle of the seeds' run folders; returns its path."""
    from .seed_runs import aggregate_seeds

    outp = Path(out)
    return str(aggregate_seeds(seeds, outp, [outp / f"seed-{s}" for s in seeds], force, render, pdf,
                               lambda m: print(m, file=sys.stderr, flush=True)))


def _executor(kind: str, folder: Path, res: Resources, n_seeds: int, name: str, gpus: int):
    """A submitit executor of ``kind`` with ``res`` (``gpus`` GPUs per task)."""
    import submitit

    if kind == "slurm":
        ex = submitit.SlurmExecutor(folder=folder)
        params = {"job_name": name, "time": res.time_min, "cpus_per_task": res.cpus_per_task,
                  "mem": f"{res.mem_gb}GB", "array_parallelism": res.parallel or n_seeds}
        if gpus:
            params["gpus_per_task"] = gpus
        if res.partition:
            params["partition"] = res.partition
        if res.account:
            params["account"] = res.account
        ex.update_parameters(**params)
        return ex
    ex = submitit.LocalExecutor(folder=folder)
    ex.update_parameters(timeout_min=res.time_min, gpus_per_node=gpus)
    return ex


def submit_seeds(config: Config, seeds: list[int], out: str | Path, executor: str = "slurm",
                 resources: Resources | None = None, force: bool = False, render: bool = True, pdf: bool = True,
                 log: Callable[[str], None] | None = None) -> Submission:
    """Submit the seeds of ``config`` as one job array and their aggregate as a job after it.

    ``executor`` ``slurm`` returns as soon as both are submitted; ``local`` runs them on
    this machine and returns when the aggregate is written (``Submission.aggregate``).
    The seeds and ``OUT`` are checked first, the aggregate's folder too (it is replaced
    only with ``force``). Raises UserError for a bad executor, resource or seed list,
    and when the scheduler refuses a submission (its message included).
    """
    from .seed_runs import check_seeds, shared_stage_names
    from .stage_keys import plan
    from ..bundle.store import check_bundle_replaceable

    if executor not in EXECUTORS:
        raise UserError(f"--executor {executor}: expected one of {', '.join(EXECUTORS)}")
    res = (resources or Resources()).checked()
    out = Path(out).absolute()
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    check_seeds(config, seeds, out)
    shared = shared_stage_names(plan(config))  # unknown or misordered stages now, not on the nodes
    check_bundle_replaceable(out / "aggregate", force)  # now, not when the array has finished
    import submitit

    folder = out / JOBS_DIR / "%j"
    gpus = res.gpus_per_task
    if executor == "local":
        import torch

        gpus = min(gpus, torch.cuda.device_count() if torch.cuda.is_available() else 0)
    try:
        shared_job = None
        if shared:  # computed once, before any seed's task starts
            # on the seeds' kind of node: a stage's key holds the device it resolved, so data generated
            # where `auto` means cpu would not be the data of a seed where it means cuda (and
            # `device: cuda` would fail there)
            sh_gpus = gpus if config.run.device != "cpu" else 0
            sh_ex = _executor(executor, folder, res, 1, "evidence-shared", sh_gpus)
            sh = sh_ex.submit(shared_task, config, seeds[0], str(out), force)
            shared_job = sh.job_id
            log(f"submitted the shared stages ({', '.join(shared)}) as job {shared_job}")
            if executor == "local":
                _result(sh, f"the shared stages ({', '.join(shared)})")
        ex = _executor(executor, folder, res, len(seeds), "evidence-seeds", gpus)
        if shared_job is not None and executor == "slurm":
            ex.update_parameters(dependency=f"afterok:{shared_job}")
        # Slurm runs at most res.parallel tasks of the array at once (--array=0-N%P); submitit's
        # local executor has no such limit, so there the seeds go in waves of res.parallel
        wave = len(seeds) if executor == "slurm" else (res.parallel or len(seeds))
        jobs = []
        for i in range(0, len(seeds), wave):
            part = list(seeds[i:i + wave])
            n = len(part)
            jobs += ex.map_array(seed_task, [config] * n, part, [str(out)] * n, [seeds[0]] * n, [force] * n,
                                 [render] * n, [pdf] * n)
            if executor == "local":
                _wait(jobs[i:], part)
        array_id = jobs[0].job_id.split("_")[0] if executor == "slurm" else None
        log(f"submitted {len(jobs)} seed tasks" + (f" as job array {array_id}" if array_id else "")
            + f" ({', '.join(j.job_id for j in jobs)})")
        agg_args = (list(seeds), str(out), True, render, pdf)
        if executor == "slurm":
            agg_ex = _executor("slurm", folder, res, 1, "evidence-aggregate", 0)
            agg_ex.update_parameters(dependency=f"afterok:{array_id}")
            try:
                agg = agg_ex.submit(aggregate_task, *agg_args)
            except (submitit.core.utils.FailedSubmissionError, submitit.core.utils.FailedJobError) as e:
                raise UserError(f"the seeds were submitted as job array {array_id}, but sbatch refused the "
                                f"aggregate: {str(e).strip()}; once the array has finished: evidence aggregate "
                                f"{out}/seed-* --out {out}/aggregate") from None
            log(f"submitted the aggregate as job {agg.job_id} (after every task of {array_id} succeeded)")
            return Submission(executor, out / JOBS_DIR, [j.job_id for j in jobs], array_id, agg.job_id,
                              shared_job=shared_job, shared_stages=tuple(shared))
        agg = _executor("local", folder, res, 1, "evidence-aggregate", 0).submit(aggregate_task, *agg_args)
        path = Path(_result(agg, "the aggregate"))
        return Submission(executor, out / JOBS_DIR, [j.job_id for j in jobs], None, agg.job_id, path,
                          shared_job=shared_job, shared_stages=tuple(shared))
    except (submitit.core.utils.FailedSubmissionError, submitit.core.utils.FailedJobError) as e:
        # sbatch's own message (a partition or account it does not know, a limit) or its output
        raise UserError(f"--executor {executor}: sbatch refused the submission: {str(e).strip()}"
                        + (f" (job {shared_job}, the shared stages, was submitted before: scancel {shared_job} "
                           f"or let it finish, the same command reuses what it wrote)"
                           if executor == "slurm" and shared_job else "")) from None
    except RuntimeError as e:  # SlurmExecutor: no srun on PATH
        raise UserError(f"--executor {executor}: {e} (submit from a Slurm login node, or use --executor local "
                        f"or --jobs N on this machine)") from None
    except ValueError as e:  # submitit's check of the parameters
        raise UserError(f"--executor {executor}: {e}") from None


def _wait(jobs, seeds: list[int]) -> None:
    """Wait for every seed's local job; UserError naming each failed seed and its log."""
    failed = []
    for seed, job in zip(seeds, jobs):
        try:
            _result(job, f"seed {seed}")
        except UserError as e:
            failed.append(str(e))
    if failed:
        raise UserError("; ".join(failed) + " (the other seeds finished and are kept: the same command resumes)")


def _result(job, what: str):
    """The job's return value, or a UserError naming ``what``, the job and its log."""
    try:
        return job.result()
    except Exception as e:  # submitit re-raises the task's own error with its traceback text
        first = str(e).strip().splitlines()
        raise UserError(f"{what} failed (job {job.job_id}; log {job.paths.stderr}): "
                        f"{first[-1] if first else type(e).__name__}") from None
