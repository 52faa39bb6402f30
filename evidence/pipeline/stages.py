"""``evidence run``: configured runners as cached, resumable stages, then the bundle.

Run directory layout::

    OUT/run.json              config hash and each stage's cache key
    OUT/stages/<name>/        a completed stage: stage.json, items/, figures/, artifacts
    OUT/work/<name>-<key>/    scratch that survives an interruption (e.g. checkpoints)
    OUT/bundle/               the evidence bundle (+ dossier.html, dossier.pdf)

A stage's cache key hashes its runner name and version, its config sections, the
seed (not for a runner marked ``seed_independent``, e.g. ``data``: retraining seeds
share its output), the device, the keys of the stages it requires and the sha256 of its declared
input files. A stage is skipped when ``stages/<name>/stage.json`` holds the same key.
Stages are written to a temporary directory and renamed into place when they finish,
so an interrupted run resumes at the first unfinished stage.

Several retraining seeds (:func:`run_seeds`) give ``DIR/seed-N/`` run folders that share
the seed-independent stages (linked from the first seed's folder) and ``DIR/aggregate``.
"""

from __future__ import annotations

import dataclasses
import os
import random
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..bundle.store import check_bundle_replaceable, now_iso, write_bundle
from ..config import Config, sha256_of_data
from ..devices import resolve_device
from ..errors import UserError
from ..fsutil import load_json, replace_dir, sha256_file, write_json_atomic
from .codehash import code_digest
from .provenance import code_version, software_versions
from .runlock import LOCK_FILE, run_lock
from ..runners.base import Runner, StageContext, registry
from ..assurance.trace import Trace, load_trace

STAGE_FILE = "stage.json"


@dataclass
class StageStatus:
    name: str
    key: str
    cached: bool
    seconds: float
    n_items: int


def seed_everything(seed: int) -> None:
    """Seed the global RNGs as a safety net; runners use explicit generators from ``ctx.seed``."""
    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def config_trace(config: Config) -> Trace:
    """The trace named by the config (paths relative to the config file)."""
    base = config.source.parent if config.source else None
    return load_trace(config.trace.catalogue, config.trace.claims, base)


def plan(config: Config, stages: list[str] | None = None) -> list[Runner]:
    """Instantiate the configured stages (or ``stages``) in order, checking that requirements come first."""
    reg = registry()
    runners: list[Runner] = []
    done: set[str] = set()
    for name in (config.run.stages if stages is None else stages):
        if name in done:
            raise UserError(f"run.stages: {name!r} is listed twice")
        r = reg[name]()
        missing = [req for req in r.requires if req not in done]
        if missing:
            raise UserError(f"run.stages: {name!r} needs {missing} earlier in the list "
                            f"(e.g. stages: [{', '.join(list(done) + missing + [name])}])")
        runners.append(r)
        done.add(name)
    return runners


def hash_inputs(runner: Runner, config: Config) -> dict[str, str]:
    """sha256 of every declared input file of ``runner`` (``sha256:<hex>``)."""
    out = {}
    for label, path in sorted(runner.input_files(config).items()):
        p = Path(path)
        if not p.is_file():
            raise UserError(f"stage {runner.name!r}: input {label!r} not found: {p}")
        out[label] = "sha256:" + sha256_file(p)
    return out


def seed_independent(runner: Runner) -> bool:
    """Whether the runner's output ignores ``run.seed`` (class attribute ``seed_independent = True``).

    Such a stage is shared by the retraining seeds of one config: its key leaves the seed
    out, so ``run_seeds`` computes it once. Only a runner without seed-dependent upstream
    stages may say so (its key still holds their keys, which do hold the seed).
    """
    return bool(getattr(runner, "seed_independent", False))


def stage_key(runner: Runner, config: Config, device: str, upstream_keys: dict[str, str],
              inputs: dict[str, str]) -> str:
    """The cache key of one stage (hex sha256); without the seed for a ``seed_independent`` runner."""
    return sha256_of_data({
        # the code the stage runs (its module and what it imports from evidence), not the
        # repository's commit: a docs commit or another runner's change re-runs nothing here
        "runner": runner.name, "version": runner.version,
        "code": code_digest(type(runner).__module__) or code_version(),
        "seed": None if seed_independent(runner) else config.run.seed, "device": device,
        "sections": {s: config.section_sha256(s) for s in runner.config_sections(config)},
        "upstream": upstream_keys, "inputs": inputs,
    })


