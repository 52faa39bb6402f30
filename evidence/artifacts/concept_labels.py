"""Concept labels of the atoms (``atom_concepts.npz`` of the ``concepts`` stage): writer and checked reader.

Written by the ``concepts`` runner (:mod:`evidence.runners.concepts`). The measurement
is described in docs/method.md, "Concept labels": the IoU of the tokens where an atom
fires with the tokens that show a concept, each atom's best concept, and whether that
IoU reaches ``min_iou`` (the atom is *grounded* in it).

=================  =======  ===========================================================
array              dtype    shape / meaning
=================  =======  ===========================================================
``names``          str      [C] concept names, then the groups (unions of concepts)
``family``         str      [C] runway | background | style | artifact
``presence``       float64  [C] patch fraction from which a concept counts as present
                            (NaN for a group: present where a member is)
``n_present``      int64    [C] tokens that show the concept
``n_fires``        int64    [K] tokens where the atom fires (x_j != 0)
``iou``            float64  [K, C] IoU of atom j's tokens with concept c's tokens
``best``           int64    [K] column of the largest IoU (-1: the atom overlaps nothing)
``best_iou``       float64  [K] that IoU (0 where best is -1)
``best_iou_ci``    float64  [K, 2] bootstrap interval of the best IoU
``best_agreement`` float64  [K] share of resamples with the same best concept (NaN where best is -1)
``precision``      float64  [K] share of the atom's tokens that show its best concept (NaN: never fires)
``grounded``       bool     [K] best >= 0 and best_iou >= min_iou
``min_iou``        float64  scalar, the grounding level
``n_resamples``    int64    scalar, bootstrap resamples behind the intervals
``split``          str      scalar, the split of the tokens
``n_tokens``       int64    scalar, tokens (non-cue patches) the IoUs are over
=================  =======  ===========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from .npzio import artifact_path, check_array, first_bad_atom, read_npz, write_npz

FILENAME = "atom_concepts.npz"
#: the stage whose folder holds the file
STAGE = "concepts"
_WHAT = "atom concept labels"
_KEYS = ("names", "family", "presence", "n_present", "n_fires", "iou", "best", "best_iou", "best_iou_ci",
         "best_agreement", "precision", "grounded", "min_iou", "n_resamples", "split", "n_tokens")
FAMILIES = ("runway", "background", "style", "artifact")


@dataclass(frozen=True)
class ConceptLabels:
    """Validated concept labels of every atom (see the module docstring for the arrays)."""

    names: np.ndarray
    family: np.ndarray
    presence: np.ndarray
    n_present: np.ndarray
    n_fires: np.ndarray
    iou: np.ndarray
    best: np.ndarray
    best_iou: np.ndarray
    best_iou_ci: np.ndarray
    best_agreement: np.ndarray
    precision: np.ndarray
    grounded: np.ndarray
    min_iou: float
    n_resamples: int
    split: str
    n_tokens: int

    @property
    def n_atoms(self) -> int:
        return int(self.iou.shape[0])

    def concept_of(self, j: int) -> str | None:
        """Atom ``j``'s best concept name when it is grounded, else None."""
        return str(self.names[self.best[j]]) if bool(self.grounded[j]) else None

    def family_of(self, j: int) -> str | None:
        """The family of atom ``j``'s grounded concept, else None."""
        return str(self.family[self.best[j]]) if bool(self.grounded[j]) else None


def write_concept_labels(where: str | Path, labels: ConceptLabels) -> Path:
    """Validate ``labels`` and write them to ``where`` (a stage directory or a ``.npz`` path)."""
    path = artifact_path(where, FILENAME)
    data = {k: np.asarray(getattr(labels, k)) for k in _KEYS}
    _validate(path, data)
    for k in ("presence", "iou", "best_iou", "best_iou_ci", "best_agreement", "precision", "min_iou"):
        data[k] = data[k].astype(np.float64)
    for k in ("n_present", "n_fires", "best", "n_resamples", "n_tokens"):
        data[k] = data[k].astype(np.int64)
    write_npz(path, data)
    return path


def read_concept_labels(where: str | Path) -> ConceptLabels:
    """Read and check ``atom_concepts.npz`` (a stage directory or the file); ArtifactError names the problem."""
    path = artifact_path(where, FILENAME)
    d = read_npz(path, _WHAT, _KEYS, stage=STAGE)
    _validate(path, d)
    return ConceptLabels(**{**d, "min_iou": float(d["min_iou"]), "n_resamples": int(d["n_resamples"]),
                            "split": str(d["split"]), "n_tokens": int(d["n_tokens"])})


