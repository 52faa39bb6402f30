"""Reading a LARD v1 / LARDv2 dataset folder: metadata discovery, rows to samples, images checked.

:func:`find_csvs` finds the metadata CSVs of a directory (or takes one CSV) and their
splits; :func:`load_lard` reads each (:func:`evidence.data.lard_csv.read_metadata_csv`),
groups the rows of one image into a :class:`~evidence.data.lard.Sample` (its first row
the target runway), reorders LARD v1 corners into the geometric order and checks every
image at the verify level asked (:mod:`evidence.data.imageio`).

Validation. Problems are reported with the file, the CSV line and the column:
missing required columns, non-numeric / NaN / infinite corners, a missing or
unreadable image, a path escaping the dataset root, an unknown ``type``, and
inconsistent image-level fields between rows of the same image.
"""

from __future__ import annotations

import base64
import binascii
import math
import os
import re
from collections import OrderedDict
from pathlib import Path
from typing import Any, Literal, Mapping

import numpy as np

from ..errors import UserError
from ..fsutil import DirCache, safe_join
from .imageio import ImageError, check_image_bytes, check_image_file, decode_image_bytes, read_image_bytes
from .lard import (IMAGE_LEVEL_COLUMNS, SPLIT_ALIASES, SPLITS, TYPE_TO_DOMAIN, V1_CORNER_COLUMNS,
                   V2_CORNER_COLUMNS, LardDataset, LardFormatError, ProblemCollector, Runway, Sample, VerifyMode,
                   reading_to_geometric)
from .lard_csv import read_metadata_csv

#: ``metadata_<source>_<split>.csv``: the name of a LARDv2 metadata file (split aliases: :data:`SPLIT_ALIASES`)
_METADATA_RE = re.compile(r"^metadata_(?P<source>.+)_(?P<split>[A-Za-z]+)\.csv$")


def find_csvs(path: Path, default_split: str = "all") -> list[tuple[Path, str]]:
    """``(csv path, split)`` pairs of a dataset given as a directory or one CSV.

    A directory: every ``metadata_<source>_<split>.csv`` in it (split from the
    name); without those, its single ``*.csv`` (LARD v1) with ``default_split``.
    A CSV: its split from its name if it follows the pattern, else ``default_split``.
    """
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: dataset not found (expected a directory or a metadata CSV)")
    if path.is_file():
        return [(path, _split_of(path.name) or default_split)]
    meta = sorted(p for p in path.glob("metadata_*_*.csv") if p.is_file())
    found = [(p, _split_of(p.name)) for p in meta]
    named = [(p, s) for p, s in found if s]
    if named:
        return named  # type: ignore[return-value]
    csvs = sorted(p for p in path.glob("*.csv") if p.is_file())
    if len(csvs) == 1:
        return [(csvs[0], default_split)]
    if not csvs:
        raise UserError(f"{path}: no metadata CSV found (expected metadata_<source>_<split>.csv "
                        f"with split one of {', '.join(SPLITS)}, or a single LARD v1 CSV)")
    raise UserError(f"{path}: {len(csvs)} CSV files but none named metadata_<source>_<split>.csv; "
                    f"pass one CSV path: {', '.join(p.name for p in csvs[:5])}")


def _split_of(name: str) -> str | None:
    m = _METADATA_RE.match(name)
    if not m:
        return None
    return SPLIT_ALIASES.get(m.group("split").lower())


