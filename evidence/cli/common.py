"""Helpers shared by the command modules (no command of their own)."""

from __future__ import annotations

from pathlib import Path

from ..errors import UserError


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


def add_trust_args(parser) -> None:
    """Add ``--pubkey PUB`` (repeatable): the bundle must be signed by one of these keys."""
    parser.add_argument("--pubkey", action="append", default=[], metavar="PUB",
                        help="require a valid signature by this public key (from evidence keygen; repeatable; "
                             "EVIDENCE_TRUSTED_KEYS names a file of trusted keys too)")


def trust_of(args, require_signature: bool = False):
    """The :class:`~evidence.bundle.trust.Trust` of parsed ``args`` (``--pubkey``) and the environment."""
    from ..bundle.trust import trust_from

    return trust_from(getattr(args, "pubkey", None) or (), require_signature=require_signature)


def refuse_inside_bundle(out: str | Path, bundle: str | Path, flag: str = "--out") -> None:
    """Refuse an output path inside ``bundle``: an extra file there would make the bundle fail verify."""
    p, f = Path(out).absolute().resolve(), Path(bundle).absolute().resolve()
    if p == f or f in p.parents:
        raise UserError(f"{flag} {out}: inside the bundle {bundle} (an extra file there would make the bundle "
                        f"fail verify and break its signature's scope); write it outside the bundle")


def check_file_output(out: Path, bundle: str | Path, force: bool) -> None:
    """The checks of a command that writes one file from a bundle: ``--out`` is a writable file
    path, outside the bundle, and not an existing file unless ``force``."""
    check_output_path(out, "--out", want_dir=False)
    refuse_inside_bundle(out, bundle)
    if Path(out).exists() and not force:
        raise UserError(f"--out {out}: exists; pass --force to overwrite it")
