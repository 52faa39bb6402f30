"""The cache key of a stage: which stages run, in which order, and what each one's key hashes.

A stage's cache key hashes its runner name and version, the code it runs (its module and
what that imports from ``evidence``, :mod:`evidence.pipeline.codehash`), its config
sections, the seed (not for a runner marked ``seed_independent``, e.g. ``data``:
retraining seeds share its output), the device, the keys of the stages it requires and
the sha256 of its declared input files. A stage is skipped when
``stages/<name>/stage.json`` (:data:`STAGE_FILE`) holds the same key.
"""

from __future__ import annotations

from pathlib import Path

from ..config import Config, sha256_of_data
from ..errors import UserError
from ..fsutil import sha256_file
from .codehash import code_digest
from .provenance import code_version
from ..runners.base import Runner, registry

#: a completed stage's record, in its folder: its key, items, timing and inputs
STAGE_FILE = "stage.json"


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


def planned_keys(config: Config, runners: list[Runner], device: str) -> dict[str, str]:
    """Stage name -> cache key of every planned stage (what ``run.json`` records after a run)."""
    keys: dict[str, str] = {}
    for runner in runners:
        keys[runner.name] = stage_key(runner, config, device, {r: keys[r] for r in runner.requires},
                                      hash_inputs(runner, config))
    return keys


def config_sha256_without_seed(config: Config) -> str:
    """Hash of the resolved config with ``run.seed`` left out: equal for the seeds of one experiment."""
    data = config.to_dict()
    data["run"] = {k: v for k, v in data["run"].items() if k != "seed"}
    return sha256_of_data(data)
