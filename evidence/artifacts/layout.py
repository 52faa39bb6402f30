"""Where a run folder keeps its stages, the items they emitted and its bundle.

The pipeline (:mod:`evidence.pipeline.stages`) writes this layout; a reader outside the
pipeline (the aggregate of retraining seeds) finds a stage's files through these names,
never by spelling the paths itself::

    RUN/
      run.json                    the stages' cache keys (RUN_FILE)
      stages/<stage>/             one folder per stage (stage_dir): its artifacts,
        items/<item id>.json      the items it emitted (read_stage_items), stage.json
      bundle/                     the bundle assembled from them (BUNDLE_DIR)

Each artifact's owner module names its file (``FILENAME``) and the stage that writes it
(``STAGE``), e.g. ``artifact_file(run, dictionary.STAGE, dictionary.FILENAME)``; its
reader checks the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import UserError
from ..fsutil import load_json

RUN_FILE = "run.json"
STAGES_DIR = "stages"
BUNDLE_DIR = "bundle"
#: a stage folder's sub-folder of emitted items, one ``<item id>.json`` each
ITEMS_DIR = "items"


def stage_dir(run_dir: str | Path, stage: str) -> Path:
    """The folder of stage ``stage`` (a runner name) in run folder ``run_dir`` (it need not exist)."""
    return Path(run_dir) / STAGES_DIR / stage


def artifact_file(run_dir: str | Path, stage: str, filename: str) -> Path:
    """Path of artifact ``filename`` of stage ``stage`` in ``run_dir`` (pass it to the owner's reader)."""
    return stage_dir(run_dir, stage) / filename


def read_stage_items(run_dir: str | Path, stage: str) -> list[tuple[Path, Any]]:
    """(path, item) of every item stage ``stage`` of ``run_dir`` emitted, sorted by path.

    The item is the parsed JSON as written (its id is the file's stem), or None where the
    file does not parse; an empty list when the stage has no items folder.
    """
    items_dir = stage_dir(run_dir, stage) / ITEMS_DIR
    out: list[tuple[Path, Any]] = []
    for path in sorted(items_dir.glob("*.json")) if items_dir.is_dir() else []:
        try:
            out.append((path, load_json(path)))
        except UserError:
            out.append((path, None))
    return out
