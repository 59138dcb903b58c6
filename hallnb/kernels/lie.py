"""Lie-group kernels for SO(3) and SE(3), batch-first.

Conventions (SPEC section 2): a twist or screw strain is ``xi = [w; v]`` with the
angular part first (SoRoSim order). Every function takes any leading batch shape:
``(..., 3) <-> (..., 3, 3)`` and ``(..., 6) <-> (..., 4, 4)``. No Python loops over
samples.

Every public function checks its argument once, vectorised, and raises
:class:`~hallnb.errors.InputError` for a wrong trailing shape (``expected shape (..., 3),
got (4,)``) or NaN/infinite entries. The exponentials also refuse inputs so large that
their powers overflow float64 (instead of returning NaN); the logarithms refuse matrices
that are not rotations (orthonormal, ``det = +1``, within :data:`ROTATION_TOL`). The
private ``_``-prefixed kernels skip these checks for callers whose inputs are checked.

References
----------
Adamu et al., "3-Axis Angular Strain Estimation With Hall Effect Sensors for
Proprioception of Soft Robotic Manipulators", IEEE RA-L 10(9), 2025: eq. (2) and
the Appendix (closed-form exponential).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch

#: Below this rotation angle (rad) the tangent operator (:func:`right_jacobian_se3`) and
#: ``V^-1`` of :func:`log_se3` switch to their Taylor series.
SMALL_ANGLE = 1e-2

#: Below this rotation angle (rad) the coefficients of the exponential, ``sin t / t``,
#: ``(1 - cos t) / t^2``, ``(t - sin t) / t^3`` and the derivatives of the last two
#: (:func:`exp_so3`, :func:`exp_se3`, :func:`log_so3` and the lanes-last kernels of
#: :mod:`hallnb.kernels.lanes`), switch to their Taylor series. Above it the closed forms
#: lose at most ``eps / t^2`` (``eps / t^4`` for the derivatives) to cancellation.
SERIES_ANGLE = 0.1

#: Largest ``|R^T R - I|`` entry, and ``|det R - 1|``, that :func:`log_so3` and
#: :func:`log_se3` accept as a rotation: loose enough for a rotation built from data rounded
#: to 6 decimals (a Motive export), tight enough to refuse a zero, scaled, sheared or
#: reflected matrix.
ROTATION_TOL = 1e-5

#: The exponentials of inputs whose entries all lie below this magnitude cannot overflow
#: float64 (their highest power, ``t^5`` in :func:`right_jacobian_se3`, stays below 1e251),
#: so they skip the overflow check on the result.
_SAFE_MAGNITUDE = 1e50


# ----------------------------------------------------------------------------- checks
def _first_bad(bad: np.ndarray) -> tuple[int, ...]:
    """Batch index of the first True entry of ``bad`` (shape = batch shape)."""
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), bad.shape))


def _overflow_checked(kernel: Callable[..., np.ndarray], x: np.ndarray, name: str, *args: int):
    """``kernel(x, *args)`` of an exponential, raising if its (matrix) result overflowed.

    The input ``x`` (``(..., 3)`` or ``(..., 6)``) is finite (checked at entry); a
    non-finite result means powers of its angle or length overflowed float64. Inputs
    below :data:`_SAFE_MAGNITUDE` cannot overflow and skip the check.
    """
    if np.max(np.abs(x), initial=0.0) < _SAFE_MAGNITUDE:
        return kernel(x, *args)
    with np.errstate(over="ignore", invalid="ignore"):
        out = kernel(x, *args)
    ok = np.isfinite(out)
    if ok.all():
        return out
    bad = ~ok.all(axis=(-2, -1))
    idx = _first_bad(bad)
    row = x[idx]
    with np.errstate(over="ignore"):
        t = float(np.linalg.norm(row[:3]))
    lin = f", |v| = {float(np.max(np.abs(row[3:]))):.3g}" if row.shape[-1] == 6 else ""
    raise InputError(
        f"{name}: expected a rotation angle (and length) whose powers stay finite in float64,"
        f" got an overflow (|w| = {t:.3g}{lin}) at index {idx}"
    )


def _check_rotation(R: np.ndarray, name: str) -> None:
    """Refuse matrices ``(..., 3, 3)`` that are not rotations within :data:`ROTATION_TOL`.

    Cheap and vectorised: ``max |R^T R - I|`` and the sign of ``det R`` (the triple
    product of the rows).
    """
    E = np.swapaxes(R, -1, -2) @ R - np.eye(3)
    err = np.max(np.abs(E), axis=(-2, -1))
    det = np.einsum("...i,...i->...", R[..., 0, :], np.cross(R[..., 1, :], R[..., 2, :]))
    bad = (err > ROTATION_TOL) | (np.abs(det - 1.0) > ROTATION_TOL)
    if np.any(bad):
        idx = _first_bad(np.asarray(bad))
        n_bad, n = int(np.count_nonzero(bad)), int(np.size(bad))
        raise InputError(
            f"{name}: expected an orthonormal rotation part with det +1 (|R^T R - I| and"
            f" |det R - 1| <= {ROTATION_TOL:g}), got {n_bad} of {n} matrices off, the first"
            f" at index {idx} with max |R^T R - I| = {float(np.asarray(err)[idx]):.3g} and"
            f" det R = {float(np.asarray(det)[idx]):.3g}"
        )


# ----------------------------------------------------------------------------- hat / vee
# The public functions check their argument once (shape, finite values); the private
# ``_hat_so3`` and ``_vee_so3`` skip that for the kernels below, whose inputs are checked.
def _hat_so3(w: np.ndarray) -> np.ndarray:
    out = np.zeros((*w.shape[:-1], 3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def _vee_so3(W: np.ndarray) -> np.ndarray:
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        axis=-1,
    )


def _hat_se3(xi: np.ndarray) -> np.ndarray:
    out = np.zeros((*xi.shape[:-1], 4, 4))
    out[..., :3, :3] = _hat_so3(xi[..., :3])
    out[..., :3, 3] = xi[..., 3:]
    return out


def _ad_se3(xi: np.ndarray) -> np.ndarray:
    W = _hat_so3(xi[..., :3])
    out = np.zeros((*xi.shape[:-1], 6, 6))
    out[..., :3, :3] = W
    out[..., 3:, 3:] = W
    out[..., 3:, :3] = _hat_so3(xi[..., 3:])
    return out


def hat_so3(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of a vector, ``hat(w) @ u = w x u``.

    Parameters
    ----------
    w : (..., 3) array
        Vectors (a rotation vector in rad, an angular strain in rad/m, a position in m).

    Returns
    -------
    (..., 3, 3) array
        ``[[0, -w3, w2], [w3, 0, -w1], [-w2, w1, 0]]``, in the unit of ``w``.

    Raises
    ------
    InputError
        For another trailing shape or non-finite values.
    """
    return _hat_so3(as_batch(w, (3,), "vector"))


