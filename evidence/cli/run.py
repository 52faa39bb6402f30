"""``evidence run``, ``config`` and ``runners``: run a config, validate it, list the runners."""

from __future__ import annotations

from pathlib import Path

from ..errors import UserError
from .common import check_output_path


def add_commands(sub) -> None:
    """Add ``run``, ``config`` and ``runners`` to the subparsers ``sub``."""
    s = sub.add_parser("run", help="run the configured stages (cached, resumable) and render the dossier")
    s.add_argument("config", help="YAML config (e.g. configs/demo.yaml)")
    s.add_argument("--out", required=True, help="run folder; the bundle is OUT/bundle (with --seeds: "
                                                "OUT/seed-N per seed and OUT/aggregate)")
    seeds = s.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, metavar="N", help="override run.seed (one job of a multi-seed study)")
    seeds.add_argument("--seeds", type=int, nargs="+", metavar="N",
                       help="one run per retraining seed (OUT/seed-N, data stage shared), then the aggregate "
                            "bundle OUT/aggregate; finished seeds are kept")
    from .seed_flags import add_seed_flags

    add_seed_flags(s)
    s.add_argument("--force", action="store_true", help="reuse an OUT that holds another config's run")
    s.add_argument("--no-render", action="store_true", help="assemble the bundle but do not render it")
    s.add_argument("--no-pdf", action="store_true", help="render HTML only")
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("config", help="list config sections and defaults, or validate a config")
    s.add_argument("config", nargs="?")
    s.add_argument("--show", action="store_true", help="print the resolved config")
    s.set_defaults(func=_cmd_config)

    s = sub.add_parser("runners", help="list the registered runners")
    s.set_defaults(func=_cmd_runners)


def _cmd_run(a) -> int:
    from ..config import load_config
    from ..pipeline.stages import run_pipeline

    cfg = load_config(a.config)
    check_output_path(a.out, "--out", want_dir=True)
    from .seed_flags import check_seed_flags, submit_from_args

    check_seed_flags(a)
    if a.seeds and a.executor:
        return submit_from_args(cfg, a)
    if a.seeds:
        from ..pipeline.seed_runs import run_seeds

        agg, runs = run_seeds(cfg, a.seeds, a.out, force=a.force, render=not a.no_render, pdf=not a.no_pdf,
                              quiet=a.quiet, jobs=a.jobs)
        for r in runs:
            ran = sum(not s.cached for s in r.statuses)
            print(f"{r.run_dir / 'bundle'}  (seed {r.seed}: " + ("finished earlier, kept)" if r.skipped else
                  f"{len(r.statuses)} stages: {ran} run, {len(r.statuses) - ran} cached)"))
        print(f"{agg}  (aggregate of {len(runs)} seeds)")
        return 0
    if a.seed is not None:
        from ..pipeline.seed_runs import with_seed

        cfg = with_seed(cfg, a.seed)
    bundle, statuses = run_pipeline(cfg, a.out, force=a.force, render=not a.no_render, pdf=not a.no_pdf,
                                    quiet=a.quiet)
    ran = sum(not s.cached for s in statuses)
    print(f"{bundle}  ({len(statuses)} stages: {ran} run, {len(statuses) - ran} cached)")
    return 0


def _cmd_config(a) -> int:
    from ..config import describe_sections, load_config

    if a.config:
        cfg = load_config(a.config)
        _check_plan(cfg)
        print(f"{a.config}: OK (sha256 {cfg.sha256()})")
        if a.show:
            import yaml

            print(yaml.safe_dump(cfg.to_dict(), sort_keys=True))
    else:
        print(describe_sections())
    return 0


def _check_plan(cfg) -> None:
    """What ``run`` would refuse before its first stage: the trace files, stage names, order,
    repeats and input files."""
    from ..pipeline.stage_keys import plan
    from ..pipeline.stages import config_trace

    try:
        config_trace(cfg)
        for runner in plan(cfg):
            for label, path in sorted(runner.input_files(cfg).items()):
                if not Path(path).is_file():
                    raise UserError(f"stage {runner.name!r}: input {label!r} not found: {path}")
    except UserError as e:
        raise UserError(f"{cfg.source}: {e}") from None


def _cmd_runners(a) -> int:
    from ..runners import registry

    for name, cls in sorted(registry().items()):
        req = f" (needs {', '.join(cls.requires)})" if cls.requires else ""
        print(f"{name:14s} {cls.description}{req}")
    return 0


