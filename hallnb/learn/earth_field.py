"""The Earth's field along the chain: the part of it that the segments below a sensor
turn (:func:`earth_change`, PCAS eq. (2) and (4)) and its fit on a training take
(:func:`estimate_earth_field`). :mod:`hallnb.learn.earth` removes it before the strain
networks read the field; its module docstring derives the split.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch, positive_lengths
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.manipulator import Manipulator
from hallnb.kernels.poly import poly_features
from hallnb.learn._split import frame_rows
from hallnb.learn.numpy_net import _vec3


def sensor_arcs(manipulator: Manipulator) -> np.ndarray:
    """Where each sensor sits in its own segment: ``X_i`` of the module docstring.

    Parameters
    ----------
    manipulator : Manipulator
        The rig: segment lengths and ``sensor_s`` (arc length of each sensor from the
        base, m), one sensor per segment, sensor ``i`` on segment ``i``.

    Returns
    -------
    (N,) array
        Arc length of sensor ``i`` from the base of segment ``i`` (m), in ``[0, L_i]``.

    Raises
    ------
    InputError
        Not a Manipulator, or a sensor that does not sit on its own segment.
    """
    if not isinstance(manipulator, Manipulator):
        raise InputError(
            f"manipulator: expected a hallnb.kernels.manipulator.Manipulator, got "
            f"{type(manipulator).__name__}"
        )
    s = np.asarray(manipulator.sensor_s, dtype=float)
    L = np.asarray(manipulator.lengths, dtype=float)
    X = s - np.concatenate([[0.0], np.cumsum(L)[:-1]])
    tol = 1e-9
    bad = np.flatnonzero((X < -tol) | (X > L + tol))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"manipulator.sensor_s: expected sensor {i + 1} on segment {i + 1} "
            f"(arc length {s[i] - X[i]:g} to {s[i] - X[i] + L[i]:g} m), got {s[i]:g} m"
        )
    return np.clip(X, 0.0, L)


def _geometry(lengths: object, sensor_arcs: object) -> tuple[np.ndarray, np.ndarray]:
    L = np.asarray(positive_lengths(lengths), dtype=float)
    X = as_batch(sensor_arcs, (), "sensor_arcs (m)").reshape(-1)
    if X.shape != L.shape or np.any(X < 0) or np.any(X > L + 1e-12):
        raise InputError(
            f"sensor_arcs (m): expected one arc length in [0, L_i] per segment "
            f"({L.size}), got {X.tolist()}"
        )
    return L, X


def earth_change(q: object, earth: object, lengths: object, sensor_arcs: object) -> np.ndarray:
    """The part of the Earth's field at each sensor that the segments below turn.

    ``dE_i = exp(X_i q_i^)^T (R_b,i^T - I) E`` with ``R_b,i = exp(L_1 q_1^) ...
    exp(L_i-1 q_i-1^)`` (PCAS, eq. (2) and (4)); zero for segment 1.

    Parameters
    ----------
    q : (..., N, 3) array
        Strains of every segment (rad/m): the chain and each sensor's own rotation.
    earth : (3,) array
        The Earth's field in the rod's base frame ``E`` (T).
    lengths : sequence of N floats
        Segment lengths ``L_i`` (m).
    sensor_arcs : (N,) array
        Arc length of each sensor in its segment ``X_i`` (m), :func:`sensor_arcs`.

    Returns
    -------
    (..., N, 3) array
        ``dE_i`` in each sensor's frame (T).
    """
    L, X = _geometry(lengths, sensor_arcs)
    E = _vec3(earth, "earth (T, base frame)")
    q = as_batch(q, (L.size, 3), "q (strains, rad/m)")
    out = np.zeros(q.shape)
    Rb = None
    for i in range(L.size):
        if Rb is not None:
            v = np.einsum("...ji,j->...i", Rb, E) - E  # (R_b^T - I) E
            out[..., i, :] = np.einsum("...ji,...j->...i", exp_so3(X[i] * q[..., i, :]), v)
        if i < L.size - 1:
            Ri = exp_so3(L[i] * q[..., i, :])
            Rb = Ri if Rb is None else Rb @ Ri
    return out


@dataclass(frozen=True)
class EarthFit:
    """The Earth's field in the rod's base frame, as fitted on a training take.

    Parameters
    ----------
    earth : (3,) array
        ``E`` (T), in the rod's base frame (x along the clamped rod).
    stderr : (3,) array
        Its standard errors (T) from the fit's Jacobian; they treat frames as
        independent, so with labels whose errors persist over many frames they are
        optimistic. NaN where not fitted.
    residual_rms : float
        RMS of the strain residuals of the fit (rad/m), at ``earth``.
    residual_rms_zero : float
        The same with ``E = 0``: how much the Earth's term explains.
    n_frames : int
        Frames used.
    degree : int
        Degree of the polynomial field maps (0 where not fitted).
    source : str
        ``"fit"`` (:func:`estimate_earth_field`), ``"given"`` (passed in) or
        ``"one segment"`` (nothing below the sensor: ``E`` is not needed, zero).
    """

    earth: np.ndarray
    stderr: np.ndarray
    residual_rms: float
    residual_rms_zero: float
    n_frames: int
    degree: int
    source: str

    def to_dict(self) -> dict[str, Any]:
        """The fit as JSON-ready values (T, rad/m).

        Returns
        -------
        dict
            ``earth_T``, ``stderr_T`` (lists of 3; None for NaN), ``residual_rms``,
            ``residual_rms_zero``, ``n_frames``, ``degree``, ``source``.
        """

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "earth_T": [float(v) for v in self.earth],
            "stderr_T": [num(v) for v in self.stderr],
            "residual_rms": num(self.residual_rms),
            "residual_rms_zero": num(self.residual_rms_zero),
            "n_frames": int(self.n_frames),
            "degree": int(self.degree),
            "source": str(self.source),
        }


def estimate_earth_field(
    B: object,
    q: object,
    lengths: object,
    sensor_arcs: object,
    *,
    rows: object | None = None,
    degree: int = 3,
    max_frames: int | None = 60_000,
) -> EarthFit:
    """Fit the Earth's field in the base frame ``E`` from a training take.

    For every sensor behind the first, ``q_i ~ P_i(B_i - dE_i(q; E))``: the segment's
    strains are a polynomial ``P_i`` (degree ``degree`` in the standardised field) of
    the field with the chain's Earth change removed (:func:`earth_change`, eq. (2),
    (4)). ``E`` (shared by all sensors, 3 numbers) minimises the misfit of the ground-
    truth strains, with each ``P_i`` solved by linear least squares inside (variable
    projection) and a robust loss (``soft_l1``, scale the residuals' MAD at ``E = 0``),
    because mocap labels have outliers. The strains are the response, not the
    regressor: label noise in ``q_i`` then does not bias ``E`` as it would in a fit of
    the field on the strains (errors in variables).

    Parameters
    ----------
    B : (n, N, 3) array
        Measured field of every sensor in its own frame (T).
    q : (n, N, 3) array
        Ground-truth strains of the same frames (rad/m): mocap labels, or the truth.
    lengths : sequence of N floats
        Segment lengths (m).
    sensor_arcs : (N,) array
        Arc length of each sensor in its segment (m), :func:`sensor_arcs`.
    rows : (n,) bool array, optional
        The frames to fit on (the training block's ``label_ok``); default all.
        Frames with a non-finite value are left out.
    degree : int
        Degree of the field-to-strain polynomials, >= 1.
    max_frames : int, optional
        At most this many frames, evenly spaced in time (None: all).

    Returns
    -------
    EarthFit
        ``source="one segment"`` and ``E = 0`` for ``N = 1``: nothing below the sensor
        turns it, and the plain network absorbs all of the Earth's field.

    Raises
    ------
    InputError
        For wrong shapes, a degree below 1, or fewer frames than unknowns.
    """
    from scipy.optimize import least_squares

    L, X = _geometry(lengths, sensor_arcs)
    N = L.size
    B = as_batch(B, (N, 3), "B (field, T)", finite=False)
    q = as_batch(q, (N, 3), "q (strains, rad/m)", finite=False)
    if B.ndim != 3 or q.shape != B.shape:
        raise InputError(
            f"B, q: expected shapes (n, {N}, 3) and the same, got {B.shape} and {q.shape}"
        )
    if int(degree) < 1:
        raise InputError(f"degree: expected >= 1, got {degree}")
    degree = int(degree)
    nan3 = np.full(3, np.nan)
    if N == 1:
        return EarthFit(np.zeros(3), nan3, np.nan, np.nan, 0, 0, "one segment")
    keep = np.isfinite(B).all(axis=(1, 2)) & np.isfinite(q).all(axis=(1, 2))
    if rows is not None:
        keep &= frame_rows(rows, len(B), "rows")
    idx = np.flatnonzero(keep)
    if max_frames is not None and idx.size > int(max_frames):
        idx = idx[np.linspace(0, idx.size - 1, int(max_frames)).round().astype(int)]
    n_feat = len(poly_features(np.zeros((1, 3)), degree)[0])
    if idx.size < 4 * n_feat:
        raise InputError(
            f"estimate_earth_field: expected at least {4 * n_feat} usable frames for degree "
            f"{degree}, got {idx.size}"
        )
    Bs, qs = B[idx], q[idx]
    # dE_i = M_i E with M_i = exp(X_i q_i^)^T (R_b,i^T - I): linear in E
    M = np.zeros((len(idx), N, 3, 3))
    Rb = None
    for i in range(N):
        if Rb is not None:
            Ro = exp_so3(X[i] * qs[:, i])
            M[:, i] = np.einsum("nji,njk->nik", Ro, np.swapaxes(Rb, -1, -2) - np.eye(3))
        if i < N - 1:
            Ri = exp_so3(L[i] * qs[:, i])
            Rb = Ri if Rb is None else Rb @ Ri
    mu = Bs.mean(axis=0)
    sd = np.where(Bs.std(axis=0) > 0, Bs.std(axis=0), 1.0)

    def residuals(e: np.ndarray) -> np.ndarray:
        out = []
        for i in range(1, N):
            z = (Bs[:, i] - M[:, i] @ e - mu[i]) / sd[i]
            P = poly_features(z, degree)
            W, *_ = np.linalg.lstsq(P, qs[:, i], rcond=None)
            out.append((qs[:, i] - P @ W).ravel())
        return np.concatenate(out)

    r0 = residuals(np.zeros(3))
    scale = max(1.4826 * float(np.median(np.abs(r0 - np.median(r0)))), 1e-6)
    sol = least_squares(
        residuals,
        np.zeros(3),
        x_scale=1e-5,
        diff_step=1e-3,
        loss="soft_l1",
        f_scale=scale,
    )
    J = sol.jac
    dof = max(sol.fun.size - 3, 1)
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        stderr = np.sqrt(np.diag(np.linalg.inv(J.T @ J)) * s2)
    except np.linalg.LinAlgError:
        stderr = nan3
    rms = float(np.sqrt(np.mean(sol.fun**2)))
    return EarthFit(
        np.asarray(sol.x, dtype=float),
        stderr,
        rms,
        float(np.sqrt(np.mean(r0**2))),
        int(idx.size),
        degree,
        "fit",
    )
