"""LARD v1 / LARDv2 on-disk format: constants and a validating loader.

Format (docs/method.md, Data): one metadata CSV per source and split
(``metadata_<source>_<split>.csv``), ``;`` or ``,`` separated, one row per
(image, runway). Several rows of one image describe parallel runways; the first
row of an image is its *target* (approached) runway - it gives the labels and
the L/R/C cue. The ``image`` cell is a path relative to the CSV's folder, or the
image itself: a ``data:image/...;base64,...`` cell (the only way raw bytes fit
in a CSV cell).

Corner order. Internally always the LARDv2 *geometric* order
``TR (far-right), TL (far-left), BL (near-left, threshold), BR (near-right,
threshold)`` as seen from the approaching aircraft, stored as a float64 array
``[4, 2]`` of ``(x, y)`` pixels. LARD v1 corners ``x_A..y_D`` are in image
reading order (ascending y, then x); they are reordered by
:func:`reading_to_geometric`: the two corners lower in the image (larger y:
nearer the camera) are the threshold ``BL``/``BR``, the other two the far end
``TL``/``TR``; within each pair the smaller x is the left one. (With strong
roll this image-based rule can swap left/right; v1 carries no more information.)

Pixel coordinates are continuous with the origin at the top-left corner of the
top-left pixel: pixel ``(row i, col j)`` covers ``[j, j+1) x [i, i+1)``.
Corners may lie outside the image (LARDv2 allows it).

Domains. ``type`` values map to the four visual domains of the method:
``earth_studio`` (and ``ges``) -> ``ges``, ``xplane``, ``arcgis``, ``bingmaps``.
Real LARDv2 also has ``real`` (real flight videos) and ``flight_simulator``;
they are *not* merged into a synthetic style domain (that would corrupt the
per-domain content/style statistics) but kept as their own domains ``real`` and
``flight_simulator`` (:data:`EXTRA_DOMAINS`); an analysis selects the domains it
uses. Any other ``type`` is an error unless mapped through ``type_map``.

Validation. Problems are reported with the file, the CSV line and the column:
missing required columns, non-numeric / NaN / infinite corners, a missing or
unreadable image, a path escaping the dataset root, an unknown ``type``, and
inconsistent image-level fields between rows of the same image.
"""

from __future__ import annotations

import base64
import binascii
import csv
import io
import math
import re
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping, Sequence

import numpy as np

from ..errors import UserError
from ..fsutil import safe_join
from .imageio import ImageError, check_image_bytes, check_image_file, decode_image_bytes, read_image_bytes
from .imageio import image_size_from_header  # noqa: F401  (re-exported: the loader's header reader)

# ----------------------------------------------------------------------------- format constants

#: LARD v1 header (image reading-order corners A..D)
V1_COLUMNS: tuple[str, ...] = (
    "image", "height", "width", "type", "original_dataset", "scenario", "airport", "runway",
    "time_to_landing", "weather", "night", "time", "slant_distance", "along_track_distance",
    "height_above_runway", "lateral_path_angle", "vertical_path_angle", "yaw", "pitch", "roll",
    "watermark_height", "x_A", "y_A", "x_B", "y_B", "x_C", "y_C", "x_D", "y_D",
)
#: LARDv2 header (geometric corners TR, TL, BL, BR)
V2_COLUMNS: tuple[str, ...] = (
    "uuid", "image", "height", "width", "type", "original_dataset", "scenario", "airport",
    "runway", "time_to_landing", "weather", "night", "time", "lat_cam", "lon_cam", "alt_cam",
    "yaw", "pitch", "roll", "slant_distance", "along_track_distance", "height_above_runway",
    "lateral_path_angle", "vertical_path_angle", "watermark_height", "runway_in_cone",
    "x_TR", "y_TR", "x_TL", "y_TL", "x_BL", "y_BL", "x_BR", "y_BR",
)
V1_CORNER_COLUMNS: tuple[str, ...] = ("x_A", "y_A", "x_B", "y_B", "x_C", "y_C", "x_D", "y_D")
V2_CORNER_COLUMNS: tuple[str, ...] = ("x_TR", "y_TR", "x_TL", "y_TL", "x_BL", "y_BL", "x_BR", "y_BR")
#: geometric corner names, in the internal order
CORNER_NAMES: tuple[str, ...] = ("TR", "TL", "BL", "BR")
#: columns every file must have besides its corners
REQUIRED_COLUMNS: tuple[str, ...] = ("image", "type", "airport", "scenario", "runway")
#: image-level columns that must agree between the rows of one image
IMAGE_LEVEL_COLUMNS: tuple[str, ...] = ("type", "height", "width", "scenario", "airport")