def with_seed(config: Config, seed: int) -> Config:
    """``config`` with ``run.seed`` replaced (same source file, so relative paths still resolve)."""
    from ..config import MAX_SEED

    if not 0 <= int(seed) <= MAX_SEED:
        raise UserError(f"--seed {seed}: expected an integer in [0, {MAX_SEED}]")
    sections = dict(config.sections, run=dataclasses.replace(config.run, seed=int(seed)))
    return Config(sections=sections, source=config.source, raw=config.raw)


def config_sha256_without_seed(config: Config) -> str:
    """Hash of the resolved config with ``run.seed`` left out: equal for the seeds of one experiment."""
    data = config.to_dict()
    data["run"] = {k: v for k, v in data["run"].items() if k != "seed"}
    return sha256_of_data(data)


def run_pipeline(config: Config, out: str | Path, force: bool = False, render: bool = True,
                 pdf: bool = True, quiet: bool = False, stages: list[str] | None = None
                 ) -> tuple[Path, list[StageStatus]]:
    """Run every configured stage (cached), assemble ``OUT/bundle`` and render it.

    ``stages`` runs only that subset of ``run.stages`` (e.g. ``evidence train``); the
    config, its hash and the stage keys stay those of the full run, so a later full
    run reuses them. Refuses an ``OUT`` holding a run of a different config unless ``force``.
    Returns (bundle path, per-stage status).
    """
    out = Path(out)
    log = (lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    # one run per folder: a second run would rename stage folders under the first one's feet
    with run_lock(out):  # a stale lock's take-over is reported even with quiet
        return _run_locked(config, out, force, render, pdf, quiet, stages, log)


def _run_locked(config: Config, out: Path, force: bool, render: bool, pdf: bool, quiet: bool,
                stages: list[str] | None, log) -> tuple[Path, list[StageStatus]]:
    cfg_sha = config.sha256()
    run_file = out / "run.json"
    if run_file.exists():
        prev = load_json(run_file)
        if prev.get("config_sha256") != cfg_sha and not force:
            raise UserError(f"{out}: holds a run of another config (sha256 {str(prev.get('config_sha256'))[:12]}..., "
                            f"this one {cfg_sha[:12]}...); pass --force to reuse the folder "
                            f"(unchanged stages stay cached) or choose another --out")
    elif out.exists() and any(p.name != LOCK_FILE for p in out.iterdir()) and not force:
        raise UserError(f"{out}: exists and is not an evidence run folder; pass --force or choose another --out")
    check_bundle_replaceable(out / "bundle", force)  # now, not after hours of stages

    trace = config_trace(config)
    device = resolve_device(config.run.device)
    if config.run.threads:
        import torch

        torch.set_num_threads(config.run.threads)
    runners = plan(config, stages)
    keys: dict[str, str] = {}
    statuses: list[StageStatus] = []
    (out / "stages").mkdir(parents=True, exist_ok=True)

    # a subset run (``evidence train``) keeps the keys of the stages it does not run
    kept = {}
    if stages is not None and run_file.exists():
        prev = load_json(run_file)
        if prev.get("config_sha256") == cfg_sha and isinstance(prev.get("stages"), dict):
            kept = {k: v for k, v in prev["stages"].items() if k not in set(stages)}

    def record() -> None:
        write_json_atomic(run_file, {"config_sha256": cfg_sha, "stages": {**kept, **keys}, "updated": now_iso()})

    # written before the first stage, so a run interrupted in it is recognised as ours
    record()
    for i, runner in enumerate(runners, start=1):
        inputs = hash_inputs(runner, config)
        key = stage_key(runner, config, device, {r: keys[r] for r in runner.requires}, inputs)
        keys[runner.name] = key
        stage_dir = out / "stages" / runner.name
        prefix = f"[{i}/{len(runners)}] {runner.name}"
        done = stage_dir / STAGE_FILE
        if done.is_file() and load_json(done).get("key") == key:
            n = len(load_json(done).get("items", []))
            log(f"{prefix}: cached ({n} items)")
            statuses.append(StageStatus(runner.name, key, True, 0.0, n))
            continue
        log(f"{prefix}: running")
        t0 = time.monotonic()
        n = _run_stage(runner, config, trace, out, key, inputs, device,
                       {r: out / "stages" / r for r in runner.requires}, quiet)
        dt = time.monotonic() - t0
        log(f"{prefix}: done in {dt:.1f}s ({n} items)")
        statuses.append(StageStatus(runner.name, key, False, dt, n))
        record()
    record()

    timings = stage_timings(out, statuses)
    log("stage timings: " + ", ".join(f"{t['stage']} {t['seconds']:.1f}s" + (" (cached)" if t["cached"] else "")
                                      for t in timings if t["seconds"] is not None)
        + f"; {sum(t['seconds'] or 0 for t in timings if not t['cached']):.1f}s run now")
    if stages is not None:
        # a subset (``evidence train``) never replaces the full run's bundle with a partial one
        return out / "bundle", statuses
    names = [r.name for r in runners]
    if all(st.cached for st in statuses) and _bundle_is_current(out / "bundle", config, trace, names):
        # nothing changed: keep the bundle as it is, with its junit.xml and signature
        bundle = out / "bundle"
        log(f"bundle: {bundle} (unchanged)")
    else:
        bundle = assemble(config, trace, out, names, force=force, timings=timings)
        log(f"bundle: {bundle}")
    if render:
        from ..render import render_bundle

        rep = render_bundle(bundle, pdf=pdf, force=True)
        for url, why in rep.refused:
            log(f"render: refused {url}: {why}")
        log(f"dossier: {rep.html}" + (f" and {rep.pdf}" if rep.pdf else "") + f" (overall: {rep.overall})")
    return bundle, statuses


def _run_stage(runner: Runner, config: Config, trace: Trace, out: Path, key: str, inputs: dict[str, str],
               device: str, upstream: dict[str, Path], quiet: bool) -> int:
    stages = out / "stages"
    tmp = stages / f".{runner.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    work = out / "work" / f"{runner.name}-{key[:12]}"
    work.mkdir(parents=True, exist_ok=True)
    started = now_iso()
    ctx = StageContext(
        runner=runner.name, config=config, seed=config.run.seed, out_dir=tmp, work_dir=work,
        upstream_dirs=upstream, input_hashes=inputs, device=device, quiet=quiet,
        # a seed-independent stage is shared by retraining seeds: its items name no seed
        provenance_base={"seed": None if seed_independent(runner) else config.run.seed,
                         "config_sha256": config.sha256(), "code_version": code_version(),
                         "software": software_versions(), "started": started, "finished": ""},
    )
    seed_everything(config.run.seed)
    t0 = time.monotonic()
    runner.run(ctx)
    seconds = time.monotonic() - t0
    finished = now_iso()
    ids = []
    for item in ctx.items:
        item["provenance"]["finished"] = finished
        from ..bundle.items import validate_item

        validate_item(item, source=f"stage {runner.name}: item {item['id']!r}",
                      objectives=trace.objectives, claims=trace.claims)
        if item["id"] in ids:
            raise UserError(f"stage {runner.name}: emitted item {item['id']!r} twice")
        ids.append(item["id"])
        write_json_atomic(tmp / "items" / f"{item['id']}.json", item)
    write_json_atomic(tmp / STAGE_FILE, {"key": key, "runner": runner.name, "version": runner.version,
                                         "items": ids, "started": started, "finished": finished,
                                         "seconds": round(seconds, 3), "inputs": inputs})
    replace_dir(tmp, stages / runner.name)
    return len(ids)


def _bundle_is_current(dest: Path, config: Config, trace: Trace, stage_names: list[str]) -> bool:
    """Whether ``dest`` is a verified bundle of exactly these stages, config and trace."""
    from ..bundle.store import TRACE_CATALOGUE, TRACE_CLAIMS, check_bundle

    if not (dest / "manifest.json").is_file():
        return False
    try:
        problems, _ = check_bundle(dest)
        manifest = load_json(dest / "manifest.json")
        same_trace = ((dest / TRACE_CATALOGUE).read_text("utf-8") == trace.catalogue_text
                      and (dest / TRACE_CLAIMS).read_text("utf-8") == trace.claims_text)
    except (UserError, OSError, UnicodeDecodeError):
        return False
    return (not problems and same_trace and manifest.get("config_sha256") == config.sha256()
            and manifest.get("stages") == stage_names)


def stage_timings(out: Path, statuses: list[StageStatus]) -> list[dict]:
    """Per stage: its compute seconds when it ran (kept in its stage.json, so a cached stage
    reports the run that made it) and whether it was cached this time."""
    rows = []
    for st in statuses:
        rec = out / "stages" / st.name / STAGE_FILE
        seconds = load_json(rec).get("seconds") if rec.is_file() else None
        rows.append({"stage": st.name, "seconds": seconds if isinstance(seconds, (int, float)) else None,
                     "cached": st.cached})
    return rows


def assemble(config: Config, trace: Trace, out: Path, stage_names: list[str], force: bool = False,
             timings: list[dict] | None = None) -> Path:
    """Collect the items and figures of the completed stages into ``OUT/bundle``.

    The previous bundle is replaced, but not when it holds files its manifest does not
    list (someone put them there): those are named and kept, unless ``force``.
    """
    dest = out / "bundle"
    check_bundle_replaceable(dest, force)
    items, roots = [], {}
    for name in stage_names:
        sdir = out / "stages" / name
        for p in sorted((sdir / "items").glob("*.json")):
            item = load_json(p)
            items.append(item)
            roots[item["id"]] = sdir
    project = {k: v for k, v in vars(config.project).items()}
    return write_bundle(dest, items, roots, trace, config.sha256(), config.run.seed, force=True,
                        extra={"project": project, "stages": stage_names, "stage_timings": timings or [],
                               "config_sha256_without_seed": config_sha256_without_seed(config)})


# ----------------------------------------------------------------------------- retraining seeds


@dataclass
class SeedRun:
    seed: int
    run_dir: Path
    skipped: bool  #: finished earlier (every stage key and the bundle matched): not touched
    statuses: list[StageStatus]


def planned_keys(config: Config, runners: list[Runner], device: str) -> dict[str, str]:
    """Stage name -> cache key of every planned stage (what ``run.json`` records after a run)."""
    keys: dict[str, str] = {}
    for runner in runners:
        keys[runner.name] = stage_key(runner, config, device, {r: keys[r] for r in runner.requires},
                                      hash_inputs(runner, config))
    return keys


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


def run_seeds(config: Config, seeds: list[int], out: str | Path, force: bool = False, render: bool = True,
              pdf: bool = True, quiet: bool = False) -> tuple[Path, list[SeedRun]]:
    """One run folder per retraining seed (``OUT/seed-N``), then the aggregate bundle ``OUT/aggregate``.

    Each seed is a normal run of ``config`` with ``run.seed = N``. The seed-independent
    stages (``data``) run in the first seed's folder and are shared with the others; a
    seed whose folder already holds its finished run (same stage keys, a verifying bundle)
    is skipped, so an interrupted call resumes where it stopped. Returns the aggregate
    bundle's path and what happened to each seed.
    """
    out = Path(out)
    log = (lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds {' '.join(map(str, seeds))}: expected at least two different seeds "
                        f"(one seed: use --seed N)")
    if (out / "run.json").is_file():
        raise UserError(f"{out}: holds a single run (run.json); --seeds writes one folder per seed under OUT "
                        f"(OUT/seed-N); choose another --out")
    from ..config import MAX_SEED

    bad = [s for s in seeds if not 0 <= int(s) <= MAX_SEED]
    if bad:  # before the first seed's hours of training, not after
        raise UserError(f"--seeds: expected integers in [0, {MAX_SEED}], got {', '.join(map(str, bad))}")
    device = resolve_device(config.run.device)
    runners = plan(config)
    done: list[SeedRun] = []
    first_dir = out / f"seed-{seeds[0]}"
    for i, seed in enumerate(seeds, start=1):
        cfg = with_seed(config, seed)
        run_dir = out / f"seed-{seed}"
        keys = planned_keys(cfg, runners, device)
        if _seed_finished(cfg, run_dir, keys, render, pdf):
            log(f"== seed {seed} ({i}/{len(seeds)}): finished earlier, kept ({run_dir})")
            done.append(SeedRun(seed, run_dir, True, []))
            continue
        log(f"== seed {seed} ({i}/{len(seeds)}) -> {run_dir}")
        if run_dir != first_dir:
            with run_lock(run_dir):
                prev = load_json(run_dir / "run.json") if (run_dir / "run.json").is_file() else None
                fresh = not run_dir.exists() or not any(p.name != LOCK_FILE for p in run_dir.iterdir())
                if fresh or (prev is not None and prev.get("config_sha256") == cfg.sha256()):
                    if fresh:  # make it this config's run folder, as run_pipeline's first record does
                        write_json_atomic(run_dir / "run.json", {"config_sha256": cfg.sha256(), "stages": {},
                                                                 "updated": now_iso()})
                    for name in share_stages(cfg, first_dir, run_dir, keys, runners):
                        log(f"seed {seed}: stage {name!r} shared with seed {seeds[0]}")
        _, statuses = run_pipeline(cfg, run_dir, force=force, render=render, pdf=pdf, quiet=quiet)
        done.append(SeedRun(seed, run_dir, False, statuses))
    from ..study.aggregate import aggregate_runs

    agg = out / "aggregate"
    check_bundle_replaceable(agg, force)
    rep = aggregate_runs([r.run_dir for r in done], agg, force=True, render=render, pdf=pdf, log=log)
    log(f"aggregate: {rep.bundle}")
    return rep.bundle, done
