"""Lie-group kernels against scipy (an independent oracle), round trips, batch vs loop."""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from hallnb import InputError
from hallnb.kernels.lie import (
    _ad_se3,
    _hat_se3,
    _vee_so3,
    exp_se3,
    exp_so3,
    hat_so3,
    inverse_se3,
    log_se3,
    log_so3,
    right_jacobian_se3,
)
from tests.conftest import CLOSE, FD_TOL, ROUND_OFF, TIGHT


def hat_se3(xi):
    """A twist's matrix in se(3) (the tests' oracles take matrices)."""
    return _hat_se3(np.asarray(xi, dtype=float))


def vee_se3(X):
    """The twist of a matrix of se(3)."""
    return np.concatenate([_vee_so3(X[..., :3, :3]), X[..., :3, 3]], axis=-1)


def random_twists(rng, n, max_angle=np.pi * 0.95, lin=0.1):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    w = axis * rng.uniform(0, max_angle, size=(n, 1))
    v = rng.normal(scale=lin, size=(n, 3))
    return np.concatenate([w, v], axis=1)


def test_hat_vee_round_trip(rng):
    w = rng.normal(size=(7, 3))
    u = rng.normal(size=(7, 3))
    assert np.allclose(hat_so3(w) @ u[..., None], np.cross(w, u)[..., None])
    assert np.allclose(_vee_so3(hat_so3(w)), w)
    xi = rng.normal(size=(2, 5, 6))
    assert np.allclose(vee_se3(hat_se3(xi)), xi)


def test_exp_so3_against_scipy(rng):
    w = random_twists(rng, 200)[:, :3]
    assert np.allclose(exp_so3(w), Rotation.from_rotvec(w).as_matrix(), atol=TIGHT)


def test_exp_se3_against_expm(rng):
    xi = random_twists(rng, 100)
    ours = exp_se3(xi)
    ref = np.stack([scipy.linalg.expm(hat_se3(x)) for x in xi])
    assert np.allclose(ours, ref, atol=TIGHT)


def test_log_se3_against_logm(rng):
    xi = random_twists(rng, 100, max_angle=3.0)
    g = exp_se3(xi)
    ref = np.stack([vee_se3(np.real(scipy.linalg.logm(gi))) for gi in g])
    assert np.allclose(log_se3(g), ref, atol=1e-8)  # logm itself is accurate to ~1e-9
    assert np.allclose(log_se3(g), xi, atol=TIGHT)


def test_log_so3_against_scipy(rng):
    R = Rotation.random(300, random_state=1)
    assert np.allclose(log_so3(R.as_matrix()), R.as_rotvec(), atol=TIGHT)


@pytest.mark.parametrize("angle", [0.0, 1e-14, 1e-9, 1e-6, 1e-3, 0.009999, 0.010001, 0.5])
def test_near_zero_accurate(angle, rng):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    xi = np.concatenate([axis * angle, [0.02, -0.01, 0.03]])
    g = exp_se3(xi)
    assert np.all(np.isfinite(g))
    ref = scipy.linalg.expm(hat_se3(xi))
    assert np.allclose(g, ref, atol=TIGHT, rtol=0)
    assert np.allclose(log_se3(g), xi, atol=TIGHT, rtol=0)


@pytest.mark.parametrize("delta", [0.0, 1e-12, 1e-8, 1e-5, 1e-3, 0.1])
def test_near_pi_finite_and_accurate(delta, rng):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    w = axis * (np.pi - delta)
    R = Rotation.from_rotvec(w).as_matrix()
    w_back = log_so3(R)
    assert np.all(np.isfinite(w_back))
    # at exactly pi the sign of the axis is ambiguous: compare rotations, and angles
    assert np.allclose(exp_so3(w_back), R, atol=TIGHT)
    assert np.isclose(np.linalg.norm(w_back), np.pi - delta, atol=TIGHT)
    if delta > 1e-6:
        assert np.allclose(w_back, w, atol=CLOSE)
    xi = np.concatenate([w, [0.01, 0.02, -0.03]])
    g = exp_se3(xi)
    assert np.allclose(exp_se3(log_se3(g)), g, atol=TIGHT)


def test_exp_log_round_trip_group(rng):
    R = Rotation.random(50, random_state=3).as_matrix()
    g = np.zeros((50, 4, 4))
    g[:, :3, :3] = R
    g[:, :3, 3] = rng.normal(size=(50, 3))
    g[:, 3, 3] = 1
    assert np.allclose(exp_se3(log_se3(g)), g, atol=TIGHT)


def test_batch_equals_loop(rng):
    xi = random_twists(rng, 24).reshape(2, 3, 4, 6)
    g = exp_se3(xi)
    loop = np.stack([exp_se3(x) for x in xi.reshape(-1, 6)]).reshape(g.shape)
    assert np.array_equal(g, loop)
    back = log_se3(g)
    loop_back = np.stack([log_se3(x) for x in g.reshape(-1, 4, 4)]).reshape(back.shape)
    assert np.array_equal(back, loop_back)


def test_inverse_and_ad(rng):
    xi = random_twists(rng, 20)
    g = exp_se3(xi)
    assert np.allclose(inverse_se3(g) @ g, np.eye(4), atol=TIGHT)
    assert np.allclose(inverse_se3(g), np.linalg.inv(g), atol=TIGHT)
    # ad_xi eta = vee([xi^, eta^]) (the adjoint matrix under right_jacobian_se3)
    eta = rng.normal(size=(20, 6))
    A, E = hat_se3(xi), hat_se3(eta)
    assert np.allclose(np.einsum("nij,nj->ni", _ad_se3(xi), eta), vee_se3(A @ E - E @ A))


