"""The content / style class of every atom (``classes.npz`` of the ``content_style`` stage).

Written by the ``content_style`` runner, read by the ``reliance``, ``gallery`` and
``ooms`` runners. The split itself is described in docs/method.md, "Content vs style":
an active atom is contentful iff its CV across domains is strictly below the median CV
of the active atoms.

=================  =======  ===========================================================
array              dtype    shape / meaning
=================  =======  ===========================================================
``cv``             float64  [K] CV of the atom's activation rates across domains (NaN if inactive)
``active``         bool     [K] the atom is used by at least one token of ``stats_split``
``contentful``     bool     [K] active and ``cv < threshold``
``agreement``      float64  [K] share of bootstrap resamples keeping the atom's class (NaN if inactive)
``rates``          float64  [K, S] activation rate of atom j on domain s
``threshold``      float64  scalar, the median CV over the active atoms
``min_agreement``  float64  scalar, the agreement level an atom needs to count as stable
``n_resamples``    int64    scalar, bootstrap resamples behind ``agreement``
``stats_split``    str      scalar, the split the rates are measured on
``domains``        str      [S] domain names (columns of ``rates``)
=================  =======  ===========================================================

Stylistic = active and not contentful; the reader checks that ``contentful`` is exactly
``active & (cv < threshold)``, so a consumer can trust the three classes partition the atoms.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from .npzio import artifact_path, check_array, read_npz, write_npz

FILENAME = "classes.npz"
#: the stage whose folder holds the file (evidence.artifacts.layout.stage_dir)
STAGE = "content_style"
_WHAT = "atom classes"
_KEYS = ("cv", "active", "contentful", "agreement", "rates", "threshold", "min_agreement", "n_resamples",
         "stats_split", "domains")
#: class names, in the order :meth:`AtomClasses.labels` uses
CONTENTFUL, STYLISTIC, INACTIVE = "contentful", "stylistic", "inactive"


@dataclass(frozen=True)
class AtomClasses:
    """A validated content / style split (see the module docstring for the arrays)."""

    cv: np.ndarray
    active: np.ndarray
    contentful: np.ndarray
    agreement: np.ndarray
    rates: np.ndarray
    threshold: float
    min_agreement: float
    n_resamples: int
    stats_split: str
    domains: np.ndarray

    @property
    def n_atoms(self) -> int:
        return int(self.cv.shape[0])

    @property
    def stylistic(self) -> np.ndarray:
        """bool [K]: active atoms that are not contentful."""
        return self.active & ~self.contentful

    @property
    def inactive(self) -> np.ndarray:
        """bool [K]: atoms no token of ``stats_split`` uses (neither class)."""
        return ~self.active

    @property
    def stable(self) -> np.ndarray:
        """bool [K]: active atoms whose bootstrap agreement reaches ``min_agreement``."""
        with np.errstate(invalid="ignore"):
            return self.active & (self.agreement >= self.min_agreement)

    def labels(self) -> np.ndarray:
        """str [K]: "contentful", "stylistic" or "inactive" per atom."""
        return np.where(self.contentful, CONTENTFUL, np.where(self.active, STYLISTIC, INACTIVE))


def write_classes(where: str | Path, classes: AtomClasses) -> Path:
    """Validate ``classes`` and write them to ``where``: a stage directory (created if needed) or a ``.npz`` path."""
    path = artifact_path(where, FILENAME)
    data = {k: np.asarray(getattr(classes, k)) for k in _KEYS}
    _validate(path, data)
    for k, dt in (("cv", np.float64), ("agreement", np.float64), ("rates", np.float64),
                  ("threshold", np.float64), ("min_agreement", np.float64), ("n_resamples", np.int64)):
        data[k] = data[k].astype(dt)
    write_npz(path, data)
    return path


def read_classes(where: str | Path) -> AtomClasses:
    """Read and check ``classes.npz`` (a stage directory or a ``.npz`` path); ArtifactError names the problem."""
    path = artifact_path(where, FILENAME)
    data = read_npz(path, _WHAT, _KEYS, stage=STAGE)
    _validate(path, data)
    return AtomClasses(
        cv=data["cv"].astype(np.float64), active=data["active"], contentful=data["contentful"],
        agreement=data["agreement"].astype(np.float64), rates=data["rates"].astype(np.float64),
        threshold=float(data["threshold"]), min_agreement=float(data["min_agreement"]),
        n_resamples=int(data["n_resamples"]), stats_split=str(data["stats_split"]), domains=data["domains"])


def _validate(path: Path, d: dict[str, np.ndarray]) -> None:
    cv = d["cv"]
    check_array(path, "cv", cv, "f", (None,))
    K = cv.shape[0]
    if K == 0:
        raise ArtifactError(f"{path}: cv: expected one value per atom, got an empty array")
    check_array(path, "domains", d["domains"], "U", (None,))
    S = d["domains"].shape[0]
    check_array(path, "rates", d["rates"], "f", (K, S), finite=True)
    for k in ("active", "contentful"):
        check_array(path, k, d[k], "b", (K,))
    check_array(path, "agreement", d["agreement"], "f", (K,))
    for k in ("threshold", "min_agreement"):
        check_array(path, k, d[k], "f", (), finite=True)
    check_array(path, "n_resamples", d["n_resamples"], "iu", ())
    check_array(path, "stats_split", d["stats_split"], "U", ())
    active, content, agree = d["active"], d["contentful"], d["agreement"]
    thr = float(d["threshold"])
    r = d["rates"]
    if (r < 0).any() or (r > 1).any():
        raise ArtifactError(f"{path}: rates: expected activation rates in [0, 1]")
    if thr < 0 or not 0 < float(d["min_agreement"]) <= 1 or int(d["n_resamples"]) < 1:
        raise ArtifactError(f"{path}: threshold >= 0, min_agreement in (0, 1] and n_resamples >= 1 expected, got "
                            f"{thr}, {float(d['min_agreement'])}, {int(d['n_resamples'])}")
    _first_bad(path, "active", active != (r.max(1) > 0), "expected True exactly where a rate is positive")
    _first_bad(path, "cv", np.isfinite(cv) != active, "expected a finite CV exactly on active atoms")
    with np.errstate(invalid="ignore"):
        _first_bad(path, "contentful", content != (active & (cv < thr)),
                   f"expected exactly the active atoms with cv < threshold ({thr:.6g})")
        _first_bad(path, "agreement", active & ~((agree >= 0) & (agree <= 1)),
                   "expected a share in [0, 1] on every active atom")
    _first_bad(path, "agreement", ~active & ~np.isnan(agree), "expected NaN on inactive atoms")


def _first_bad(path: Path, name: str, bad: np.ndarray, what: str) -> None:
    if bad.any():
        j = int(np.argmax(bad))
        raise ArtifactError(f"{path}: {name}: {what}; atom {j} disagrees ({int(bad.sum())} atom(s) in all)")
