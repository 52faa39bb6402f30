"""Scoring with a fitted out-of-model-scope monitor: support -> p_IMS, and which atoms failed to fire.

Pure numerics (arrays in, arrays out; no I/O). A monitor is the intercept ``b`` and
the weights ``beta`` of its *selected* atoms (``atoms``); atoms it did not select carry
no weight and are not part of it. The ``ooms`` runner scores its evaluation samples
with these functions and the exported monitor (``evidence monitor score``) uses them
too, so an exported monitor gives bit-identical scores on the same support.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit

from ..validation import AnalysisInputError


def _check_monitor(atoms, beta, n_atoms: int) -> tuple[np.ndarray, np.ndarray]:
    atoms = np.asarray(atoms)
    beta = np.asarray(beta, dtype=np.float64)
    if atoms.ndim != 1 or (atoms.size and atoms.dtype.kind not in "iu"):
        raise AnalysisInputError(f"atoms: expected a 1-D list of atom indices, got {atoms.dtype} {atoms.shape}")
    if beta.shape != atoms.shape:
        raise AnalysisInputError(f"beta: expected one weight per selected atom ({atoms.size}), got shape {beta.shape}")
    if atoms.size and (atoms.min() < 0 or atoms.max() >= n_atoms):
        raise AnalysisInputError(f"atoms: expected indices in [0, {n_atoms}), got range "
                                 f"[{int(atoms.min())}, {int(atoms.max())}]")
    if np.unique(atoms).size != atoms.size:
        raise AnalysisInputError("atoms: an atom is listed twice")
    if not np.isfinite(beta).all() or (beta < 0).any():
        raise AnalysisInputError("beta: expected finite weights >= 0 (the monitor's sign constraint)")
    return atoms.astype(np.int64), beta


def _check_support(support) -> np.ndarray:
    a = np.asarray(support)
    if a.ndim != 2 or a.dtype.kind not in "biu":
        raise AnalysisInputError(f"support: expected a binary bool / 0-1 array [n, K], got {a.dtype} {a.shape}")
    if a.dtype.kind != "b" and not np.isin(a, (0, 1)).all():
        raise AnalysisInputError("support: expected the binary support 0/1 of the codes")
    return a.astype(bool)


def support_from_codes(idx, val, n_atoms: int) -> np.ndarray:
    """Binary support bool [n, K]: ``a[i, j]`` is True where row ``i``'s code gives atom ``j`` a non-zero value.

    ``idx`` int [n, k], ``val`` float [n, k]: a sparse code as :func:`evidence.sparse.matching_pursuit`
    returns it (zeros pad merged repeats).
    """
    idx, val = np.asarray(idx), np.asarray(val)
    if idx.ndim != 2 or idx.shape != val.shape or idx.dtype.kind not in "iu":
        raise AnalysisInputError(f"idx, val: expected integer and float arrays of one shape [n, k], got "
                                 f"{idx.dtype} {idx.shape} and {val.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= n_atoms):
        raise AnalysisInputError(f"idx: expected atom indices in [0, {n_atoms})")
    a = np.zeros((idx.shape[0], int(n_atoms)), dtype=bool)
    nz = val != 0
    a[np.nonzero(nz)[0], idx[nz]] = True
    return a


def monitor_logit(support, atoms, beta, b: float) -> np.ndarray:
    """Logit [n] = ``b + sum_{j in atoms, a_j = 1} beta_j`` for the binary ``support`` [n, K].

    The sum runs over the selected atoms in the order given, in float64, so the runner and
    an exported monitor (same order) get the same bits.
    """
    a = _check_support(support)
    atoms, beta = _check_monitor(atoms, beta, a.shape[1])
    if not np.isfinite(b) or b > 0:
        raise AnalysisInputError(f"b: expected a finite intercept <= 0, got {b!r}")
    return float(b) + a[:, atoms].astype(np.float64) @ beta


def p_ims(support, atoms, beta, b: float) -> np.ndarray:
    """In-scope probability [n] = ``sigmoid(monitor_logit(...))`` (higher = more in scope)."""
    return expit(monitor_logit(support, atoms, beta, b))


def failed_atoms(support_row, atoms) -> np.ndarray:
    """The selected ``atoms`` (int [m], in monitor order) that did not fire in one sample's support [K]."""
    a = np.asarray(support_row)
    if a.ndim != 1:
        raise AnalysisInputError(f"support_row: expected one sample's support [K], got shape {a.shape}")
    atoms = np.asarray(atoms, dtype=np.int64)
    return atoms[~a.astype(bool)[atoms]]


def threshold_from_counts(values, counts, retention: float) -> float:
    """Threshold keeping ``retention`` of in-scope samples given their distinct scores and counts.

    ``values`` [m] distinct in-scope scores ascending, ``counts`` [m] how many samples
    had each. Same order-statistic rule as
    :func:`evidence.analysis.roc.detection_rate_at_retention`: the score at ascending
    position ``floor((1 - retention) * n)`` of the expanded sample.
    """
    from .roc import detection_rate_at_retention

    v = np.asarray(values, dtype=np.float64)
    c = np.asarray(counts)
    if v.ndim != 1 or v.shape != c.shape or v.size == 0 or c.dtype.kind not in "iu" or (c < 1).any():
        raise AnalysisInputError("values, counts: expected non-empty 1-D arrays of one length, counts >= 1")
    if (np.diff(v) <= 0).any():
        raise AnalysisInputError("values: expected distinct scores in ascending order")
    return detection_rate_at_retention(np.repeat(v, c), v[:1], retention).threshold
