"""``evidence argument``: export a bundle's assurance argument as GSN for other tools.

``argument BUNDLE --out argument.gsn.yaml`` writes the argument the dossier draws
(top goal, contexts, strategy, one sub-goal per claim, the evidence items as
solutions, the computed defeaters as counter-goals) in the YAML form gsn2x reads:
element id -> ``text``, ``supportedBy``, ``inContextOf``, ``challenges``,
``undeveloped``, ``url`` (into the bundle's ``dossier.html``), ``classes`` (the verdict).
The bundle must verify first (``--no-verify`` exports one that does not; the file's
header says so).
"""

from __future__ import annotations

from pathlib import Path

from .common import add_trust_args, check_file_output, trust_of

DEFAULT_OUT = "argument.gsn.yaml"


def add_commands(sub) -> None:
    """Add ``argument`` to the subparsers ``sub``."""
    s = sub.add_parser("argument", help="export the assurance argument as GSN (YAML that gsn2x reads)",
                       description="Write the bundle's assurance argument (claims, verdicts, evidence, computed "
                                   "defeaters) as a GSN YAML file in gsn2x's format.")
    s.add_argument("bundle", type=Path)
    s.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), metavar="FILE",
                   help=f"YAML file to write (default: {DEFAULT_OUT})")
    s.add_argument("--dossier-url", default="dossier.html", metavar="URL",
                   help="where the elements' url links point (default: dossier.html)")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    s.add_argument("--no-verify", action="store_true",
                   help="export from a bundle whose files do not match its manifest (the file says UNVERIFIED)")
    add_trust_args(s)
    s.set_defaults(func=_cmd_argument)


def _cmd_argument(a) -> int:
    from ..bundle.trust import open_bundle
    from ..fsutil import write_text_atomic
    from ..render.context import assess
    from ..render.gsn import gsn2x_yaml

    check_file_output(a.out, a.bundle, a.force)
    checked = open_bundle(a.bundle, action="export the argument of", no_verify=a.no_verify, trust=trust_of(a))
    bundle, problems = checked.bundle, checked.problems
    _, _, defeaters, arg = assess(bundle)
    header = [f"GSN argument of evidence bundle {bundle.manifest['bundle_id']} (written by evidence argument;",
              "gsn2x format: element id -> text, supportedBy, inContextOf, challenges, undeveloped)"]
    if problems:
        header.append(f"UNVERIFIED: the bundle's files or signature do not check out ({len(problems)} problem(s))")
    header.append(f"signature: {checked.signature.line()}")
    write_text_atomic(a.out, gsn2x_yaml(arg, header, a.dossier_url))
    n_undeveloped = sum(e.undeveloped for e in arg.elements.values())
    print(a.out)
    print(f"{len(arg.elements)} elements: {len(arg.claims)} claims ({n_undeveloped} undeveloped), "
          f"{sum(e.kind == 'solution' for e in arg.elements.values())} solutions, {len(defeaters)} counter-goals"
          + ("; the bundle does not verify: marked UNVERIFIED" if problems else ""))
    return 0
