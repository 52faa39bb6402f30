"""``evidence diff``: metrics and claim verdicts of two or more bundles side by side."""

from __future__ import annotations

from ..errors import UserError
from .common import add_trust_args, trust_of


def add_commands(sub) -> None:
    """Add ``diff`` to the subparsers ``sub``."""
    s = sub.add_parser("diff", help="compare bundles: metric changes and verdicts (exit 1 when a verdict changed)")
    s.add_argument("bundles", nargs="+", metavar="BUNDLE",
                   help="bundles or run folders (RUN/bundle); two: old and new; three or more: mean +- std")
    fmt = s.add_mutually_exclusive_group()
    fmt.add_argument("--md", action="store_true", help="Markdown tables (to paste in a pull request)")
    fmt.add_argument("--json", action="store_true", help="JSON")
    s.add_argument("--all", action="store_true", help="show unchanged metrics and verdicts too")
    s.add_argument("--precision", type=int, default=4, metavar="N", help="significant digits (default 4)")
    s.add_argument("--no-verify", action="store_true",
                   help="compare bundles whose files do not match their manifest anyway (the output says so)")
    add_trust_args(s)
    s.set_defaults(func=_cmd_diff)


def _cmd_diff(a) -> int:
    from ..study.diff import diff_bundles, format_json, format_markdown, format_text

    if not 1 <= a.precision <= 17:
        raise UserError(f"--precision {a.precision}: expected 1 to 17 significant digits")
    d = diff_bundles(a.bundles, no_verify=a.no_verify, trust=trust_of(a))
    if a.json:
        print(format_json(d, a.all), end="")
    elif a.md:
        print(format_markdown(d, a.all, a.precision), end="")
    else:
        print(format_text(d, a.all, a.precision), end="")
    return d.exit_code
