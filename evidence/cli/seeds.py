"""``evidence aggregate``: the aggregate bundle of several retraining seeds' runs."""

from __future__ import annotations

import sys

from .common import add_trust_args, check_output_path, trust_of


def add_commands(sub) -> None:
    """Add ``aggregate`` to the subparsers ``sub``."""
    s = sub.add_parser("aggregate", help="one bundle from several seeds' runs: mean +- std, atom stability")
    s.add_argument("runs", nargs="+", metavar="RUN",
                   help="run folders DIR/seed-N (bare bundles work too, without seeds.stability)")
    s.add_argument("--out", required=True, help="aggregate bundle folder (e.g. DIR/aggregate)")
    s.add_argument("--allow-config-mismatch", action="store_true",
                   help="aggregate bundles of configs that differ beyond run.seed (recorded in the manifest)")
    s.add_argument("--force", action="store_true", help="replace an existing bundle at --out")
    s.add_argument("--no-render", action="store_true", help="do not render the dossier")
    s.add_argument("--no-pdf", action="store_true", help="render HTML only")
    s.add_argument("--no-verify", action="store_true",
                   help="aggregate bundles whose files do not match their manifest anyway (recorded)")
    add_trust_args(s)
    s.set_defaults(func=_cmd_aggregate)


def _cmd_aggregate(a) -> int:
    from ..study.aggregate import aggregate_runs

    check_output_path(a.out, "--out", want_dir=True)
    rep = aggregate_runs(a.runs, a.out, allow_config_mismatch=a.allow_config_mismatch, force=a.force,
                         no_verify=a.no_verify, render=not a.no_render, pdf=not a.no_pdf, trust=trust_of(a),
                         log=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"{rep.bundle}  (seeds {', '.join(map(str, rep.seeds))}; seeds.stability "
          f"{'included' if rep.stability else 'not computed'})")
    return 0
