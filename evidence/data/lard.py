"""LARD v1 / LARDv2 on-disk format: constants, the records of a loaded dataset, a sample's pixels.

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

The records of a loaded dataset (:class:`LardDataset`, :class:`Sample`,
:class:`Runway`) and of its defects (:class:`Problem`, :class:`LardFormatError`)
live here too, with the reading of a sample's pixels. Reading a dataset folder:
:mod:`evidence.data.lard_reader` (:func:`~evidence.data.lard_reader.load_lard`);
the CSV text itself: :mod:`evidence.data.lard_csv`.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Mapping, Sequence

import numpy as np

from ..errors import UserError
from .imageio import ImageError, decode_image_bytes, read_image_bytes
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


class ProblemCollector:
    """The defects found while reading a dataset: every one counted, the first ``limit`` kept.

    ``items``: the kept :class:`Problem` records, in the order found; ``total``: how many
    were found (``>= len(items)``).
    """

    def __init__(self, limit: int):
        self.items: list[Problem] = []
        self.total = 0
        self.limit = limit

    def add(self, file: str, line: int | None, column: str | None, message: str) -> None:
        """Count one defect at ``file`` (CSV line, column when known); keep it while under the limit."""
        self.total += 1
        if len(self.items) < self.limit:
            self.items.append(Problem(file, line, column, message))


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
