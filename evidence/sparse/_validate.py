"""Input checks shared by the sparse engine (clear messages naming the argument)."""

from __future__ import annotations

import numbers

import numpy as np

from ..errors import UserError


class SparseInputError(UserError, ValueError):
    """Bad input to the sparse engine.

    Subclasses both :class:`evidence.errors.UserError` (the CLI maps it to exit code 2)
    and :class:`ValueError` (what scikit-learn style callers expect).
    """


def as_float_matrix(x, name: str, *, n_cols: int | None = None, cols_name: str = "d",
                    dtype=None, allow_empty: bool = False) -> np.ndarray:
    """``x`` as a C-contiguous 2-D float array, checked for shape and finiteness.

    ``dtype`` None keeps float32/float64 as given and turns integer input into float32;
    otherwise the result is cast to ``dtype``. Raises :class:`SparseInputError` naming
    ``name``, the shape expected and, for non-finite entries, the first bad row/column.
    """
    if isinstance(x, (list, tuple)):
        x = np.asarray(x)
    if not isinstance(x, np.ndarray):
        raise SparseInputError(f"{name}: expected a 2-D numpy array, got {type(x).__name__}")
    if x.ndim != 2:
        raise SparseInputError(f"{name}: expected a 2-D array [n, {cols_name}], got shape {x.shape}")
    if x.dtype.kind not in "fiu":
        raise SparseInputError(f"{name}: expected a real numeric array, got dtype {x.dtype}")
    if dtype is None:
        dtype = x.dtype if x.dtype in (np.float32, np.float64) else np.float32
    if n_cols is not None and x.shape[1] != n_cols:
        raise SparseInputError(
            f"{name}: expected shape [n, {cols_name}={n_cols}], got {x.shape}")
    if x.shape[0] == 0 and not allow_empty:
        raise SparseInputError(f"{name}: expected at least one row, got shape {x.shape}")
    if x.shape[1] == 0:
        raise SparseInputError(f"{name}: expected at least one column, got shape {x.shape}")
    out = np.ascontiguousarray(x, dtype=dtype)
    check_finite(out, name)
    return out


def check_finite(x: np.ndarray, name: str) -> None:
    """Raise :class:`SparseInputError` if ``x`` holds NaN/inf, naming the first bad entry."""
    if x.dtype.kind == "f":
        # np.isfinite over a huge array allocates a bool copy; sum() first is one pass, no copy
        total = x.sum(dtype=np.float64) if x.size else 0.0
        if not np.isfinite(total):
            bad = ~np.isfinite(x)
            if bad.any():
                where = np.argwhere(bad)[0]
                loc = ", ".join(f"{a}={int(b)}" for a, b in zip(("row", "column"), where))
                raise SparseInputError(
                    f"{name}: contains {int(bad.sum())} non-finite value(s) (NaN or inf), first at {loc}")


def check_int(value, name: str, *, min_value: int | None = None, max_value: int | None = None) -> int:
    """``value`` as an int within bounds, else :class:`SparseInputError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SparseInputError(f"{name}: expected an integer, got {value!r}")
    value = int(value)
    if min_value is not None and value < min_value:
        raise SparseInputError(f"{name}: expected an integer >= {min_value}, got {value}")
    if max_value is not None and value > max_value:
        raise SparseInputError(f"{name}: expected an integer <= {max_value}, got {value}")
    return value


def as_dictionary(D, name: str = "D", *, n_features: int | None = None, dtype=None) -> np.ndarray:
    """Dictionary ``D`` [d, K] checked: 2-D, finite, unit-norm columns (tolerance 1e-3)."""
    D = as_float_matrix(D, name, n_cols=None, dtype=dtype)
    if n_features is not None and D.shape[0] != n_features:
        raise SparseInputError(
            f"{name}: expected shape [d={n_features}, K] (atoms are columns), got {D.shape}")
    norms = np.sqrt(np.einsum("ij,ij->j", D, D, dtype=np.float64))
    bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-3)
    if bad.size:
        raise SparseInputError(
            f"{name}: atoms (columns) must have unit L2 norm; column {int(bad[0])} has norm "
            f"{norms[bad[0]]:.6g} ({bad.size} column(s) off by more than 1e-3)")
    return D