# ----------------------------------------------------------------------------- coefficients
# The coefficients of the exponential of a rotation vector of angle ``t``, and the
# derivatives of two of them, are computed in one place for every kernel (the reference
# exponentials here and the lanes-last marker kinematics of :mod:`hallnb.kernels.lanes`):
# from ``t^2``, closed forms above :data:`SERIES_ANGLE` and Taylor series below it.
def _closed_coefficients(t2: np.ndarray, derivatives: bool) -> list[np.ndarray]:
    """Closed forms of the coefficients of :func:`_rodrigues_coefficients`, 1-D ``t2 > 0``."""
    t = np.sqrt(t2)
    s, c = np.sin(t), np.cos(t)
    inv2 = 1.0 / t2
    inv3 = inv2 / t
    out = [s / t, (1 - c) * inv2, (t - s) * inv3]
    if derivatives:
        out.append((t * s - 2 + 2 * c) * (inv2 * inv2))
        out.append((3 * s - 2 * t - t * c) * (inv2 * inv3))
    return out


def _series_coefficients(u: np.ndarray, derivatives: bool) -> list[np.ndarray]:
    """Taylor series (Horner in ``u = t^2``) of the coefficients of
    :func:`_rodrigues_coefficients`, for ``t`` below :data:`SERIES_ANGLE`.

    Five terms for the coefficients, four for the derivatives: the first term left out
    is below 3e-18 relative at ``t = 0.1``.
    """
    out = [
        1 + u * (-1 / 6 + u * (1 / 120 + u * (-1 / 5040 + u / 362880))),
        0.5 + u * (-1 / 24 + u * (1 / 720 + u * (-1 / 40320 + u / 3628800))),
        1 / 6 + u * (-1 / 120 + u * (1 / 5040 + u * (-1 / 362880 + u / 39916800))),
    ]
    if derivatives:
        out.append(-1 / 12 + u * (1 / 180 + u * (-1 / 6720 + u / 453600)))
        out.append(-1 / 60 + u * (1 / 1260 + u * (-1 / 60480 + u / 4989600)))
    return out


