"""Several seeds at a time on one machine (``evidence run --seeds ... --jobs N``).

Each seed runs in its own process (``python -m evidence.pipeline.seed_worker``), at most
``N`` at once. A running seed holds one of ``N`` slots; a slot owns a disjoint share of the
CPUs this process may use (its CPU affinity and the thread count of torch, OpenMP and
numba) and, where torch sees several CUDA devices and the config asks for ``cuda`` or
``auto``, one of them round-robin through ``CUDA_VISIBLE_DEVICES``. The seed's output
(stdout and stderr) goes to ``OUT/logs/seed-N.log`` and, line by line with a ``[seed N]``
prefix, to our stderr. A failed seed does not stop the others.

Same results as one seed after another: a seed's stages read only the config, their
seed and their upstream stages (every stage seeds its own generators), so which process
runs them changes nothing but timestamps; tests/test_seed_jobs.py compares the bundles.
One exception, said when it applies: with ``run.threads: 0`` on CPU a seed runs fewer
torch threads than one process would, and torch's CPU sums depend on the thread count.
"""

from __future__ import annotations

import json
import os
import pickle
import queue
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..config import Config
from ..devices import resolve_device

#: the worker reads its CPU share from these (set by :func:`slot_env`)
CPUS_ENV = "EVIDENCE_SEED_CPUS"
#: thread-count variables of the libraries a stage may use, all set to the slot's CPU count
THREAD_ENVS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
#: seconds a seed's process gets to stop after ctrl-c before it is killed
STOP_GRACE_S = 20.0


@dataclass
class SeedProcess:
    """What one seed's process did."""

    seed: int
    returncode: int  #: 0 when the seed finished
    log: Path  #: its stdout and stderr
    result: dict | None  #: the worker's record (seed, skipped, statuses), None when it failed


