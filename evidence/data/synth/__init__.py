"""Procedural four-domain runway approach images in the LARDv2 format.

:func:`generate_dataset` writes ``DIR/metadata_synth_<split>.csv`` (train, val,
test) and ``DIR/images/<split>/<domain>/<uuid>.png``. Approaches go to the real
runways of :mod:`evidence.data.runways`; every runway of the airport is drawn, so
parallel runways lie where they really are. Splits are separated by airport.
The camera is :func:`evidence.data.camera.lard_intrinsics` (LARDv2's 30 deg
horizontal FoV kept for the output width, square pixels, principal point at the
centre). Same arguments, same bytes.

The four domains (xplane, ges, arcgis, bingmaps) share every pose: image ``i`` of
a split shows the same approach in each, so they differ in style only.

Modules, in pipeline order:

* :mod:`.odd` - the LARDv2 approach ODD, approach geometry, pose sampling, labels
  (projected corners and ``runway_in_cone``).
* :mod:`.looks` - the fixed look of each domain and the per-image style jitter.
* :mod:`.textures` - terrain, detail, cloud and sensor-noise tiles as mip atlases.
* :mod:`.markings` - runway marking layout and exact box-filtered paint coverage.
* :mod:`.render` - one image, in named steps (half-res shading, grading,
  runways, horizon, sensor).
* :mod:`.plan` - airport splits, the list of images to render, rendering one.
* :mod:`.writer` - CSV records, PNGs, ``synth_summary.json``, progress.

This package re-exports the public names of those modules (and the few private
helpers the tests exercise directly), so ``from evidence.data.synth import ...``
works for all of them.
"""

from __future__ import annotations

from ..lard import DOMAINS
from .looks import DOMAIN_LOOKS, DomainLook, StyleParams, sample_style
from .markings import _box_cov, _stripes_cov
from .odd import ODD_BANDS, ODD_MARGINS, VPA_REF_M, OddBand, approach_geometry, label_rows, runway_in_cone, sample_pose
from .plan import (SPLITS, ItemSpec, assign_airports, check_images_per_split, item_uuid, parse_size, plan_dataset,
                   render_item, split_counts)
from .render import STRIP_HALF_WIDTH_M, Scene, render_scene
from .textures import _build_atlas, _sample_atlas
from .writer import (CSV_COLUMNS, FT_M, LARD_TYPE, NM_M, ORIGINAL_DATASET, csv_rows, generate_dataset)

__all__ = [
    "CSV_COLUMNS", "DOMAINS", "DOMAIN_LOOKS", "FT_M", "LARD_TYPE", "NM_M", "ODD_BANDS", "ODD_MARGINS",
    "ORIGINAL_DATASET", "SPLITS", "STRIP_HALF_WIDTH_M", "VPA_REF_M", "DomainLook", "ItemSpec", "OddBand",
    "Scene", "StyleParams", "approach_geometry", "assign_airports", "csv_rows", "generate_dataset",
    "item_uuid", "label_rows", "parse_size", "plan_dataset", "render_item", "render_scene", "runway_in_cone",
    "sample_pose", "sample_style",
    # private helpers the tests call directly
    "_box_cov", "_build_atlas", "_sample_atlas", "_stripes_cov",
]