def _rodrigues_coefficients(t2: np.ndarray, derivatives: bool = False) -> tuple[np.ndarray, ...]:
    """Coefficients of the SO(3) and SE(3) exponentials from the squared angle.

    Parameters
    ----------
    t2 : (...) array
        Squared rotation angle ``t^2 = |w|^2`` (rad^2), finite and >= 0.
    derivatives : bool
        Also return ``a'(t) / t`` and ``b'(t) / t``.

    Returns
    -------
    tuple of (...) arrays
        ``sinc = sin t / t``, ``a = (1 - cos t) / t^2``, ``b = (t - sin t) / t^3`` (the
        Appendix's closed form: ``exp(W) = I + sinc W + a W^2``, and
        ``exp(X) = I + X + a X^2 + b X^3`` in SE(3)) and, with ``derivatives``,
        ``da = a'(t) / t = (t sin t - 2 + 2 cos t) / t^4`` and
        ``db = b'(t) / t = (3 sin t - 2 t - t cos t) / t^5``. Closed forms
        (:func:`_closed_coefficients`) at and above :data:`SERIES_ANGLE`, Taylor series
        (:func:`_series_coefficients`) below it.
    """
    shape = np.shape(t2)
    t2 = np.asarray(t2, dtype=float).reshape(-1)
    small = t2 < SERIES_ANGLE**2
    out = _closed_coefficients(np.where(small, 1.0, t2), derivatives)
    if np.any(small):
        k = np.nonzero(small)
        for c, series in zip(out, _series_coefficients(t2[k], derivatives)):
            c[k] = series
    return tuple(c.reshape(shape) for c in out)


# ----------------------------------------------------------------------------- SO(3)
def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues' formula).

    ``exp(w^) = I + (sin t / t) w^ + ((1 - cos t) / t^2) w^2`` with ``t = |w|``, the
    coefficients in Taylor series below :data:`SERIES_ANGLE`.

    Parameters
    ----------
    w : (..., 3) array
        Rotation vectors (rad).

    Returns
    -------
    (..., 3, 3) array
        Rotation matrices.

    Raises
    ------
    InputError
        For a wrong shape, non-finite values, or an angle so large (above about 1e154 rad)
        that its square overflows float64.
    """
    return _overflow_checked(_exp_so3, as_batch(w, (3,), "rotation vector"), "rotation vector")


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """:func:`exp_so3` of a checked rotation vector."""
    sinc, a, _ = _rodrigues_coefficients(np.einsum("...i,...i->...", w, w))
    W = _hat_so3(w)
    eye = np.broadcast_to(np.eye(3), W.shape)
    return eye + sinc[..., None, None] * W + a[..., None, None] * (W @ W)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, the inverse of :func:`exp_so3`.

    The angle comes from ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``, accurate over the
    whole range. Near zero the axis scaling uses the series of ``t / sin t``; beyond
    ``3 pi / 4`` the axis is taken from the symmetric part ``(R + R^T) / 2 - cos t I =
    (1 - cos t) a a^T`` and its sign from the skew part, so the result stays finite and
    accurate up to and at ``pi``.

    Parameters
    ----------
    R : (..., 3, 3) array
        Rotation matrices.

    Returns
    -------
    (..., 3) array
        Rotation vectors (rad), of norm in ``[0, pi]``.

    Raises
    ------
    InputError
        Unless ``R`` is orthonormal with ``det R = +1`` within :data:`ROTATION_TOL` (a
        zero matrix, a reflection or a scaled matrix has no rotation vector).
    """
    R = as_batch(R, (3, 3), "rotation matrix")
    _check_rotation(R, "rotation matrix")
    return _log_so3(R)


