"""``evidence run``: configured runners as cached, resumable stages, then the bundle.

Run directory layout::

    OUT/run.json              config hash and each stage's cache key
    OUT/stages/<name>/        a completed stage: stage.json, items/, figures/, artifacts
    OUT/work/<name>-<key>/    scratch that survives an interruption (e.g. checkpoints)
    OUT/bundle/               the evidence bundle (+ dossier.html, dossier.pdf)

A stage's cache key (:mod:`evidence.pipeline.stage_keys`) hashes its code, config
sections, seed, device, upstream keys and inputs; a stage is skipped when
``stages/<name>/stage.json`` holds the same key. Stages are written to a temporary
directory and renamed into place when they finish, so an interrupted run resumes at the
first unfinished stage. The bundle is assembled last (:mod:`evidence.pipeline.assembly`).

Several retraining seeds of one config are :mod:`evidence.pipeline.seed_runs`.
"""

from __future__ import annotations

import random
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..bundle.manifest import now_iso
from ..bundle.store import check_bundle_replaceable
from ..config import Config
from ..devices import resolve_device
from ..errors import UserError
from ..fsutil import load_json, replace_dir, write_json_atomic
from .assembly import assemble, bundle_is_current, stability_attachments
from .provenance import code_version, software_versions
from .runlock import LOCK_FILE, run_lock
from .stage_keys import STAGE_FILE, hash_inputs, plan, seed_independent, stage_key
from ..runners.base import Runner, StageContext
from ..assurance.trace import Trace, load_trace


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
    with stability_attachments(out, names) as attachments:  # built once: compared, or attached
        if all(st.cached for st in statuses) and bundle_is_current(out / "bundle", config, trace, names,
                                                                    attachments):
            # nothing changed: keep the bundle as it is, with its junit.xml and signature
            bundle = out / "bundle"
            log(f"bundle: {bundle} (unchanged)")
        else:
            bundle = assemble(config, trace, out, names, force=force, timings=timings, attachments=attachments)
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