def load_lard(path: str | Path, *, default_split: str = "all", verify: VerifyMode = "header",
              type_map: Mapping[str, str] | None = None, on_error: Literal["raise", "collect"] = "raise",
              max_problems: int = 1000) -> LardDataset:
    """Load a LARD v1 / LARDv2 dataset (a directory or one metadata CSV).

    ``verify``: how much of each image is checked - ``"none"`` (nothing),
    ``"exists"`` (the file exists), ``"header"`` (PNG/JPEG header readable, at most
    :data:`~evidence.data.imageio.MAX_IMAGE_PIXELS`, end marker present; gives the size),
    ``"decode"`` (the same checks, then fully decoded; slow). ``type_map`` adds or overrides
    ``type -> domain`` entries. ``on_error="raise"`` raises
    :class:`LardFormatError` after reading everything if any problem was found;
    ``"collect"`` returns the valid samples with ``problems`` (the first
    ``max_problems``) and ``n_problems`` set; samples with a problem are dropped.
    The dataset root (images may not escape it) is the directory given, or the
    CSV's folder.
    """
    path = Path(path)
    root = path if path.is_dir() else path.parent
    pairs = find_csvs(path, default_split)
    col = ProblemCollector(max_problems)
    samples: list[Sample] = []
    versions: dict[str, str] = {}
    for csv_path, split in pairs:
        recs, header, version = read_metadata_csv(csv_path, col)
        if recs is None:
            continue
        versions[csv_path.name] = version
        samples += _build_samples(recs, header, version, csv_path, csv_path.parent, root, split,
                                  verify, type_map, col)
    ds = LardDataset(root=root, samples=samples, csv_files=[p for p, _ in pairs],
                     problems=col.items, n_problems=col.total, version=versions)
    if on_error == "raise" and col.total:
        raise LardFormatError(col.items, col.total)
    return ds


def _number(cell: Any) -> float | None:
    if isinstance(cell, (int, float)) and not isinstance(cell, bool):
        v = float(cell)
    else:
        try:
            v = float(str(cell).strip())
        except ValueError:
            return None
    return v if math.isfinite(v) else None


def _int_cell(cell: Any) -> int | None:
    v = _number(cell)
    if v is None or not v.is_integer() or v < 1:
        return None
    return int(v)


def _build_samples(recs, header, version, csv_path: Path, base: Path, root: Path, split: str,
                   verify: VerifyMode, type_map, col: ProblemCollector) -> list[Sample]:
    fname = csv_path.name
    stem = csv_path.stem
    tmap = dict(TYPE_TO_DOMAIN)
    tmap.update(type_map or {})
    corner_cols = V2_CORNER_COLUMNS if version == "v2" else V1_CORNER_COLUMNS
    groups: "OrderedDict[Any, dict]" = OrderedDict()
    bad_images: set = set()
    dirs = DirCache()  # the images of one CSV lie in a few folders: resolve each once
    for line, rec in recs:
        ok = True
        # --- corners
        vals = []
        for c in corner_cols:
            v = _number(rec.get(c, ""))
            if v is None:
                raw = rec.get(c, "")
                what = "empty" if str(raw).strip() == "" else repr(str(raw)[:40])
                col.add(fname, line, c, f"expected a finite number (pixels), got {what}")
                ok = False
            vals.append(v)
        # --- type
        typ = str(rec.get("type", "")).strip()
        domain = tmap.get(typ)
        if domain is None:
            col.add(fname, line, "type", f"unknown type {typ!r}; expected one of "
                                         f"{', '.join(sorted(tmap))} (or map it with type_map)")
            ok = False
        # --- sizes given in the CSV (optional columns)
        sizes = {}
        for c in ("width", "height"):
            if c in rec and str(rec[c]).strip() != "":
                iv = _int_cell(rec[c])
                if iv is None:
                    col.add(fname, line, c, f"expected a positive integer (pixels), got {str(rec[c])[:40]!r}")
                    ok = False
                sizes[c] = iv
        # --- image reference
        cell = rec.get("image", "")
        key, image, img_err = _image_ref(cell, base, root, dirs)
        if img_err:
            col.add(fname, line, "image", img_err)
            ok = False
        if not ok:
            if key is not None:
                bad_images.add(key)
            continue
        if version == "v2":
            corners = np.asarray(vals, dtype=np.float64).reshape(4, 2)
        else:
            corners = reading_to_geometric(np.asarray(vals, dtype=np.float64).reshape(4, 2))
        meta = {k: (v if isinstance(v, str) else ("<bytes>" if isinstance(v, bytes) else str(v)))
                for k, v in rec.items() if k != "image"}
        rw = Runway(designator=str(rec.get("runway", "")).strip(), corners=corners,
                    row_id=f"{stem}:{line}", meta=meta)
        g = groups.get(key)
        if g is None:
            # first row of this image: check the image itself now, so problems come in line order
            w, h = sizes.get("width") or 0, sizes.get("height") or 0
            if verify != "none" and key not in bad_images:
                err, size = _verify_image(image, verify)
                if err:
                    col.add(fname, line, "image", err)
                    bad_images.add(key)
                elif size is not None:
                    for c, given, actual in (("width", w, size[0]), ("height", h, size[1])):
                        if given and given != actual:
                            col.add(fname, line, c, f"{given} in the CSV but the image is {actual} px")
                            bad_images.add(key)
                    w, h = size
            groups[key] = {"line": line, "image": image, "domain": domain, "rec": rec,
                           "runways": [rw], "wh": (w, h)}
            continue
        # --- consistency of image-level fields between rows of one image
        first = g["rec"]
        for c in IMAGE_LEVEL_COLUMNS:
            a, b = str(first.get(c, "")).strip(), str(rec.get(c, "")).strip()
            if a != b:
                col.add(fname, line, c, f"{b!r} differs from {a!r} on line {g['line']} "
                                        f"for the same image")
                bad_images.add(key)
        g["runways"].append(rw)

    samples = []
    for key, g in groups.items():
        if key in bad_images:
            continue
        rec, line = g["rec"], g["line"]
        w, h = g["wh"]
        samples.append(Sample(
            sample_id=f"{stem}:{line}", image=g["image"], domain=g["domain"], split=split,
            airport=str(rec.get("airport", "")).strip(), scenario=str(rec.get("scenario", "")).strip(),
            width=int(w), height=int(h), runways=tuple(g["runways"]), source_csv=fname))
    return samples