def _log_so3(R: np.ndarray) -> np.ndarray:
    """:func:`log_so3` of checked rotations."""
    s = _vee_so3(R)  # = sin(t) * axis
    sin_t = np.linalg.norm(s, axis=-1)
    cos_t = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    t = np.arctan2(sin_t, cos_t)

    # generic / small-angle branch: w = s * t / sin t
    w_gen = s / _rodrigues_coefficients(t * t)[0][..., None]

    # near-pi branch
    near_pi = t > 0.75 * np.pi
    if np.any(near_pi):
        S = 0.5 * (R + np.swapaxes(R, -1, -2)) - cos_t[..., None, None] * np.eye(3)
        one_m_cos = np.where(near_pi, 1.0 - cos_t, 1.0)
        aat = S / one_m_cos[..., None, None]
        diag = np.diagonal(aat, axis1=-2, axis2=-1)
        j = np.argmax(diag, axis=-1)
        col = np.take_along_axis(aat, j[..., None, None], axis=-1)[..., 0]
        a = col / np.sqrt(np.maximum(np.take_along_axis(diag, j[..., None], -1), 1e-300))
        sign = np.where(np.sum(a * s, axis=-1) < 0.0, -1.0, 1.0)
        w_pi = a * (sign * t)[..., None]
        return np.where(near_pi[..., None], w_pi, w_gen)
    return w_gen


