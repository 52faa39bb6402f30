"""The dataset writer of the generator: CSV records, PNG files, the summary and progress.

Layout: ``DIR/metadata_synth_<split>.csv`` (train, val, test, ``;``-separated,
the LARDv2 header), ``DIR/images/<split>/<domain>/<uuid>.png`` and
``DIR/synth_summary.json``, and per image its concept map
``DIR/concepts/<split>/<domain>/<uuid>.png`` with the legend ``DIR/concept_maps.json``
(:mod:`evidence.data.concept_maps`). Images and maps are written first, then the
legend and the summary, then the CSVs atomically, so a crashed run never leaves a CSV
pointing at missing images or maps.

CSV quantities (LARDv2 units and signs): ``slant_distance`` and
``along_track_distance`` in nautical miles from the landing threshold point
(LTP, midpoint of BL-BR); ``height_above_runway`` in feet; ``lateral_path_angle``
in degrees, negative when the aircraft is left of the extended centreline;
``vertical_path_angle`` in degrees from the point 305 m past the LTP, positive
above the runway plane (the ODD's vertical range -5.2..-1.8 applies to its
negation); ``yaw`` true heading in [0, 360); ``pitch`` = 90 + elevation of the
optical axis; ``roll`` positive right wing down. ``time_to_landing``, ``weather``,
``night`` and ``time`` are left empty (not simulated; LARD leaves missing values
empty). Pixel coordinates: origin at the top-left corner of the top-left pixel.
The arcgis domain's JPEG round trip happens before the lossless PNG.
"""

from __future__ import annotations

import csv
import io
import shutil
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ...errors import UserError
from ...fsutil import WRITE_ERRNOS, WriteError, write_bytes_atomic, write_json_atomic, write_text_atomic
from ..concept_maps import LEGEND_NAME, encode_concept_map, legend_dict
from ..lard import DOMAINS, V2_COLUMNS
from ..runways import load_airports
from .artifact import ARTIFACTS
from .plan import SPLITS, ItemSpec, _check_fractions, check_images_per_split, item_uuid, plan_dataset, render_item
from .render import Scene

#: domain -> LARDv2 ``type`` value
LARD_TYPE: dict[str, str] = {"xplane": "xplane", "ges": "earth_studio", "arcgis": "arcgis", "bingmaps": "bingmaps"}
ORIGINAL_DATASET = "evidence-synth"
#: the LARDv2 header, from the format module the loader reads it with
CSV_COLUMNS: tuple[str, ...] = V2_COLUMNS
NM_M = 1852.0
FT_M = 0.3048


def _fmt(x: float, nd: int) -> str:
    s = f"{x:.{nd}f}"
    return "0." + "0" * nd if s == "-0." + "0" * nd else s


def csv_rows(spec: ItemSpec, scene: Scene, image_rel: str) -> list[dict[str, str]]:
    """CSV records (column -> text) of one rendered item, target runway first."""
    airport = load_airports()[spec.airport]
    lat, lon, alt = airport.enu_to_geodetic(scene.pose.position)
    base = {
        "uuid": item_uuid(spec), "image": image_rel, "height": str(spec.size[1]), "width": str(spec.size[0]),
        "type": LARD_TYPE[spec.domain], "original_dataset": ORIGINAL_DATASET, "scenario": spec.scenario,
        "airport": spec.airport, "time_to_landing": "", "weather": "", "night": "", "time": "",
        "lat_cam": _fmt(lat, 9), "lon_cam": _fmt(lon, 9), "alt_cam": _fmt(alt, 3),
        "yaw": _fmt(scene.pose.yaw % 360.0, 4), "pitch": _fmt(90.0 + scene.pose.pitch, 4),
        "roll": _fmt(scene.pose.roll, 4), "watermark_height": "0",
    }
    out = []
    for r in scene.rows:
        g = r["geometry"]
        rec = dict(base)
        rec.update({
            "runway": r["runway"],
            "slant_distance": _fmt(g["slant_m"] / NM_M, 6),
            "along_track_distance": _fmt(abs(g["along_track_m"]) / NM_M, 6),
            "height_above_runway": _fmt(g["height_m"] / FT_M, 3),
            "lateral_path_angle": _fmt(g["lateral_deg"], 4),
            "vertical_path_angle": _fmt(g["vertical_deg"], 4),
            "runway_in_cone": r["runway_in_cone"],
        })
        for (name, (x, y)) in zip(("TR", "TL", "BL", "BR"), r["corners"]):
            rec[f"x_{name}"] = _fmt(float(x), 3)
            rec[f"y_{name}"] = _fmt(float(y), 3)
        out.append(rec)
    return out