def _image_ref(cell: Any, base: Path, root: Path, dirs: DirCache | None = None):
    """``(group key, Path | bytes, error message | None)`` of an ``image`` cell (``dirs``: the load's
    folder cache, :class:`~evidence.fsutil.DirCache`)."""
    if isinstance(cell, (bytes, bytearray, memoryview)):
        data = bytes(cell)
        return ("bytes", data), data, (None if data else "empty image bytes")
    s = str(cell).strip()
    if not s:
        return None, None, "empty image cell (expected a path relative to the CSV or image bytes)"
    if s.startswith("data:"):
        head, _, payload = s.partition(",")
        if ";base64" not in head:
            return None, None, "data: image cell must be base64-encoded (data:image/png;base64,...)"
        try:
            data = base64.b64decode(payload, validate=True)
        except (binascii.Error, ValueError):
            return None, None, "data: image cell is not valid base64"
        return ("bytes", data), data, None
    try:
        p = safe_join(base, s, dirs)
    except UserError:
        if Path(s).is_absolute() or re.match(r"^[A-Za-z]:[\\/]", s):
            return s, None, f"path {s!r} is absolute; expected a path relative to the CSV's folder"
        return s, None, f"path {s!r} escapes the dataset root {root}"
    try:
        # the CSV's folder may itself lie below the dataset root: check that too
        p.relative_to(Path(dirs.realpath(os.fspath(root))) if dirs is not None else Path(root).resolve())
    except ValueError:
        return s, None, f"path {s!r} escapes the dataset root {root}"
    return p, p, None


def _verify_image(image: Path | bytes, verify: VerifyMode) -> tuple[str | None, tuple[int, int] | None]:
    """(error message, (width, height)) for an image reference at the given verify level.

    ``"header"`` and ``"decode"`` check the header first (:mod:`evidence.data.imageio`: PNG /
    JPEG, size, pixel cap, end marker); ``"decode"`` then decodes. Nothing is decoded for
    an image whose header claims more than ``MAX_IMAGE_PIXELS``.
    """
    if isinstance(image, bytes):
        what = "image bytes"
    elif not image.is_file():
        return f"image {str(image)!r} is missing", None
    else:
        what = f"image {str(image)!r}"
    if verify == "exists":
        return None, None
    try:
        if verify == "decode":
            data = image if isinstance(image, bytes) else read_image_bytes(image)
            img = decode_image_bytes(data, what)
            return None, (img.shape[1], img.shape[0])
        h = check_image_bytes(image, what) if isinstance(image, bytes) else check_image_file(image)
    except ImageError as e:
        return f"{what} is unreadable: {e.reason}", None
    return None, (h.width, h.height)
