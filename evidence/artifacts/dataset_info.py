"""The ``data`` stage's record of the dataset it built or validated (``dataset.json``).

Fields: ``schema_version`` (1), ``source`` (``synth`` | ``lard``), ``root`` and
``root_relative`` (a relative root resolves against the stage directory), ``csv_path``
(a single CSV inside the root, or null), ``default_split``, ``type_map``, ``domains``
(the configured domains, in order), ``crop`` (``size``, ``patch``, ``margin``,
``strict``, ``seed``), ``csv_sha256`` (CSV name -> hex digest, checked when the
dataset is reloaded), ``summary``, ``n_images_used`` and ``concepts`` (the per-pixel
concepts the dataset carries: ``source`` ``maps`` | ``labels``, ``names`` in bit order,
``pixel_coverage``; absent in a record written before concept maps existed; read it
with :func:`dataset_concepts`).

Downstream stages reload the dataset through
:func:`evidence.data.dataset.load_stage_dataset`, which reads this record.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import ArtifactError, UserError
from ..fsutil import load_json, write_json_atomic

FILENAME = "dataset.json"
SCHEMA_VERSION = 1
#: field -> expected JSON type(s)
_FIELDS: dict[str, tuple[type, ...]] = {
    "root": (str,), "root_relative": (bool,), "crop": (dict,), "domains": (list,), "csv_sha256": (dict,),
}
_CROP = {"size": int, "patch": int, "margin": (int, float), "strict": bool, "seed": int}


def write_dataset_info(stage_dir: str | Path, info: dict[str, Any]) -> Path:
    """Validate ``info`` and write it as ``stage_dir/dataset.json`` (atomic)."""
    path = Path(stage_dir) / FILENAME
    info = {"schema_version": SCHEMA_VERSION, **info}
    _validate(path, info)
    write_json_atomic(path, info)
    return path


def read_dataset_info(stage_dir: str | Path) -> dict[str, Any]:
    """The checked ``dataset.json`` of a ``data`` stage directory."""
    path = Path(stage_dir) / FILENAME
    if not path.is_file():
        raise ArtifactError(f"{path}: missing; run the 'data' stage first (add it to run.stages)")
    try:
        info = load_json(path)
    except UserError as e:  # unreadable / invalid JSON: same message, typed as an artifact problem
        raise ArtifactError(str(e)) from None
    _validate(path, info)
    return info


def dataset_root(stage_dir: str | Path, info: dict[str, Any] | None = None) -> Path:
    """Dataset root recorded by the ``data`` stage (relative roots resolve against ``stage_dir``)."""
    info = info or read_dataset_info(stage_dir)
    root = Path(info["root"])
    return Path(stage_dir) / root if info["root_relative"] else root


def dataset_concepts(info: dict[str, Any]) -> dict[str, Any] | None:
    """``{"source", "names", "pixel_coverage"}`` of a checked record, or None when it has none."""
    c = info.get("concepts")
    return None if c is None else {"source": c["source"], "names": list(c["names"]),
                                   "pixel_coverage": float(c["pixel_coverage"])}


def _validate_concepts(path: Path, c: Any) -> None:
    if not isinstance(c, dict):
        raise ArtifactError(f"{path}: concepts: expected an object")
    if c.get("source") not in ("maps", "labels"):
        raise ArtifactError(f"{path}: concepts.source: expected 'maps' or 'labels', got {c.get('source')!r}")
    names = c.get("names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
        raise ArtifactError(f"{path}: concepts.names: expected a list of distinct concept names")
    pc = c.get("pixel_coverage")
    if isinstance(pc, bool) or not isinstance(pc, (int, float)) or not 0 < pc <= 1:
        raise ArtifactError(f"{path}: concepts.pixel_coverage: expected a number in (0, 1], got {pc!r}")


def _validate(path: Path, info: Any) -> None:
    if not isinstance(info, dict):
        raise ArtifactError(f"{path}: expected a JSON object")
    for key, types in _FIELDS.items():
        if key not in info:
            raise ArtifactError(f"{path}: field {key!r} missing (written by an incompatible version?)")
        if not isinstance(info[key], types) or (types == (int,) and isinstance(info[key], bool)):
            raise ArtifactError(f"{path}: field {key!r}: expected {types[0].__name__}, "
                                f"got {type(info[key]).__name__}")
    for key, tp in _CROP.items():
        v = info["crop"].get(key)
        if not isinstance(v, tp) or (tp is not bool and isinstance(v, bool)):
            want = "number" if isinstance(tp, tuple) else tp.__name__
            raise ArtifactError(f"{path}: crop.{key}: expected {want}, got {v!r}")
    if not all(isinstance(d, str) for d in info["domains"]) or not info["domains"]:
        raise ArtifactError(f"{path}: domains: expected a non-empty list of domain names")
    if "concepts" in info:
        _validate_concepts(path, info["concepts"])
    if info.get("schema_version", SCHEMA_VERSION) != SCHEMA_VERSION:
        raise ArtifactError(f"{path}: schema_version: expected {SCHEMA_VERSION}, got {info.get('schema_version')!r}")
