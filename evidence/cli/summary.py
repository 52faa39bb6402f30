"""``evidence summary``: verdicts and failed checks of a bundle, for pull requests and CI."""

from __future__ import annotations

import sys

from .common import add_trust_args, trust_of


def add_commands(sub) -> None:
    """Add ``summary`` to the subparsers ``sub``."""
    s = sub.add_parser("summary", help="verdicts per claim and failing / warning checks (text, or --md)")
    s.add_argument("bundle")
    s.add_argument("--md", action="store_true", help="Markdown (a pull-request comment, a CI job summary)")
    s.add_argument("--dossier-url", default="dossier.html", metavar="URL",
                   help="where the links to the dossier's sections point (default: dossier.html)")
    s.add_argument("--policy", help="policy YAML (default: the claims' thresholds, as gate)")
    s.add_argument("--no-verify", action="store_true",
                   help="summarise a bundle whose files do not match its manifest (marked UNVERIFIED)")
    add_trust_args(s)
    s.set_defaults(func=_cmd_summary)


def _cmd_summary(a) -> int:
    from ..assurance.summary import summarise, to_markdown, to_text

    s = summarise(a.bundle, a.policy, no_verify=a.no_verify, trust=trust_of(a))
    sys.stdout.write(to_markdown(s, a.dossier_url) if a.md else to_text(s))
    return 0
