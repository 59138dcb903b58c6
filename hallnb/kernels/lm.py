"""Levenberg-Marquardt, batched over many small independent least-squares problems.

``K`` problems of ``n`` unknowns each, ``min_x |r(x)|^2``, are solved side by side. The
pieces work *lanes last*: a normal matrix is ``(n, n, K)``, a vector ``(n, K)``, one
problem per element of the last axis, so that each numpy call runs over all ``K``
problems with contiguous inner loops while the small dimension ``n`` is spelled out in
front (the same layout as :mod:`hallnb.kernels.lanes`).

With ``H = J^T J`` and ``g = J^T r`` (the cost being ``|r|^2``, its gradient is ``2 g``),
one iteration is:

- the damped normal equations ``(H + lam D) dx = -g`` with Marquardt's scaling
  ``D = diag(H)`` (:func:`marquardt_diagonal`), solved by an unrolled batched Cholesky
  (:func:`damped_step`, :func:`cholesky_solve`); a problem whose matrix is not positive
  definite gets no step;
- the acceptance test: the trial cost is finite and lower (:func:`accept`);
- the damping update: fixed factors (:func:`fixed_damping`, Marquardt's rule) or
  following the gain ratio of actual to predicted reduction (:func:`gain_ratio`,
  :func:`step_model`, :func:`nielsen_damping`);
- the convergence tests, on the predicted reduction (:func:`predicted_reduction`) or the
  step size.

:func:`least_squares_batch` is the whole loop for problems given by a residual and
Jacobian function (the inversion of :mod:`hallnb.learn.calibration` uses it; the tests
check it against ``scipy.optimize.least_squares(method="lm")``). The marker fit of
eq. (7) (:mod:`hallnb.data.markerfit`) drives its own loop from the same pieces, because
its lanes walk from frame to frame, hold an active set on the strain bound, cap the
rotation per step and shorten the next step along the parabola of the last one.

The strain network's trainer (:mod:`hallnb.learn.strainnet`, MATLAB ``trainlm``) uses
:func:`fixed_damping` and :func:`accept` but not the solve: its problem is one system of
``P`` (203 for the paper's network, thousands for wider ones) unknowns, not many small
ones; its ``J^T J`` is a torch tensor accumulated over chunks of samples, solved by
torch's LAPACK Cholesky; its damping is Levenberg's ``mu I``, not Marquardt's
``diag(J^T J)``; and it retries a rejected step within the same epoch and stops on
validation early stopping rather than on a step or reduction test.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hallnb.errors import InputError


# =============================================================================== linear algebra
def cholesky(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lanes-last Cholesky factor of symmetric matrices, unrolled over the small dimension.

    Parameters
    ----------
    A : (n, n, K) array
        ``K`` symmetric matrices, one per element of the last axis.

    Returns
    -------
    L : (n, n, K) array
        Lower triangular factors, ``A = L L^T`` where positive definite.
    ok : (K,) bool array
        The lanes that were positive definite; the others got a unit pivot where the
        pivot was not positive (their ``L`` is meaningless).
    """
    n, K = A.shape[0], A.shape[-1]
    L = np.zeros_like(A)
    ok = np.ones(K, dtype=bool)
    for j in range(n):
        d = A[j, j] - np.einsum("aK,aK->K", L[j, :j], L[j, :j]) if j else A[0, 0].copy()
        pos = d > 0
        ok &= pos
        dj = np.sqrt(np.where(pos, d, 1.0))
        L[j, j] = dj
        if j + 1 < n:
            s = A[j + 1 :, j]
            if j:
                s = s - np.einsum("iaK,aK->iK", L[j + 1 :, :j], L[j, :j])
            L[j + 1 :, j] = s / dj
    return L, ok


