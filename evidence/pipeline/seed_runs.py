"""Several retraining seeds of one config: a run folder per seed, shared stages, then the aggregate.

:func:`run_seeds` gives ``DIR/seed-N/`` run folders that share the seed-independent
stages (linked from the first seed's folder) and ``DIR/aggregate``.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..bundle.manifest import now_iso
from ..bundle.store import check_bundle_replaceable
from ..config import Config
from ..devices import resolve_device
from ..errors import UserError
from ..fsutil import load_json, replace_dir, write_json_atomic
from .runlock import LOCK_FILE, run_lock
from .stage_keys import STAGE_FILE, plan, planned_keys, seed_independent
from .stages import StageStatus, run_pipeline
from ..runners.base import Runner


#: at most this many seeds at a time on one machine (``--jobs``)
MAX_JOBS = 256


@dataclass
class SeedRun:
    seed: int
    run_dir: Path
    skipped: bool  #: finished earlier (every stage key and the bundle matched): not touched
    statuses: list[StageStatus]


def with_seed(config: Config, seed: int) -> Config:
    """``config`` with ``run.seed`` replaced (same source file, so relative paths still resolve)."""
    from ..config import MAX_SEED

    if not 0 <= int(seed) <= MAX_SEED:
        raise UserError(f"--seed {seed}: expected an integer in [0, {MAX_SEED}]")
    sections = dict(config.sections, run=dataclasses.replace(config.run, seed=int(seed)))
    return Config(sections=sections, source=config.source, raw=config.raw)


def _seed_finished(config: Config, run_dir: Path, keys: dict[str, str], render: bool, pdf: bool) -> bool:
    """Whether ``run_dir`` holds a finished run of ``config``: same keys, a verifying bundle (rendered if asked)."""
    from ..bundle.store import read_manifest, verify_bundle
    from ..errors import BundleError

    run_file, bundle = run_dir / "run.json", run_dir / "bundle"
    try:
        prev = load_json(run_file) if run_file.is_file() else {}
        if prev.get("config_sha256") != config.sha256() or prev.get("stages") != keys:
            return False
        if any(load_json(run_dir / "stages" / n / STAGE_FILE).get("key") != k for n, k in keys.items()):
            return False
        manifest = read_manifest(bundle)
    except (UserError, BundleError, OSError):
        return False
    wanted = {"dossier.html"} | ({"dossier.pdf"} if pdf else set()) if render else set()
    return (manifest.get("config_sha256") == config.sha256() and wanted <= set(manifest["files"])
            and not verify_bundle(bundle))


def _link_or_copy(src: str, dst: str) -> None:
    # stage files are never rewritten in place (stages are replaced whole), so a hard link is safe
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def share_stages(config: Config, src_run: Path, dst_run: Path, keys: dict[str, str],
                 runners: list[Runner]) -> list[str]:
    """Link the seed-independent stages of ``src_run`` into ``dst_run`` where their keys match.

    Files are hard-linked (copied across file systems) into a temporary folder renamed into
    place, so a stage is either fully shared or absent; relative paths inside a stage (a
    generated dataset's ``dataset/`` root) keep working. ``dst_run`` must be new or a run of
    ``config``. Returns the names of the stages shared.
    """
    shared = []
    for runner in runners:
        name = runner.name
        if not seed_independent(runner):
            continue
        src, dst = src_run / "stages" / name, dst_run / "stages" / name
        try:
            if load_json(src / STAGE_FILE).get("key") != keys[name]:
                continue
            if (dst / STAGE_FILE).is_file() and load_json(dst / STAGE_FILE).get("key") == keys[name]:
                continue
        except UserError:
            continue
        tmp = dst.parent / f".{name}.share"
        if tmp.exists():
            shutil.rmtree(tmp)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(src, tmp, copy_function=_link_or_copy, symlinks=True)
        replace_dir(tmp, dst)
        shared.append(name)
    return shared


def check_seeds(config: Config, seeds: list[int], out: str | Path) -> None:
    """Refuse a seed list or an ``OUT`` that ``run_seeds`` (local, parallel or on a cluster) cannot use."""
    from ..config import MAX_SEED

    out = Path(out)
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds {' '.join(map(str, seeds))}: expected at least two different seeds "
                        f"(one seed: use --seed N)")
    if (out / "run.json").is_file():
        raise UserError(f"{out}: holds a single run (run.json); --seeds writes one folder per seed under OUT "
                        f"(OUT/seed-N); choose another --out")
    bad = [s for s in seeds if not 0 <= int(s) <= MAX_SEED]
    if bad:  # before the first seed's hours of training, not after
        raise UserError(f"--seeds: expected integers in [0, {MAX_SEED}], got {', '.join(map(str, bad))}")


def shared_stage_names(runners: list[Runner]) -> list[str]:
    """The seed-independent stages of a plan whose upstream stages are all seed-independent too.

    These can run once, in the first seed's folder, before the seeds run side by side.
    """
    names: list[str] = []
    for r in runners:
        if seed_independent(r) and all(req in names for req in r.requires):
            names.append(r.name)
    return names


def run_shared_stages(config: Config, first_seed: int, out: str | Path, force: bool = False, quiet: bool = False,
                      log: Callable[[str], None] | None = None) -> list[str]:
    """Run the plan's :func:`shared_stage_names` once, in ``OUT/seed-<first_seed>``; returns their names.

    The seeds started after it link them (:func:`share_stages`) instead of computing them.
    """
    names = shared_stage_names(plan(config))
    if names:
        if log:
            log(f"== shared stages {', '.join(names)} in {Path(out) / f'seed-{first_seed}'}")
        run_pipeline(with_seed(config, first_seed), Path(out) / f"seed-{first_seed}", force=force, render=False,
                     quiet=quiet, stages=names)
    return names


def run_one_seed(config: Config, seed: int, out: str | Path, first_seed: int, force: bool = False,
                 render: bool = True, pdf: bool = True, quiet: bool = False,
                 log: Callable[[str], None] | None = None, position: str = "") -> SeedRun:
    """Run seed ``seed`` of ``config`` in ``OUT/seed-<seed>`` (one job of :func:`run_seeds`).

    A folder holding this seed's finished run is kept untouched. Otherwise the
    seed-independent stages are linked from ``OUT/seed-<first_seed>`` where that folder
    holds them with the same keys (a stage is shared whole or not at all, so a first seed
    still running is harmless), and the pipeline runs (cached stages are kept).
    ``position`` (e.g. ``"2/4"``) only labels the progress lines.
    """
    out = Path(out)
    log = log or ((lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True)))
    cfg = with_seed(config, seed)
    run_dir, first_dir = out / f"seed-{seed}", out / f"seed-{first_seed}"
    device = resolve_device(config.run.device)
    runners = plan(config)
    keys = planned_keys(cfg, runners, device)
    label = f"seed {seed}" + (f" ({position})" if position else "")
    if _seed_finished(cfg, run_dir, keys, render, pdf):
        log(f"== {label}: finished earlier, kept ({run_dir})")
        return SeedRun(seed, run_dir, True, [])
    log(f"== {label} -> {run_dir}")
    if run_dir != first_dir:
        with run_lock(run_dir):
            prev = load_json(run_dir / "run.json") if (run_dir / "run.json").is_file() else None
            fresh = not run_dir.exists() or not any(p.name != LOCK_FILE for p in run_dir.iterdir())
            if fresh or (prev is not None and prev.get("config_sha256") == cfg.sha256()):
                if fresh:  # make it this config's run folder, as run_pipeline's first record does
                    write_json_atomic(run_dir / "run.json", {"config_sha256": cfg.sha256(), "stages": {},
                                                             "updated": now_iso()})
                for name in share_stages(cfg, first_dir, run_dir, keys, runners):
                    log(f"seed {seed}: stage {name!r} shared with seed {first_seed}")
    _, statuses = run_pipeline(cfg, run_dir, force=force, render=render, pdf=pdf, quiet=quiet)
    return SeedRun(seed, run_dir, False, statuses)


def run_seeds(config: Config, seeds: list[int], out: str | Path, force: bool = False, render: bool = True,
              pdf: bool = True, quiet: bool = False, jobs: int = 1) -> tuple[Path, list[SeedRun]]:
    """One run folder per retraining seed (``OUT/seed-N``), then the aggregate bundle ``OUT/aggregate``.

    Each seed is a normal run of ``config`` with ``run.seed = N``. The seed-independent
    stages (``data``) run in the first seed's folder and are shared with the others; a
    seed whose folder already holds its finished run (same stage keys, a verifying bundle)
    is skipped, so an interrupted call resumes where it stopped. ``jobs`` > 1 runs that
    many seeds at a time, each in its own process (:mod:`evidence.pipeline.parallel`):
    the shared stages first, here, then the seeds, with the same results as ``jobs=1``.
    Returns the aggregate bundle's path and what happened to each seed.
    """
    out = Path(out)
    log = (lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    check_seeds(config, seeds, out)
    if not 1 <= int(jobs) <= MAX_JOBS:
        raise UserError(f"--jobs {jobs}: expected an integer in [1, {MAX_JOBS}]")
    resolve_device(config.run.device)  # a missing GPU is reported before any stage runs
    done: list[SeedRun] = []
    if jobs == 1 or len(seeds) == 1:
        for i, seed in enumerate(seeds, start=1):
            done.append(run_one_seed(config, seed, out, seeds[0], force=force, render=render, pdf=pdf,
                                     quiet=quiet, log=log, position=f"{i}/{len(seeds)}"))
    else:
        from .parallel import run_seed_processes

        run_shared_stages(config, seeds[0], out, force, quiet, log)  # before the seeds: none computes them again
        procs = run_seed_processes(config, seeds, out, min(jobs, len(seeds)), force=force, render=render, pdf=pdf,
                                   quiet=quiet, log=log)
        failed = [p for p in procs if p.returncode != 0]
        if failed:
            raise UserError("; ".join(f"seed {p.seed} failed (exit code {p.returncode}; log {p.log})" for p in failed)
                            + f" ({len(failed)} of {len(seeds)} seeds; the others finished and are kept: the "
                            f"same command resumes)")
        done = [SeedRun(p.result["seed"], Path(p.result["run_dir"]), p.result["skipped"],
                        [StageStatus(**st) for st in p.result["statuses"]]) for p in procs]
    return aggregate_seeds(seeds, out, [r.run_dir for r in done], force, render, pdf, log), done


def aggregate_seeds(seeds: list[int], out: Path, run_dirs: list[Path], force: bool, render: bool, pdf: bool,
                    log: Callable[[str], None]) -> Path:
    """The aggregate bundle ``OUT/aggregate`` of the seeds' run folders; returns its path."""
    from ..study.aggregate import aggregate_runs

    agg = Path(out) / "aggregate"
    check_bundle_replaceable(agg, force)
    rep = aggregate_runs(run_dirs, agg, force=True, render=render, pdf=pdf, log=log)
    log(f"aggregate: {rep.bundle}")
    return rep.bundle
