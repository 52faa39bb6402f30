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

Optional, all three or none (files written before the leave-one-domain-out variant, or
from fewer than three domains, lack them; :attr:`AtomClasses.has_lodo` says which):

===================  =======  =========================================================
array                dtype    shape / meaning
===================  =======  =========================================================
``lodo_cv``          float64  [K, S] CV over every domain but s (NaN if inactive on them)
``lodo_threshold``   float64  [S] median of ``lodo_cv[:, s]`` over its finite entries (NaN if none)
``lodo_contentful``  bool     [K, S] the atom's class when domain s is left out
===================  =======  =========================================================

Stylistic = active and not contentful; the reader checks that ``contentful`` is exactly
``active & (cv < threshold)``, so a consumer can trust the three classes partition the atoms,
and the same of each left-out domain's column (active there = a positive rate on another domain).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from .npzio import artifact_path, check_array, first_bad_atom, read_npz, write_npz

FILENAME = "classes.npz"
#: the stage whose folder holds the file (evidence.artifacts.layout.stage_dir)
STAGE = "content_style"
_WHAT = "atom classes"
_KEYS = ("cv", "active", "contentful", "agreement", "rates", "threshold", "min_agreement", "n_resamples",
         "stats_split", "domains")
#: the leave-one-domain-out members, written together or not at all
_LODO_KEYS = ("lodo_cv", "lodo_threshold", "lodo_contentful")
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
    lodo_cv: np.ndarray | None = None
    lodo_threshold: np.ndarray | None = None
    lodo_contentful: np.ndarray | None = None

    @property
    def has_lodo(self) -> bool:
        """Whether the leave-one-domain-out classes are present."""
        return self.lodo_cv is not None

    @property
    def lodo_active(self) -> np.ndarray | None:
        """bool [K, S]: the atom is active on some domain other than s (None without the variant)."""
        return None if self.lodo_cv is None else np.isfinite(self.lodo_cv)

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

    def lodo_labels(self) -> np.ndarray | None:
        """str [K, S]: the atom's class name when domain s is left out (None without the variant)."""
        if self.lodo_contentful is None:
            return None
        return np.where(self.lodo_contentful, CONTENTFUL, np.where(self.lodo_active, STYLISTIC, INACTIVE))


def write_classes(where: str | Path, classes: AtomClasses) -> Path:
    """Validate ``classes`` and write them to ``where``: a stage directory (created if needed) or a ``.npz`` path."""
    path = artifact_path(where, FILENAME)
    given = [k for k in _LODO_KEYS if getattr(classes, k) is not None]
    if given and len(given) < len(_LODO_KEYS):
        raise ArtifactError(f"{path}: {', '.join(given)} given without "
                            f"{', '.join(k for k in _LODO_KEYS if k not in given)}; the leave-one-domain-out "
                            f"arrays go together")
    data = {k: np.asarray(getattr(classes, k)) for k in _KEYS + tuple(given)}
    _validate(path, data)
    for k, dt in (("cv", np.float64), ("agreement", np.float64), ("rates", np.float64),
                  ("threshold", np.float64), ("min_agreement", np.float64), ("n_resamples", np.int64),
                  ("lodo_cv", np.float64), ("lodo_threshold", np.float64)):
        if k in data:
            data[k] = data[k].astype(dt)
    write_npz(path, data)
    return path


def read_classes(where: str | Path) -> AtomClasses:
    """Read and check ``classes.npz`` (a stage directory or a ``.npz`` path); ArtifactError names the problem."""
    path = artifact_path(where, FILENAME)
    data = read_npz(path, _WHAT, _KEYS + _lodo_members(path), stage=STAGE)
    _validate(path, data)
    lodo = {}
    if "lodo_cv" in data:
        lodo = dict(lodo_cv=data["lodo_cv"].astype(np.float64),
                    lodo_threshold=data["lodo_threshold"].astype(np.float64),
                    lodo_contentful=data["lodo_contentful"])
    return AtomClasses(
        cv=data["cv"].astype(np.float64), active=data["active"], contentful=data["contentful"],
        agreement=data["agreement"].astype(np.float64), rates=data["rates"].astype(np.float64),
        threshold=float(data["threshold"]), min_agreement=float(data["min_agreement"]),
        n_resamples=int(data["n_resamples"]), stats_split=str(data["stats_split"]), domains=data["domains"],
        **lodo)


def _lodo_members(path: Path) -> tuple[str, ...]:
    """All leave-one-domain-out keys when the file holds any of them (so a partial set is reported
    missing by read_npz), none otherwise; an unreadable file is left to read_npz to report."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (OSError, zipfile.BadZipFile):
        return ()
    return _LODO_KEYS if any(f"{k}.npy" in names for k in _LODO_KEYS) else ()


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
    first_bad_atom(path, "active", active != (r.max(1) > 0), "expected True exactly where a rate is positive")
    first_bad_atom(path, "cv", np.isfinite(cv) != active, "expected a finite CV exactly on active atoms")
    with np.errstate(invalid="ignore"):
        first_bad_atom(path, "contentful", content != (active & (cv < thr)),
                       f"expected exactly the active atoms with cv < threshold ({thr:.6g})")
        first_bad_atom(path, "agreement", active & ~((agree >= 0) & (agree <= 1)),
                       "expected a share in [0, 1] on every active atom")
    first_bad_atom(path, "agreement", ~active & ~np.isnan(agree), "expected NaN on inactive atoms")
    if "lodo_cv" in d:
        _validate_lodo(path, d, K, S)


def _validate_lodo(path: Path, d: dict[str, np.ndarray], K: int, S: int) -> None:
    cv, thr, content = d["lodo_cv"], d["lodo_threshold"], d["lodo_contentful"]
    check_array(path, "lodo_cv", cv, "f", (K, S))
    check_array(path, "lodo_threshold", thr, "f", (S,))
    check_array(path, "lodo_contentful", content, "b", (K, S))
    r = d["rates"]
    # active without s = a positive rate on some other domain
    others = np.stack([np.delete(r, s, axis=1).max(1) > 0 for s in range(S)], axis=1) if S > 1 else \
        np.zeros((K, S), dtype=bool)
    active = np.isfinite(cv)
    for s in range(S):
        where = f"lodo_cv[:, {s}] (domain {str(d['domains'][s])!r} left out)"
        first_bad_atom(path, where, active[:, s] != others[:, s],
                       "expected a finite CV exactly on the atoms with a positive rate on another domain")
        if active[:, s].any() != bool(np.isfinite(thr[s])) or (np.isfinite(thr[s]) and thr[s] < 0):
            raise ArtifactError(f"{path}: lodo_threshold[{s}]: expected a CV >= 0 when an atom is active without "
                                f"domain {s}, NaN otherwise; got {float(thr[s])}")
        with np.errstate(invalid="ignore"):
            first_bad_atom(path, f"lodo_contentful[:, {s}]", content[:, s] != (active[:, s] & (cv[:, s] < thr[s])),
                           f"expected exactly the atoms active without domain {s} with lodo_cv < "
                           f"lodo_threshold ({float(thr[s]):.6g})")
