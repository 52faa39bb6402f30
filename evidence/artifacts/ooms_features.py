"""The features of the out-of-model-scope monitor (``ooms_features.npz`` of the ``ooms`` stage).

One row per sample: the in-scope (BOGO, label 1) and the out-of-scope (inverse-BOGO,
label 0) crop of every test row that has both (docs/method.md, OOMS monitor). Written by
the ``ooms`` runner; read back by its tests and by anyone re-scoring an exported monitor
on the very samples the runner evaluated.

================  =======  ============================================================
array             dtype    shape / meaning
================  =======  ============================================================
``s``             float32  [n, d] pooled summary (alpha renormalised over non-cue patches)
``idx``           int32    [n, k] atom index of each matching-pursuit step of ``s``
``val``           float32  [n, k] its coefficient (0 where MP merged a repeated atom)
``label``         int8     [n] 1 = in scope (BOGO crop), 0 = out of scope (inverse crop)
``is_train``      bool     [n] in the fitting part of the 70/30 split (else evaluation)
``row``           int32    [n] index into ``row_ids`` (the two crops of a row share it)
``domain``        int16    [n] index into ``domains``
``entropy_score`` float64  [n] minus the mean soft-argmax entropy (nats) of the head
``row_ids``       str      [n_rows] dataset row id
``row_group``     int32    [n_rows] dependence group of each row (``ooms.group_by``): the
                           split and the bootstrap keep a group together
``domains``       str      [S] domain names
``n_atoms``       int64    scalar, K (the dictionary's atom count)
``split``         str      scalar, the dataset split the crops come from
``n_no_inverse``  int64    scalar, rows of ``split`` with a BOGO crop but no inverse crop
``n_no_bogo``     int64    scalar, rows of ``split`` with no valid BOGO crop
================  =======  ============================================================

The binary support ``a`` of a row (``a_j = 1`` where atom ``j`` has a non-zero
coefficient) is :meth:`OomsFeatures.support`; it is derived, not stored, so it can never
disagree with the codes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from .npzio import artifact_path, check_array, check_index, read_npz, write_npz

FILENAME = "ooms_features.npz"
_WHAT = "OOMS monitor features"
_KEYS = ("s", "idx", "val", "label", "is_train", "row", "domain", "entropy_score", "row_ids", "row_group",
         "domains", "n_atoms", "split", "n_no_inverse", "n_no_bogo")
_DTYPES = {"s": np.float32, "idx": np.int32, "val": np.float32, "label": np.int8, "is_train": np.bool_,
           "row": np.int32, "row_group": np.int32, "domain": np.int16, "entropy_score": np.float64, "n_atoms": np.int64,
           "n_no_inverse": np.int64, "n_no_bogo": np.int64}


@dataclass(frozen=True)
class OomsFeatures:
    """Validated monitor features (see the module docstring for the arrays)."""

    s: np.ndarray
    idx: np.ndarray
    val: np.ndarray
    label: np.ndarray
    is_train: np.ndarray
    row: np.ndarray
    domain: np.ndarray
    entropy_score: np.ndarray
    row_ids: np.ndarray
    row_group: np.ndarray
    domains: np.ndarray
    n_atoms: int
    split: str
    n_no_inverse: int
    n_no_bogo: int

    @property
    def n(self) -> int:
        return int(self.s.shape[0])

    @property
    def k(self) -> int:
        return int(self.idx.shape[1])

    def sample_group(self) -> np.ndarray:
        """Dependence group of every sample [n] (its row's group), for a cluster bootstrap."""
        return np.asarray(self.row_group)[np.asarray(self.row)]

    def support(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Binary support bool [n_rows, K] of the rows selected by ``mask`` (bool [n]; all rows if None)."""
        idx, val = (self.idx, self.val) if mask is None else (self.idx[mask], self.val[mask])
        a = np.zeros((idx.shape[0], int(self.n_atoms)), dtype=bool)
        rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
        nz = val.ravel() != 0
        a[rows[nz], idx.ravel()[nz]] = True
        return a


def write_features(where: str | Path, f: OomsFeatures) -> Path:
    """Validate ``f`` and write it to ``where`` (a stage directory or a ``.npz`` path); returns the path."""
    path = artifact_path(where, FILENAME)
    data = {k: np.asarray(getattr(f, k)) for k in _KEYS}
    _validate(path, data)
    for k, dt in _DTYPES.items():
        data[k] = data[k].astype(dt)
    write_npz(path, data)
    return path


def read_features(where: str | Path) -> OomsFeatures:
    """Read and check ``ooms_features.npz`` (a stage directory or the file); ArtifactError names the problem."""
    path = artifact_path(where, FILENAME)
    data = read_npz(path, _WHAT, _KEYS, stage="ooms")
    _validate(path, data)
    for k, dt in _DTYPES.items():
        data[k] = data[k].astype(dt)
    return OomsFeatures(**{**{k: data[k] for k in _KEYS}, "n_atoms": int(data["n_atoms"]),
                           "split": str(data["split"]), "n_no_inverse": int(data["n_no_inverse"]),
                           "n_no_bogo": int(data["n_no_bogo"])})


def _validate(path: Path, d: dict[str, np.ndarray]) -> None:
    s = d["s"]
    check_array(path, "s", s, "f", (None, None), finite=True)
    n = s.shape[0]
    if n == 0 or s.shape[1] == 0:
        raise ArtifactError(f"{path}: s: expected a non-empty [n, d] array, got {list(s.shape)}")
    check_array(path, "idx", d["idx"], "iu", (n, None))
    k = d["idx"].shape[1]
    if k == 0:
        raise ArtifactError(f"{path}: idx: expected at least one code entry per row, got shape [{n}, 0]")
    check_array(path, "val", d["val"], "f", (n, k), finite=True)
    check_array(path, "label", d["label"], "iub", (n,))
    check_array(path, "is_train", d["is_train"], "b", (n,))
    for key in ("row", "domain"):
        check_array(path, key, d[key], "iu", (n,))
    check_array(path, "entropy_score", d["entropy_score"], "f", (n,), finite=True)
    check_array(path, "row_ids", d["row_ids"], "U", (None,))
    check_array(path, "row_group", d["row_group"], "iu", (len(d["row_ids"]),))
    check_array(path, "domains", d["domains"], "U", (None,))
    check_array(path, "split", d["split"], "U", ())
    for key in ("n_atoms", "n_no_inverse", "n_no_bogo"):
        check_array(path, key, d[key], "iu", ())
    K = int(d["n_atoms"])
    if K < 1 or int(d["n_no_inverse"]) < 0 or int(d["n_no_bogo"]) < 0:
        raise ArtifactError(f"{path}: n_atoms >= 1, n_no_inverse >= 0 and n_no_bogo >= 0 expected, got "
                            f"{K}, {int(d['n_no_inverse'])}, {int(d['n_no_bogo'])}")
    check_index(path, "idx", d["idx"], K, "atoms")
    check_index(path, "row", d["row"], len(d["row_ids"]), "row_ids")
    check_index(path, "domain", d["domain"], len(d["domains"]), "domains")
    if not np.isin(d["label"], (0, 1)).all():
        raise ArtifactError(f"{path}: label: expected 0 (out of scope) or 1 (in scope) only")
    # each row contributes one crop of each label, both on the same side of the split
    y = d["label"].astype(bool)
    rows = np.asarray(d["row"])
    pos, neg = np.bincount(rows[y], minlength=len(d["row_ids"])), np.bincount(rows[~y], minlength=len(d["row_ids"]))
    bad = (pos != 1) | (neg != 1)
    if bad.any():
        j = int(np.argmax(bad))
        raise ArtifactError(f"{path}: row: expected one in-scope and one out-of-scope sample per row id, row "
                            f"{j} ({d['row_ids'][j]}) has {int(pos[j])} and {int(neg[j])}")
    train_of_row = np.zeros(len(d["row_ids"]), dtype=int)
    np.add.at(train_of_row, rows, np.asarray(d["is_train"], dtype=int))
    split_row = (train_of_row != 0) & (train_of_row != 2)
    if split_row.any():
        j = int(np.argmax(split_row))
        raise ArtifactError(f"{path}: is_train: the two crops of row {j} ({d['row_ids'][j]}) are on different "
                            f"sides of the split")
    # a dependence group lies wholly on one side, so the evaluation is out of sample for it
    row_train = train_of_row == 2
    grp = np.asarray(d["row_group"])
    mixed = [g for g in np.unique(grp) if 0 < row_train[grp == g].sum() < (grp == g).sum()]
    if mixed:
        raise ArtifactError(f"{path}: row_group: group {int(mixed[0])} has rows on both sides of the split "
                            f"({len(mixed)} such group(s))")
