"""``evidence review``: write the page on which a reviewer judges a bundle's gallery atoms.

``review BUNDLE [--out review.html] [--force]`` writes one self-contained HTML file (no
server, nothing fetched): each shown atom's gallery, class, reliance score, fingerprint
and current review with its state (current, suspect, awaiting review), and a form whose
result downloads as ``reviews.yaml`` (docs/method.md, Galleries). The bundle is opened
like every other reader's (signature, ``--pubkey``, ``--no-verify``).
"""

from __future__ import annotations

from pathlib import Path

from .common import add_trust_args, check_file_output, trust_of

DEFAULT_OUT = "review.html"


def add_commands(sub) -> None:
    """Add ``review`` to the subparsers ``sub``."""
    s = sub.add_parser("review", help="write the review page of a bundle's atom galleries (downloads reviews.yaml)",
                       description="Write one self-contained HTML page of the bundle's atom galleries on which a "
                                   "reviewer sets each atom's disposition and downloads reviews.yaml.")
    s.add_argument("bundle", type=Path, metavar="BUNDLE", help="a bundle (or a run folder's RUN/bundle)")
    s.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), metavar="FILE",
                   help=f"HTML file to write (default: {DEFAULT_OUT}; never inside the bundle)")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    s.add_argument("--no-verify", action="store_true",
                   help="write the page of a bundle that does not verify (the page says UNVERIFIED)")
    add_trust_args(s)
    s.set_defaults(func=_cmd_review)


def _cmd_review(a) -> int:
    from ..bundle.trust import open_bundle
    from ..fsutil import write_text_atomic
    from ..render.review_page import review_page_html

    check_file_output(a.out, a.bundle, a.force)
    checked = open_bundle(a.bundle, action="write the review page of", no_verify=a.no_verify, trust=trust_of(a))
    write_text_atomic(a.out, review_page_html(checked))
    print(a.out)
    if checked.problems:
        print(f"the bundle does not verify ({len(checked.problems)} problem(s)): the page says UNVERIFIED")
    return 0
