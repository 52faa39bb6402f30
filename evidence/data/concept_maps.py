"""Per-pixel concept maps of a dataset: the format, its legend, reading one, deriving one from labels.

A concept map says, per pixel of an image, which named concepts (the runway surface,
each marking type, the corners' neighbourhoods, sky, ground, ...) cover it. The
generator writes one per image (``concepts/<split>/<domain>/<uuid>.png`` beside
``images/<split>/<domain>/<uuid>.png``: the image's path relative to the dataset root
with its first part ``images`` replaced by ``concepts``) and the legend
``concept_maps.json`` at the dataset root; a real LARD dataset has none, and
:func:`label_concept_map` derives what its labels allow.

Format 1: a lossless 8-bit RGB PNG the size of the image; a pixel's value
``R | G << 8 | B << 16`` holds one bit per concept, bit ``i`` = ``CONCEPTS[i]``, set
when the concept covers at least :data:`PIXEL_COVERAGE` of the pixel's area. The layout,
the families and every threshold: docs/concept-maps.md. No torch here (data layer).
"""

from __future__ import annotations

import os

import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError
from ..fsutil import DirCache, safe_join
from .camera import Pose, lard_intrinsics, pixel_ray_matrix
from .concept_geometry import (CORNER_MIN_PX, CORNER_WIDTH_FRACTION, HORIZON_MIN_PX, HORIZON_WIDTH_FRACTION,
                               corner_radius_px, disc_mask, horizon_distance, horizon_half_width_px,
                               polygon_coverage, side_band, sky_alpha_from_distance)
from .imageio import PNG_SIGNATURE, ImageError, check_image_bytes, read_image_bytes
from .lard import Sample

#: concept names in bit order (bit i = CONCEPTS[i])
CONCEPTS: tuple[str, ...] = (
    "runway_surface", "edge_lines", "threshold_bars", "centreline", "aiming_point", "touchdown_zone",
    "designators", "rubber", "corner_tr", "corner_tl", "corner_bl", "corner_br", "other_runways",
    "airfield_strip", "sky", "ground", "clouds", "horizon", "shared_artifact",
)
BIT: dict[str, int] = {c: i for i, c in enumerate(CONCEPTS)}
MARKINGS: tuple[str, ...] = ("edge_lines", "threshold_bars", "centreline", "aiming_point", "touchdown_zone",
                             "designators")
CORNERS: tuple[str, ...] = ("corner_tr", "corner_tl", "corner_bl", "corner_br")  # the label order TR, TL, BL, BR
CONCEPT_FAMILY: dict[str, str] = {
    c: ("runway" if c in ("runway_surface", "rubber") + MARKINGS + CORNERS else
        "style" if c == "clouds" else "artifact" if c == "shared_artifact" else "background")
    for c in CONCEPTS}
#: unions analysed as extra columns
CONCEPT_GROUPS: dict[str, tuple[str, ...]] = {"corners": CORNERS, "markings": MARKINGS}
#: a bit is set when its concept covers at least this share of the pixel's area
PIXEL_COVERAGE = 0.1
LEGEND_NAME = "concept_maps.json"
FORMAT = 1
LAYOUT = ("concepts/<split>/<domain>/<uuid>.png beside images/<split>/<domain>/<uuid>.png; lossless 8-bit "
          "RGB PNG; pixel bits = R | G << 8 | B << 16, bit i = concepts[i]")
#: the concepts label_concept_map derives (the pose-dependent three only where the pose columns parse)
LABEL_CONCEPTS: tuple[str, ...] = ("runway_surface", "edge_lines") + CORNERS + ("other_runways",)
HORIZON_CONCEPTS: tuple[str, ...] = ("sky", "ground", "horizon")
#: width of each painted edge line as a share of the runway's width (0.9 m of about 45 m), label-derived maps
EDGE_FRACTION = 0.02


@dataclass(frozen=True)
class ConceptLegend:
    """What ``concept_maps.json`` says: the bit order, the coverage threshold, the generator's settings."""

    names: tuple[str, ...]
    pixel_coverage: float
    source: str = "maps"
    artifact: str = "none"


