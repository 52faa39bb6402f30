"""One seed of ``evidence run --seeds ... --jobs N`` in its own process (started by
:mod:`evidence.pipeline.parallel`, never by hand).

Reads the job (a pickled dict written by the parent: config, seed, out, first_seed, force,
render, pdf, quiet, position, result) from stdin, keeps to the CPU share the parent gave it
(``EVIDENCE_SEED_CPUS``), runs :func:`evidence.pipeline.seed_runs.run_one_seed` and writes
its record to the ``result`` file. Exits 0 when the seed finished, 2 on bad input (the
message on stderr), 130 on ctrl-c, 1 on a bug (with its traceback).
"""

from __future__ import annotations

import os
import pickle
import sys
import traceback


def _keep_to_cpus() -> int | None:
    """Pin this process to the parent's CPU share; returns the share's size (None: not given)."""
    from .parallel import CPUS_ENV

    cpus = [int(c) for c in os.environ.get(CPUS_ENV, "").split(",") if c.strip()]
    if not cpus:
        return None
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cpus)
    return len(cpus)


def main() -> int:
    """Run the seed job read from stdin; returns the exit code."""
    import signal

    # the parent stops its seeds with SIGINT: honour it even where this process was started with SIGINT
    # ignored (a shell's background job is), which would leave the seed running until it is killed
    signal.signal(signal.SIGINT, signal.default_int_handler)
    n_cpus = _keep_to_cpus()
    job = pickle.loads(sys.stdin.buffer.read())  # written by our own parent process, never by a user
    from ..errors import UserError
    from ..fsutil import write_json_atomic
    from .seed_runs import run_one_seed

    try:
        if n_cpus and not job["config"].run.threads:
            import torch

            torch.set_num_threads(n_cpus)  # an explicit run.threads is applied by the pipeline itself
        r = run_one_seed(job["config"], job["seed"], job["out"], job["first_seed"], force=job["force"],
                         render=job["render"], pdf=job["pdf"], quiet=job["quiet"], position=job["position"])
    except UserError as e:
        print(f"error: {e}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        print("interrupted (finished stages are kept)", file=sys.stderr, flush=True)
        return 130
    except Exception:  # a bug: its traceback goes to the seed's log
        traceback.print_exc()
        return 1
    write_json_atomic(job["result"], {
        "seed": r.seed, "run_dir": str(r.run_dir), "skipped": r.skipped,
        "statuses": [{"name": s.name, "key": s.key, "cached": s.cached, "seconds": s.seconds,
                      "n_items": s.n_items} for s in r.statuses]})
    return 0


if __name__ == "__main__":
    sys.exit(main())
