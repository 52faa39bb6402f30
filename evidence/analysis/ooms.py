"""Sign-constrained L1 logistic regression for the out-of-model-scope monitor.

Pure numerics (arrays in, arrays out; no I/O). The monitor predicts
``p_IMS(a) = sigmoid(b + beta . a)`` from the binary support ``a`` [K] of a sample's
sparse code (label 1 = in scope) and is fitted by

    minimise  sum_i BCE_i(b, beta) + lam * sum_j beta_j   over  b <= 0, beta >= 0.

The BCE is *summed* over the training samples (not averaged), so ``lam`` is in units
of summed log-loss and its effect depends on the sample count; ``lam / n`` is the
per-sample equivalent. Under ``beta >= 0`` the L1 term is linear, so the problem is
smooth with box constraints and L-BFGS-B with the analytic gradient solves it. The
constraints say: an atom can only vote *for* in-scope by firing, and with no atom
firing the monitor leans towards out-of-scope (docs/method.md, OOMS monitor).

Per sample, with ``z = b + a . beta`` and ``BCE = softplus(z) - y z``
(``softplus(z) = log(1 + e^z)``, evaluated with ``np.logaddexp`` so huge margins do
not overflow), the gradient is ``sum_i (sigmoid(z_i) - y_i) [1, a_i]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize
from scipy.special import expit

from ..validation import ANALYSIS as check, AnalysisInputError

SELECT_TOL = 1e-8  # beta_j above this counts as selected (reported in info)


class PathPoint(NamedTuple):
    """One point of :func:`lambda_path`: the ``lam`` and its fit ``(b, beta, info)``."""

    lam: float
    b: float
    beta: np.ndarray
    info: dict


def _as_support(A, name: str = "A") -> sp.csr_matrix:
    """Binary support [n, K] (bool, 0/1 ints or floats, dense or scipy sparse) as float64 CSR."""
    if sp.issparse(A):
        m = sp.csr_matrix(A, dtype=np.float64)
        m.sum_duplicates()
        values = m.data
    else:
        a = np.asarray(A)
        if a.dtype.kind not in "biuf":
            raise AnalysisInputError(f"{name}: expected a binary 0/1 array [n, K], got dtype {a.dtype}")
        if a.ndim != 2:
            raise AnalysisInputError(f"{name}: expected a 2-D array [n, K], got shape {a.shape}")
        values = a.ravel()
        m = None
    if values.dtype.kind == "f" and not np.isfinite(values).all():
        raise AnalysisInputError(f"{name}: contains NaN/inf; expected the binary support 0/1 of the codes")
    if not np.isin(values, (0, 1)).all():
        bad = values[~np.isin(values, (0, 1))][0]
        raise AnalysisInputError(
            f"{name}: expected the binary support 0/1 of the codes (a_j = 1 where x_j != 0), found {bad!r}; "
            f"pass (codes != 0), not the coefficients")
    if m is None:
        m = sp.csr_matrix(np.asarray(A, dtype=np.float64))
    if m.shape[0] == 0 or m.shape[1] == 0:
        raise AnalysisInputError(f"{name}: expected a non-empty [n, K] matrix, got shape {m.shape}")
    return m


def _objective(A: sp.csr_matrix, AT: sp.csr_matrix, y: np.ndarray, lam: float):
    def fun(theta: np.ndarray) -> tuple[float, np.ndarray]:
        z = theta[0] + A @ theta[1:]
        loss = np.sum(np.logaddexp(0.0, z) - y * z) + lam * theta[1:].sum()
        r = expit(z) - y
        grad = np.empty_like(theta)
        grad[0] = r.sum()
        grad[1:] = AT @ r + lam
        return float(loss), grad
    return fun


def kkt_violation(grad: np.ndarray, theta: np.ndarray) -> float:
    """Largest violation of the optimality conditions of the box-constrained problem.

    ``grad`` [1 + K]: gradient of the full objective (the ``lam`` term included) at
    ``theta = (b, beta)``. For ``beta_j = 0`` the condition is ``grad_j >= 0``, for
    ``beta_j > 0`` it is ``grad_j = 0``; for ``b = 0`` it is ``grad_b <= 0``, for
    ``b < 0`` ``grad_b = 0``. Units: summed log-loss per unit weight (the projected
    gradient's largest entry).
    """
    g_b, g = grad[0], grad[1:]
    b, beta = theta[0], theta[1:]
    v_b = max(g_b, 0.0) if b >= 0 else abs(g_b)
    v = np.where(beta <= 0, np.maximum(-g, 0.0), np.abs(g))
    return float(max(v_b, v.max(initial=0.0)))


def fit_constrained_l1_logreg(A, y, lam: float, init=None, *, tol: float = SELECT_TOL,
                              maxiter: int = 20000) -> tuple[float, np.ndarray, dict]:
    """Fit ``p = sigmoid(b + A beta)`` with summed BCE + ``lam * sum(beta)``, ``b <= 0``, ``beta >= 0``.

    ``A`` [n, K]: binary support (bool or 0/1, dense or scipy sparse; sparse is faster
    when each row has few atoms); ``y`` [n]: 1 = in scope, 0 = out of scope, both
    present; ``lam >= 0``; ``init``: optional warm start ``(b, beta)``, clipped into the
    bounds. Returns ``(b, beta [K], info)`` with ``info`` keys: ``status``, ``message``,
    ``success`` (optimizer), ``n_iter``, ``n_fun``, ``objective``, ``kkt_violation``
    (see :func:`kkt_violation`), ``kkt_violation_per_sample`` (divided by n), ``selected``
    [K] bool (``beta > tol``), ``n_selected``, ``tol``, ``lam``, ``lam_per_sample``.

    ``lam = 0`` is the sign-constrained maximum-likelihood fit; if the classes are
    separable under the constraints its optimum is at infinity and the optimizer stops
    on its iteration limit (``success`` False). A very large ``lam`` selects nothing and
    leaves the intercept-only fit.
    """
    M = _as_support(A)
    yv = check.labels(y, "y", M.shape[0]).astype(np.float64)
    if yv.all() or not yv.any():
        raise AnalysisInputError(
            f"y: the fit needs both in-scope (1) and out-of-scope (0) samples, got {int(yv.sum())} of {yv.size} ones")
    if isinstance(lam, bool) or not np.isscalar(lam) or not np.isfinite(lam) or lam < 0:
        raise AnalysisInputError(f"lam: expected a finite number >= 0, got {lam!r}")
    n, K = M.shape
    theta0 = np.zeros(K + 1)
    theta0[0] = min(0.0, float(np.log(yv.mean() / (1 - yv.mean()))))  # intercept-only optimum, clipped
    if init is not None:
        try:
            b0, beta0 = init
            beta0 = np.asarray(beta0, dtype=np.float64)
        except (TypeError, ValueError):
            raise AnalysisInputError("init: expected a pair (b, beta [K])") from None
        if beta0.shape != (K,) or not np.isfinite(beta0).all() or not np.isfinite(b0):
            raise AnalysisInputError(f"init: expected a finite (b, beta [{K}]), got beta of shape {beta0.shape}")
        theta0[0], theta0[1:] = min(float(b0), 0.0), np.maximum(beta0, 0.0)
    fun = _objective(M, sp.csr_matrix(M.T), yv, float(lam))
    bounds = [(None, 0.0)] + [(0.0, None)] * K
    # pgtol is exactly the KKT measure; relative to n so it means the same at any sample size
    res = minimize(fun, theta0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": maxiter, "maxfun": 4 * maxiter, "ftol": 1e-15,
                            "gtol": 1e-9 * max(n, 1), "maxcor": 20})
    theta = np.clip(res.x, [-np.inf] + [0.0] * K, [0.0] + [np.inf] * K)
    obj, grad = fun(theta)
    viol = kkt_violation(grad, theta)
    beta = theta[1:]
    selected = beta > tol
    info = {
        "status": int(res.status), "message": str(res.message), "success": bool(res.success),
        "n_iter": int(res.nit), "n_fun": int(res.nfev), "objective": obj,
        "kkt_violation": viol, "kkt_violation_per_sample": viol / n,
        "selected": selected, "n_selected": int(selected.sum()), "tol": float(tol),
        "lam": float(lam), "lam_per_sample": float(lam) / n,
    }
    return float(theta[0]), beta, info


def lambda_path(A, y, lams, **kwargs) -> list[PathPoint]:
    """Fits for every ``lam`` in ``lams``, warm-started from the largest ``lam`` down.

    Large ``lam`` gives a sparse solution that is cheap to find; each smaller ``lam``
    starts from its neighbour's solution, adding atoms as the penalty relaxes (the
    usual pathwise order). Returns one :class:`PathPoint` per ``lam``, **in the order
    given**. ``kwargs`` go to :func:`fit_constrained_l1_logreg`.
    """
    lam_arr = np.asarray(lams, dtype=np.float64)
    if lam_arr.ndim != 1 or lam_arr.size == 0:
        raise AnalysisInputError(f"lams: expected a non-empty 1-D list of penalties, got shape {lam_arr.shape}")
    M = _as_support(A)  # checked once; the per-lam fits take the CSR matrix as it is
    out: dict[int, PathPoint] = {}
    init = None
    for i in np.argsort(-lam_arr, kind="stable"):
        b, beta, info = fit_constrained_l1_logreg(M, y, float(lam_arr[i]), init=init, **kwargs)
        out[int(i)] = PathPoint(float(lam_arr[i]), b, beta, info)
        init = (b, beta)
    return [out[i] for i in range(lam_arr.size)]


def predict_proba(A, b: float, beta) -> np.ndarray:
    """``p_IMS`` [n] = ``sigmoid(b + A beta)`` for binary support ``A`` [n, K]."""
    M = _as_support(A)
    beta = np.asarray(beta, dtype=np.float64)
    if beta.shape != (M.shape[1],):
        raise AnalysisInputError(f"beta: expected shape [{M.shape[1]}], got {beta.shape}")
    return expit(b + M @ beta)
