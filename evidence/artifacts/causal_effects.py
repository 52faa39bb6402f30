"""Per-atom causal effects of the ``ablation`` stage (``ablation_atoms.npz``): writer and checked reader.

Written by the ``ablation`` runner's per-atom item (:mod:`evidence.runners.ablation_atoms`),
read by the ``concepts`` runner. The measurement is described in docs/method.md,
"Reliance ablation": each measured atom is removed from every code, and scrubbed to
another domain's mean coefficient, and the change in keypoint error is its effect.

=====================  =======  ======================================================
array                  dtype    shape / meaning
=====================  =======  ======================================================
``atoms``              int64    [V] measured atoms: the top atoms by score, then controls
``random``             bool     [V] the atom is a random control atom
``scores``             float64  [K] the reliance score of every atom
``removal_effect``     float64  [V] change in mean keypoint error on removal, px
``removal_ci``         float64  [V, 2] its bootstrap interval, px
``removal_per_corner`` float64  [V, n_kp] change per keypoint, px
``removal_samples``    float64  [R, V] bootstrap draws of ``removal_effect``
``scrub_effect``       float64  [V] change on scrubbing, px (and ``scrub_ci``, ``scrub_per_corner``,
                                ``scrub_samples`` as for removal)
``scrub_values``       float64  [V, S] coefficient an atom is given in images of domain s
``scrub_reference``    int64    [V, S] the domain that coefficient comes from
=====================  =======  ======================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from .npzio import artifact_path, check_array, check_index, read_npz, write_npz

FILENAME = "ablation_atoms.npz"
#: the stage whose folder holds the file
STAGE = "ablation"
_WHAT = "per-atom causal effects"
_KEYS = ("atoms", "random", "scores", "removal_effect", "removal_ci", "removal_per_corner", "removal_samples",
         "scrub_effect", "scrub_ci", "scrub_per_corner", "scrub_samples", "scrub_values", "scrub_reference")
_FLOATS = ("scores", "removal_effect", "removal_ci", "removal_per_corner", "removal_samples", "scrub_effect",
           "scrub_ci", "scrub_per_corner", "scrub_samples", "scrub_values")


@dataclass(frozen=True)
class CausalEffectsFile:
    """The validated per-atom effects (arrays as in the module docstring)."""

    atoms: np.ndarray
    random: np.ndarray
    scores: np.ndarray
    removal_effect: np.ndarray
    removal_ci: np.ndarray
    removal_per_corner: np.ndarray
    removal_samples: np.ndarray
    scrub_effect: np.ndarray
    scrub_ci: np.ndarray
    scrub_per_corner: np.ndarray
    scrub_samples: np.ndarray
    scrub_values: np.ndarray
    scrub_reference: np.ndarray

    @property
    def n_atoms(self) -> int:
        """K, the dictionary size the scores cover."""
        return int(self.scores.shape[0])

    def top_by_effect(self, n: int) -> np.ndarray:
        """int64 [min(n, V)]: the measured atoms with the largest removal effect, largest first
        (ties by atom id; NaN effects last)."""
        eff = np.where(np.isfinite(self.removal_effect), self.removal_effect, -np.inf)
        order = np.lexsort((self.atoms, -eff))
        return self.atoms[order[:max(0, int(n))]]


def write_causal_effects(where: str | Path, effects: CausalEffectsFile) -> Path:
    """Validate ``effects`` and write them to ``where`` (a stage directory or a ``.npz`` path)."""
    path = artifact_path(where, FILENAME)
    data = {k: np.asarray(getattr(effects, k)) for k in _KEYS}
    _validate(path, data)
    for k in _FLOATS:
        data[k] = data[k].astype(np.float64)
    data["atoms"] = data["atoms"].astype(np.int64)
    data["scrub_reference"] = data["scrub_reference"].astype(np.int64)
    write_npz(path, data)
    return path


def read_causal_effects(where: str | Path) -> CausalEffectsFile:
    """Read and check ``ablation_atoms.npz`` (a stage directory or a ``.npz`` path); ArtifactError names
    the problem, and says so when the ablation stage ran without its per-atom item."""
    path = artifact_path(where, FILENAME)
    if not path.is_file() and path.parent.is_dir():
        raise ArtifactError(f"{path}: {_WHAT} not found: the ablation stage ran without its per-atom item "
                            f"(set ablation.n_causal_atoms >= 1 and re-run it)")
    data = read_npz(path, _WHAT, _KEYS, stage=STAGE)
    _validate(path, data)
    return CausalEffectsFile(**{k: (data[k].astype(np.float64) if k in _FLOATS else data[k]) for k in _KEYS})


def _validate(path: Path, d: dict[str, np.ndarray]) -> None:
    check_array(path, "scores", d["scores"], "f", (None,))
    K = d["scores"].shape[0]
    check_array(path, "atoms", d["atoms"], "iu", (None,))
    V = d["atoms"].shape[0]
    check_index(path, "atoms", d["atoms"], K, "atoms of the dictionary")
    if np.unique(d["atoms"]).size != V:
        raise ArtifactError(f"{path}: atoms: an atom is measured twice")
    check_array(path, "random", d["random"], "b", (V,))
    for part in ("removal", "scrub"):
        check_array(path, f"{part}_effect", d[f"{part}_effect"], "f", (V,))
        check_array(path, f"{part}_ci", d[f"{part}_ci"], "f", (V, 2))
        check_array(path, f"{part}_per_corner", d[f"{part}_per_corner"], "f", (V, None))
        check_array(path, f"{part}_samples", d[f"{part}_samples"], "f", (None, V))
    check_array(path, "scrub_values", d["scrub_values"], "f", (V, None))
    S = d["scrub_values"].shape[1]
    check_array(path, "scrub_reference", d["scrub_reference"], "iu", (V, S))
    ref = d["scrub_reference"]
    if ref.size and (ref.min() < -1 or ref.max() >= S):
        raise ArtifactError(f"{path}: scrub_reference: expected domain indices in -1..{S - 1}")