@pytest.mark.parametrize("scale", [1e-4, 1e-2, 0.3, 2.5])
def test_right_jacobian_finite_differences(scale, rng):
    xi = random_twists(rng, 10) * scale
    T = right_jacobian_se3(xi)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        fd = vee_se3(np.linalg.inv(exp_se3(xi)) @ (exp_se3(xi + d) - exp_se3(xi - d)) / (2 * h))
        assert np.allclose(T[:, :, k], fd, atol=FD_TOL)


def test_bad_input_messages():
    with pytest.raises(InputError, match=r"expected shape \(\.\.\., 6\), got \(5, 3\)"):
        exp_se3(np.zeros((5, 3)))
    with pytest.raises(InputError, match="NaN"):
        exp_se3(np.array([np.nan, 0, 0, 1, 0, 0]))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        log_se3(np.eye(3))


@pytest.mark.parametrize(
    ("func", "arg", "shape"),
    [
        (hat_so3, np.zeros(4), r"\(\.\.\., 3\), got \(4,\)"),
        (hat_so3, np.float64(1.0), r"\(\.\.\., 3\), got \(\)"),
    ],
)
def test_hat_vee_ad_refuse_wrong_shapes(func, arg, shape):
    with pytest.raises(InputError, match="expected shape " + shape):
        func(arg)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_hat_refuses_non_finite(bad):
    func = hat_so3
    x = np.zeros((2, 3))
    x[1].flat[1] = bad
    with pytest.raises(InputError, match="expected finite values"):
        func(x)


@pytest.mark.parametrize(
    "w",
    [
        [1e155, 1e155, 0.0],  # |w| overflows
        [1.2e154, 1.2e154, 0.0],  # |w| finite, |w|^2 overflows in hat(w)^2
        [1e300, 0.0, 0.0],
    ],
)
def test_exp_refuses_overflowing_angles(w):
    with pytest.raises(InputError, match=r"rotation vector: expected .*overflow"):
        exp_so3(np.array(w))
    with pytest.raises(InputError, match=r"twist: expected .*overflow"):
        exp_se3(np.array([*w, 0.0, 0.0, 0.0]))
    with pytest.raises(InputError, match=r"twist: expected .*overflow"):
        right_jacobian_se3(np.array([*w, 0.0, 0.0, 0.0]))
    # a batch with one bad row is refused as a whole, and says which row
    batch = np.zeros((3, 3))
    batch[2] = w
    with pytest.raises(InputError, match=r"index \(2,\)"):
        exp_so3(batch)


def test_exp_large_but_finite_angles_stay_finite():
    w = np.array([[1e100, 0.0, 0.0], [3e5, -2e5, 1e5]])
    R = exp_so3(w)
    assert np.all(np.isfinite(R))
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=ROUND_OFF)


def _pose(R, r=(0.1, 0.0, 0.0)):
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = r
    return g


@pytest.mark.parametrize(
    ("R", "what"),
    [
        (np.zeros((3, 3)), "zero"),
        (np.diag([1.0, 1.0, -1.0]), "reflection"),
        (2.0 * np.eye(3), "scaled"),
        (np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "sheared"),
    ],
)
def test_logs_refuse_non_rotations(R, what):
    with pytest.raises(InputError, match=r"rotation matrix: expected .*orthonormal.*det \+1"):
        log_so3(R)
    with pytest.raises(InputError, match=r"pose: expected .*orthonormal.*det \+1"):
        log_se3(_pose(R))
    batch = np.stack([np.eye(3), np.eye(3), R])
    with pytest.raises(InputError, match=r"index \(2,\)"):
        log_so3(batch)


def test_log_se3_refuses_a_bad_last_row():
    g = _pose(np.eye(3))
    g[3] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(InputError, match=r"pose: expected last row \(0, 0, 0, 1\)"):
        log_se3(g)


def test_logs_accept_rotations_within_tolerance(rng):
    R = Rotation.random(20, random_state=5).as_matrix()
    R_noisy = R + 1e-9 * rng.normal(size=R.shape)  # e.g. from rounded quaternions
    assert np.allclose(log_so3(R_noisy), log_so3(R), atol=1e-8)


def _mp_exp_se3(xi):
    """exp of a twist ``[w; v]`` in 80-digit arithmetic: ``(R, r)`` as mpmath matrices."""
    mp = mpmath.mp
    w = mpmath.matrix([mp.mpf(x) for x in xi[:3]])
    v = mpmath.matrix([mp.mpf(x) for x in xi[3:]])
    t = mpmath.sqrt(sum(x * x for x in w))
    W = mpmath.matrix([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    W2 = W * W
    a, b, c = mpmath.sin(t) / t, (1 - mpmath.cos(t)) / t**2, (t - mpmath.sin(t)) / t**3
    eye = mpmath.eye(3)
    return eye + a * W + b * W2, (eye + b * W + c * W2) * v


@pytest.mark.parametrize(
    "angle",
    [1e-4, 0.009, 0.0099999, 0.01, 0.0100001, 0.0101, 0.011, 0.015, 0.02, 0.05, 0.1, 0.7, 2.0, 3.0],
)
def test_log_se3_linear_part_against_mpmath(angle, rng):
    mpmath.mp.dps = 80
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    xi = np.concatenate([axis * angle, rng.normal(scale=0.05, size=3)])
    R_mp, r_mp = _mp_exp_se3(xi)
    g = np.eye(4)
    g[:3, :3] = np.array(R_mp.tolist(), dtype=float)
    g[:3, 3] = np.array(r_mp.tolist(), dtype=float).ravel()
    # xi is the exact log of the exact g; g holds it rounded to double (1e-16 relative)
    v = log_se3(g)[3:]
    rel = np.linalg.norm(v - xi[3:]) / np.linalg.norm(xi[3:])
    assert rel < 1e-14, rel