# ----------------------------------------------------------------------------- SE(3)
def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Exponential map of se(3): the pose reached along a constant twist.

    The closed form of the paper's Appendix (used in eq. (2), ``g_i(X) = exp(X xi^)``):

    .. math::
        \\exp(\\hat\\Omega) = I_4 + \\hat\\Omega + \\frac{1-\\cos\\theta}{\\theta^2}\\hat\\Omega^2
        + \\frac{\\theta - \\sin\\theta}{\\theta^3}\\hat\\Omega^3,
        \\quad \\theta = \\|\\Omega_{1:3}\\|,

    with the Taylor series of both coefficients below :data:`SERIES_ANGLE`.

    Parameters
    ----------
    xi : (..., 6) array
        Twists ``[w; v]``, angular part first (rad, m); in eq. (2) ``X xi_i``.

    Returns
    -------
    (..., 4, 4) array
        Rigid transforms (rotation and translation in m).

    Raises
    ------
    InputError
        For a wrong shape, non-finite values, or a twist so large that the powers of
        ``Omega^`` overflow float64.
    """
    return _overflow_checked(_exp_se3, as_batch(xi, (6,), "twist"), "twist")


def _exp_se3(xi: np.ndarray) -> np.ndarray:
    """:func:`exp_se3` of a checked twist."""
    w = xi[..., :3]
    _, a, b = _rodrigues_coefficients(np.einsum("...i,...i->...", w, w))
    X = _hat_se3(xi)
    X2 = X @ X
    eye = np.broadcast_to(np.eye(4), X.shape)
    return eye + X + a[..., None, None] * X2 + b[..., None, None] * (X2 @ X)


def _coef_vinv(t: np.ndarray) -> np.ndarray:
    """(1 - t sin t / (2 (1 - cos t))) / t^2, the W^2 coefficient of V^-1; finite on [0, pi].

    Evaluated in the half-angle form ``(1 - (t/2) / tan(t/2)) / t^2``: ``1 - cos t``
    cancels for small ``t`` (it lost 3-4 digits just above :data:`SMALL_ANGLE`), while
    ``tan(t/2)`` is accurate to the last bit.
    """
    small = t < SMALL_ANGLE
    ts = np.where(small, 1.0, t)
    t2 = t * t
    series = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    half = 0.5 * ts
    exact = (1.0 - half / np.tan(half)) / (ts * ts)
    return np.where(small, series, exact)


def log_se3(g: np.ndarray) -> np.ndarray:
    """Logarithm of SE(3), the inverse of :func:`exp_se3`.

    ``w = log_so3(R)`` and ``v = V(w)^{-1} r`` with
    ``V^{-1} = I - W/2 + c(t) W^2``. Exact near zero (series) and finite up to ``pi``;
    it replaces the Appendix's closed form, which is singular at ``theta = 0``.
    Used by eq. (6): ``xi_1 = log(g_tr)^vee / L_1``.

    Parameters
    ----------
    g : (..., 4, 4) array
        Rigid transforms (translation in m).

    Returns
    -------
    (..., 6) array
        Twists ``[w; v]`` (rad, m), ``|w|`` in ``[0, pi]``.

    Raises
    ------
    InputError
        Unless the rotation part is orthonormal with ``det = +1`` and the last row is
        ``(0, 0, 0, 1)``, both within :data:`ROTATION_TOL`.
    """
    g = as_batch(g, (4, 4), "pose")
    last = np.max(np.abs(g[..., 3, :] - (0.0, 0.0, 0.0, 1.0)), axis=-1)
    if np.any(last > ROTATION_TOL):
        idx = _first_bad(np.asarray(last > ROTATION_TOL))
        raise InputError(
            f"pose: expected last row (0, 0, 0, 1) of a rigid transform, got"
            f" {np.asarray(g[idx][3]).tolist()} at index {idx}"
        )
    _check_rotation(g[..., :3, :3], "pose")
    w = _log_so3(g[..., :3, :3])
    t = np.linalg.norm(w, axis=-1)[..., None, None]
    W = _hat_so3(w)
    Vinv = np.eye(3) - 0.5 * W + _coef_vinv(t) * (W @ W)
    v = np.einsum("...ij,...j->...i", Vinv, g[..., :3, 3])
    return np.concatenate([w, v], axis=-1)


def inverse_se3(g: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms, in closed form.

    Parameters
    ----------
    g : (..., 4, 4) array
        Rigid transforms ``[R, r]`` (translation in m); not checked for orthonormality.

    Returns
    -------
    (..., 4, 4) array
        ``[R^T, -R^T r]``.
    """
    g = as_batch(g, (4, 4), "pose")
    Rt = np.swapaxes(g[..., :3, :3], -1, -2)
    out = np.zeros_like(g)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, g[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def right_jacobian_se3(xi: np.ndarray, terms: int = 8) -> np.ndarray:
    """Tangent operator ``T(xi)`` of the SE(3) exponential.

    It satisfies ``exp(xi + d)  = exp(xi) exp((T(xi) d)^)`` to first order in ``d``, i.e.
    ``T = sum_k (-ad_xi)^k / (k+1)!``. Closed form (Boyer/Renda, as in SoRoSim):

    .. math::
        T = I - c_1 ad + c_2 ad^2 - c_3 ad^3 + c_4 ad^4

    with ``c_1 = (4 - 4 cos t - t sin t) / (2 t^2)``, ``c_2 = (4 t - 5 sin t + t cos t) /
    (2 t^3)``, ``c_3 = (2 - 2 cos t - t sin t) / (2 t^4)``, ``c_4 = (2 t - 3 sin t +
    t cos t) / (2 t^5)``; below :data:`SMALL_ANGLE` the power series (``terms`` terms).
    :meth:`hallnb.kernels.rod.Rod.points_jacobian` builds the eq. (7) Jacobian on it.

    Parameters
    ----------
    xi : (..., 6) array
        Twists ``[w; v]``, angular part first (rad, m).
    terms : int
        Terms of the power series below :data:`SMALL_ANGLE`.

    Returns
    -------
    (..., 6, 6) array
        ``T(xi)``, dimensionless on twists.

    Raises
    ------
    InputError
        For a wrong shape, non-finite values, or a twist so large that these powers
        overflow float64.
    """
    return _overflow_checked(_right_jacobian_se3, as_batch(xi, (6,), "twist"), "twist", terms)


def _right_jacobian_se3(xi: np.ndarray, terms: int) -> np.ndarray:
    """:func:`right_jacobian_se3` of a checked twist."""
    A = -_ad_se3(xi)
    t = np.linalg.norm(xi[..., :3], axis=-1)[..., None, None]
    eye = np.broadcast_to(np.eye(6), A.shape)
    A2 = A @ A
    A3 = A2 @ A
    A4 = A3 @ A
    small = t < SMALL_ANGLE
    ts = np.where(small, 1.0, t)
    c, s = np.cos(ts), np.sin(ts)
    c1 = (4.0 - 4.0 * c - ts * s) / (2.0 * ts**2)
    c2 = (4.0 * ts - 5.0 * s + ts * c) / (2.0 * ts**3)
    c3 = (2.0 - 2.0 * c - ts * s) / (2.0 * ts**4)
    c4 = (2.0 * ts - 3.0 * s + ts * c) / (2.0 * ts**5)
    closed = eye + c1 * A + c2 * A2 + c3 * A3 + c4 * A4
    if not np.any(small):
        return closed
    series = np.array(eye)
    term = np.array(eye)
    fact = 1.0
    for k in range(1, terms):
        term = term @ A
        fact *= k + 1
        series = series + term / fact
    return np.where(small, series, closed)
