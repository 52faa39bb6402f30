"""evidence.validation: constraint objects, validate_params, and the checks bound to each layer's error."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from evidence.errors import ArtifactError, UserError
from evidence.validation import (ANALYSIS, SPARSE, AnalysisInputError, Checks, Interval, Options, SparseInputError,
                                 ValidationError, non_finite, validate_params)


def test_layer_errors_exit_2_and_are_value_errors():
    for err in (SparseInputError, AnalysisInputError):
        assert issubclass(err, ValidationError) and issubclass(err, UserError) and issubclass(err, ValueError)
    assert not issubclass(SparseInputError, AnalysisInputError) and not issubclass(AnalysisInputError, SparseInputError)
    # the packages re-export the same classes their callers catch
    from evidence.analysis import AnalysisInputError as A
    from evidence.sparse import SparseInputError as S

    assert (A, S) == (AnalysisInputError, SparseInputError)


@pytest.mark.parametrize("constraint, value, expected", [
    (Interval(int, 1, None), 3, 3),
    (Interval(int, 1, None), np.int16(3), 3),
    (Interval(int, None, None), -5, -5),
    (Interval(float, 0, 1, closed="right"), 1, 1.0),
    (Interval(float, 0, 1, closed="left"), 0, 0.0),
    (Options(("mp", "omp")), "omp", "omp"),
])
def test_valid_values_come_back_canonical(constraint, value, expected):
    out = validate_params({"p": constraint}, {"p": value})["p"]
    assert out == expected and type(out) is type(expected)


@pytest.mark.parametrize("constraint, value, message", [
    (Interval(int, 1, None), 0, "p: expected an integer >= 1, got 0"),
    (Interval(int, 1, 20), 21, "p: expected an integer <= 20, got 21 (range [1, 20])"),
    (Interval(int, 1, 20), 0, "p: expected an integer >= 1, got 0 (range [1, 20])"),
    (Interval(int, 1, 20), 2.0, "p: expected an integer in [1, 20], got 2.0"),
    (Interval(int, 0, None), True, "p: expected an integer >= 0, got True"),
    (Interval(int, None, 5), "3", "p: expected an integer <= 5, got '3'"),
    (Interval(float, 0, 1, closed="right"), 0, "p: expected a number > 0, got 0.0 (range (0, 1])"),
    (Interval(float, 0, 1, closed="left"), 1, "p: expected a number < 1, got 1.0 (range [0, 1))"),
    (Interval(float, 0, 1, closed="neither"), float("nan"), "p: expected a number in (0, 1), got nan"),
    (Interval(float, None, None), float("inf"), "p: expected a finite number, got inf"),
    (Options(("mp", "omp")), "ista", "p: expected one of 'mp', 'omp', got 'ista'"),
    (Options({"b", "a"}), "c", "p: expected one of 'a', 'b', got 'c'"),
    (Options(("mp",)), np.array(["mp", "mp"]), "p: expected one of 'mp', got array"),
])
def test_invalid_values_name_the_parameter_the_rule_and_the_value(constraint, value, message):
    with pytest.raises(ValidationError) as e:
        validate_params({"p": constraint}, {"p": value})
    assert str(e.value).startswith(message), str(e.value)


def test_validate_params_checks_in_order_only_the_constrained_names_and_raises_the_given_error():
    cons = {"a": Interval(int, 0, None), "b": Interval(int, 0, None)}
    assert validate_params(cons, {"a": 1, "b": 2, "other": object()}) == {"a": 1, "b": 2}
    with pytest.raises(SparseInputError, match="^a: "):  # the first bad one, in the constraints' order
        validate_params(cons, {"b": -1, "a": -1}, error=SparseInputError)
    with pytest.raises(KeyError):  # a constrained name not passed is a programming error
        validate_params(cons, {"a": 1})
    with pytest.raises(TypeError):
        Interval(complex, 0, 1)
    with pytest.raises(ValueError):
        Interval(int, 0, 1, closed="both-ish")


def test_each_checks_instance_raises_its_layer_error():
    for checks, err in ((SPARSE, SparseInputError), (ANALYSIS, AnalysisInputError), (Checks(ArtifactError),
                                                                                      ArtifactError)):
        with pytest.raises(err, match="k: expected an integer >= 1, got 0"):
            checks.integer(0, "k", min_value=1)
        with pytest.raises(err, match=r"Z: contains 1 non-finite value\(s\) \(NaN or inf\), first at row=1, column=0"):
            checks.float_matrix(np.array([[0.0, 1.0], [np.nan, 2.0]]), "Z")
        with pytest.raises(err, match="coder: expected one of 'mp', 'omp', got 'x'"):
            checks.option("x", "coder", ("mp", "omp"))


@pytest.mark.parametrize("shape", [(7,), (4, 5), (2, 3, 4)])
def test_non_finite_counts_and_locates_like_a_brute_force_scan(shape):
    rng = np.random.default_rng(0)
    for trial in range(20):
        x = rng.normal(size=shape)
        flat = x.reshape(-1)
        hit = rng.random(flat.size) < 0.15 * (trial % 3)
        flat[hit] = rng.choice([np.nan, np.inf, -np.inf], size=int(hit.sum()))
        bad = [i for i in np.ndindex(*shape) if not np.isfinite(x[i])]
        assert non_finite(x) == ((len(bad), bad[0]) if bad else None)
    assert non_finite(np.array([1e308, 1e308])) is None  # the sum overflows; no entry is bad
    assert non_finite(np.array([1, 2])) is None and non_finite(np.zeros((0, 3))) is None


def test_array_checks_keep_their_messages():
    with pytest.raises(AnalysisInputError, match=r"x: expected a 2-D array \[n, d\], got shape \(3,\)"):
        ANALYSIS.real([1, 2, 3], "x", ndim=2, shape_doc="[n, d]")
    with pytest.raises(AnalysisInputError, match="x: expected a dense array"):
        ANALYSIS.real(sp.eye(3, format="csr"), "x", ndim=2, shape_doc="[n, d]")
    with pytest.raises(AnalysisInputError, match="x: expected a real numeric array"):
        ANALYSIS.real(np.array(["a"]), "x", ndim=1, shape_doc="[n]")
    with pytest.raises(AnalysisInputError, match="x: expected a non-empty array"):
        ANALYSIS.real(np.zeros(0), "x", ndim=1, shape_doc="[n]")
    with pytest.raises(AnalysisInputError, match=r"x: contains 1 non-finite value\(s\) .*, first at index 1"):
        ANALYSIS.real([0.0, np.inf], "x", ndim=1, shape_doc="[n]")
    assert ANALYSIS.real([0.0, np.inf], "x", ndim=1, shape_doc="[n]", finite=False)[1] == np.inf
    with pytest.raises(AnalysisInputError, match=r"y: expected binary labels 0/1 \(or bool\), got 2 at index 2"):
        ANALYSIS.labels([0, 1, 2], "y")
    with pytest.raises(AnalysisInputError, match="y: expected 4 labels"):
        ANALYSIS.labels([0, 1, 1], "y", 4)
    assert ANALYSIS.labels([0.0, 1.0, True], "y").tolist() == [False, True, True]
    D = np.eye(3)
    D[0, 0] = 2.0
    with pytest.raises(SparseInputError, match=r"D: atoms \(columns\) must have unit L2 norm; column 0 has norm 2"):
        SPARSE.dictionary(D)
    with pytest.raises(SparseInputError, match=r"D: expected shape \[d=4, K\]"):
        SPARSE.dictionary(np.eye(3), n_features=4)
    assert SPARSE.float_matrix(np.ones((2, 3), dtype=np.int32), "Z").dtype == np.float32
    with pytest.raises(SparseInputError, match=r"Z: expected shape \[n, d=4\], got \(2, 3\)"):
        SPARSE.float_matrix(np.ones((2, 3)), "Z", n_cols=4)
    with pytest.raises(ArtifactError, match=r"f.npz: idx: expected shape \[\*, 3\], got \[4\]"):
        Checks(ArtifactError).array(np.zeros(4, np.int64), "f.npz: idx", "iu", (None, 3))
    with pytest.raises(ArtifactError, match=r"v: expected dtype float, got int64"):
        Checks(ArtifactError).array(np.zeros(4, np.int64), "v", "f", (4,))


def test_fraction_generator_and_tables():
    assert ANALYSIS.fraction(1, "q") == 1.0 and ANALYSIS.fraction(0, "q", open_low=False) == 0.0
    with pytest.raises(AnalysisInputError, match=r"q: expected a number > 0, got 0.0 \(range \(0, 1\]\)"):
        ANALYSIS.fraction(0, "q")
    rng = np.random.default_rng(5)
    assert ANALYSIS.generator(rng) is rng
    assert ANALYSIS.generator(3).integers(1 << 30) == np.random.default_rng(3).integers(1 << 30)
    with pytest.raises(AnalysisInputError, match="seed: expected an integer >= 0, got -1"):
        ANALYSIS.generator(-1)
    n_p, dom, S = ANALYSIS.image_table([4, 4, 2], [0, 1, 1])
    assert S == 2 and dom.tolist() == [0, 1, 1] and n_p.tolist() == [4.0, 4.0, 2.0]
    with pytest.raises(AnalysisInputError, match="domain 1 has no images"):
        ANALYSIS.image_table([4, 4], [0, 2])
    m = ANALYSIS.per_image(sp.csr_matrix(([1.0, 2.0], ([0, 0], [1, 1])), shape=(2, 3)), "counts", 2)
    assert m.nnz == 1 and m[0, 1] == 3.0  # duplicates summed
    with pytest.raises(AnalysisInputError, match="counts: entries must be finite and >= 0"):
        ANALYSIS.per_image(-np.ones((2, 2)), "counts")