def cholesky_solve(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``A x = b`` for lanes-last symmetric positive definite ``A`` by Cholesky.

    Every numpy call runs over all ``K`` systems (forward and back substitution unrolled
    over ``n``).

    Parameters
    ----------
    A : (n, n, K) array
        Symmetric positive definite matrices.
    b : (n, K) array
        Right-hand sides.

    Returns
    -------
    x : (n, K) array
        Solutions (meaningless where ``ok`` is false).
    ok : (K,) bool array
        The systems whose matrix was positive definite.
    """
    L, ok = cholesky(A)
    n = A.shape[0]
    y = np.empty_like(b)
    for i in range(n):  # forward substitution
        s = b[i] - np.einsum("aK,aK->K", L[i, :i], y[:i]) if i else b[0]
        y[i] = s / L[i, i]
    x = np.empty_like(b)
    for i in range(n - 1, -1, -1):  # back substitution
        s = y[i] - np.einsum("aK,aK->K", L[i + 1 :, i], x[i + 1 :]) if i < n - 1 else y[i]
        x[i] = s / L[i, i]
    return x, ok


# =============================================================================== one iteration
def marquardt_diagonal(H: np.ndarray) -> np.ndarray:
    """Marquardt's scaling ``diag(J^T J)``, kept above ``1e-12`` of its largest entry.

    Parameters
    ----------
    H : (n, n, K) array
        Normal matrices ``J^T J``.

    Returns
    -------
    (n, K) array
        ``max(H_ii, 1e-12 max_i H_ii + 1e-300)``: a column of ``J`` that vanishes is
        still damped, so the damped matrix stays positive definite.
    """
    dg = np.arange(H.shape[0])
    d = H[dg, dg]
    return np.maximum(d, 1e-12 * d.max(axis=0) + 1e-300)


def damped_step(H: np.ndarray, g: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Levenberg-Marquardt step: solve ``(H + lam D) dx = -g``, ``D`` of
    :func:`marquardt_diagonal`.

    Parameters
    ----------
    H : (n, n, K) array
        ``J^T J`` per problem.
    g : (n, K) array
        ``J^T r`` per problem (half the gradient of the cost ``|r|^2``).
    lam : (K,) array
        Damping per problem (dimensionless: relative to ``diag(J^T J)``).

    Returns
    -------
    dx : (n, K) array
        The step; zero where the damped matrix was not positive definite.
    ok : (K,) bool array
        Where it was.
    """
    dg = np.arange(H.shape[0])
    A = H.copy()
    A[dg, dg] += lam * marquardt_diagonal(H)
    dx, ok = cholesky_solve(A, -g)
    return np.where(ok, dx, 0.0), ok


def predicted_reduction(H: np.ndarray, g: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Reduction of the cost ``|r|^2`` that the Gauss-Newton model predicts for ``dx``.

    Parameters
    ----------
    H : (n, n, K) array
        ``J^T J``.
    g : (n, K) array
        ``J^T r``.
    dx : (n, K) array
        The step.

    Returns
    -------
    (K,) array
        ``|r|^2 - |r + J dx|^2 = -dx . (2 g + H dx)``.
    """
    Hdx = np.einsum("ijK,jK->iK", H, dx)
    return -np.einsum("iK,iK->K", dx, 2.0 * g + Hdx)


def step_model(H: np.ndarray, g: np.ndarray, dx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton model along a step: its first-order and its predicted reduction.

    Parameters
    ----------
    H : (n, n, K) array
        ``J^T J``.
    g : (n, K) array
        ``J^T r``.
    dx : (n, K) array
        The step actually tried (after any clipping).

    Returns
    -------
    linear : (K,) array
        ``-2 g . dx``, the reduction of the cost to first order (its slope along ``dx``).
    predicted : (K,) array
        ``linear - dx . H dx``, the reduction the quadratic model predicts (the value of
        :func:`predicted_reduction`, summed in another order).
    """
    linear = -2.0 * np.einsum("iK,iK->K", g, dx)
    return linear, linear - np.einsum("iK,ijK,jK->K", dx, H, dx)


def gain_ratio(cost: np.ndarray, cost_trial: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Actual over predicted reduction of the cost.

    Parameters
    ----------
    cost, cost_trial : (K,) arrays
        Cost ``|r|^2`` at the iterate and at the trial point.
    predicted : (K,) array
        Predicted reduction (:func:`step_model`).

    Returns
    -------
    (K,) array
        ``(cost - cost_trial) / predicted``; 0 where that is not finite.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (cost - cost_trial) / predicted
    return np.where(np.isfinite(rho), rho, 0.0)


def accept(cost: np.ndarray, cost_trial: np.ndarray, ok: np.ndarray | bool = True) -> np.ndarray:
    """The acceptance test of a trial step: it exists and lowers the cost.

    Parameters
    ----------
    cost, cost_trial : (K,) arrays or floats
        Cost at the iterate and at the trial point.
    ok : (K,) bool array or bool
        Whether a step was computed (the damped matrix was positive definite).

    Returns
    -------
    (K,) bool array (or a numpy bool)
        ``ok`` and ``cost_trial`` finite and strictly below ``cost``.
    """
    return ok & np.isfinite(cost_trial) & (cost_trial < cost)


def fixed_damping(
    lam: np.ndarray | float,
    accepted: np.ndarray | bool,
    shrink: float,
    grow: float,
    floor: float = 0.0,
) -> np.ndarray:
    """Marquardt's damping rule: times ``shrink`` after an accepted step (not below
    ``floor``), times ``grow`` after a rejected one.

    Parameters
    ----------
    lam : (K,) array or float
        Current damping.
    accepted : (K,) bool array or bool
        Whether the step was taken (:func:`accept`).
    shrink, grow : float
        Factors (``shrink < 1 < grow``; MATLAB ``trainlm``: 0.1 and 10).
    floor : float
        Smallest damping after a shrink.

    Returns
    -------
    (K,) array (0-d for a float ``lam``)
        The new damping.
    """
    return np.where(accepted, np.maximum(lam * shrink, floor), lam * grow)


def nielsen_damping(
    lam: np.ndarray,
    rho: np.ndarray,
    accepted: np.ndarray,
    tried: np.ndarray,
    floor: float = 1e-9,
    grow: float = 10.0,
) -> np.ndarray:
    """Damping that follows the gain ratio (Nielsen's rule).

    Parameters
    ----------
    lam : (K,) array
        Current damping.
    rho : (K,) array
        Gain ratio of the step (:func:`gain_ratio`).
    accepted : (K,) bool array
        Steps taken.
    tried : (K,) bool array
        Problems that tried a step (the others keep their damping).
    floor : float
        Smallest damping after an accepted step.
    grow : float
        Factor after a rejected step.

    Returns
    -------
    (K,) array
        ``lam max(1/3, 1 - (2 rho - 1)^3)`` (at least ``floor``) where accepted,
        ``grow lam`` where tried and rejected, ``lam`` elsewhere.

    Notes
    -----
    H. B. Nielsen, "Damping parameter in Marquardt's method", IMM-REP-1999-05, DTU.
    """
    up = np.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
    return np.where(accepted, np.maximum(lam * up, floor), np.where(tried, lam * grow, lam))


# =============================================================================== the whole loop
@dataclass(frozen=True, eq=False)  # holds arrays: identity equality
class LMResult:
    """Result of :func:`least_squares_batch` for ``K`` problems of ``n`` unknowns and ``m``
    residuals.

    Attributes
    ----------
    x : (K, n) array
        Solutions (inside the bounds).
    residual : (K, m) array
        Residual at the last evaluated point (the last accepted one; a final step below
        ``xtol`` is applied to ``x`` without a new evaluation).
    jacobian : (K, m, n) array
        Jacobian there.
    cost : (K,) array
        ``|residual|^2``.
    converged : (K,) bool array
        The step fell below ``xtol`` or the cost below ``cost_tol`` within ``max_iter``.
    n_iter : (K,) int array
        Iterations used.
    """

    x: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray
    cost: np.ndarray
    converged: np.ndarray
    n_iter: np.ndarray


def least_squares_batch(
    fun: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0: np.ndarray,
    *,
    lower: float | np.ndarray = -np.inf,
    upper: float | np.ndarray = np.inf,
    max_iter: int = 100,
    xtol: float = 1e-8,
    cost_tol: float = 0.0,
    damping: float = 1e-3,
    shrink: float = 1.0 / 3.0,
    grow: float = 5.0,
    floor: float = 1e-9,
    max_damping: float = 1e8,
) -> LMResult:
    """Projected Levenberg-Marquardt on ``K`` independent problems ``min_x |r(x)|^2``.

    Each iteration evaluates only the problems still running: one call of ``fun`` for all
    of them. The step solves the damped normal equations with Marquardt's scaling
    (:func:`damped_step`), is clipped into ``[lower, upper]`` and, when its length is
    below ``xtol``, applied without a new evaluation and the problem ends. Otherwise it
    is taken when it lowers the cost (:func:`accept`); the damping follows
    :func:`fixed_damping`. A problem ends when its cost falls below ``cost_tol``, after a
    rejected step that left the damping above ``max_damping`` (no step lowers the cost:
    not converged), or after ``max_iter`` iterations.

    The bounds are kept by clipping the step, without an active set: where a bound binds
    and the unknowns are coupled (Rosenbrock with ``x_1 <= 0.5``), the iterates creep
    along it and may end on ``max_iter`` or ``max_damping`` short of the constrained
    optimum (the marker fit holds an active set for that reason).

    Parameters
    ----------
    fun : callable
        ``fun(x, lanes) -> (r, J)``: residuals ``(k, m)`` and Jacobian ``(k, m, n)`` at
        ``x (k, n)`` for the problems ``lanes (k,)`` (indices into the batch), in the
        units the caller chooses (whitened residuals make ``cost`` a chi-square).
    x0 : (K, n) array
        Starts; clipped into the bounds.
    lower, upper : float or (n,) array
        Bounds on ``x``.
    max_iter : int
        Iterations at most per problem.
    xtol : float
        Step length (Euclidean, units of ``x``) below which a problem has converged.
    cost_tol : float
        Cost below which a problem is solved (0: never by this test).
    damping : float
        Initial damping, relative to ``diag(J^T J)``.
    shrink, grow, floor : float
        Damping rule (:func:`fixed_damping`).
    max_damping : float
        Damping above which a problem gives up.

    Returns
    -------
    LMResult
    """
    x = np.array(x0, dtype=float)
    if x.ndim != 2:
        raise InputError(f"x0: expected shape (K, n), got {x.shape}")
    if int(max_iter) < 1:
        raise InputError(f"max_iter: expected a positive number of iterations, got {max_iter!r}")
    K = len(x)
    x = np.clip(x, lower, upper)
    r, J = fun(x, np.arange(K))
    r, J = np.array(r, dtype=float), np.array(J, dtype=float)
    cost = np.einsum("km,km->k", r, r)
    lam = np.full(K, float(damping))
    converged = cost < cost_tol
    active = ~converged
    n_iter = np.zeros(K, dtype=np.int64)
    for _ in range(int(max_iter)):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ji = J[idx]
        H = np.einsum("kmi,kmj->ijk", Ji, Ji)
        g = np.einsum("kmi,km->ik", Ji, r[idx])
        dx, _ = damped_step(H, g, lam[idx])
        xt = np.clip(x[idx] + dx.T, lower, upper)
        step = np.linalg.norm(xt - x[idx], axis=-1)
        small = step < xtol
        if small.any():  # converged: the step is applied, not evaluated
            fin = idx[small]
            x[fin] = xt[small]
            n_iter[fin] += 1
            converged[fin] = True
            active[fin] = False
            idx, xt = idx[~small], xt[~small]
            if idx.size == 0:
                break
        rt, Jt = fun(xt, idx)
        ct = np.einsum("km,km->k", rt, rt)
        acc = accept(cost[idx], ct)
        a = idx[acc]
        x[a], r[a], J[a], cost[a] = xt[acc], rt[acc], Jt[acc], ct[acc]
        lam[idx] = fixed_damping(lam[idx], acc, shrink, grow, floor)
        n_iter[idx] += 1
        done = acc & (ct < cost_tol)
        stuck = ~acc & (lam[idx] > max_damping)
        converged[idx[done]] = True
        active[idx[done | stuck]] = False
    return LMResult(x, r, J, cost, converged, n_iter)
