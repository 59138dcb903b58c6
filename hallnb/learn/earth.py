"""The Earth's field along the chain: strain networks that see it turn with the rod.

A sensor measures its magnet's field plus the Earth's, turned into the sensor's frame
(SPEC section 3). With the base clamped, the Earth's field ``E`` is a constant vector in
the rod's base frame, and sensor ``i`` (at arc length ``X_i`` into segment ``i``) reads

    B_i = f_i(q_i) + R_s,i(q)^T E,    R_s,i = R_b,i exp(X_i q_i^),
    R_b,i = exp(L_1 q_1^) ... exp(L_i-1 q_i-1^)

(PCAS, eq. (2) and (4); the sensor's small mounting rotation is left out, about 1 uT).
Split the Earth's term in two:

    R_s,i^T E = exp(X_i q_i^)^T E  +  exp(X_i q_i^)^T (R_b,i^T - I) E.

The first part depends on the segment's own strains only, as the magnet's field does,
and the paper's per-sensor network (Sec. III-A) learns it with the rest. The second,
``dE_i`` (:func:`earth_change`), is what the segments below turn: the network of a
sensor on segment 2 or 3 cannot see it, and its error follows the pose of the chain
(docs/strainnet.md, "The Earth's field along the chain").

:class:`EarthChainNetSet` removes it. It estimates the segments in order from the base:
segment ``i``'s network reads ``B_i - dE_i(q_hat)``, with the chain ``R_b,i`` from the
estimates of segments ``1 .. i-1`` and its own rotation ``exp(X_i q_i^)`` from a
fixed-point iteration on its own estimate (``n_iter`` passes). On segment 1, and on a
one-segment rod, ``R_b = I`` and ``dE = 0``: it is the paper's network, unchanged.

``E`` is fitted on the training take (:func:`estimate_earth_field`) from the measured
fields and the ground-truth strains; :func:`train_earth_chain` does all of it, and the
fitted ``E`` travels in the model file (:meth:`EarthChainNetSet.save`; header metadata
``earth_chain``). Files without it load as the plain networks they are
(:func:`hallnb.learn.strainnet.load_strainnet`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations_with_replacement
from math import sin, sqrt
from pathlib import Path
from typing import Any

import numpy as np

from hallnb.errors import HallnbWarning, InputError
from hallnb.kernels.checks import as_batch, positive_lengths
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.manipulator import Manipulator
from hallnb.learn.strainnet import (
    DEFAULT_HIDDEN,
    ModelFileError,
    StrainNet,
    StrainNetSet,
    TimeSplit,
    TrainOptions,
    time_ordered_split,
    train_strainnet,
)

__all__ = [
    "EARTH_CHAIN_FORMAT",
    "EARTH_FIELD_MAX_T",
    "EarthChainFrame",
    "EarthChainNetSet",
    "EarthFit",
    "earth_change",
    "estimate_earth_field",
    "sensor_arcs_of",
    "train_earth_chain",
]

#: Version of the ``earth_chain`` metadata in a model file (:meth:`EarthChainNetSet.save`).
EARTH_CHAIN_FORMAT = 1

#: Fixed-point passes on a segment's own rotation (:class:`EarthChainNetSet`). Each pass
#: shrinks the error of the own-rotation term by about the ratio of the Earth's and the
#: magnet's sensitivity to the strains (under 0.25 on the simulated rig): three passes
#: leave under 0.01 rad/m at the 99th percentile there (docs/strainnet.md).
DEFAULT_N_ITER = 3

#: Largest plausible magnitude of the fitted ``E`` (T). The geomagnetic field at the
#: Earth's surface is 22-67 uT (strongest near the south magnetic pole); a fit beyond
#: 70 uT has taken up label errors of a short or poorly labelled training take, not
#: the Earth's field, and compensating with it makes the distal networks worse than
#: the paper's (docs/strainnet.md). :func:`train_earth_chain` then trains the paper's.
EARTH_FIELD_MAX_T = 70e-6


# =========================================================================== geometry
def sensor_arcs_of(manipulator: Manipulator) -> np.ndarray:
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


def _earth3(earth: object) -> np.ndarray:
    e = as_batch(earth, (3,), "earth (T, base frame)")
    if e.shape != (3,):
        raise InputError(f"earth (T, base frame): expected shape (3,), got {e.shape}")
    return e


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
        Arc length of each sensor in its segment ``X_i`` (m), :func:`sensor_arcs_of`.

    Returns
    -------
    (..., N, 3) array
        ``dE_i`` in each sensor's frame (T).
    """
    L, X = _geometry(lengths, sensor_arcs)
    E = _earth3(earth)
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


