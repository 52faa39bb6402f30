"""``evidence data ...`` commands: ``check`` (validate a LARD dataset) and ``synth`` (generate one).

The main CLI calls :func:`add_commands` with its subparsers; every subcommand
sets ``func`` to a function ``(args) -> exit code``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from typing import Mapping, TextIO

from ..config import MAX_SEED
from ..errors import UserError
from ..progress import line_printer
from .common import check_output_path

#: the bound of the config key ``data.images_per_domain``
MAX_IMAGES_PER_DOMAIN = 100_000


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Add the ``data`` command (with ``check`` and ``synth``) to ``subparsers``."""
    p = subparsers.add_parser("data", help="validate or generate runway datasets",
                              description="Validate a LARD / LARDv2 dataset or generate a procedural one.")
    sub = p.add_subparsers(dest="data_command", metavar="{check,synth}")
    sub.required = True

    c = sub.add_parser("check", help="validate a dataset and print its summary",
                       description="Validate a LARD v1 / LARDv2 dataset (a directory with "
                                   "metadata_<source>_<split>.csv files, or one CSV): every row, "
                                   "every image decoded. Prints a summary and the first problems; "
                                   "exit 2 if any problem is found.")
    c.add_argument("path", type=Path, help="dataset directory or metadata CSV")
    c.add_argument("--max-errors", type=int, default=20, metavar="N",
                   help="show at most N problems (all are counted; default 20)")
    c.add_argument("--split", default="all",
                   help="split name for a CSV whose name carries none (LARD v1; default 'all')")
    c.add_argument("--type-map", action="append", default=[], metavar="TYPE=DOMAIN",
                   help="accept an extra `type` value as DOMAIN (repeatable)")
    c.add_argument("--header-only", action="store_true",
                   help="read image headers only instead of decoding every image (faster)")
    c.set_defaults(func=cmd_check)

    s = sub.add_parser("synth", help="generate a procedural LARDv2-format dataset",
                       description="Generate a procedural runway-approach dataset in the LARDv2 format.")
    s.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    s.add_argument("--images-per-domain", type=int, required=True, metavar="N")
    s.add_argument("--seed", type=int, required=True, metavar="S")
    s.add_argument("--size", default="512x512", metavar="WxH", help="image size (default 512x512)")
    s.add_argument("--images-per-split", action="append", default=[], metavar="SPLIT=N",
                   help="N images per domain in SPLIT (train, val or test) instead of its share of "
                        "--images-per-domain; the airports keep their split (repeatable)")
    s.add_argument("--artifact", default="none", choices=("none", "hud_symbol"),
                   help="paint an artifact identical in every domain's image of a pose (hud_symbol: a HUD-like "
                        "symbol; its pixels carry the shared_artifact concept; default none)")
    s.add_argument("--force", action="store_true", help="replace an existing dataset at DIR")
    s.set_defaults(func=cmd_synth)
    return p


def _parse_split_counts(items) -> dict[str, int]:
    """``["test=1800", ...]`` -> ``{"test": 1800}``; UserError naming ``--images-per-split`` otherwise."""
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        try:
            n = int(v)
        except ValueError:
            n = None
        if not sep or not k.strip() or n is None:
            raise UserError(f"--images-per-split {it!r}: expected SPLIT=N, e.g. test=1800")
        if n > MAX_IMAGES_PER_DOMAIN:
            raise UserError(f"--images-per-split {it!r}: expected N <= {MAX_IMAGES_PER_DOMAIN} (the limit)")
        out[k.strip()] = n
    return out


def _parse_type_map(items) -> dict[str, str]:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k.strip() or not v.strip():
            raise UserError(f"--type-map {it!r}: expected TYPE=DOMAIN")
        out[k.strip()] = v.strip()
    return out


def cmd_check(args) -> int:
    """``evidence data check``: 0 valid, 2 problems found."""
    if args.max_errors < 0:
        print("error: --max-errors: expected N >= 0", file=sys.stderr)
        return 2
    try:
        tmap = _parse_type_map(args.type_map)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run_check(args.path, args.max_errors, default_split=args.split, type_map=tmap,
                     decode=not args.header_only)


def cmd_synth(args) -> int:
    """``evidence data synth``: generate, print what was written, 0 on success."""
    try:
        try:
            from ..data.synth import generate_dataset, parse_size as synth_size
        except ImportError as e:  # the generator module ships with the package
            raise UserError(f"the procedural generator is not available: {e}") from None
        size = synth_size(args.size)
        if args.images_per_domain < 3:
            raise UserError("--images-per-domain: expected N >= 3 (every split needs an image)")
        if args.images_per_domain > MAX_IMAGES_PER_DOMAIN:
            raise UserError(f"--images-per-domain: expected N <= {MAX_IMAGES_PER_DOMAIN} (the limit), "
                            f"got {args.images_per_domain}")
        if not 0 <= args.seed <= MAX_SEED:
            raise UserError(f"--seed: expected an integer from 0 to {MAX_SEED}, got {args.seed}")
        per_split = _parse_split_counts(args.images_per_split)
        check_output_path(args.out, "--out", want_dir=True)
        summary = generate_dataset(args.out, args.images_per_domain, args.seed, size=size,
                                   force=args.force, progress=line_printer(), images_per_split=per_split or None,
                                   artifact=args.artifact)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    counts = summary.get("counts", {}) if isinstance(summary, dict) else {}
    n = sum(sum(v.values()) for v in counts.values())
    print(f"wrote {args.out}: {n} images ({', '.join(f'{k} {sum(v.values())}' for k, v in counts.items())})")
    return 0


def run_check(path: str | Path, max_errors: int = 20, *, default_split: str = "all",
              type_map: Mapping[str, str] | None = None, decode: bool = True,
              out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Validate the dataset at ``path``; print its summary and the first ``max_errors`` problems.

    Returns 0 when the dataset is valid, 2 when any problem was found (or the
    path is not a dataset). ``decode``: decode every image (else header only).
    """
    from ..data.check import dataset_summary, format_summary
    from ..data.lard_reader import load_lard

    out = out or sys.stdout
    err = err or sys.stderr
    try:
        ds = load_lard(path, default_split=default_split, verify="decode" if decode else "header",
                       type_map=type_map, on_error="collect", max_problems=max(max_errors, 0))
    except UserError as e:
        print(f"error: {e}", file=err)
        return 2
    print(f"dataset: {path} ({len(ds.csv_files)} CSV file{'s' if len(ds.csv_files) != 1 else ''}: "
          f"{', '.join(f'{k} [{v}]' for k, v in ds.version.items())})", file=out)
    print(format_summary(dataset_summary(ds)), file=out)
    if ds.n_problems:
        print("", file=err)
        print(f"{ds.n_problems} problem{'s' if ds.n_problems != 1 else ''} found"
              + (f" (first {len(ds.problems)} shown)" if ds.n_problems > len(ds.problems) else "") + ":",
              file=err)
        for p in ds.problems:
            print(f"  {p}", file=err)
        print("(the summary above counts only the valid images)", file=err)
        return 2
    print("OK: no problems found", file=out)
    return 0