def _bar(done: int, total: int, t0: float, width: int = 30) -> str:
    frac = done / total if total else 1.0
    fill = int(round(width * frac))
    rate = done / max(time.perf_counter() - t0, 1e-9)
    return f"synth [{'#' * fill}{'.' * (width - fill)}] {done}/{total} images, {rate:.1f} img/s"


#: fast lossless PNG settings: zlib level 1, RLE strategy, SUB filter (3-4x faster than
#: the default, files about 25 % smaller than level 1 with adaptive filters on these images)
_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
               cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]


def _encode_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB -> PNG bytes (lossless)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), _PNG_PARAMS)
    if not ok:  # pragma: no cover - cv2 failure
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _write_png(path: Path, rgb: np.ndarray) -> None:
    # a temporary file renamed into place (removed if the write fails: a full disk, a size
    # limit); images need no fsync: the CSVs (written last, fsynced) publish them
    write_bytes_atomic(path, _encode_png(rgb), sync=False)


def generate_dataset(out_dir: Path, images_per_domain: int, seed: int, size: tuple[int, int] = (512, 512),
                     split_fractions=(0.7, 0.15, 0.15), force: bool = False,
                     progress: Callable[[str], None] | None = None, images_per_split=None,
                     artifact: str = "none") -> dict:
    """Write a LARDv2-format synthetic dataset to ``out_dir`` and return a summary.

    ``images_per_domain``: images per domain over all splits; ``size``: (width, height)
    pixels; ``split_fractions``: (train, val, test) shares of both the airports and the
    images; ``images_per_split``: optional split -> images per domain, replacing the
    share of the images (not of the airports) for the splits it names; ``artifact``: the
    shared artifact option (:data:`evidence.data.synth.artifact.ARTIFACTS`, default
    ``"none"``). Refuses a non-empty ``out_dir`` unless ``force`` (which first removes the
    ``metadata_synth_*.csv``, ``synth_summary.json``, ``concept_maps.json``, ``images/``
    and ``concepts/`` of an earlier run and nothing else). Images and their concept maps
    are written first, then ``concept_maps.json`` and ``synth_summary.json``, then the
    three CSVs atomically, so a crashed run never leaves a CSV pointing at missing files.

    Summary: ``{"generator", "seed", "size", "images_per_domain", "split_fractions",
    "airports": {split: [ICAO]}, "counts": {split: {domain: n_images}}, "rows": {split: n_rows},
    "csv": {split: path}, "out_dir", "images_per_second", "seconds"}``, plus
    ``"images_per_split"`` (the override as given) when one is set and ``"synth_artifact"``
    when the artifact option is on; the same minus the
    timings, with CSV file names, is written to ``synth_summary.json``.
    """
    out_dir = Path(out_dir)
    override = check_images_per_split(images_per_split)  # before anything is removed
    if artifact not in ARTIFACTS:
        raise UserError(f"artifact: expected one of {', '.join(ARTIFACTS)}, got {artifact!r}")
    _clear_previous_run(out_dir, force)
    specs, assign = plan_dataset(images_per_domain, seed, tuple(size), split_fractions, override)
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError.from_os_error(out_dir, e, action="cannot create the folder") from None
    try:
        return _generate(out_dir, specs, assign, seed, size, images_per_domain, split_fractions, override, progress,
                         artifact)
    except (WriteError, OSError) as e:
        # a full disk, a size limit...: remove what this run wrote (the folder was empty, or
        # cleared by force), so that no image without its CSV row is left and the same
        # command runs again as it is
        _clear_previous_run(out_dir, force=True)
        if created:
            try:
                out_dir.rmdir()
            except OSError:
                pass
        left = f"nothing is left of the dataset in {out_dir}"
        if isinstance(e, WriteError):
            raise WriteError(e.path, e.reason, e.errno, e.action, written=left) from None
        if e.errno not in WRITE_ERRNOS:
            raise
        where = Path(e.filename) if e.filename is not None else out_dir
        raise WriteError.from_os_error(where, e, written=left) from None


