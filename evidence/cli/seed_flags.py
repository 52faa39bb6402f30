"""The seeds flags of ``evidence run``: ``--jobs`` (seeds side by side here), ``--executor``
(seeds through submitit: a Slurm job array, or local processes) and the resources a task asks for."""

from __future__ import annotations

from ..errors import UserError

#: flag -> field of :class:`evidence.pipeline.slurm.Resources`
RESOURCE_FLAGS = {"partition": "partition", "account": "account", "time": "time_min",
                  "gpus_per_task": "gpus_per_task", "cpus_per_task": "cpus_per_task", "mem": "mem_gb"}


def add_seed_flags(s) -> None:
    """Add ``--jobs``, ``--executor`` and the resource flags to the ``run`` parser ``s``."""
    s.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="with --seeds: run N seeds at a time on this machine, each in its own process with "
                        "1/N of the CPUs (and a GPU of its own round-robin where torch sees several); "
                        "with --executor: at most N seed tasks at once (default: all)")
    s.add_argument("--executor", choices=("local", "slurm"), default=None,
                   help="with --seeds: submit the seeds through submitit as one job array and the aggregate "
                        "as a job after it; slurm returns at once (the jobs ids are printed), local runs "
                        "the same jobs here and waits")
    g = s.add_argument_group("resources of one seed's task (--executor)")
    g.add_argument("--partition", metavar="NAME", help="Slurm partition (default: the cluster's)")
    g.add_argument("--account", metavar="NAME", help="Slurm account to charge (default: yours)")
    g.add_argument("--time", type=int, metavar="MIN", help="wall-clock limit per seed, minutes (default 720)")
    g.add_argument("--gpus-per-task", type=int, metavar="N", help="GPUs per seed (default 1)")
    g.add_argument("--cpus-per-task", type=int, metavar="N", help="CPU cores per seed (default 8)")
    g.add_argument("--mem", type=int, metavar="GB", help="memory per seed, GB (default 32)")


def check_seed_flags(a) -> None:
    """Refuse seeds flags that make no sense together (UserError naming the flag)."""
    from ..pipeline.seed_runs import MAX_JOBS

    given = [f"--{k.replace('_', '-')}" for k in RESOURCE_FLAGS if getattr(a, k) is not None]
    if not a.seeds:
        extra = (["--jobs"] if a.jobs != 1 else []) + (["--executor"] if a.executor else []) + given
        if extra:
            raise UserError(f"{', '.join(extra)}: only with --seeds")
    if not 1 <= a.jobs <= MAX_JOBS:
        raise UserError(f"--jobs {a.jobs}: expected an integer in [1, {MAX_JOBS}]")
    if given and not a.executor:
        raise UserError(f"{', '.join(given)}: only with --executor slurm or local (--jobs divides this "
                        f"machine's CPUs and GPUs by itself)")


def resources_from_args(a):
    """The :class:`~evidence.pipeline.slurm.Resources` the flags ask for (defaults for the rest), checked."""
    from ..pipeline.slurm import Resources

    kw = {field: getattr(a, flag) for flag, field in RESOURCE_FLAGS.items() if getattr(a, flag) is not None}
    if a.jobs != 1:
        kw["parallel"] = a.jobs
    res = Resources(**kw)
    try:
        return res.checked()
    except UserError as e:  # name the flag, not the field
        name = str(e).split(" ", 1)[0]
        flag = next((f for f, fld in RESOURCE_FLAGS.items() if fld == name), "jobs" if name == "parallel" else name)
        raise UserError(f"--{flag.replace('_', '-')} {str(e).split(' ', 1)[1]}") from None


def submit_from_args(cfg, a) -> int:
    """``run --seeds ... --executor``: submit, print the job ids and how to follow them."""
    from ..pipeline.slurm import submit_seeds

    sub = submit_seeds(cfg, a.seeds, a.out, executor=a.executor, resources=resources_from_args(a), force=a.force,
                       render=not a.no_render, pdf=not a.no_pdf,
                       log=(lambda m: None) if a.quiet else None)
    if sub.executor == "slurm":
        if sub.shared_job:
            print(f"shared stages: job {sub.shared_job} ({', '.join(sub.shared_stages)}, once, in "
                  f"{a.out}/seed-{a.seeds[0]}; the seeds start after it succeeded)")
        print(f"seeds: job array {sub.array_id} ({len(sub.seed_jobs)} tasks: seed "
              + ", ".join(f"{s} = {j}" for s, j in zip(a.seeds, sub.seed_jobs)) + ")")
        print(f"aggregate: job {sub.aggregate_job} (starts after every seed succeeded; writes {a.out}/aggregate)")
        ids = ([sub.shared_job] if sub.shared_job else []) + [sub.array_id, sub.aggregate_job]
        print(f"follow: squeue -j {','.join(ids)}; logs in {sub.folder}/<job id>/; "
              f"a failed seed leaves the aggregate pending"
              + (", a failed shared-stages job the array and the aggregate" if sub.shared_job else "")
              + f": scancel what is pending and run the same command again (finished stages and seeds are "
              f"kept); once every seed has finished, `evidence aggregate {a.out}/seed-* --out {a.out}/aggregate` "
              f"also works")
    else:
        print(f"{sub.aggregate}  (aggregate of {len(a.seeds)} seeds, local jobs {', '.join(sub.seed_jobs)})")
    return 0