def available_cpus() -> list[int]:
    """The CPU ids this process may run on (its affinity; all CPUs where that is not known)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return list(range(os.cpu_count() or 1))


def cpu_shares(cpus: list[int], jobs: int) -> list[list[int]]:
    """``cpus`` split into ``jobs`` disjoint, contiguous shares of ``max(1, len(cpus) // jobs)`` CPUs.

    With fewer CPUs than jobs, shares of one CPU repeat round-robin (two jobs then share
    a CPU rather than all jobs sharing all of them). Returns ``jobs`` lists of CPU ids.
    """
    if not cpus or jobs < 1:
        raise ValueError(f"cpu_shares: need CPUs and jobs >= 1, got {len(cpus)} CPUs, {jobs} jobs")
    per = max(1, len(cpus) // jobs)
    groups = [cpus[i * per:(i + 1) * per] for i in range(len(cpus) // per)]
    return [groups[j % len(groups)] for j in range(jobs)]


def cuda_devices(device: str) -> list[str]:
    """The CUDA devices to spread seeds over: several visible ones, for ``run.device`` auto or cuda.

    Empty (leave ``CUDA_VISIBLE_DEVICES`` alone) with one or no GPU, or when the config pins
    ``cpu`` or ``cuda:N``. The ids are those of the current ``CUDA_VISIBLE_DEVICES`` where it
    is set, so a parent's restriction is kept.
    """
    if str(device).strip() not in ("auto", "cuda"):
        return []
    import torch

    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if n < 2:
        return []
    visible = [v.strip() for v in os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",") if v.strip()]
    return visible[:n] if len(visible) >= n else [str(i) for i in range(n)]


def slot_env(slot: int, shares: list[list[int]], gpus: list[str], base: dict[str, str] | None = None
             ) -> dict[str, str]:
    """The environment of a seed's process in ``slot``: its CPU share, thread counts and GPU."""
    env = dict(os.environ if base is None else base)
    cpus = shares[slot]
    env[CPUS_ENV] = ",".join(map(str, cpus))
    for name in THREAD_ENVS:
        env[name] = str(len(cpus))
    if gpus:
        env["CUDA_VISIBLE_DEVICES"] = gpus[slot % len(gpus)]
    env["PYTHONUNBUFFERED"] = "1"  # progress lines as they happen, not when a buffer fills
    # the package the parent runs (a checkout or an install) is the one the child imports
    root = str(Path(__file__).resolve().parent.parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_seed_processes(config: Config, seeds: list[int], out: str | Path, jobs: int, force: bool = False,
                       render: bool = True, pdf: bool = True, quiet: bool = False,
                       log: Callable[[str], None] | None = None) -> list[SeedProcess]:
    """Run each seed of ``config`` in its own process, ``jobs`` at a time; wait for all of them.

    The config travels to each process pickled on its stdin (a config built in memory has
    no file to reload). On ctrl-c the running seeds are asked to stop (SIGINT, then killed
    after :data:`STOP_GRACE_S`) and the interrupt is raised again; their stages are
    cached, so the same call resumes. Returns one :class:`SeedProcess` per seed, in order.
    """
    out = Path(out)
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    shares = cpu_shares(available_cpus(), jobs)
    gpus = cuda_devices(config.run.device)
    if config.run.threads and config.run.threads > len(shares[0]):
        log(f"note: run.threads {config.run.threads} per seed on {len(shares[0])} CPUs per job (--jobs {jobs})")
    elif not config.run.threads and resolve_device(config.run.device) == "cpu":
        # torch's CPU kernels split their sums by thread: another thread count, other roundings
        log(f"note: run.threads is 0 (torch's default), so each seed runs {len(shares[0])} torch threads here "
            f"against {len(available_cpus())} in one process; CPU results depend on the thread count and "
            f"may differ from --jobs 1 in their last digits (set run.threads for the same bytes)")
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    slots: queue.Queue[int] = queue.Queue()
    for i in range(jobs):
        slots.put(i)
    running: dict[int, subprocess.Popen] = {}
    lock, stopping = threading.Lock(), threading.Event()

    def one(i: int, seed: int) -> SeedProcess:
        slot = slots.get()
        try:
            log_path, result_path = logs / f"seed-{seed}.log", logs / f"seed-{seed}.result.json"
            result_path.unlink(missing_ok=True)
            if stopping.is_set():
                return SeedProcess(seed, 130, log_path, None)
            job = {"config": config, "seed": seed, "out": str(out), "first_seed": seeds[0], "force": force,
                   "render": render, "pdf": pdf, "quiet": quiet, "position": f"{i}/{len(seeds)}",
                   "result": str(result_path)}
            env = slot_env(slot, shares, gpus)
            where = f"CPUs {env[CPUS_ENV]}" + (f", GPU {env['CUDA_VISIBLE_DEVICES']}" if gpus else "")
            log(f"[seed {seed}] started ({where}); log {log_path}")
            with lock:
                proc = subprocess.Popen([sys.executable, "-m", "evidence.pipeline.seed_worker"], env=env,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
                running[seed] = proc
            try:
                with open(log_path, "ab") as fh:
                    proc.stdin.write(pickle.dumps(job))
                    proc.stdin.close()
                    for line in proc.stdout:  # line-buffered in the child (PYTHONUNBUFFERED)
                        fh.write(line)
                        fh.flush()
                        if not quiet:
                            log(f"[seed {seed}] {line.decode(errors='replace').rstrip()}")
                rc = proc.wait()
            finally:
                with lock:
                    running.pop(seed, None)
            result = json.loads(result_path.read_text()) if rc == 0 and result_path.is_file() else None
            if rc == 0 and result is None:  # exited 0 without its record: not a finished seed
                rc = 1
            log(f"[seed {seed}] " + ("finished" if rc == 0 else f"failed (exit code {rc}); see {log_path}"))
            return SeedProcess(seed, rc, log_path, result)
        finally:
            slots.put(slot)

    pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="seed")
    futures = [pool.submit(one, i, s) for i, s in enumerate(seeds, start=1)]
    try:
        return [f.result() for f in futures]
    except KeyboardInterrupt:
        stopping.set()
        _stop(running, lock)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _stop(running: dict[int, subprocess.Popen], lock: threading.Lock) -> None:
    """SIGINT to every running seed (a stage stops at once, its finished stages stay cached), then kill."""
    import signal

    with lock:
        procs = list(running.values())
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            p.kill()