def _validate(path: Path, d: dict[str, np.ndarray]) -> None:
    names = d["names"]
    check_array(path, "names", names, "U", (None,))
    C = names.shape[0]
    if C == 0 or len(set(names.tolist())) != C or any(not str(n) for n in names):
        raise ArtifactError(f"{path}: names: expected distinct non-empty concept names, got {names.tolist()}")
    check_array(path, "family", d["family"], "U", (C,))
    bad = [str(f) for f in d["family"] if f not in FAMILIES]
    if bad:
        raise ArtifactError(f"{path}: family: expected one of {', '.join(FAMILIES)}, got {bad[0]!r}")
    for k in ("min_iou",):
        check_array(path, k, d[k], "f", (), finite=True)
    for k in ("n_resamples", "n_tokens"):
        check_array(path, k, d[k], "iu", ())
    check_array(path, "split", d["split"], "U", ())
    min_iou, n_tok = float(d["min_iou"]), int(d["n_tokens"])
    if not 0 < min_iou <= 1 or n_tok < 1 or int(d["n_resamples"]) < 1:
        raise ArtifactError(f"{path}: expected min_iou in (0, 1], n_tokens >= 1 and n_resamples >= 1, got "
                            f"{min_iou}, {n_tok}, {int(d['n_resamples'])}")
    pres = d["presence"]
    check_array(path, "presence", pres, "f", (C,))
    with np.errstate(invalid="ignore"):
        if not (np.isnan(pres) | ((pres > 0) & (pres <= 1))).all():
            raise ArtifactError(f"{path}: presence: expected patch fractions in (0, 1] (NaN for a group)")
    check_array(path, "n_present", d["n_present"], "iu", (C,))
    if (d["n_present"] < 0).any() or (d["n_present"] > n_tok).any():
        raise ArtifactError(f"{path}: n_present: expected token counts in [0, n_tokens = {n_tok}]")
    iou = d["iou"]
    check_array(path, "iou", iou, "f", (None, C), finite=True)
    K = iou.shape[0]
    if K == 0 or (iou < 0).any() or (iou > 1).any():
        raise ArtifactError(f"{path}: iou: expected one row per atom with values in [0, 1]")
    check_array(path, "n_fires", d["n_fires"], "iu", (K,))
    if (d["n_fires"] < 0).any() or (d["n_fires"] > n_tok).any():
        raise ArtifactError(f"{path}: n_fires: expected token counts in [0, n_tokens = {n_tok}]")
    best, best_iou = d["best"], d["best_iou"]
    check_array(path, "best", best, "iu", (K,))
    check_array(path, "best_iou", best_iou, "f", (K,), finite=True)
    if best.size and (int(best.min()) < -1 or int(best.max()) >= C):
        raise ArtifactError(f"{path}: best: expected columns -1..{C - 1}")
    rows = np.arange(K)
    want = np.where(best >= 0, iou[rows, np.maximum(best, 0)], 0.0)
    first_bad_atom(path, "best_iou", best_iou != want, "expected the IoU of the best column (0 where best is -1)")
    first_bad_atom(path, "best", (best >= 0) != (iou.max(axis=1) > 0), "expected -1 exactly where every IoU is 0")
    first_bad_atom(path, "best", best_iou < iou.max(axis=1), "expected the column of the largest IoU")
    ci = d["best_iou_ci"]
    check_array(path, "best_iou_ci", ci, "f", (K, 2), finite=True)
    if (ci < 0).any() or (ci > 1).any() or (ci[:, 0] > ci[:, 1]).any():
        raise ArtifactError(f"{path}: best_iou_ci: expected intervals low <= high within [0, 1]")
    for k in ("best_agreement", "precision"):
        check_array(path, k, d[k], "f", (K,))
        with np.errstate(invalid="ignore"):
            first_bad_atom(path, k, ~(np.isnan(d[k]) | ((d[k] >= 0) & (d[k] <= 1))),
                           "expected a share in [0, 1] or NaN")
    first_bad_atom(path, "best_agreement", np.isnan(d["best_agreement"]) != (best < 0),
                   "expected NaN exactly where the atom has no best concept")
    first_bad_atom(path, "precision", np.isnan(d["precision"]) != (d["n_fires"] == 0),
                   "expected NaN exactly where the atom never fires")
    first_bad_atom(path, "best", (best >= 0) & (d["n_fires"] == 0), "expected -1 where the atom never fires")
    check_array(path, "grounded", d["grounded"], "b", (K,))
    first_bad_atom(path, "grounded", d["grounded"] != ((best >= 0) & (best_iou >= min_iou)),
                   f"expected True exactly where best_iou >= min_iou ({min_iou:g})")