#: the four visual domains of the method, in their canonical (index) order
DOMAINS: tuple[str, ...] = ("xplane", "ges", "arcgis", "bingmaps")
#: domains of real LARDv2 that are kept apart from the four synthetic ones
EXTRA_DOMAINS: tuple[str, ...] = ("real", "flight_simulator")
#: LARD ``type`` value -> domain
TYPE_TO_DOMAIN: dict[str, str] = {
    "earth_studio": "ges", "ges": "ges", "xplane": "xplane", "arcgis": "arcgis",
    "bingmaps": "bingmaps", "real": "real", "flight_simulator": "flight_simulator",
}
#: split names recognised in ``metadata_<source>_<split>.csv`` (aliases -> canonical)
SPLIT_ALIASES: dict[str, str] = {"train": "train", "val": "val", "valid": "val",
                                 "validation": "val", "test": "test"}
SPLITS: tuple[str, ...] = ("train", "val", "test")
_METADATA_RE = re.compile(r"^metadata_(?P<source>.+)_(?P<split>[A-Za-z]+)\.csv$")

#: cue codes (dataset items carry the int, reports the letter)
CUE_CODES: dict[str, int] = {"": 0, "L": 1, "R": 2, "C": 3}
CUE_LETTERS: tuple[str, ...] = ("", "L", "R", "C")

VerifyMode = Literal["none", "exists", "header", "decode"]


# ----------------------------------------------------------------------------- records


@dataclass(frozen=True)
class Problem:
    """One defect of the input: where (file, CSV line, column) and what was expected."""

    file: str
    line: int | None
    column: str | None
    message: str

    def __str__(self) -> str:
        where = self.file
        if self.line is not None:
            where += f", line {self.line}"
        if self.column:
            where += f", column {self.column!r}"
        return f"{where}: {self.message}"


class LardFormatError(UserError):
    """A LARD dataset is malformed; ``problems`` lists every defect found."""

    def __init__(self, problems: Sequence[Problem], total: int | None = None):
        self.problems = list(problems)
        total = len(self.problems) if total is None else total
        shown = self.problems[:5]
        msg = "\n  ".join(str(p) for p in shown)
        more = f"\n  ... and {total - len(shown)} more (run `evidence data check` for the list)" \
            if total > len(shown) else ""
        super().__init__(f"invalid LARD dataset ({total} problem{'s' if total != 1 else ''}):\n  {msg}{more}")


@dataclass(frozen=True, eq=False)
class Runway:
    """One (image, runway) row.

    ``corners``: float64 ``[4, 2]`` pixel ``(x, y)`` in geometric order TR, TL, BL, BR.
    ``row_id``: ``<csv stem>:<line>`` (stable while the CSV is unchanged).
    """

    designator: str
    corners: np.ndarray
    row_id: str
    meta: Mapping[str, str] = field(default_factory=dict, compare=False)

    @property
    def cue(self) -> str:
        """``"L"``, ``"R"``, ``"C"`` or ``""`` from the designator suffix."""
        return designator_cue(self.designator)


@dataclass(frozen=True, eq=False)
class Sample:
    """One image with its runways (the first is the target: labels and cue).

    ``image`` is a file path or the encoded image bytes; ``width``/``height`` in
    pixels (from the image header when verified, else from the CSV, else 0).
    """

    sample_id: str
    image: Path | bytes
    domain: str
    split: str
    airport: str
    scenario: str
    width: int
    height: int
    runways: tuple[Runway, ...]
    source_csv: str

    @property
    def target(self) -> Runway:
        return self.runways[0]

    @property
    def cue(self) -> str:
        return self.target.cue

    @property
    def meta(self) -> Mapping[str, str]:
        """All CSV cells of the target row."""
        return self.target.meta

    @property
    def image_name(self) -> str:
        """A printable name of the image (path, or ``<bytes of row-id>``)."""
        return str(self.image) if isinstance(self.image, Path) else f"<bytes of {self.sample_id}>"


@dataclass
class LardDataset:
    """A loaded dataset: samples (one per image) in file order, plus load problems."""

    root: Path
    samples: list[Sample]
    csv_files: list[Path]
    problems: list[Problem] = field(default_factory=list)
    n_problems: int = 0
    version: dict[str, str] = field(default_factory=dict)  #: csv name -> "v1" | "v2"

    def split(self, name: str) -> list[Sample]:
        """Samples of split ``name`` (``"all"``: every sample)."""
        return list(self.samples) if name == "all" else [s for s in self.samples if s.split == name]

    @property
    def splits(self) -> list[str]:
        seen = list(OrderedDict.fromkeys(s.split for s in self.samples))
        order = {n: i for i, n in enumerate(SPLITS)}
        return sorted(seen, key=lambda n: (order.get(n, len(order)), n))

    @property
    def domains(self) -> list[str]:
        seen = set(s.domain for s in self.samples)
        canon = [d for d in DOMAINS + EXTRA_DOMAINS if d in seen]
        return canon + sorted(seen - set(canon))

    def __len__(self) -> int:
        return len(self.samples)


