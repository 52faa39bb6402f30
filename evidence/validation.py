"""Argument and array checks shared by every layer, with messages that name the argument.

Two parts, after scikit-learn's ``utils/validation.py`` and ``utils/_param_validation.py``:

* constraint objects (:class:`Interval`, :class:`Options`) and the one entry point that
  applies them, :func:`validate_params`: each bad value becomes one error naming the
  parameter, what it must be and what it was;
* :class:`Checks`, the array and argument checks (real arrays, float matrices, binary
  labels, unit-norm dictionaries, per-image tables, integers, fractions, finiteness)
  bound to the error class of the layer that calls them. The numerics packages use
  :data:`SPARSE` (raising :class:`SparseInputError`) and :data:`ANALYSIS` (raising
  :class:`AnalysisInputError`); the artifact readers bind :class:`evidence.errors.ArtifactError`.

Every error raised here is a :class:`evidence.errors.UserError` (the CLI exits 2), and the
layer errors are also :class:`ValueError` (what numeric callers expect). This module is a
leaf beside :mod:`evidence.errors`: it imports nothing else of ``evidence``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import UserError


class ValidationError(UserError, ValueError):
    """A bad argument to a numerics function; the message names it and what was expected."""


class SparseInputError(ValidationError):
    """Bad input to the sparse engine (:mod:`evidence.sparse`)."""


class AnalysisInputError(ValidationError):
    """Bad input to an analysis function (:mod:`evidence.analysis`)."""


# ----------------------------------------------------------------------------- constraints


class Violation(Exception):
    """A value fails a constraint; the message says what was expected and what was given
    (:func:`validate_params` puts the parameter name in front)."""


class Constraint:
    """A rule one parameter value must satisfy."""

    def describe(self) -> str:
        """What a valid value is, as a phrase ("an integer >= 1")."""
        raise NotImplementedError

    def validate(self, value: Any) -> Any:
        """``value`` in canonical form (e.g. a numpy integer as ``int``); :class:`Violation` if invalid."""
        raise NotImplementedError


class Interval(Constraint):
    """A number of type ``kind`` (``int`` or ``float``) between ``low`` and ``high`` (None: unbounded).

    ``closed`` says which ends belong to the interval: "both" (default), "left", "right"
    or "neither". ``int`` accepts any integral number but no bool; ``float`` accepts any
    finite real number but no bool. The value comes back as ``int`` or ``float``.
    """

    def __init__(self, kind: type, low: float | None, high: float | None, *, closed: str = "both") -> None:
        if kind not in (int, float):
            raise TypeError(f"Interval: kind must be int or float, got {kind!r}")
        if closed not in ("both", "left", "right", "neither"):
            raise ValueError(f"Interval: closed must be 'both', 'left', 'right' or 'neither', got {closed!r}")
        self.kind, self.low, self.high, self.closed = kind, low, high, closed

    @property
    def _low_closed(self) -> bool:
        return self.closed in ("both", "left")

    @property
    def _high_closed(self) -> bool:
        return self.closed in ("both", "right")

    def _noun(self) -> str:
        return "an integer" if self.kind is int else "a number"

    def _range(self) -> str:
        return (f"{'[' if self._low_closed else '('}{self.low}, "
                f"{self.high}{']' if self._high_closed else ')'}")

    def describe(self) -> str:
        if self.low is not None and self.high is not None:
            return f"{self._noun()} in {self._range()}"
        if self.low is not None:
            return f"{self._noun()} {'>=' if self._low_closed else '>'} {self.low}"
        if self.high is not None:
            return f"{self._noun()} {'<=' if self._high_closed else '<'} {self.high}"
        return "an integer" if self.kind is int else "a finite number"

    def validate(self, value: Any) -> int | float:
        if self.kind is int:
            ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        else:
            ok = (isinstance(value, numbers.Real) and not isinstance(value, bool)
                  and math.isfinite(value))
        if not ok:
            raise Violation(f"expected {self.describe()}, got {value!r}")
        v = self.kind(value)
        # the bound that is broken, then the whole range when both ends are bounded
        side = None
        if self.low is not None and (v < self.low or (v == self.low and not self._low_closed)):
            side = f"{'>=' if self._low_closed else '>'} {self.low}"
        elif self.high is not None and (v > self.high or (v == self.high and not self._high_closed)):
            side = f"{'<=' if self._high_closed else '<'} {self.high}"
        if side is not None:
            both = f" (range {self._range()})" if self.low is not None and self.high is not None else ""
            raise Violation(f"expected {self._noun()} {side}, got {v}{both}")
        return v


class Options(Constraint):
    """One of the given values (compared with ``==``; listed in the given order in messages)."""

    def __init__(self, values: Sequence[Any] | set | frozenset) -> None:
        if isinstance(values, (set, frozenset)):
            values = sorted(values, key=repr)
        self.values = tuple(values)
        if not self.values:
            raise ValueError("Options: expected at least one allowed value")

    def describe(self) -> str:
        return "one of " + ", ".join(map(repr, self.values))

    def validate(self, value: Any) -> Any:
        try:
            ok = value in self.values
        except (TypeError, ValueError):  # e.g. an array, whose == gives no single truth value
            ok = False
        if not ok:
            raise Violation(f"expected {self.describe()}, got {value!r}")
        return value


def validate_params(constraints: Mapping[str, Constraint], params: Mapping[str, Any], *,
                    error: type[Exception] = ValidationError) -> dict[str, Any]:
    """Check ``params[name]`` against ``constraints[name]`` for every constrained name, in order.

    Returns name -> the value in canonical form (only the constrained names). The first
    bad value raises ``error("<name>: expected ..., got ...")``. Names without a
    constraint are not looked at; a constrained name missing from ``params`` is a
    programming error (KeyError).
    """
    out: dict[str, Any] = {}
    for name, constraint in constraints.items():
        try:
            out[name] = constraint.validate(params[name])
        except Violation as e:
            raise error(f"{name}: {e}") from None
    return out


# ----------------------------------------------------------------------------- arrays


def non_finite(x: np.ndarray) -> tuple[int, tuple[int, ...]] | None:
    """``(count, index of the first)`` of the NaN/inf entries of a float array, or None if there are none.

    Arrays of other dtypes have none. The common all-finite case costs one summing pass
    and no temporary (a bool mask of a paper-scale token pool is gigabytes).
    """
    if x.dtype.kind != "f" or x.size == 0:
        return None
    with np.errstate(over="ignore", invalid="ignore"):  # inf - inf in the sum is the case looked for
        if np.isfinite(x.sum(dtype=np.float64)):
            return None
    bad = ~np.isfinite(x)
    if not bad.any():  # the sum overflowed; every entry is finite
        return None
    return int(bad.sum()), tuple(int(i) for i in np.argwhere(bad)[0])


def _position(index: tuple[int, ...]) -> str:
    if len(index) == 2:
        return f"row={index[0]}, column={index[1]}"
    if len(index) == 1:
        return f"index {index[0]}"
    return f"index {index}"


_DTYPE_KIND_NAMES = {"f": "float", "i": "int", "u": "unsigned int", "b": "bool", "U": "string"}


class Checks:
    """The argument and array checks, raising ``error`` (a :class:`evidence.errors.UserError` subclass).

    One instance per layer (:data:`SPARSE`, :data:`ANALYSIS`, an artifact reader's own),
    so a caller catching its layer's error catches every check of that layer.
    """

    def __init__(self, error: type[Exception]) -> None:
        self.error = error

    def __repr__(self) -> str:
        return f"Checks({self.error.__name__})"

    # -------------------------------------------------------------- scalars
    def params(self, constraints: Mapping[str, Constraint], params: Mapping[str, Any]) -> dict[str, Any]:
        """:func:`validate_params` raising this layer's error."""
        return validate_params(constraints, params, error=self.error)

    def integer(self, value, name: str, *, min_value: int | None = None, max_value: int | None = None) -> int:
        """``value`` as an ``int`` in ``[min_value, max_value]`` (None: unbounded); bool is refused."""
        return self.params({name: Interval(int, min_value, max_value)}, {name: value})[name]

    def fraction(self, value, name: str, *, open_low: bool = True) -> float:
        """``value`` as a float in (0, 1] (or [0, 1] when not ``open_low``)."""
        return self.params({name: Interval(float, 0, 1, closed="right" if open_low else "both")},
                           {name: value})[name]

    def option(self, value, name: str, options: Sequence[Any]) -> Any:
        """``value`` if it is one of ``options``, else the error listing them."""
        return self.params({name: Options(options)}, {name: value})[name]

    def generator(self, seed) -> np.random.Generator:
        """A numpy Generator from an int seed >= 0 (or the Generator itself)."""
        if isinstance(seed, np.random.Generator):
            return seed
        return np.random.default_rng(self.integer(seed, "seed", min_value=0))

    # -------------------------------------------------------------- arrays
    def finite(self, x: np.ndarray, name: str) -> None:
        """Refuse NaN/inf in ``x``; the message gives their count and the first position."""
        found = non_finite(x)
        if found is not None:
            n, where = found
            raise self.error(f"{name}: contains {n} non-finite value(s) (NaN or inf), first at {_position(where)}")

    def real(self, x, name: str, *, ndim: int, shape_doc: str, dtype=np.float64, allow_empty: bool = False,
             finite: bool = True) -> np.ndarray:
        """``x`` as a C-contiguous real array of ``ndim`` dimensions, cast to ``dtype``.

        Bool, integer and float input is accepted; a scipy sparse matrix is refused.
        ``shape_doc`` names the dimensions in messages (e.g. ``"[K, S]"``). NaN/inf are
        refused when ``finite``.
        """
        import scipy.sparse as sp  # here: the sparse engine never calls this and need not load scipy

        if sp.issparse(x):
            raise self.error(f"{name}: expected a dense array {shape_doc}, got a scipy sparse matrix")
        x = np.asarray(x)
        if x.dtype.kind not in "biuf":
            raise self.error(f"{name}: expected a real numeric array {shape_doc}, got dtype {x.dtype}")
        if x.ndim != ndim:
            raise self.error(f"{name}: expected a {ndim}-D array {shape_doc}, got shape {x.shape}")
        if x.size == 0 and not allow_empty:
            raise self.error(f"{name}: expected a non-empty array {shape_doc}, got shape {x.shape}")
        out = np.ascontiguousarray(x, dtype=dtype)
        if finite:
            self.finite(out, name)
        return out

    def float_matrix(self, x, name: str, *, n_cols: int | None = None, cols_name: str = "d", dtype=None,
                     allow_empty: bool = False) -> np.ndarray:
        """``x`` as a C-contiguous finite 2-D float array [n, n_cols].

        ``dtype`` None keeps float32/float64 as given and turns integer input into
        float32; otherwise the result is cast to ``dtype``. At least one column always,
        at least one row unless ``allow_empty``. ``cols_name`` names the columns in messages.
        """
        if isinstance(x, (list, tuple)):
            x = np.asarray(x)
        if not isinstance(x, np.ndarray):
            raise self.error(f"{name}: expected a 2-D numpy array, got {type(x).__name__}")
        if x.ndim != 2:
            raise self.error(f"{name}: expected a 2-D array [n, {cols_name}], got shape {x.shape}")
        if x.dtype.kind not in "fiu":
            raise self.error(f"{name}: expected a real numeric array, got dtype {x.dtype}")
        if dtype is None:
            dtype = x.dtype if x.dtype in (np.float32, np.float64) else np.float32
        if n_cols is not None and x.shape[1] != n_cols:
            raise self.error(f"{name}: expected shape [n, {cols_name}={n_cols}], got {x.shape}")
        if x.shape[0] == 0 and not allow_empty:
            raise self.error(f"{name}: expected at least one row, got shape {x.shape}")
        if x.shape[1] == 0:
            raise self.error(f"{name}: expected at least one column, got shape {x.shape}")
        out = np.ascontiguousarray(x, dtype=dtype)
        self.finite(out, name)
        return out

    def dictionary(self, D, name: str = "D", *, n_features: int | None = None, dtype=None) -> np.ndarray:
        """Dictionary ``D`` [d, K] (atoms are columns): 2-D, finite, unit L2-norm columns (tolerance 1e-3)."""
        D = self.float_matrix(D, name, dtype=dtype)
        if n_features is not None and D.shape[0] != n_features:
            raise self.error(f"{name}: expected shape [d={n_features}, K] (atoms are columns), got {D.shape}")
        norms = np.sqrt(np.einsum("ij,ij->j", D, D, dtype=np.float64))
        bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-3)
        if bad.size:
            raise self.error(
                f"{name}: atoms (columns) must have unit L2 norm; column {int(bad[0])} has norm "
                f"{norms[bad[0]]:.6g} ({bad.size} column(s) off by more than 1e-3)")
        return D

    def labels(self, labels, name: str, n: int | None = None) -> np.ndarray:
        """Binary labels [n] (bool, or integers/floats equal to 0 or 1) as a bool array."""
        y = self.real(labels, name, ndim=1, shape_doc="[n]")
        binary = np.isin(y, (0.0, 1.0))
        if not binary.all():
            i = int(np.flatnonzero(~binary)[0])
            raise self.error(f"{name}: expected binary labels 0/1 (or bool), got {y[i]:g} at index {i}")
        if n is not None and y.shape[0] != n:
            raise self.error(f"{name}: expected {n} labels (one per sample), got {y.shape[0]}")
        return y.astype(bool)

    def per_image(self, matrix, name: str, n_images: int | None = None):
        """A per-image x atom matrix [n_images, K] (scipy sparse or dense) as non-negative float64 CSR."""
        import scipy.sparse as sp

        if sp.issparse(matrix):
            m = sp.csr_matrix(matrix, dtype=np.float64)
            m.sum_duplicates()
        else:
            m = sp.csr_matrix(self.real(matrix, name, ndim=2, shape_doc="[n_images, K]"))
        data = m.data
        if m.ndim != 2 or m.shape[0] == 0 or m.shape[1] == 0:
            raise self.error(f"{name}: expected a non-empty [n_images, K] matrix, got shape {m.shape}")
        if data.size and (not np.isfinite(data).all() or (data < 0).any()):
            raise self.error(f"{name}: entries must be finite and >= 0 (counts or sums of |x|)")
        if n_images is not None and m.shape[0] != n_images:
            raise self.error(f"{name}: expected {n_images} rows (one per image), got shape {m.shape}")
        return m

    def image_table(self, n_patches, domain, name_patches: str = "n_patches",
                    name_domain: str = "domain") -> tuple[np.ndarray, np.ndarray, int]:
        """Per-image patch counts [n_images] (whole numbers > 0), domain ids [n_images] (0..S-1), and S.

        Every domain id between 0 and max(domain) must have at least one image: a domain
        with no images has no activation rate.
        """
        n_p = self.real(n_patches, name_patches, ndim=1, shape_doc="[n_images]")
        if (n_p <= 0).any() or (n_p != np.round(n_p)).any():
            i = int(np.flatnonzero((n_p <= 0) | (n_p != np.round(n_p)))[0])
            raise self.error(
                f"{name_patches}: every image needs a positive whole number of patches; image {i} has {n_p[i]}")
        dom = self.real(domain, name_domain, ndim=1, shape_doc="[n_images]")
        if dom.shape != n_p.shape:
            raise self.error(
                f"{name_domain}: expected one domain id per image ({n_p.shape[0]}), got {dom.shape[0]}")
        if (dom < 0).any() or (dom != np.round(dom)).any():
            raise self.error(f"{name_domain}: domain ids must be integers 0..S-1")
        dom = dom.astype(np.int64)
        S = int(dom.max()) + 1
        per = np.bincount(dom, minlength=S)
        if (per == 0).any():
            raise self.error(f"{name_domain}: domain {int(np.flatnonzero(per == 0)[0])} has no images "
                             f"(ids must be 0..S-1 with every domain present)")
        return n_p, dom, S

    def array(self, a: np.ndarray, name: str, kinds: str, shape: tuple[int | None, ...],
              finite: bool = False) -> None:
        """Check one stored array: dtype kind (``numpy.dtype.kind`` letters), shape (None = any size), finiteness."""
        if a.dtype.kind not in kinds:
            raise self.error(f"{name}: expected dtype {'/'.join(_DTYPE_KIND_NAMES.get(k, k) for k in kinds)}, "
                             f"got {a.dtype}")
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
            raise self.error(f"{name}: expected shape {want}, got {list(a.shape)}")
        found = non_finite(a) if finite else None
        if found is not None:
            raise self.error(f"{name}: {found[0]} non-finite value(s), first at {list(found[1])}")

    def index(self, a: np.ndarray, name: str, n: int, of: str) -> None:
        """Check that integer array ``a`` indexes a sequence of length ``n`` (``of`` names it)."""
        if a.size and (int(a.min()) < 0 or int(a.max()) >= n):
            raise self.error(f"{name}: expected indices in [0, {n}) into {of!r}, got range "
                             f"[{int(a.min())}, {int(a.max())}]")


#: the checks of the sparse engine (:mod:`evidence.sparse`)
SPARSE = Checks(SparseInputError)
#: the checks of the analysis numerics (:mod:`evidence.analysis`)
ANALYSIS = Checks(AnalysisInputError)
