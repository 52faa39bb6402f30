"""``evidence render``, ``gate``, ``verify`` and ``pack``: commands on a finished bundle.

None of them imports torch: they work on a machine that only reviews evidence.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from ..errors import UserError
from ..escape import shown
from .common import add_trust_args, check_output_path, trust_of

_NO_VERIFY_HELP = ("use a bundle whose files do not match its manifest anyway (the output is marked "
                   "UNVERIFIED); by default such a bundle is refused")


def add_commands(sub) -> None:
    """Add ``render``, ``gate``, ``verify`` and ``pack`` to the subparsers ``sub``."""
    s = sub.add_parser("render", help="write dossier.html and dossier.pdf into a bundle")
    s.add_argument("bundle")
    s.add_argument("--force", action="store_true", help="replace an existing dossier")
    s.add_argument("--no-pdf", action="store_true", help="HTML only (an old dossier.pdf is removed)")
    s.add_argument("--max-rows", type=int, default=200, metavar="N",
                   help="show at most N rows of each table (the item file keeps them all; default 200)")
    s.add_argument("--no-verify", action="store_true", help=_NO_VERIFY_HELP)
    add_trust_args(s)
    s.set_defaults(func=_cmd_render)

    s = sub.add_parser("gate", help="check thresholds (exit 1 on failure) and write junit.xml")
    s.add_argument("bundle")
    s.add_argument("--policy", help="policy YAML (default: the claims' thresholds)")
    s.add_argument("--junit", help="where to write the JUnit XML (default: BUNDLE/junit.xml)")
    s.add_argument("--force", action="store_true",
                   help="overwrite a --junit file that is not a previous gate's report")
    s.add_argument("--no-verify", action="store_true",
                   help=_NO_VERIFY_HELP + "; the gate then reports the checks but never passes (exit 1)")
    add_trust_args(s)
    s.set_defaults(func=_cmd_gate)

    s = sub.add_parser("verify", help="check every file of a bundle (or a dossier.pdf's attached evidence) "
                                      "against its manifest (exit 1 on problems)")
    s.add_argument("bundle", help="a bundle folder, or a dossier .pdf file")
    add_trust_args(s)
    s.set_defaults(func=_cmd_verify)

    s = sub.add_parser("pack", help="write a deterministic .tar.gz of a bundle for hand-over")
    s.add_argument("bundle")
    s.add_argument("--out", help="archive path (default: <bundle-id>.tar.gz)")
    s.add_argument("--force", action="store_true", help="overwrite an existing archive")
    add_trust_args(s)
    s.set_defaults(func=_cmd_pack)


def _cmd_render(a) -> int:
    from ..render import render_bundle

    rep = render_bundle(a.bundle, pdf=not a.no_pdf, force=a.force, no_verify=a.no_verify, max_rows=a.max_rows,
                        trust=trust_of(a))
    if not rep.verified:
        print("warning: the bundle does not verify; the dossier is marked UNVERIFIED", file=sys.stderr)
    print(f"signature: {rep.signature}", file=sys.stderr)
    for url, why in rep.refused:
        print(f"refused: {url}: {why}", file=sys.stderr)
    print(f"{rep.html}" + (f"\n{rep.pdf}" if rep.pdf else ""))
    print(f"overall verdict: {rep.overall}" + (f"; {len(rep.refused)} resource(s) refused" if rep.refused else ""))
    return 0


def _cmd_gate(a) -> int:
    from ..assurance.gate import JUNIT_NAME, run_gate

    target = Path(a.junit) if a.junit else Path(a.bundle) / JUNIT_NAME
    if a.junit and _inside(target, Path(a.bundle)) and target.absolute() != (Path(a.bundle) / JUNIT_NAME).absolute():
        # any other file in the bundle would change what the manifest (and a signature) covers
        raise UserError(f"--junit {target}: inside the bundle; the only report a bundle holds is "
                        f"{Path(a.bundle) / JUNIT_NAME} (leave --junit out, or write it outside the bundle)")
    _check_junit_target(target, a.force)
    outcome = run_gate(a.bundle, a.policy, a.junit, no_verify=a.no_verify, trust=trust_of(a))
    if outcome.unverified:
        print("warning: the bundle does not verify; the JUnit report is marked UNVERIFIED and the gate "
              "fails whatever the checks say:\n  " + "\n  ".join(outcome.unverified), file=sys.stderr)
    for r in outcome.results:
        tag = {"pass": "PASS", "fail": "FAIL", "missing": "MISSING"}[r.status]
        if r.failed and not r.blocking:
            tag = "WARN"
        print(f"{tag:8s} {shown(outcome.sentence(r))}")
    c = outcome.counts
    print(f"signature: {outcome.signature.line()}")
    print(f"{c['passed']} passed, {c['failed']} failed, {c['warnings']} warnings  -> {outcome.junit}"
          + ("  (UNVERIFIED bundle: gate fails)" if outcome.unverified else ""))
    return outcome.exit_code


def _cmd_verify(a) -> int:
    from ..bundle.store import read_bundle
    from ..bundle.trust import check_files_and_signature

    trust = trust_of(a)
    if Path(a.bundle).suffix.lower() == ".pdf" and not Path(a.bundle).is_dir():
        from ..render.pdfa import verify_pdf

        from ..bundle.trust import judge_signature

        problems, check = verify_pdf(a.bundle, None)
        status = judge_signature(check, trust) if check is not None else None
        if status is not None:
            problems += [p for p in status.problems if p not in problems]
        what = "every attached file matches the attached manifest"
    else:
        # files, id, signature and trust, then schema and references (as every other command)
        problems, status = check_files_and_signature(a.bundle, trust)
        if not problems:
            try:
                read_bundle(a.bundle, verified=True)
            except UserError as e:  # an invalid item or trace, an item without its figures: a failed check
                problems.append(str(e))
        what = "every file matches the manifest"
    if not problems:
        print(f"{shown(a.bundle)}: OK ({what}; {status.line() if status else 'unsigned'})")
        if status is not None and status.state == "valid":
            # the signature covers the evidence (items, figures, trace), not the rendered pages
            print("note: the signature covers the evidence files; the rendered dossier pages are not signed: "
                  "re-render from the verified evidence to read pages you can trust", file=sys.stderr)
        return 0
    for p in problems:
        print(p)
    print(f"{shown(a.bundle)}: {len(problems)} problem(s)")
    return 1


def _cmd_pack(a) -> int:
    from ..bundle.pack import pack_bundle
    from ..bundle.manifest import read_manifest

    out = Path(a.out) if a.out else Path(f"{read_manifest(Path(a.bundle))['bundle_id']}.tar.gz")
    if _inside(out, Path(a.bundle)):
        raise UserError(f"--out {out}: inside the bundle it packs (it would become an extra file of the bundle); "
                        f"write the archive outside {a.bundle}")
    check_output_path(out, "--out", want_dir=False)
    pack_bundle(a.bundle, out, force=a.force, trust=trust_of(a))
    print(out)
    return 0


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` lies inside ``folder`` (both resolved; ``path`` need not exist)."""
    p, f = path.absolute().resolve(), folder.absolute().resolve()
    return p == f or f in p.parents


#: the start of a report written by ``gate`` (see evidence.assurance.gate.junit_xml)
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