# ----------------------------------------------------------------------------- pure helpers


def designator_cue(designator: str) -> str:
    """Suffix letter of a runway designator: ``"27L" -> "L"``, ``"09" -> ""``."""
    d = designator.strip().upper()
    if len(d) >= 2 and d[-1] in "LRC" and d[-2].isdigit():
        return d[-1]
    return ""


def reading_to_geometric(points: np.ndarray) -> np.ndarray:
    """Reorder 4 image points into the geometric order TR, TL, BL, BR.

    ``points``: ``[4, 2]`` pixel ``(x, y)`` in any order (LARD v1: reading order).
    The two with the larger y (lower in the image, nearer the camera) are the
    threshold BL/BR; the others the far end TL/TR; left/right by x. Ties are
    broken by the original order (stable sorts). Returns float64 ``[4, 2]``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(4, 2)
    by_y = p[np.argsort(p[:, 1], kind="stable")]
    far, near = by_y[:2], by_y[2:]
    far = far[np.argsort(far[:, 0], kind="stable")]
    near = near[np.argsort(near[:, 0], kind="stable")]
    # TR, TL, BL, BR
    return np.stack([far[1], far[0], near[0], near[1]])


def decode_image(data: bytes) -> np.ndarray | None:
    """Decode encoded image bytes into an RGB uint8 ``[H, W, 3]`` array (None if refused or undecodable).

    Bounded like every read here (:mod:`evidence.data.imageio`); :func:`read_image` says why.
    """
    try:
        return decode_image_bytes(data, "image")
    except UserError:
        return None


def read_image(sample: Sample) -> np.ndarray:
    """The sample's pixels as RGB uint8 ``[H, W, 3]``; UserError naming the image if unreadable.

    The header is checked first (:mod:`evidence.data.imageio`: PNG / JPEG only, at most
    ``MAX_IMAGE_PIXELS``, not truncated), so an oversized image is refused before decoding.
    """
    try:
        data = sample.image if isinstance(sample.image, bytes) else read_image_bytes(sample.image)
        return decode_image_bytes(data, sample.image_name)
    except ImageError as e:
        raise UserError(f"{e} ({sample.sample_id})") from None


# ----------------------------------------------------------------------------- discovery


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


# ----------------------------------------------------------------------------- loading


class _Collector:
    def __init__(self, limit: int):
        self.items: list[Problem] = []
        self.total = 0
        self.limit = limit

    def add(self, file: str, line: int | None, column: str | None, message: str) -> None:
        self.total += 1
        if len(self.items) < self.limit:
            self.items.append(Problem(file, line, column, message))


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
    col = _Collector(max_problems)
    samples: list[Sample] = []
    versions: dict[str, str] = {}
    for csv_path, split in pairs:
        recs, header, version = _read_csv(csv_path, col)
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


def _detect_version(header: Sequence[str], file: str, col: _Collector) -> str | None:
    hs = set(header)
    missing_req = [c for c in REQUIRED_COLUMNS if c not in hs]
    v2_missing = [c for c in V2_CORNER_COLUMNS if c not in hs]
    v1_missing = [c for c in V1_CORNER_COLUMNS if c not in hs]
    version = "v2" if not v2_missing else ("v1" if not v1_missing else None)
    if missing_req:
        col.add(file, 1, None, f"missing required column(s) {', '.join(missing_req)} "
                               f"(header has: {', '.join(header) or 'nothing'})")
    if version is None:
        # name the set the file most resembles
        want = v1_missing if len(v1_missing) < len(v2_missing) else v2_missing
        kind = "LARD v1" if want is v1_missing else "LARDv2"
        col.add(file, 1, None, f"missing corner column(s) {', '.join(want)} ({kind} corners "
                               f"{', '.join(V1_CORNER_COLUMNS if want is v1_missing else V2_CORNER_COLUMNS)})")
    if missing_req or version is None:
        return None
    return version


def _read_csv(path: Path, col: _Collector):
    """Rows of one CSV as ``[(line, {column: cell})]``, its header and version (v1/v2)."""
    try:
        text = path.read_bytes().decode("utf-8-sig")  # no newline translation: csv does it
    except UnicodeDecodeError as e:
        col.add(path.name, None, None, f"not UTF-8 text: {e}")
        return None, [], ""
    except OSError as e:
        col.add(path.name, None, None, f"cannot read: {e.strerror or e}")
        return None, [], ""
    first = text.split("\n", 1)[0]
    delim = ";" if first.count(";") >= first.count(",") and ";" in first else ","
    # base64 image cells are long; the stdlib default (128 KiB) would reject them
    csv.field_size_limit(max(csv.field_size_limit(), 1 << 30))
    # newline="": the csv module handles \r\n and newlines inside quoted cells itself
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delim)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        col.add(path.name, 1, None, "empty file (expected a header line)")
        return None, [], ""
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        col.add(path.name, 1, None, f"duplicate column(s) {', '.join(dup)}")
        return None, header, ""
    version = _detect_version(header, path.name, col)
    if version is None:
        return None, header, ""
    recs = []
    start = reader.line_num + 1  # first line of the record being read
    try:
        for cells in reader:
            line = reader.line_num
            first, start = start, line + 1
            if not cells or all(not c.strip() for c in cells):
                continue
            if line > first and (len(cells) != len(header) or _swallowed_row(cells, len(header), delim)):
                # a stray quote opened on `first` and ran to a closing (or another stray) quote
                col.add(path.name, first, _multiline_column(cells, header),
                        _unbalanced_quote(first, line))
                continue
            if len(cells) != len(header):
                col.add(path.name, line, None, f"{len(cells)} cells, expected {len(header)} "
                                               f"(separator {delim!r})")
                continue
            recs.append((line, dict(zip(header, cells))))
    except csv.Error as e:
        if reader.line_num > start:  # end of file inside a quoted cell
            col.add(path.name, start, None, _unbalanced_quote(start, reader.line_num) + f" ({e})")
        else:
            col.add(path.name, reader.line_num, None, f"CSV syntax error: {e}")
    return recs, header, version


def _unbalanced_quote(first: int, last: int) -> str:
    return (f"unbalanced quote: a quoted cell opens on this line and runs to line {last}, swallowing "
            f"lines {first}-{last} (in a CSV a '\"' inside a cell is written '\"\"' in a quoted cell)")


def _swallowed_row(cells: Sequence[str], n_columns: int, delim: str) -> bool:
    """True when a cell holds a whole row after a line break (a quoted cell may hold a short line break)."""
    return any(ln.count(delim) >= n_columns - 1 for c in cells for ln in c.splitlines()[1:])


def _multiline_column(cells: Sequence[str], header: Sequence[str]) -> str | None:
    """The column of the first cell holding a line break (where the stray quote opened)."""
    at = next((i for i, c in enumerate(cells) if "\n" in c or "\r" in c), None)
    return header[at] if at is not None and at < len(header) else None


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
                   verify: VerifyMode, type_map, col: _Collector) -> list[Sample]:
    fname = csv_path.name
    stem = csv_path.stem
    tmap = dict(TYPE_TO_DOMAIN)
    tmap.update(type_map or {})
    corner_cols = V2_CORNER_COLUMNS if version == "v2" else V1_CORNER_COLUMNS
    groups: "OrderedDict[Any, dict]" = OrderedDict()
    bad_images: set = set()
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
        key, image, img_err = _image_ref(cell, base, root)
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


def _image_ref(cell: Any, base: Path, root: Path):
    """``(group key, Path | bytes, error message | None)`` of an ``image`` cell."""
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
        p = safe_join(base, s)
    except UserError:
        if Path(s).is_absolute() or re.match(r"^[A-Za-z]:[\\/]", s):
            return s, None, f"path {s!r} is absolute; expected a path relative to the CSV's folder"
        return s, None, f"path {s!r} escapes the dataset root {root}"
    try:
        # the CSV's folder may itself lie below the dataset root: check that too
        p.relative_to(Path(root).resolve())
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


# ----------------------------------------------------------------------------- writing


def format_lard_csv(rows: Iterable[Mapping[str, Any]], columns: Sequence[str] = V2_COLUMNS,
                    delimiter: str = ";") -> str:
    """CSV text in the LARD layout: a header of ``columns`` then one line per row.

    Missing cells are written empty; floats with ``repr`` precision (so reading
    back gives the identical float64).
    """
    buf = io.StringIO()
    w = csv.writer(buf, delimiter=delimiter, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow(["" if r.get(c) is None else (repr(float(r[c])) if isinstance(r[c], float) else r[c])
                    for c in columns])
    return buf.getvalue()
