"""The ``evidence`` command line (presentation layer only: parse, call, print, exit code).

Exit codes: 0 success, 1 a check failed (gate, verify), 2 bad input (the message names
the file / field), 3 an unexpected failure (a bug: traceback printed), 130 interrupted
(rerun the same command to resume).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from . import __version__
from .errors import UserError

#: modules that add their own sub-commands with ``add_commands(subparsers)``
PLUGIN_COMMANDS = ("evidence.data.cli", "evidence.training.cli")


def _cmd_run(a) -> int:
    from .config import load_config
    from .pipeline import run_pipeline

    cfg = load_config(a.config)
    bundle, statuses = run_pipeline(cfg, a.out, force=a.force, render=not a.no_render, pdf=not a.no_pdf,
                                    quiet=a.quiet)
    ran = sum(not s.cached for s in statuses)
    print(f"{bundle}  ({len(statuses)} stages: {ran} run, {len(statuses) - ran} cached)")
    return 0


def _cmd_render(a) -> int:
    from .render import render_bundle

    rep = render_bundle(a.bundle, pdf=not a.no_pdf, force=a.force)
    for url, why in rep.refused:
        print(f"refused: {url}: {why}", file=sys.stderr)
    print(f"{rep.html}" + (f"\n{rep.pdf}" if rep.pdf else ""))
    print(f"overall verdict: {rep.overall}" + (f"; {len(rep.refused)} resource(s) refused" if rep.refused else ""))
    return 0


def _cmd_gate(a) -> int:
    from .gate import run_gate

    outcome = run_gate(a.bundle, a.policy, a.junit)
    for r in outcome.results:
        tag = {"pass": "PASS", "fail": "FAIL", "missing": "MISSING"}[r.status]
        if r.failed and not r.blocking:
            tag = "WARN"
        print(f"{tag:8s} {r.message}")
    c = outcome.counts
    print(f"{c['passed']} passed, {c['failed']} failed, {c['warnings']} warnings  -> {outcome.junit}")
    return outcome.exit_code


def _cmd_verify(a) -> int:
    from .bundle.store import read_bundle, verify_bundle

    problems = verify_bundle(a.bundle)
    if not problems:
        read_bundle(a.bundle)  # schema and references too
        print(f"{a.bundle}: OK (every file matches the manifest)")
        return 0
    for p in problems:
        print(p)
    print(f"{a.bundle}: {len(problems)} problem(s)")
    return 1


def _cmd_pack(a) -> int:
    from .bundle.store import pack_bundle, read_manifest

    out = Path(a.out) if a.out else Path(f"{read_manifest(Path(a.bundle))['bundle_id']}.tar.gz")
    pack_bundle(a.bundle, out, force=a.force)
    print(out)
    return 0


def _cmd_config(a) -> int:
    from .config import describe_sections, load_config

    if a.config:
        cfg = load_config(a.config)
        print(f"{a.config}: OK (sha256 {cfg.sha256()})")
        if a.show:
            import yaml

            print(yaml.safe_dump(cfg.to_dict(), sort_keys=True))
    else:
        print(describe_sections())
    return 0


def _cmd_runners(a) -> int:
    from .runners import registry

    for name, cls in sorted(registry().items()):
        req = f" (needs {', '.join(cls.requires)})" if cls.requires else ""
        print(f"{name:14s} {cls.description}{req}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="evidence", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"evidence {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    s = sub.add_parser("run", help="run the configured stages (cached, resumable) and render the dossier")
    s.add_argument("config", help="YAML config (e.g. configs/demo.yaml)")
    s.add_argument("--out", required=True, help="run folder; the bundle is OUT/bundle")
    s.add_argument("--force", action="store_true", help="reuse an OUT that holds another config's run")
    s.add_argument("--no-render", action="store_true", help="assemble the bundle but do not render it")
    s.add_argument("--no-pdf", action="store_true", help="render HTML only")
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("render", help="write dossier.html and dossier.pdf into a bundle")
    s.add_argument("bundle")
    s.add_argument("--force", action="store_true", help="replace an existing dossier")
    s.add_argument("--no-pdf", action="store_true", help="HTML only")
    s.set_defaults(func=_cmd_render)

    s = sub.add_parser("gate", help="check thresholds (exit 1 on failure) and write junit.xml")
    s.add_argument("bundle")
    s.add_argument("--policy", help="policy YAML (default: the claims' thresholds)")
    s.add_argument("--junit", help="where to write the JUnit XML (default: BUNDLE/junit.xml)")
    s.set_defaults(func=_cmd_gate)

    s = sub.add_parser("verify", help="check every file of a bundle against its manifest (exit 1 on problems)")
    s.add_argument("bundle")
    s.set_defaults(func=_cmd_verify)

    s = sub.add_parser("pack", help="write a deterministic .tar.gz of a bundle for hand-over")
    s.add_argument("bundle")
    s.add_argument("--out", help="archive path (default: <bundle-id>.tar.gz)")
    s.add_argument("--force", action="store_true", help="overwrite an existing archive")
    s.set_defaults(func=_cmd_pack)

    s = sub.add_parser("config", help="list config sections and defaults, or validate a config")
    s.add_argument("config", nargs="?")
    s.add_argument("--show", action="store_true", help="print the resolved config")
    s.set_defaults(func=_cmd_config)

    s = sub.add_parser("runners", help="list the registered runners")
    s.set_defaults(func=_cmd_runners)

    for mod in PLUGIN_COMMANDS:
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:  # a real import error inside the module: surface it
                raise
            continue
        m.add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``evidence`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    except Exception:  # a bug, not bad input: show it, but never exit 1 ("a check failed")
        import traceback

        traceback.print_exc()
        print("error: unexpected failure (a bug in evidence); please report the traceback above",
              file=sys.stderr)
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
