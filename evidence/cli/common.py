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
