"""The K-SVD dictionary of the ``ksvd`` stage: writer and checked reader.

``dictionary.npy``: float32 [d, K], one unit-norm atom per column.
``holdout_images.npy``: int64 [m], pool image ids (``pool.image``) held out of the fit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from ..fsutil import atomic_path
from .npzio import check_array, check_npy_file

FILENAME = "dictionary.npy"
#: the stage whose folder holds the file (evidence.artifacts.layout.stage_dir)
STAGE = "ksvd"
HOLDOUT = "holdout_images.npy"
#: how far from 1 an atom norm may be (float32 round-off of a normalised column)
NORM_TOL = 1e-3


def _save_npy(path: Path, a: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, a, allow_pickle=False)


def write_dictionary(stage_dir: str | Path, D: np.ndarray, holdout_images: np.ndarray) -> Path:
    """Write ``D`` [d, K] (float32, unit columns) and the held-out image ids into ``stage_dir``."""
    stage_dir = Path(stage_dir)
    D = np.asarray(D, dtype=np.float32)
    _check_D(stage_dir / FILENAME, D)
    _save_npy(stage_dir / FILENAME, D)
    _save_npy(stage_dir / HOLDOUT, np.asarray(holdout_images, dtype=np.int64))
    return stage_dir / FILENAME


def read_dictionary(where: str | Path) -> np.ndarray:
    """The dictionary ``D`` [d, K] float32 from a ``ksvd`` stage directory (or the file)."""
    p = Path(where)
    path = p / FILENAME if p.is_dir() else p
    D = _load_npy(path, "the K-SVD dictionary")
    _check_D(path, D)
    return np.ascontiguousarray(D, dtype=np.float32)


def _load_npy(path: Path, what: str) -> np.ndarray:
    if not path.is_file():
        raise ArtifactError(f"{path}: {what} not found (did the ksvd stage run?)")
    check_npy_file(path, what)  # its header against its size, before anything is allocated
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise ArtifactError(f"{path}: cannot read {what} as .npy (truncated or corrupt?): {e}") from None


def _check_D(path: Path, D: np.ndarray) -> None:
    if not isinstance(D, np.ndarray):
        raise ArtifactError(f"{path}: expected a [d, K] array")
    check_array(path, "dictionary", D, "f", (None, None), finite=True)
    if D.shape[0] == 0 or D.shape[1] == 0:
        raise ArtifactError(f"{path}: dictionary: expected a non-empty [d, K] array, got {list(D.shape)}")
    norms = np.linalg.norm(D.astype(np.float64), axis=0)
    bad = np.abs(norms - 1) > NORM_TOL
    if bad.any():
        j = int(np.argmax(bad))
        raise ArtifactError(f"{path}: dictionary: expected unit-norm atoms (columns), atom {j} has norm "
                            f"{norms[j]:.6g} ({int(bad.sum())} atom(s) off by more than {NORM_TOL})")