def _generate(out_dir: Path, specs: list[ItemSpec], assign: dict, seed: int, size: tuple[int, int],
              images_per_domain: int, split_fractions, override: dict | None,
              progress: Callable[[str], None] | None, artifact: str = "none") -> dict:
    """The body of :func:`generate_dataset` once the plan is made and ``out_dir`` exists."""
    t0 = time.perf_counter()
    rows, counts = _write_images(out_dir, specs, progress, artifact)
    elapsed = time.perf_counter() - t0
    csv_paths = {s: str(out_dir / f"metadata_synth_{s}.csv") for s in SPLITS}
    manifest = {
        "generator": "evidence.data.synth", "seed": int(seed), "size": [int(size[0]), int(size[1])],
        "images_per_domain": int(images_per_domain), "split_fractions": list(_check_fractions(split_fractions)),
        "airports": assign, "counts": counts, "rows": {s: len(rows[s]) for s in SPLITS},
        "csv": {s: Path(p).name for s, p in csv_paths.items()},
    }
    if override:  # only then: a dataset made without it keeps the bytes of its summary
        manifest["images_per_split"] = override
    if artifact != "none":  # likewise: the option off keeps the bytes
        manifest["synth_artifact"] = artifact
    write_json_atomic(out_dir / LEGEND_NAME, legend_dict(artifact))
    # the file holds no timings or absolute paths: same arguments, same bytes
    write_json_atomic(out_dir / "synth_summary.json", manifest)
    summary = dict(manifest, out_dir=str(out_dir), csv=csv_paths,
                   images_per_second=round(len(specs) / max(elapsed, 1e-9), 2), seconds=round(elapsed, 2))
    for s in SPLITS:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), delimiter=";", lineterminator="\n")
        w.writeheader()
        w.writerows(rows[s])
        write_text_atomic(csv_paths[s], buf.getvalue())
    if progress is not None:
        progress(f"done: {len(specs)} images, {sum(summary['rows'].values())} rows in {elapsed:.1f} s -> {out_dir}")
    return summary


def _clear_previous_run(out_dir: Path, force: bool) -> None:
    """Refuse a non-empty ``out_dir`` unless ``force``; with it, remove only what an earlier run wrote."""
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"{out_dir}: exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            raise UserError(f"{out_dir}: directory is not empty; pass force (--force) to overwrite")
        for p in out_dir.glob("metadata_synth_*.csv"):
            p.unlink()
        for name in ("synth_summary.json", LEGEND_NAME):
            if (out_dir / name).exists():
                (out_dir / name).unlink()
        for name in ("images", "concepts"):
            if (out_dir / name).is_dir():
                shutil.rmtree(out_dir / name)


def _write_images(out_dir: Path, specs: list[ItemSpec], progress: Callable[[str], None] | None,
                  artifact: str = "none") -> tuple[dict[str, list[dict[str, str]]], dict[str, dict[str, int]]]:
    """Render and write every image of ``specs`` and its concept map.

    Returns (CSV records per split, image counts per split and domain).
    """
    rows: dict[str, list[dict[str, str]]] = {s: [] for s in SPLITS}
    counts = {s: {d: 0 for d in DOMAINS} for s in SPLITS}
    t0 = time.perf_counter()
    step = max(1, len(specs) // 100)
    made: set[Path] = set()
    # PNG encoding and writing run on one worker thread (zlib and OpenCV release the GIL) while
    # the next image renders; leaving the `with` waits for every write, so a failure's clean-up
    # (generate_dataset) never races a write still under way
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending: deque = deque()
        for k, spec in enumerate(specs):
            _write_one(out_dir, spec, made, pool, pending, rows, counts, artifact)
            while len(pending) > _MAX_PENDING:
                pending.popleft().result()
            if progress is not None and ((k + 1) % step == 0 or k + 1 == len(specs)):
                progress(_bar(k + 1, len(specs), t0))
        while pending:
            pending.popleft().result()
    return rows, counts


#: rendered images waiting for the writer thread at most (bounds the memory they hold)
_MAX_PENDING = 4


def _write_files(path: Path, image: np.ndarray, concept_path: Path, concepts: np.ndarray) -> None:
    """Encode and write one image and its concept map (the writer thread's work)."""
    _write_png(path, image)
    # like the images: no fsync, the CSVs written last publish them
    write_bytes_atomic(concept_path, encode_concept_map(concepts), sync=False)


def _write_one(out_dir: Path, spec: ItemSpec, made: set, pool, pending: deque, rows, counts, artifact: str) -> None:
    """Render one item, queue its files on the writer thread, record its CSV rows."""
    scene = render_item(spec, with_mask=False, concepts=True, artifact=artifact)
    rel = f"images/{spec.split}/{spec.domain}/{item_uuid(spec)}.png"
    path = out_dir / rel
    cdir = out_dir / "concepts" / spec.split / spec.domain
    if path.parent not in made:
        path.parent.mkdir(parents=True, exist_ok=True)
        cdir.mkdir(parents=True, exist_ok=True)
        made.add(path.parent)
    pending.append(pool.submit(_write_files, path, scene.image, cdir / path.name, scene.concepts))
    rows[spec.split].extend(csv_rows(spec, scene, rel))
    counts[spec.split][spec.domain] += 1
