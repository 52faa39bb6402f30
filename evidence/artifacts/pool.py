"""The dictionary pool of the ``embeddings`` stage (``pool.npz``): writer and checked reader.

Rows are tokens: per image the CLS token and the top-alpha non-cue patch tokens
(see docs/method.md, "Embeddings dictionary pool").

=========  =========  =========================================================
array      dtype      shape / meaning
=========  =========  =========================================================
``Z``      float32    [n, d] token embeddings
``is_cls`` bool       [n] the row is a CLS token
``image``  int64      [n] index into ``row_ids``
``patch``  int64      [n] patch index of the token, -1 for CLS
``domain`` int64      [n] index into ``domains``
``row_ids`` str       [n_images] dataset row id of each image
``domains`` str       [S] visual domain names
=========  =========  =========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from .npzio import artifact_path, check_array, check_index, read_npz, write_npz

FILENAME = "pool.npz"
#: the stage whose folder holds the file (evidence.artifacts.layout.stage_dir)
STAGE = "embeddings"
_WHAT = "dictionary pool"
_KEYS = ("Z", "is_cls", "image", "patch", "domain", "row_ids", "domains")


@dataclass(frozen=True)
class Pool:
    """A validated dictionary pool (see module docstring for the arrays)."""

    Z: np.ndarray
    is_cls: np.ndarray
    image: np.ndarray
    patch: np.ndarray
    domain: np.ndarray
    row_ids: np.ndarray
    domains: np.ndarray

    @property
    def n_tokens(self) -> int:
        return int(self.Z.shape[0])

    @property
    def dim(self) -> int:
        return int(self.Z.shape[1])


def write_pool(where: str | Path, pool: Pool) -> Path:
    """Validate ``pool`` and write it to ``where`` (a stage directory or a file path)."""
    path = artifact_path(where, FILENAME)
    _validate(path, {k: np.asarray(getattr(pool, k)) for k in _KEYS})
    write_npz(path, {k: getattr(pool, k) for k in _KEYS})
    return path


def read_pool(where: str | Path) -> Pool:
    """Read and check ``pool.npz`` (a stage directory or the file); ArtifactError names the problem."""
    path = artifact_path(where, FILENAME)
    data = read_npz(path, _WHAT, _KEYS, stage=STAGE)
    _validate(path, data)
    data["Z"] = np.ascontiguousarray(data["Z"], dtype=np.float32)
    return Pool(**{k: data[k] for k in _KEYS})


def _validate(path: Path, d: dict[str, np.ndarray]) -> None:
    Z = d["Z"]
    check_array(path, "Z", Z, "f", (None, None), finite=True)
    n = Z.shape[0]
    if n == 0 or Z.shape[1] == 0:
        raise ArtifactError(f"{path}: Z: expected a non-empty [n, d] array, got {list(Z.shape)}")
    check_array(path, "is_cls", d["is_cls"], "b", (n,))
    for k in ("image", "patch", "domain"):
        check_array(path, k, d[k], "iu", (n,))
    check_array(path, "row_ids", d["row_ids"], "U", (None,))
    check_array(path, "domains", d["domains"], "U", (None,))
    check_index(path, "image", d["image"], len(d["row_ids"]), "row_ids")
    check_index(path, "domain", d["domain"], len(d["domains"]), "domains")
    bad = d["is_cls"] != (d["patch"] < 0)
    if bad.any():
        raise ArtifactError(f"{path}: patch: expected -1 exactly on CLS rows, row {int(np.argmax(bad))} disagrees")