# =========================================================================== B_E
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


def _poly_features(z: np.ndarray, degree: int) -> np.ndarray:
    """All monomials of the columns of ``z (n, 3)`` up to ``degree``, constant first."""
    cols = [np.ones(len(z))]
    for d in range(1, degree + 1):
        for c in combinations_with_replacement(range(z.shape[1]), d):
            cols.append(np.prod(z[:, list(c)], axis=1))
    return np.stack(cols, axis=1)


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
        Arc length of each sensor in its segment (m), :func:`sensor_arcs_of`.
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
    keep = np.all(np.isfinite(B.reshape(len(B), -1)), axis=1) & np.all(
        np.isfinite(q.reshape(len(q), -1)), axis=1
    )
    if rows is not None:
        r = np.asarray(rows)
        if r.shape != (len(B),) or r.dtype != bool:
            raise InputError(f"rows: expected ({len(B)},) booleans, got {r.dtype} {r.shape}")
        keep &= r
    idx = np.flatnonzero(keep)
    if max_frames is not None and idx.size > int(max_frames):
        idx = idx[np.linspace(0, idx.size - 1, int(max_frames)).round().astype(int)]
    n_feat = len(_poly_features(np.zeros((1, 3)), degree)[0])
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
            P = _poly_features(z, degree)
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


# =========================================================================== estimator
def _rot(a: float, b: float, c: float) -> tuple[float, ...]:
    """``exp(hat((a, b, c)))`` on Python floats, row-major (Rodrigues, half-angle form)."""
    t = sqrt(a * a + b * b + c * c)
    if t < 1e-8:
        s, k = 1.0 - t * t / 6.0, 0.5 - t * t / 24.0
    else:
        h = 0.5 * t
        sh = sin(h) / h
        s, k = sin(t) / t, 0.5 * sh * sh  # sin t / t, (1 - cos t) / t^2
    aa, bb, cc, ab, ac, bc = a * a, b * b, c * c, a * b, a * c, b * c
    return (
        1.0 - k * (bb + cc),
        k * ab - s * c,
        k * ac + s * b,
        k * ab + s * c,
        1.0 - k * (aa + cc),
        k * bc - s * a,
        k * ac - s * b,
        k * bc + s * a,
        1.0 - k * (aa + bb),
    )


def _mul(A: tuple[float, ...], B: tuple[float, ...]) -> tuple[float, ...]:
    """Product of two row-major 3 x 3 matrices on floats."""
    return tuple(
        A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c]
        for r in range(3)
        for c in range(3)
    )


