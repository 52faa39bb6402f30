"""``evidence run``: configured runners as cached, resumable stages, then the bundle.

Run directory layout::

    OUT/run.json              config hash and each stage's cache key
    OUT/stages/<name>/        a completed stage: stage.json, items/, figures/, artifacts
    OUT/work/<name>-<key>/    scratch that survives an interruption (e.g. checkpoints)
    OUT/bundle/               the evidence bundle (+ dossier.html, dossier.pdf)

A stage's cache key hashes its runner name and version, its config sections, the
seed, the device, the keys of the stages it requires and the sha256 of its declared
input files. A stage is skipped when ``stages/<name>/stage.json`` holds the same key.
Stages are written to a temporary directory and renamed into place when they finish,
so an interrupted run resumes at the first unfinished stage.
"""

from __future__ import annotations

import random
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .bundle.store import foreign_files, now_iso, write_bundle
from .config import Config, sha256_of_data
from .devices import resolve_device
from .errors import UserError
from .fsutil import load_json, replace_dir, sha256_file, write_json_atomic
from .provenance import code_version, software_versions
from .runlock import LOCK_FILE, run_lock
from .runners.base import Runner, StageContext, registry
from .trace import Trace, load_trace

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


def stage_key(runner: Runner, config: Config, device: str, upstream_keys: dict[str, str],
              inputs: dict[str, str]) -> str:
    """The cache key of one stage (hex sha256)."""
    return sha256_of_data({
        # the code version too: results of other code are never reused silently
        "runner": runner.name, "version": runner.version, "code": code_version(),
        "seed": config.run.seed, "device": device,
        "sections": {s: config.section_sha256(s) for s in runner.config_sections(config)},
        "upstream": upstream_keys, "inputs": inputs,
    })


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

    def record() -> None:
        write_json_atomic(run_file, {"config_sha256": cfg_sha, "stages": keys, "updated": now_iso()})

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

    bundle = assemble(config, trace, out, [r.name for r in runners], force=force)
    log(f"bundle: {bundle}")
    if render:
        from .render import render_bundle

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
        provenance_base={"seed": config.run.seed, "config_sha256": config.sha256(),
                         "code_version": code_version(), "software": software_versions(),
                         "started": started, "finished": ""},
    )
    seed_everything(config.run.seed)
    runner.run(ctx)
    finished = now_iso()
    ids = []
    for item in ctx.items:
        item["provenance"]["finished"] = finished
        from .bundle.items import validate_item

        validate_item(item, source=f"stage {runner.name}: item {item['id']!r}",
                      objectives=trace.objectives, claims=trace.claims)
        if item["id"] in ids:
            raise UserError(f"stage {runner.name}: emitted item {item['id']!r} twice")
        ids.append(item["id"])
        write_json_atomic(tmp / "items" / f"{item['id']}.json", item)
    write_json_atomic(tmp / STAGE_FILE, {"key": key, "runner": runner.name, "version": runner.version,
                                         "items": ids, "started": started, "finished": finished,
                                         "inputs": inputs})
    replace_dir(tmp, stages / runner.name)
    return len(ids)


def check_bundle_replaceable(dest: Path, force: bool) -> None:
    """Refuse to replace bundle folder ``dest`` holding files its manifest does not list, unless ``force``.

    A previous run's own files (items, figures, the dossier and junit.xml it recorded)
    are replaced freely; anything else was put there by someone and is named.
    """
    foreign = foreign_files(dest) if dest.is_dir() else []
    if foreign and not force:
        shown = ", ".join(foreign[:10]) + (f" and {len(foreign) - 10} more" if len(foreign) > 10 else "")
        raise UserError(f"{dest}: holds {len(foreign)} file(s) the bundle does not list: {shown}; "
                        f"move them out of the bundle folder (it is replaced by every run) or pass --force "
                        f"to replace it anyway")


def assemble(config: Config, trace: Trace, out: Path, stage_names: list[str], force: bool = False) -> Path:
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
                        extra={"project": project, "stages": stage_names})
