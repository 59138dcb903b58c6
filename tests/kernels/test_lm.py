"""The batched Levenberg-Marquardt core against numpy's linear algebra and scipy's MINPACK."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from hallnb.errors import InputError
from hallnb.kernels.lm import (
    accept,
    cholesky,
    cholesky_solve,
    damped_step,
    fixed_damping,
    gain_ratio,
    least_squares_batch,
    marquardt_diagonal,
    nielsen_damping,
    predicted_reduction,
    step_model,
)
from tests.conftest import CLOSE, ROUND_OFF, TIGHT

#: Agreement with scipy's optimum (both stop on a step or reduction test near it).
OPT_TOL = 1e-7


def _spd(rng: np.random.Generator, n: int, K: int) -> np.ndarray:
    """``K`` random symmetric positive definite ``n x n`` matrices, lanes last."""
    X = rng.standard_normal((K, n + 2, n))
    return np.ascontiguousarray(np.einsum("kmi,kmj->ijk", X, X))


def test_cholesky_and_solve_equal_numpy(rng):
    A = _spd(rng, 9, 50)
    b = rng.standard_normal((9, 50))
    L, ok = cholesky(A)
    assert ok.all()
    want = np.linalg.cholesky(np.moveaxis(A, -1, 0))
    assert np.allclose(np.moveaxis(L, -1, 0), want, atol=TIGHT)
    x, ok = cholesky_solve(A, b)
    assert ok.all()
    want_x = np.linalg.solve(np.moveaxis(A, -1, 0), b.T[..., None])[..., 0]
    assert np.allclose(x.T, want_x, rtol=CLOSE, atol=TIGHT)
    # a lane that is not positive definite is flagged, the others are untouched
    A[:, :, 3] = -np.eye(9)
    A[4, 4, 7] = -1.0
    x2, ok = cholesky_solve(A, b)
    assert not ok[3] and not ok[7] and ok.sum() == 48
    keep = np.flatnonzero(ok)
    assert np.array_equal(x2[:, keep], x[:, keep])


def test_damped_step_solves_the_marquardt_system(rng):
    n, K = 6, 40
    J = rng.standard_normal((K, 10, n))
    J[0, :, 2] = 0.0  # a vanishing column: still damped, still solvable
    r = rng.standard_normal((K, 10))
    H = np.einsum("kmi,kmj->ijk", J, J)
    g = np.einsum("kmi,km->ik", J, r)
    lam = rng.uniform(1e-4, 10.0, K)
    dx, ok = damped_step(H, g, lam)
    assert ok.all()
    d = marquardt_diagonal(H)
    for k in range(K):
        A = H[..., k] + lam[k] * np.diag(d[:, k])
        assert np.allclose(dx[:, k], np.linalg.solve(A, -g[:, k]), rtol=CLOSE, atol=TIGHT)
    assert d[2, 0] > 0 and np.allclose(d[:, 1:], np.einsum("iik->ik", H)[:, 1:], rtol=0)
    # the model's reduction is |r|^2 - |r + J dx|^2, in both of its forms
    closed = np.sum(r**2, axis=1) - np.sum((r + np.einsum("kmi,ik->km", J, dx)) ** 2, axis=1)
    assert np.allclose(predicted_reduction(H, g, dx), closed, rtol=CLOSE)
    linear, pred = step_model(H, g, dx)
    assert np.allclose(pred, closed, rtol=CLOSE)
    assert np.allclose(linear, -2.0 * np.einsum("ik,ik->k", g, dx), rtol=0)
    # a linear residual: the quadratic model is exact, the gain ratio is 1
    ct = np.sum((r + np.einsum("kmi,ik->km", J, dx)) ** 2, axis=1)
    assert np.allclose(gain_ratio(np.sum(r**2, axis=1), ct, pred), 1.0, atol=1e-8)
    assert gain_ratio(np.ones(1), np.ones(1), np.zeros(1))[0] == 0.0


def test_damping_rules_and_acceptance():
    lam = np.array([1.0, 1.0, 1e-9, 2.0])
    acc = np.array([True, False, True, False])
    assert np.array_equal(fixed_damping(lam, acc, 0.1, 10.0, 1e-9), [0.1, 10.0, 1e-9, 20.0])
    assert float(fixed_damping(1e-3, True, 0.1, 10.0)) == 1e-3 * 0.1  # MATLAB trainlm
    rho = np.array([1.0, 0.0, 0.5, 0.0])
    tried = np.array([True, True, True, False])
    got = nielsen_damping(lam, rho, acc, tried)
    assert np.allclose(got, [1.0 / 3.0, 10.0, 1e-9, 2.0])  # rho = 1/2 keeps lam
    assert np.array_equal(
        accept(np.array([1.0, 1.0, 1.0, 1.0]), np.array([0.5, 1.0, np.nan, 0.5]), acc | True),
        [True, False, False, True],
    )
    assert not accept(1.0, 0.5, False)


def _rosenbrock(x: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.stack([10.0 * (x[:, 1] - x[:, 0] ** 2), 1.0 - x[:, 0]], axis=1)
    J = np.zeros((len(x), 2, 2))
    J[:, 0, 0], J[:, 0, 1], J[:, 1, 0] = -20.0 * x[:, 0], 10.0, -1.0
    return r, J


T_EXP = np.linspace(0.0, 2.0, 15)


def _exp_data(rng: np.random.Generator, K: int) -> np.ndarray:
    a, b = rng.uniform(0.5, 2.0, K), rng.uniform(-1.5, 0.5, K)
    return a[:, None] * np.exp(b[:, None] * T_EXP) + 0.05 * rng.standard_normal((K, T_EXP.size))


def _exp_fun(y: np.ndarray):
    def fun(x: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = np.exp(x[:, 1:2] * T_EXP)
        r = x[:, :1] * e - y[lanes]
        J = np.stack([e, x[:, :1] * T_EXP * e], axis=-1)
        return r, J

    return fun


@pytest.mark.parametrize("problem", ["rosenbrock", "exponential"])
def test_least_squares_batch_equals_scipy_lm_and_its_own_loop(problem, rng):
    K = 12
    if problem == "rosenbrock":  # zero residual at (1, 1)
        fun = _rosenbrock
        x0 = rng.uniform(-2.0, 2.0, (K, 2))
    else:  # a residual at the noise: a * exp(b t) fitted to noisy samples
        fun = _exp_fun(_exp_data(rng, K))
        x0 = np.tile([1.0, 0.0], (K, 1))
    res = least_squares_batch(fun, x0, max_iter=200, xtol=1e-12)
    assert res.converged.all()
    for k in range(K):

        def one(x, k=k):
            return fun(x[None], np.array([k]))[0][0]

        def jac(x, k=k):
            return fun(x[None], np.array([k]))[1][0]

        ref = least_squares(one, x0[k], jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        assert np.allclose(res.x[k], ref.x, rtol=OPT_TOL, atol=OPT_TOL)
        assert res.cost[k] == pytest.approx(2.0 * ref.cost, rel=CLOSE, abs=1e-20)
        # batched equals one problem at a time
        alone = least_squares_batch(
            lambda x, lanes, k=k: fun(x, np.full(len(x), k)),
            x0[k : k + 1],
            max_iter=200,
            xtol=1e-12,
        )
        assert np.allclose(alone.x[0], res.x[k], rtol=ROUND_OFF, atol=1e-14)
        assert alone.n_iter[0] == res.n_iter[k]
    assert np.allclose(res.residual, fun(res.x, np.arange(K))[0], atol=1e-6)


def _decoupled(x: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.stack([x[:, 0] ** 2 - 4.0, x[:, 1] - 0.3], axis=1)
    J = np.zeros((len(x), 2, 2))
    J[:, 0, 0], J[:, 1, 1] = 2.0 * x[:, 0], 1.0
    return r, J


def test_least_squares_batch_bounds_and_stops(rng):
    # x0^2 = 4 with x0 <= 1.5: the optimum is on the bound (the steps are clipped)
    x0 = rng.uniform(0.5, 1.4, (6, 2))
    res = least_squares_batch(_decoupled, x0, upper=np.array([1.5, np.inf]))
    assert np.allclose(res.x, [1.5, 0.3], atol=CLOSE)
    ref = least_squares(
        lambda x: _decoupled(x[None], None)[0][0],
        x0[0],
        jac=lambda x: _decoupled(x[None], None)[1][0],
        bounds=([-np.inf, -np.inf], [1.5, np.inf]),
        method="trf",
    )
    assert np.allclose(res.x[0], ref.x, atol=1e-6)
    # Rosenbrock with x1 <= 0.5 stays inside the box and lowers the cost
    start = rng.uniform(-1.0, 0.4, (6, 2))
    box = least_squares_batch(_rosenbrock, start, upper=np.array([0.5, np.inf]))
    assert np.all(box.x[:, 0] <= 0.5)
    assert np.all(box.cost <= np.sum(_rosenbrock(start, None)[0] ** 2, axis=1))
    # a cost below cost_tol at the start ends at once; max_iter bounds the iterations
    done = least_squares_batch(_rosenbrock, np.ones((2, 2)), cost_tol=1e-24)
    assert done.converged.all() and np.all(done.n_iter == 0)
    short = least_squares_batch(_rosenbrock, np.full((1, 2), -1.5), max_iter=2, xtol=0.0)
    assert short.n_iter[0] == 2 and not short.converged[0]
    with pytest.raises(InputError, match=r"expected shape \(K, n\)"):
        least_squares_batch(_rosenbrock, np.zeros(2))