class EarthChainFrame:
    """One frame at a time: :meth:`EarthChainNetSet.predict` for the live path.

    The networks run on their folded weights with numpy (no torch), the rotations on
    Python floats; the same algorithm and order as the batch, equal to rounding
    (tests/learn/test_earth.py). Use one instance per thread.

    Parameters
    ----------
    model : EarthChainNetSet
        The trained estimator.
    """

    def __init__(self, model: EarthChainNetSet) -> None:
        self._layers = [
            [(np.ascontiguousarray(W), np.asarray(b)) for W, b in n.numpy_weights()["layers"]]
            for n in model.nets
        ]
        self._E = tuple(float(v) for v in model.earth)
        self._L = tuple(float(v) for v in model.lengths)
        self._X = tuple(float(v) for v in model.sensor_arcs)
        self._n_iter = int(model.n_iter)
        self._N = len(self._layers)
        self._zero = not any(self._E)

    def _net(self, i: int, x: np.ndarray) -> np.ndarray:
        layers = self._layers[i]
        h = x
        for W, b in layers[:-1]:
            h = np.tanh(W @ h + b)
        W, b = layers[-1]
        return W @ h + b

    def predict_frame(self, B: np.ndarray) -> np.ndarray:
        """Strains of one frame; no input checks (the hot path).

        Parameters
        ----------
        B : (N, 3) float array
            Field of each sensor in its own frame (T).

        Returns
        -------
        (N, 3) array
            Strains of each segment (rad/m).
        """
        out = np.empty((self._N, 3))
        E0, E1, E2 = self._E
        Rb = None
        for i in range(self._N):
            Bi = B[i]
            qi = self._net(i, Bi)
            if Rb is not None and not self._zero:
                # v = (R_b^T - I) E
                v0 = Rb[0] * E0 + Rb[3] * E1 + Rb[6] * E2 - E0
                v1 = Rb[1] * E0 + Rb[4] * E1 + Rb[7] * E2 - E1
                v2 = Rb[2] * E0 + Rb[5] * E1 + Rb[8] * E2 - E2
                X = self._X[i]
                for _ in range(self._n_iter):
                    a, b, c = qi.tolist()
                    R = _rot(X * a, X * b, X * c)
                    d = np.array(
                        (
                            R[0] * v0 + R[3] * v1 + R[6] * v2,
                            R[1] * v0 + R[4] * v1 + R[7] * v2,
                            R[2] * v0 + R[5] * v1 + R[8] * v2,
                        )
                    )
                    qi = self._net(i, Bi - d)
            out[i] = qi
            if i < self._N - 1:
                Li = self._L[i]
                a, b, c = qi.tolist()
                Ri = _rot(Li * a, Li * b, Li * c)
                Rb = Ri if Rb is None else _mul(Rb, Ri)
        return out