def legend_dict(artifact: str = "none") -> dict:
    """The JSON object of ``concept_maps.json`` this version writes (format 1)."""
    return {"format": FORMAT, "concepts": list(CONCEPTS), "pixel_coverage": PIXEL_COVERAGE, "layout": LAYOUT,
            "corner_radius_px": {"min_px": CORNER_MIN_PX, "width_fraction": CORNER_WIDTH_FRACTION},
            "horizon_half_width_px": {"min_px": HORIZON_MIN_PX, "width_fraction": HORIZON_WIDTH_FRACTION},
            "artifact": artifact}


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _palette_rows(bits: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(palette values (n,) uint32, indices (H, W) uint8) of a map with at most 256 distinct values, else None.

    Found run by run along the raster (a map is long runs of one value), so only the
    runs' values are sorted.
    """
    flat = bits.ravel()
    starts = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    starts = np.concatenate([np.zeros(1, dtype=starts.dtype), starts])
    vals, inv = np.unique(flat[starts], return_inverse=True)
    if vals.size > 256:
        return None
    lengths = np.diff(np.append(starts, flat.size))
    return vals, np.repeat(inv.astype(np.uint8), lengths).reshape(bits.shape)


def encode_concept_map(bits: np.ndarray) -> bytes:
    """uint32 ``[H, W]`` concept bits (< 2**24) -> lossless 8-bit PNG bytes, pixel (R, G, B) = bits 0-7, 8-15, 16-23.

    Indexed colour (a palette of the map's distinct values, one byte per pixel) when the
    map has at most 256, else 8-bit truecolour RGB: either decodes to the same RGB
    pixels. Rows carry the PNG ``Sub`` filter and are deflated with zlib's run-length
    strategy: a map is runs of equal pixels, which the filter turns into zeros.
    """
    bits = np.asarray(bits)
    if bits.ndim != 2 or bits.dtype != np.uint32 or 0 in bits.shape:
        raise ValueError(f"concept bits: expected uint32 [H, W], got {bits.dtype} {bits.shape}")
    if int(bits.max()) >> 24:
        raise ValueError("concept bits: values above 2**24 - 1 do not fit 8-bit RGB")
    H, W = bits.shape
    pal = _palette_rows(bits)
    if pal is not None:
        vals, px = pal
        bpp, colour = 1, 3
        plte = np.ascontiguousarray(vals, dtype="<u4").view(np.uint8).reshape(-1, 4)[:, :3].tobytes()
    else:
        px = np.ascontiguousarray(bits, dtype="<u4").view(np.uint8).reshape(H, W, 4)[..., :3].reshape(H, W * 3)
        bpp, colour, plte = 3, 2, b""
    rows = np.empty((H, 1 + px.shape[1]), dtype=np.uint8)
    rows[:, 0] = 1  # filter type Sub: each byte minus the byte one pixel to its left
    rows[:, 1:1 + bpp] = px[:, :bpp]
    np.subtract(px[:, bpp:], px[:, :-bpp], out=rows[:, 1 + bpp:])
    z = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_RLE)
    idat = z.compress(rows.tobytes()) + z.flush()
    ihdr = struct.pack(">IIBBBBB", W, H, 8, colour, 0, 0, 0)  # 8-bit, no interlace
    return (PNG_SIGNATURE + _png_chunk(b"IHDR", ihdr) + (_png_chunk(b"PLTE", plte) if plte else b"")
            + _png_chunk(b"IDAT", idat) + _png_chunk(b"IEND", b""))


def decode_concept_map(data: bytes, where: str, *, n_bits: int = len(CONCEPTS),
                       shape: tuple[int, int] | None = None) -> np.ndarray:
    """Concept-map PNG bytes -> uint32 ``[H, W]`` bits; a UserError naming ``where`` when refused.

    Refused: not a PNG (a JPEG is lossy), damaged, not 8-bit, not 3 channels, a size
    other than ``shape`` (H, W) when given, bits at or above ``n_bits`` (outside the legend).
    """
    import cv2

    h = check_image_bytes(data, where)
    if h.format != "PNG":
        raise ImageError(where, f"concept map is a {h.format}; expected a lossless PNG")
    try:
        arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        arr = None
    if arr is None:
        raise ImageError(where, f"concept map ({h.width} x {h.height} px) cannot be decoded (damaged PNG data)")
    if arr.dtype != np.uint8:
        raise ImageError(where, f"concept map has {arr.dtype} samples; expected 8-bit RGB")
    if arr.ndim != 3 or arr.shape[2] != 3:
        ch = 1 if arr.ndim == 2 else arr.shape[2]
        raise ImageError(where, f"concept map has {ch} channel(s); expected 3 (RGB)")
    if shape is not None and tuple(arr.shape[:2]) != tuple(shape):
        raise ImageError(where, f"concept map is {arr.shape[1]} x {arr.shape[0]} px; the image is "
                                f"{shape[1]} x {shape[0]} px")
    # BGR -> RGBA in one C pass, then each pixel's 4 bytes read as one little-endian uint32 (alpha masked off)
    rgba = cv2.cvtColor(arr, cv2.COLOR_BGR2RGBA)
    bits = rgba.view("<u4")[..., 0].astype(np.uint32) & np.uint32(0xFFFFFF)
    extra = bits >> np.uint32(n_bits) if n_bits < 32 else np.zeros_like(bits)
    if extra.any():
        i, j = (int(k[0]) for k in np.nonzero(extra))
        raise ImageError(where, f"concept map pixel (row {i}, col {j}) = {int(bits[i, j])} sets a bit at or above "
                                f"{n_bits}, outside the legend's {n_bits} concepts")
    return bits


def read_legend(root: str | Path) -> ConceptLegend | None:
    """The checked legend ``root/concept_maps.json``, or None when the dataset has no concept maps."""
    from ..fsutil import load_json

    path = Path(root) / LEGEND_NAME
    if not path.exists():
        return None
    data = load_json(path)
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a JSON object")
    if data.get("format") != FORMAT:
        raise UserError(f"{path}: format: expected {FORMAT}, got {data.get('format')!r}")
    names = data.get("concepts")
    if (not isinstance(names, list) or not names or len(names) > 24 or len(set(names)) != len(names)
            or not all(isinstance(n, str) for n in names)):
        raise UserError(f"{path}: concepts: expected a list of 1 to 24 distinct names, got {names!r}")
    unknown = [n for n in names if n not in BIT]
    if unknown:
        raise UserError(f"{path}: concepts: unknown concept {unknown[0]!r} (known: {', '.join(CONCEPTS)})")
    pc = data.get("pixel_coverage")
    if isinstance(pc, bool) or not isinstance(pc, (int, float)) or not 0 < pc <= 1:
        raise UserError(f"{path}: pixel_coverage: expected a number in (0, 1], got {pc!r}")
    art = data.get("artifact", "none")
    if not isinstance(art, str):
        raise UserError(f"{path}: artifact: expected a name, got {art!r}")
    return ConceptLegend(names=tuple(names), pixel_coverage=float(pc), source="maps", artifact=art)


def concept_names_for(legend: ConceptLegend | None, with_horizon: bool = True) -> tuple[str, ...]:
    """The concepts a dataset carries, in bit order: the legend's, else those the labels give.

    ``with_horizon``: whether the labels' pose columns give the horizon (sky, ground, horizon).
    """
    if legend is not None:
        if legend.artifact == "none":
            return tuple(n for n in CONCEPTS if n in legend.names and n != "shared_artifact")
        return tuple(n for n in CONCEPTS if n in legend.names)
    have = set(LABEL_CONCEPTS) | (set(HORIZON_CONCEPTS) if with_horizon else set())
    return tuple(n for n in CONCEPTS if n in have)


def concept_map_path(root: str | Path, sample: Sample, dirs: DirCache | None = None) -> Path:
    """Where the concept map of ``sample`` lies (checked to stay inside ``root``); UserError otherwise.

    ``dirs``: a :class:`~evidence.fsutil.DirCache` shared by the calls of one pass over a dataset.
    """
    if not isinstance(sample.image, Path):
        raise UserError(f"{sample.image_name}: the image is inline bytes in the CSV; no concept map file pairs "
                        f"with it")
    if dirs is None:
        dirs = DirCache()
    root_r = Path(dirs.realpath(os.fspath(root)))
    try:
        rel = Path(dirs.resolve(sample.image)).relative_to(root_r)
    except ValueError:
        raise UserError(f"{sample.image_name}: image lies outside the dataset root {root}") from None
    parts = rel.parts
    rel_map = Path("concepts", *parts[1:]) if parts and parts[0] == "images" else Path("concepts", *parts)
    return safe_join(root_r, rel_map.with_suffix(".png").as_posix(), dirs)


def _to_concept_order(bits: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """Bits in a legend's order -> bits in :data:`CONCEPTS` order."""
    if names == CONCEPTS[:len(names)]:
        return bits
    vals, inv = np.unique(bits, return_inverse=True)
    out = np.zeros_like(vals)
    for i, n in enumerate(names):
        out |= ((vals >> np.uint32(i)) & np.uint32(1)) << np.uint32(BIT[n])
    return out[inv].reshape(bits.shape)


def concept_map_for(root: str | Path, sample: Sample, legend: ConceptLegend | None,
                    dirs: DirCache | None = None) -> np.ndarray:
    """uint32 ``[H, W]`` concept bits (:data:`CONCEPTS` order) of ``sample`` at the image's resolution.

    The dataset's map file when it has a legend (``legend`` from :func:`read_legend`), else
    derived from the labels (:func:`label_concept_map`). UserError naming the file when
    the map is missing or refused. ``dirs``: as for :func:`concept_map_path`.
    """
    if legend is None:
        return label_concept_map(sample)
    path = concept_map_path(root, sample, dirs)
    if not path.is_file():
        raise UserError(f"{path}: concept map missing (the dataset's {LEGEND_NAME} says every image has one)")
    shape = (sample.height, sample.width) if sample.width and sample.height else None
    bits = decode_concept_map(read_image_bytes(path), str(path), n_bits=len(legend.names), shape=shape)
    return _to_concept_order(bits, legend.names)


def _pose_matrix(sample: Sample, width: int, height: int) -> np.ndarray | None:
    """The pixel -> ray matrix from the target row's yaw / pitch / roll (LARDv2 columns), or None."""
    vals = []
    for c in ("yaw", "pitch", "roll"):
        try:
            v = float(str(sample.meta.get(c, "")).strip())
        except ValueError:
            return None
        if not math.isfinite(v):
            return None
        vals.append(v)
    yaw, pitch90, roll = vals
    # the LARDv2 CSV stores pitch as 90 + the optical axis' elevation
    pose = Pose(np.zeros(3), yaw, pitch90 - 90.0, roll)
    return pixel_ray_matrix(lard_intrinsics(width, height), pose)


def has_pose(sample: Sample) -> bool:
    """Whether the sample's target row carries parseable yaw / pitch / roll (the horizon concepts)."""
    return _pose_matrix(sample, max(sample.width, 1), max(sample.height, 1)) is not None


def label_concept_map(sample: Sample, width: int | None = None, height: int | None = None,
                      pixel_coverage: float = PIXEL_COVERAGE) -> np.ndarray:
    """uint32 ``[H, W]`` concept bits derived from a sample's labels (:data:`CONCEPTS` bit order).

    ``runway_surface``: the target's corner polygon (TR, TL, BL, BR) covering at least
    ``pixel_coverage`` of a pixel (4 x 4 sub-samples); ``edge_lines``: its left and right
    side bands, :data:`EDGE_FRACTION` of its width each; ``corner_*``: the corner
    neighbourhoods (:func:`~evidence.data.concept_geometry.corner_radius_px`);
    ``other_runways``: the other rows' polygons; and, where the target row's yaw / pitch
    / roll parse (LARD's 30 deg horizontal field of view assumed), ``sky`` (above the
    horizon line ``d_z = 0``), ``horizon`` (the band around it) and ``ground`` (below it,
    off the runways). ``width`` / ``height`` default to the sample's.
    """
    W = int(width or sample.width)
    H = int(height or sample.height)
    if W < 1 or H < 1:
        raise UserError(f"{sample.image_name}: image size unknown (no width / height); cannot derive its concepts")
    thr = np.float32(pixel_coverage)
    bits = np.zeros((H, W), dtype=np.uint32)

    def put(name: str, where: np.ndarray) -> None:
        bits[where] |= np.uint32(1 << BIT[name])

    target = np.asarray(sample.target.corners, dtype=np.float64)
    surf = polygon_coverage(target, W, H)
    put("runway_surface", surf >= thr)
    for band in side_band(target, EDGE_FRACTION):
        put("edge_lines", polygon_coverage(band, W, H) >= thr)
    r = corner_radius_px(W)
    for name, c in zip(CORNERS, target):
        put(name, disc_mask(c, r, W, H))
    any_rw = surf
    for rw in sample.runways[1:]:
        cov = polygon_coverage(np.asarray(rw.corners, dtype=np.float64), W, H)
        put("other_runways", cov >= thr)
        any_rw = np.maximum(any_rw, cov)
    M = _pose_matrix(sample, W, H)
    d = horizon_distance(M, W, H) if M is not None else None
    if d is not None:
        a = sky_alpha_from_distance(d)
        put("sky", a >= thr)
        put("horizon", np.abs(d) <= np.float32(horizon_half_width_px(W)))
        put("ground", (np.float32(1.0) - a) * (np.float32(1.0) - np.minimum(any_rw, 1.0)) >= thr)
    return bits
