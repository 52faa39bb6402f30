"""The ``evidence`` command line (presentation layer only: parse, call, print, exit code).

Exit codes: 0 success, 1 a check failed (gate, verify), 2 bad input (the message names
the file / field), 3 an unexpected failure (a bug: traceback printed), 130 interrupted
(rerun the same command to resume).
"""

from __future__ import annotations

import argparse
import importlib
import re
import signal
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
    check_output_path(a.out, "--out", want_dir=True)
    bundle, statuses = run_pipeline(cfg, a.out, force=a.force, render=not a.no_render, pdf=not a.no_pdf,
                                    quiet=a.quiet)
    ran = sum(not s.cached for s in statuses)
    print(f"{bundle}  ({len(statuses)} stages: {ran} run, {len(statuses) - ran} cached)")
    return 0


def _cmd_render(a) -> int:
    from .render import render_bundle

    rep = render_bundle(a.bundle, pdf=not a.no_pdf, force=a.force, no_verify=a.no_verify, max_rows=a.max_rows)
    if not rep.verified:
        print("warning: the bundle does not verify; the dossier is marked UNVERIFIED", file=sys.stderr)
    for url, why in rep.refused:
        print(f"refused: {url}: {why}", file=sys.stderr)
    print(f"{rep.html}" + (f"\n{rep.pdf}" if rep.pdf else ""))
    print(f"overall verdict: {rep.overall}" + (f"; {len(rep.refused)} resource(s) refused" if rep.refused else ""))
    return 0


def _cmd_gate(a) -> int:
    from .gate import JUNIT_NAME, run_gate

    _check_junit_target(Path(a.junit) if a.junit else Path(a.bundle) / JUNIT_NAME, a.force)
    outcome = run_gate(a.bundle, a.policy, a.junit, no_verify=a.no_verify)
    if outcome.unverified:
        print("warning: the bundle does not verify; the JUnit report is marked UNVERIFIED:\n  "
              + "\n  ".join(outcome.unverified), file=sys.stderr)
    for r in outcome.results:
        tag = {"pass": "PASS", "fail": "FAIL", "missing": "MISSING"}[r.status]
        if r.failed and not r.blocking:
            tag = "WARN"
        print(f"{tag:8s} {r.message}")
    c = outcome.counts
    print(f"{c['passed']} passed, {c['failed']} failed, {c['warnings']} warnings  -> {outcome.junit}")
    return outcome.exit_code


def _cmd_verify(a) -> int:
    from .bundle.store import check_bundle

    problems, _ = check_bundle(a.bundle)  # hashes, then schema and references (as pack, gate, render)
    if not problems:
        print(f"{a.bundle}: OK (every file matches the manifest)")
        return 0
    for p in problems:
        print(p)
    print(f"{a.bundle}: {len(problems)} problem(s)")
    return 1


def _cmd_pack(a) -> int:
    from .bundle.store import pack_bundle, read_manifest

    out = Path(a.out) if a.out else Path(f"{read_manifest(Path(a.bundle))['bundle_id']}.tar.gz")
    check_output_path(out, "--out", want_dir=False)
    pack_bundle(a.bundle, out, force=a.force)
    print(out)
    return 0


def _cmd_config(a) -> int:
    from .config import describe_sections, load_config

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
    from .pipeline import config_trace, plan

    try:
        config_trace(cfg)
        for runner in plan(cfg):
            for label, path in sorted(runner.input_files(cfg).items()):
                if not Path(path).is_file():
                    raise UserError(f"stage {runner.name!r}: input {label!r} not found: {path}")
    except UserError as e:
        raise UserError(f"{cfg.source}: {e}") from None


def check_output_path(path: str | Path, flag: str, want_dir: bool) -> None:
    """Refuse an output path that cannot be written as the kind asked for (before any work is done)."""
    path = Path(path)
    if want_dir and path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: exists and is not a directory; expected a folder for the run")
    if not want_dir and path.is_dir():
        raise UserError(f"{flag} {path}: is a directory; expected a file path")
    if not want_dir and path.exists() and not path.is_file():
        raise UserError(f"{flag} {path}: is not a regular file; expected a file path")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"{flag} {path}: {parent} is not a directory")
            break


#: the start of a report written by ``gate`` (see evidence.gate.junit_xml)
_GATE_JUNIT = re.compile(rb'^(<\?xml[^>]*\?>\s*)?<testsuites\b[^>]*\bname="evidence\.gate"')


def _check_junit_target(path: Path, force: bool) -> None:
    """Refuse a ``--junit`` that is a folder, or an existing file not written by a previous gate."""
    check_output_path(path, "--junit", want_dir=False)
    if path.is_file() and not force:
        with open(path, "rb") as f:
            head = f.read(4096)
        if not _GATE_JUNIT.match(head):
            raise UserError(f"--junit {path}: exists and is not a JUnit report of a previous gate; "
                            f"pass --force to overwrite it")


def _cmd_runners(a) -> int:
    from .runners import registry

    for name, cls in sorted(registry().items()):
        req = f" (needs {', '.join(cls.requires)})" if cls.requires else ""
        print(f"{name:14s} {cls.description}{req}")
    return 0


_NO_VERIFY_HELP = ("use a bundle whose files do not match its manifest anyway (the output is marked "
                   "UNVERIFIED); by default such a bundle is refused")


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
    s.add_argument("--no-pdf", action="store_true", help="HTML only (an old dossier.pdf is removed)")
    s.add_argument("--max-rows", type=int, default=200, metavar="N",
                   help="show at most N rows of each table (the item file keeps them all; default 200)")
    s.add_argument("--no-verify", action="store_true", help=_NO_VERIFY_HELP)
    s.set_defaults(func=_cmd_render)

    s = sub.add_parser("gate", help="check thresholds (exit 1 on failure) and write junit.xml")
    s.add_argument("bundle")
    s.add_argument("--policy", help="policy YAML (default: the claims' thresholds)")
    s.add_argument("--junit", help="where to write the JUnit XML (default: BUNDLE/junit.xml)")
    s.add_argument("--force", action="store_true",
                   help="overwrite a --junit file that is not a previous gate's report")
    s.add_argument("--no-verify", action="store_true", help=_NO_VERIFY_HELP)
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
    previous = _sigterm_as_interrupt()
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
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _sigterm_as_interrupt():
    """Make SIGTERM (kill, a CI timeout) stop a command like Ctrl-C; returns the previous handler.

    None when no handler can be installed (not the main thread).
    """
    try:
        return signal.signal(signal.SIGTERM, _raise_interrupt)
    except ValueError:  # signal handlers can only be set from the main thread
        return None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