class EarthChainNetSet(StrainNetSet):
    """The per-sensor networks with the Earth's field of the chain removed.

    A :class:`~hallnb.learn.strainnet.StrainNetSet` (one 3-10-8-6-3 network per sensor,
    Sec. III-A) whose network ``i`` reads ``B_i - dE_i``, the field without the part of
    the Earth's field that the segments below turn (module docstring,
    :func:`earth_change`). Segments are estimated in order from the base; segment 1's
    network (and a one-segment rod's) is the paper's, unchanged.

    Parameters
    ----------
    nets : sequence of StrainNet
        One per segment, base first, trained on compensated fields
        (:func:`train_earth_chain`).
    earth : (3,) array
        The Earth's field in the rod's base frame (T).
    lengths : sequence of float
        Segment lengths (m).
    sensor_arcs : (N,) array
        Arc length of each sensor in its segment (m), :func:`sensor_arcs_of`.
    n_iter : int
        Fixed-point passes on each segment's own rotation (>= 0; 0 leaves it at the
        network's reading of the uncompensated field).
    fit : EarthFit or dict, optional
        How ``earth`` was found (kept in the file's metadata).
    """

    def __init__(
        self,
        nets: Sequence[StrainNet],
        earth: object,
        lengths: object,
        sensor_arcs: object,
        n_iter: int = DEFAULT_N_ITER,
        fit: EarthFit | dict | None = None,
    ) -> None:
        super().__init__(nets)
        L, X = _geometry(lengths, sensor_arcs)
        if L.size != self.n_segments:
            raise InputError(f"lengths: expected one per network ({self.n_segments}), got {L.size}")
        if int(n_iter) < 0:
            raise InputError(f"n_iter: expected >= 0, got {n_iter}")
        self.earth = _earth3(earth).copy()
        self.lengths = L
        self.sensor_arcs = X
        self.n_iter = int(n_iter)
        self.fit_info = fit.to_dict() if isinstance(fit, EarthFit) else dict(fit or {})
        # the networks read compensated fields: they carry that with them, so that any
        # set saved from them loads back compensated
        meta = self.chain_metadata()
        for net in self.nets:
            net.metadata["earth_chain"] = meta

    # ------------------------------------------------------------------ prediction
    def _solve(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains and the compensated fields of a checked ``(n, N, 3)`` batch."""
        q = np.empty_like(B)
        Bc = B.copy()
        E = self.earth
        Rb = None
        for i, net in enumerate(self.nets):
            Bi = B[:, i]
            qi = net.predict(Bi)
            if Rb is not None and np.any(E != 0):
                v = np.einsum("nji,j->ni", Rb, E) - E  # (R_b^T - I) E
                for _ in range(self.n_iter):
                    d = np.einsum("nji,nj->ni", exp_so3(self.sensor_arcs[i] * qi), v)
                    Bc[:, i] = Bi - d
                    qi = net.predict(Bc[:, i])
            q[:, i] = qi
            if i < self.n_segments - 1:
                Ri = exp_so3(self.lengths[i] * qi)
                Rb = Ri if Rb is None else Rb @ Ri
        return q, Bc

    def predict_compensated(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains and the fields the networks read.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured field of every sensor in its own frame (T).

        Returns
        -------
        q : (..., N, 3) array
            Strains (rad/m).
        B_read : (..., N, 3) array
            ``B - dE(q)`` (T): the fields after the last pass (segment 1: ``B``).
        """
        B = self._check(B, "B (field, T)")
        lead = B.shape[:-2]
        q, Bc = self._solve(B.reshape(-1, self.n_segments, 3))
        return q.reshape(B.shape), Bc.reshape(*lead, self.n_segments, 3)

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains of every segment, estimated from the base to the tip.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured field of every sensor in its own frame (T).

        Returns
        -------
        (..., N, 3) array
            Strains (rad/m).
        """
        return self.predict_compensated(B)[0]

    def out_of_range(self, B: np.ndarray) -> np.ndarray:
        """Out-of-range flags of the fields the networks read.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured fields (T).

        Returns
        -------
        (..., N) bool array
            :meth:`StrainNet.out_of_range` of each network on ``B - dE``.
        """
        return self.predict_with_flags(B)[1]

    def predict_with_flags(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` and :meth:`out_of_range` in one pass.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured fields (T).

        Returns
        -------
        q : (..., N, 3) array
            Strains (rad/m).
        outside : (..., N) bool array
        """
        q, Bc = self.predict_compensated(B)
        flags = np.stack([n.out_of_range(Bc[..., i, :]) for i, n in enumerate(self.nets)], -1)
        return q, flags

    def frame_estimator(self) -> EarthChainFrame:
        """The one-frame evaluator of the live path (:class:`EarthChainFrame`).

        Returns
        -------
        EarthChainFrame
        """
        return EarthChainFrame(self)

    def numpy_weights(self) -> list[dict[str, Any]]:
        """Not available: the networks alone would ignore the compensation.

        Returns
        -------
        list of dict
            Never; use :meth:`frame_estimator` for the fast path, or ``self.nets[i]``
            for one network's weights.

        Raises
        ------
        NotImplementedError
            Always (:func:`hallnb.learn.numpy_net.fast_model` then takes ``predict``).
        """
        raise NotImplementedError(
            "EarthChainNetSet: the per-sensor weights alone ignore the Earth compensation; "
            "use frame_estimator()"
        )

    def c_header(self, prefix: str = "strainnet") -> str:
        """Not available: the C header holds the networks only, not the compensation.

        Parameters
        ----------
        prefix : str
            Unused.

        Returns
        -------
        str
            Never.

        Raises
        ------
        InputError
            Always: export ``StrainNetSet(model.nets)`` and remove ``dE`` on the board.
        """
        raise InputError(
            "EarthChainNetSet: the C header would hold the networks without the Earth "
            "compensation; export StrainNetSet(model.nets) and remove dE before each call"
        )

    # ------------------------------------------------------------------ files
    def chain_metadata(self) -> dict[str, Any]:
        """What :meth:`save` writes into every network's metadata as ``earth_chain``.

        Returns
        -------
        dict
            ``format`` (:data:`EARTH_CHAIN_FORMAT`), ``earth_T`` (3 numbers, base frame),
            ``lengths_m``, ``sensor_arcs_m`` (N each), ``n_iter``, ``fit``
            (:meth:`EarthFit.to_dict`, or what was given).
        """
        return {
            "format": EARTH_CHAIN_FORMAT,
            "earth_T": [float(v) for v in self.earth],
            "lengths_m": [float(v) for v in self.lengths],
            "sensor_arcs_m": [float(v) for v in self.sensor_arcs],
            "n_iter": self.n_iter,
            "fit": self.fit_info,
        }

    def save(self, path: str | Path) -> Path:
        """The networks and the compensation in one model file.

        The format is :meth:`StrainNetSet.save`'s; every network's metadata holds
        ``earth_chain`` (:meth:`chain_metadata`, set when the estimator is made), and
        :func:`~hallnb.learn.strainnet.load_strainnet` gives this class back.

        Parameters
        ----------
        path : str or Path
            The file to write (``.npz``).

        Returns
        -------
        Path
        """
        meta = self.chain_metadata()  # n_iter may have been changed since
        for net in self.nets:
            net.metadata["earth_chain"] = meta
        return super().save(path)

    @classmethod
    def from_set(cls, nets: StrainNetSet, source: str = "model") -> EarthChainNetSet:
        """The estimator described by a loaded set's ``earth_chain`` metadata.

        Parameters
        ----------
        nets : StrainNetSet
            Networks loaded from a file written by :meth:`save`.
        source : str
            Named in errors (the file).

        Returns
        -------
        EarthChainNetSet

        Raises
        ------
        ModelFileError
            When the metadata is missing, differs between networks, or does not
            describe a valid compensation.
        """
        metas = [n.metadata.get("earth_chain") for n in nets.nets]
        m = metas[0]
        if not isinstance(m, dict) or any(x != m for x in metas):
            raise ModelFileError(
                f"{source}: expected the same earth_chain metadata in every network"
            )
        if m.get("format") != EARTH_CHAIN_FORMAT:
            raise ModelFileError(
                f"{source}: earth_chain format {m.get('format')!r}, this hallnb reads "
                f"{EARTH_CHAIN_FORMAT}"
            )
        try:
            n_iter = m["n_iter"]
            if not isinstance(n_iter, int) or isinstance(n_iter, bool):
                raise InputError(f"n_iter: expected an integer, got {n_iter!r}")
            return cls(
                nets.nets,
                np.asarray(m["earth_T"], dtype=float),
                m["lengths_m"],
                np.asarray(m["sensor_arcs_m"], dtype=float),
                n_iter,
                m.get("fit") if isinstance(m.get("fit"), dict) else None,
            )
        except (KeyError, TypeError, ValueError) as exc:  # InputError is a ValueError
            raise ModelFileError(f"{source}: invalid earth_chain metadata ({exc})") from exc

    @classmethod
    def load(cls, path: str | Path) -> EarthChainNetSet:
        """Read a file written by :meth:`save` (checks as :meth:`StrainNetSet.load`).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        EarthChainNetSet

        Raises
        ------
        ModelFileError
            For a damaged file, or one without the compensation (a plain set: load it
            with :func:`~hallnb.learn.strainnet.load_strainnet`).
        """
        nets = StrainNetSet.load(path)
        if isinstance(nets, EarthChainNetSet):
            return nets
        raise ModelFileError(
            f"{path}: plain strain networks without the Earth compensation (no earth_chain "
            "metadata); load them with load_strainnet"
        )


# =========================================================================== training
def train_earth_chain(
    B: object,
    q: object,
    manipulator: Manipulator,
    *,
    label_ok: object | None = None,
    earth: object | None = None,
    degree: int = 3,
    n_iter: int = DEFAULT_N_ITER,
    fractions: Sequence[float] = (0.7, 0.15, 0.15),
    gap: int = 0,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    options: TrainOptions | None = None,
    layout: Any = None,
    sensor: Any = None,
    fallback: bool = True,
    **overrides: Any,
) -> tuple[EarthChainNetSet | StrainNetSet, TimeSplit]:
    """Train the per-sensor networks with the Earth's field of the chain removed.

    1. ``E`` from the training block (the first ``fractions[0]`` of the frames, the
       rows with ``label_ok``): :func:`estimate_earth_field`, unless ``earth`` is given
       (for example from an orientation-only take);
    2. the training fields compensated with the ground-truth strains,
       ``B - dE(q)`` (:func:`earth_change`);
    3. one network per sensor on them, as :func:`~hallnb.learn.strainnet.train_strainnet`
       (same split, rows, options and seed as the paper's networks).

    With one segment nothing is compensated (``dE = 0``, ``E`` not fitted) and the
    networks are those :func:`~hallnb.learn.strainnet.train_strainnet` trains. A
    fitted ``E`` stronger than :data:`EARTH_FIELD_MAX_T` is no Earth's field (the fit
    took up label errors): a :class:`~hallnb.errors.HallnbWarning` names it and, with
    ``fallback``, the paper's networks are trained instead.

    Parameters
    ----------
    B : (n, N, 3) array
        Measured field of every sensor (T), frames in time order (a processed table's
        ``B``).
    q : (n, N, 3) array
        Ground-truth strains (rad/m), the table's ``q``.
    manipulator : Manipulator
        The rig (segment lengths, sensor arc lengths; :func:`sensor_arcs_of`).
    label_ok : (n,) bool array, optional
        The rows whose label may train (the table's ``label_ok``); default all.
    earth : (3,) array, optional
        The Earth's field in the base frame (T), instead of fitting it.
    degree : int
        Degree of :func:`estimate_earth_field`'s polynomials.
    n_iter : int
        Own-rotation passes at prediction (:class:`EarthChainNetSet`).
    fractions, gap
        The time-ordered split (:func:`~hallnb.learn.strainnet.time_ordered_split`).
    hidden, options, layout, sensor, **overrides
        As :func:`~hallnb.learn.strainnet.train_strainnet` (``epochs``, ``seed``, ...).
    fallback : bool
        Train the paper's networks where the fitted ``E`` is implausible.

    Returns
    -------
    model : EarthChainNetSet or StrainNetSet
        ``model.predict(B (m, N, 3)) -> q (m, N, 3)``; ``model.earth`` is ``E``,
        ``model.fit_info`` how it was found. The plain
        :class:`~hallnb.learn.strainnet.StrainNetSet` where ``fallback`` applied.
    split : TimeSplit
        Of all ``n`` frames, as :func:`~hallnb.learn.strainnet.train_strainnet`'s.
    """
    arcs = sensor_arcs_of(manipulator)
    lengths = np.asarray(manipulator.lengths, dtype=float)
    N = lengths.size
    B = as_batch(B, (N, 3), "B (field, T)")
    q = as_batch(q, (N, 3), "q (strains, rad/m)")
    if B.ndim != 3 or q.shape != B.shape:
        raise InputError(
            f"B, q: expected shapes (n, {N}, 3) and the same, got {B.shape} and {q.shape}"
        )
    n = len(B)
    split = time_ordered_split(n, fractions, gap)
    ok = np.ones(n, bool) if label_ok is None else np.asarray(label_ok)
    if ok.shape != (n,) or ok.dtype != bool:
        raise InputError(f"label_ok: expected ({n},) booleans, got {ok.dtype} {ok.shape}")
    nan3 = np.full(3, np.nan)
    if N == 1:
        fit = EarthFit(np.zeros(3), nan3, np.nan, np.nan, 0, 0, "one segment")
    elif earth is not None:
        fit = EarthFit(_earth3(earth), nan3, np.nan, np.nan, 0, 0, "given")
    else:
        rows = np.zeros(n, bool)
        rows[split.train] = True
        fit = estimate_earth_field(B, q, lengths, arcs, rows=rows & ok, degree=degree)
    strength = float(np.linalg.norm(fit.earth))
    train = dict(fractions=fractions, gap=gap, hidden=hidden, options=options, layout=layout)
    train.update(sensor=sensor, train_rows=None if label_ok is None else ok, **overrides)
    if fit.source == "fit" and strength > EARTH_FIELD_MAX_T:
        warnings.warn(
            f"the Earth's field fitted on the training rows, E = "
            f"({', '.join(f'{1e6 * v:.1f}' for v in fit.earth)}) uT ({1e6 * strength:.0f} uT), "
            f"is stronger than any on the Earth's surface (at most "
            f"{1e6 * EARTH_FIELD_MAX_T:.0f} uT): most likely it took up label errors of the "
            "training take; "
            + (
                "the networks are the paper's, without the chain's compensation"
                if fallback
                else "compensating with it anyway"
            ),
            HallnbWarning,
            stacklevel=2,
        )
        if fallback:
            return train_strainnet(B, q, **train)
    Bc = B if N == 1 else B - earth_change(q, fit.earth, lengths, arcs)
    nets, split = train_strainnet(Bc, q, **train)
    model = EarthChainNetSet(nets.nets, fit.earth, lengths, arcs, n_iter, fit)
    return model, split
