"""Physics-based strain estimation: self-calibration, batched inversion, uncertainty.

The paper's network learns the map from field to strain from a long motion-capture
session for every sensor/magnet pair. This module needs far less: it inverts the
Magpylib forward model of :mod:`hallnb.physics.magnetics` itself, after fitting each pair's
actual fabrication from a short take with ground-truth strains (default: its first
30 s). Three stages, all on arrays (docs/calibration.md):

1. :func:`calibrate` -- least squares of modelled against measured field over all
   frames of the short take at once: offset ``h``, gap ``d``, tilt ``theta``, magnet
   polarisation ``J``, the sensor's mounting rotation (3) and a constant field offset
   (3, sensor frame; it absorbs the Earth's field for a fixed base and the sensor's own
   offsets). Returns a :class:`Calibration` with standard errors.
2. :func:`invert` -- per frame, solve ``B_model(q) + offset = B_measured`` for the
   segment's three strains by Levenberg-Marquardt, batched over frames, warm started
   from the previous frame, clipped to the Table I range. One Magpylib call per
   iteration evaluates every frame and its three finite-difference Jacobian columns.
3. Uncertainty of every frame from the Jacobian and the MLX90393's noise and
   quantisation: covariance, 1-sigma per axis, and an ill-conditioning flag
   (:class:`Inversion`).

On top: :class:`ResidualModel` / :class:`HybridEstimator` (the inversion refined by a
polynomial regression on its residual), :class:`InversionEstimator`, and
:func:`learning_curve` with :func:`learning_curve_table` for the comparison against the
strain network (its figure: :func:`hallnb.learn._plot.plot_learning_curve`).

Conventions: SI units (T, rad/m, m, rad), strains ``q = (torsion, bending y,
bending z)``; a pair's field depends only on its own segment's constant strain
(eq. (2): the magnet's section sits at ``exp(d xi^)`` from the sensor's).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pandas as pd
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from hallnb.errors import InputError
from hallnb.kernels._checks import as_batch, positive_lengths
from hallnb.kernels._poly import poly_features
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.lm import least_squares_batch
from hallnb.kernels.rod import STRAIN_AXES, Rod
from hallnb.paper import TABLE1_RANGES
from hallnb.physics.magnetics import RIG_LAYOUT, Layout, field_at_sensor
from hallnb.physics.mlx90393 import MLX90393Settings

__all__ = [
    "DEFAULT_FRACTIONS",
    "PARAM_NAMES",
    "STRAIN_LIMIT",
    "Calibration",
    "Estimator",
    "HybridEstimator",
    "Inversion",
    "InversionEstimator",
    "ResidualModel",
    "calibrate",
    "calibrate_pairs",
    "calibration_table",
    "invert",
    "invert_pairs",
    "learning_curve",
    "learning_curve_table",
    "measurement_sigma",
    "model_field",
]

#: Table I of the paper: every strain in [-30, 30] rad/m.
STRAIN_LIMIT = TABLE1_RANGES["strain"][1]

#: Calibration parameters, in the order of the parameter vector (SI units: m, m, rad,
#: T, rad x3, T x3, T x3). ``sensor_r*`` is the mounting rotation vector, ``offset_*``
#: the constant field offset in the sensor frame, ``earth_*`` the Earth's field in the
#: frame of the rod's base (fitted only with ``sensor_arc``, see :func:`calibrate`).
PARAM_NAMES = (
    "h",
    "d",
    "theta",
    "polarization",
    "sensor_rx",
    "sensor_ry",
    "sensor_rz",
    "offset_x",
    "offset_y",
    "offset_z",
    "earth_x",
    "earth_y",
    "earth_z",
)

#: Scale of each parameter (SI) used to make the least-squares problem dimensionless:
#: 0.1 mm, 0.1 mm, 1 deg, 10 mT of polarisation, 1 deg, 10 microtesla.
_PARAM_SCALE = np.array(
    [1e-4, 1e-4, np.deg2rad(1.0), 1e-2, *[np.deg2rad(1.0)] * 3, *[1e-5] * 3, *[1e-5] * 3]
)

#: Largest deviation from the nominal layout that the fit may reach (SI), the bounds of
#: the least squares: 1 mm, 1 mm, 10 deg, 20 % of J (relative), 10 deg, 1 mT, 1 mT.
_PARAM_MAX_DEV = np.array(
    [1e-3, 1e-3, np.deg2rad(10.0), 0.2, *[np.deg2rad(10.0)] * 3, *[1e-3] * 3, *[1e-3] * 3]
)
_N_PARAMS = len(PARAM_NAMES)

#: Forward-difference step of the calibration's Jacobian, in units of the parameter
#: scales (1e-4 x 0.1 mm = 10 nm, ...).
_FIT_STEP = 1e-4

#: Default training fractions of the learning curve.
DEFAULT_FRACTIONS = (0.01, 0.03, 0.1, 0.3, 1.0)

#: Forward-difference step of the inversion's Jacobian (rad/m).
FD_STEP = 1e-4


# ----------------------------------------------------------------------------- model
def measurement_sigma(settings: MLX90393Settings | None = None) -> np.ndarray:
    """1-sigma measurement error per axis (T), ``(3,)``.

    White noise (:attr:`MLX90393Settings.noise_rms`) and uniform quantisation
    (``sensitivity / sqrt(12)``) added in quadrature.

    Parameters
    ----------
    settings : MLX90393Settings or None
        Gain, resolution, oversampling and filter of the sensor; None: the defaults.

    Returns
    -------
    (3,) array
        ``sqrt(noise_rms**2 + sensitivity**2 / 12)`` for x, y, z (T).
    """
    s = MLX90393Settings() if settings is None else settings
    return np.sqrt(s.noise_rms**2 + s.sensitivity**2 / 12.0)


def model_field(
    layout: Layout,
    offset: np.ndarray,
    q: np.ndarray,
    *,
    earth: np.ndarray | None = None,
    sensor_arc: float | None = None,
    R_prev: np.ndarray | None = None,
) -> np.ndarray:
    """Modelled reading, ``(N, 3)`` T, for strains ``q (N, 3)`` rad/m.

    ``B_model(q; layout) + offset`` (eq. (2) through
    :func:`hallnb.physics.magnetics.field_at_sensor`), plus, when ``sensor_arc`` is given, the
    Earth's field ``earth`` (T, in the frame of the rod's base) turned into the sensor
    frame: ``R_mount^T R_s^T earth`` with ``R_s = R_prev exp(sensor_arc q^)`` the
    rotation of the sensor's cross-section (PCAS, eq. (2) and (4)) and ``R_prev (N, 3,
    3)`` that of the segment's base (identity for the first segment).

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair (nominal or calibrated).
    offset : (3,) array
        Constant field offset in the sensor frame (T), added to every frame.
    q : (N, 3) array
        Strains of the pair's segment (torsion, bending y, bending z), rad/m.
    earth : (3,) array or None
        The Earth's field in the frame of the rod's base (T); None: not modelled.
    sensor_arc : float or None
        Arc length (m) of the sensor from its segment's base; None: the Earth's field
        is not modelled (``earth`` is ignored).
    R_prev : (N, 3, 3) array or None
        Rotation of the segment's base in the frame of the rod's base, per frame; None:
        the identity (the first segment). Used only with ``earth`` and ``sensor_arc``.

    Returns
    -------
    (N, 3) array
        Modelled reading in the sensor frame (T), without noise or quantisation.
    """
    B = field_at_sensor(layout, q) + np.asarray(offset, dtype=float)
    if sensor_arc is None or earth is None:
        return B
    return B + _earth_in_sensor(layout, np.asarray(earth, float), sensor_arc, q, R_prev)


def _earth_in_sensor(
    layout: Layout,
    earth: np.ndarray,
    sensor_arc: float,
    q: np.ndarray,
    R_prev: np.ndarray | None,
) -> np.ndarray:
    """``R_mount^T R_s^T earth`` per frame, ``(N, 3)`` (see :func:`model_field`)."""
    R = exp_so3(sensor_arc * q)
    if R_prev is not None:
        R = R_prev @ R
    e_sec = np.einsum("...ji,j->...i", R, earth)
    return e_sec @ exp_so3(np.asarray(layout.sensor_rotvec))


# ----------------------------------------------------------------------------- calibration
@dataclass(frozen=True, eq=False)  # holds arrays: identity equality
class Calibration:
    """A pair's fitted fabrication, from :func:`calibrate`.

    Attributes
    ----------
    layout : Layout
        The nominal layout with ``h``, ``d``, ``theta``, ``polarization`` and
        ``sensor_rotvec`` replaced by their fitted values.
    offset : (3,) array
        Constant field offset in the sensor frame (T): the sensor's own offsets, plus the
        Earth's field for the take's base orientation unless it is modelled.
    stderr : dict
        Standard error of every entry of :data:`PARAM_NAMES` (SI units; 0 for a
        parameter held fixed), from the Jacobian at the optimum and the residual
        variance: ``cov = s^2 (J^T J)^-1``, ``s^2 = |r|^2 / (m - n)``.
    residual_rms : (3,) array
        RMS of modelled minus measured field per axis over the fitted frames (T).
    n_frames : int
        Frames used.
    settings : MLX90393Settings
        Sensor settings that set the measurement weights (and later the inversion's
        noise model).
    cov : (13, 13) array
        Parameter covariance (SI), rows and columns in :data:`PARAM_NAMES` order.
    earth : (3,) array
        The Earth's field in the frame of the rod's base (T); zero unless modelled.
    sensor_arc : float or None
        Arc length (m) of the sensor from its segment's base when the Earth's field is
        modelled as turning with the sensor (:func:`model_field`); None: it is not, and
        ``offset`` holds it for the calibration take's orientation.
    """

    layout: Layout
    offset: np.ndarray
    stderr: dict[str, float]
    residual_rms: np.ndarray
    n_frames: int = 0
    settings: MLX90393Settings = field(default_factory=MLX90393Settings)
    cov: np.ndarray = field(default_factory=lambda: np.zeros((_N_PARAMS,) * 2), repr=False)
    earth: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sensor_arc: float | None = None

    @classmethod
    def nominal(
        cls,
        layout: Layout = RIG_LAYOUT,
        offset: np.ndarray | Sequence[float] = (0.0, 0.0, 0.0),
        settings: MLX90393Settings | None = None,
        *,
        earth: np.ndarray | Sequence[float] | None = None,
        sensor_arc: float | None = None,
    ) -> Calibration:
        """A calibration that simply trusts ``layout``, ``offset`` and (with
        ``sensor_arc``) the Earth's field ``earth`` in the base frame (no fit).

        Parameters
        ----------
        layout : Layout
            The pair's layout, taken as it is.
        offset : (3,) array_like
            Constant field offset in the sensor frame (T).
        settings : MLX90393Settings or None
            Sensor settings for the inversion's noise model; None: the defaults.
        earth : (3,) array_like or None
            The Earth's field in the frame of the rod's base (T); None: zero.
        sensor_arc : float or None
            Arc length (m, >= 0) of the sensor from its segment's base, with which
            ``earth`` turns with the sensor (:func:`model_field`); None: not modelled.

        Returns
        -------
        Calibration
            With zero standard errors and covariance, ``residual_rms`` NaN and
            ``n_frames`` 0.
        """
        off = as_batch(offset, (3,), "offset (T)").reshape(3)
        e = np.zeros(3) if earth is None else as_batch(earth, (3,), "earth (T)").reshape(3)
        return cls(
            layout=layout,
            offset=off,
            stderr=dict.fromkeys(PARAM_NAMES, 0.0),
            residual_rms=np.full(3, np.nan),
            settings=MLX90393Settings() if settings is None else settings,
            earth=e,
            sensor_arc=_check_arc(sensor_arc),
        )

    def values(self) -> dict[str, float]:
        """Fitted values of :data:`PARAM_NAMES` (SI units).

        Returns
        -------
        dict of str to float
            One entry per name of :data:`PARAM_NAMES`, in its order: ``h``, ``d`` (m),
            ``theta`` (rad), ``polarization`` (T), ``sensor_r*`` (rad, rotation vector),
            ``offset_*`` (T, sensor frame), ``earth_*`` (T, base frame).
        """
        return dict(zip(PARAM_NAMES, _params_of(self.layout, self.offset, self.earth)))

    def field(self, q: np.ndarray, R_prev: np.ndarray | None = None) -> np.ndarray:
        """The calibrated model's reading ``(N, 3)`` T for strains ``q (N, 3)``.

        :func:`model_field` with this calibration's layout, offset, Earth's field and
        ``sensor_arc``.

        Parameters
        ----------
        q : (N, 3) array
            Strains of the pair's segment (torsion, bending y, bending z), rad/m.
        R_prev : (N, 3, 3) array or None
            Rotation of the segment's base in the frame of the rod's base; None: the
            identity. Used only when the Earth's field is modelled (``sensor_arc``).

        Returns
        -------
        (N, 3) array
            Modelled reading in the sensor frame (T).
        """
        q = as_batch(q, (3,), "q (strains, rad/m)")
        return model_field(
            self.layout,
            self.offset,
            q,
            earth=self.earth,
            sensor_arc=self.sensor_arc,
            R_prev=R_prev,
        )


def _check_arc(sensor_arc: float | None) -> float | None:
    if sensor_arc is None:
        return None
    if not np.isfinite(sensor_arc) or sensor_arc < 0:
        raise InputError(f"sensor_arc: expected an arc length >= 0 m, got {sensor_arc!r}")
    return float(sensor_arc)


def _check_R_prev(R_prev: np.ndarray | None, n: int) -> np.ndarray | None:
    if R_prev is None:
        return None
    R = as_batch(R_prev, (3, 3), "R_prev (rotation of the segment's base)")
    if R.shape != (n, 3, 3):
        raise InputError(
            f"R_prev (rotation of the segment's base): expected shape ({n}, 3, 3), got {R.shape}"
        )
    return R


def _params_of(layout: Layout, offset: np.ndarray, earth: np.ndarray | None = None) -> np.ndarray:
    e = np.zeros(3) if earth is None else earth
    return np.array(
        [
            layout.h,
            layout.d,
            layout.theta,
            layout.polarization,
            *layout.sensor_rotvec,
            *offset,
            *e,
        ],
        dtype=float,
    )


def _layout_of(base: Layout, p: np.ndarray) -> Layout:
    return base.with_(
        h=float(p[0]),
        d=float(p[1]),
        theta=float(p[2]),
        polarization=float(p[3]),
        sensor_rotvec=(float(p[4]), float(p[5]), float(p[6])),
    )


def _take_window(
    n: int, t: np.ndarray | None, duration: float | None, rate_hz: float
) -> np.ndarray:
    """Boolean mask of the frames in the first ``duration`` seconds."""
    if duration is None:
        return np.ones(n, dtype=bool)
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(f"duration: expected a positive number of seconds, got {duration!r}")
    if t is None:
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            raise InputError(f"rate_hz: expected a positive sampling rate, got {rate_hz!r}")
        t = np.arange(n) / rate_hz
    else:
        t = as_batch(t, (), "t (s)")
        if t.shape != (n,):
            raise InputError(f"t (s): expected shape ({n},) like B, got {t.shape}")
    return (t - t[0]) < duration


def calibrate(
    B: np.ndarray,
    q: np.ndarray,
    *,
    layout0: Layout = RIG_LAYOUT,
    t: np.ndarray | None = None,
    duration: float | None = 30.0,
    rate_hz: float = 90.0,
    settings: MLX90393Settings | None = None,
    fixed: Collection[str] = (),
    max_frames: int | None = None,
    sensor_arc: float | None = None,
    R_prev: np.ndarray | None = None,
) -> Calibration:
    """Fit one pair's fabrication from a short take with ground-truth strains.

    Minimises ``sum_i |(B_model(q_i; p) - B_i) / sigma|^2`` over all frames at once
    (scipy ``least_squares``, trust-region reflective, bounds around the nominal layout),
    with ``B_model`` of :func:`model_field` and ``p`` the parameters of
    :data:`PARAM_NAMES`, made dimensionless by 0.1 mm, 1 deg, 10 mT and 10 microtesla
    scales; ``sigma`` is :func:`measurement_sigma`.

    Parameters
    ----------
    B : (N, 3) array
        Measured field in the sensor frame (T), in time order.
    q : (N, 3) array
        Ground-truth strains of the pair's segment at the same instants (rad/m).
    layout0 : Layout
        Nominal layout: the start of the fit and the fields not fitted (magnet size,
        tilt interpretation, ``magnet_rotvec``).
    t : (N,) array, optional
        Times (s). Without it frames are taken as uniform at ``rate_hz``.
    duration : float or None
        Use the frames in the first ``duration`` seconds (default 30 s); None: all.
    rate_hz : float
        Sampling rate when ``t`` is not given (the sensor stream's 90 Hz).
    settings : MLX90393Settings, optional
        Sensor settings (noise and quantisation weights). Default: the banner's.
    fixed : collection of str
        Names from :data:`PARAM_NAMES` to hold at their nominal value (offsets and
        Earth at 0; ``"sensor_rotvec"``, ``"offset"`` and ``"earth"`` name all three of
        theirs).
    max_frames : int, optional
        Keep at most this many frames of the window, evenly spaced (speed).
    sensor_arc : float, optional
        Model the Earth's field as fixed in the rod's base frame and turning with the
        sensor, whose cross-section sits at this arc length (m) from its segment's base
        (mid-segment on the rig); ``earth_*`` are then fitted. None (default): the
        Earth's field is part of the constant ``offset`` and ``earth_*`` are fixed at 0.
    R_prev : (N, 3, 3) array, optional
        With ``sensor_arc``: rotation of the segment's base relative to the rod's base
        at each frame (from the previous segments' ground truth, the rotation part of
        :meth:`~hallnb.kernels.rod.Rod.segment_base_poses`); None: identity (first
        segment).

    Returns
    -------
    Calibration
        Fitted layout and offset (and Earth), standard errors, residual RMS.

    Notes
    -----
    The standard errors assume the ground-truth strains are exact and the model's form
    is right; on a rig, ground-truth noise (eq. (6)/(7) from mocap) and model error
    (strain not constant along the segment; without ``sensor_arc`` the Earth's field
    turning with the sensor) bias the fit beyond them: compare ``residual_rms`` with
    :func:`measurement_sigma`.
    """
    B = as_batch(B, (3,), "B (field, T)")
    q = as_batch(q, (3,), "q (strains, rad/m)")
    if B.ndim != 2 or q.shape != B.shape:
        raise InputError(
            f"calibrate: expected B and q of the same shape (N, 3), got B {B.shape}, q {q.shape}"
        )
    arc = _check_arc(sensor_arc)
    R_prev = _check_R_prev(R_prev, len(B))
    settings = MLX90393Settings() if settings is None else settings
    names_fixed = _fixed_names(fixed, arc)
    idx = _calibration_frames(
        len(B), t, duration, rate_hz, max_frames, n_free=_N_PARAMS - len(names_fixed)
    )
    problem = _FitProblem(
        layout0,
        names_fixed,
        B[idx],
        q[idx],
        measurement_sigma(settings),
        arc,
        None if R_prev is None else R_prev[idx],
    )
    res = least_squares(
        problem.residual,
        np.zeros(problem.cols.size),
        jac=problem.jacobian,
        bounds=(problem.z_lo, problem.z_hi),
        method="trf",
        x_scale=1.0,
        xtol=1e-8,
        ftol=1e-10,
        gtol=1e-10,
        max_nfev=100,
    )
    return problem.calibration(res, settings)


#: Names of :data:`PARAM_NAMES` that ``calibrate(fixed=...)`` takes for all three of theirs.
_PARAM_GROUPS = {
    "sensor_rotvec": ("sensor_rx", "sensor_ry", "sensor_rz"),
    "offset": ("offset_x", "offset_y", "offset_z"),
    "earth": ("earth_x", "earth_y", "earth_z"),
}


def _fixed_names(fixed: Collection[str], arc: float | None) -> set[str]:
    """The parameters :func:`calibrate` holds fixed: ``fixed`` expanded, and the Earth's
    field unless it is modelled (``arc``)."""
    names_fixed: set[str] = set()
    for name in fixed:
        if name in _PARAM_GROUPS:
            names_fixed.update(_PARAM_GROUPS[name])
        elif name in PARAM_NAMES:
            names_fixed.add(name)
        else:
            raise InputError(
                f"calibrate fixed: expected names from {PARAM_NAMES + tuple(_PARAM_GROUPS)}, "
                f"got {name!r}"
            )
    if arc is None:
        names_fixed.update(_PARAM_GROUPS["earth"])
    return names_fixed


def _calibration_frames(
    n: int,
    t: np.ndarray | None,
    duration: float | None,
    rate_hz: float,
    max_frames: int | None,
    n_free: int,
) -> np.ndarray:
    """Indices of the frames :func:`calibrate` fits: the first ``duration`` seconds, at
    most ``max_frames`` of them evenly spaced, more residuals than ``n_free`` parameters."""
    idx = np.flatnonzero(_take_window(n, t, duration, rate_hz))
    if max_frames is not None:
        if int(max_frames) < 10:
            raise InputError(f"max_frames: expected at least 10, got {max_frames!r}")
        if idx.size > max_frames:
            idx = idx[np.linspace(0, idx.size - 1, int(max_frames)).round().astype(int)]
    if 3 * idx.size <= n_free:
        raise InputError(
            f"calibrate: expected more than {n_free // 3 + 1} frames in the window, got {idx.size}"
        )
    return idx


class _FitProblem:
    """The least squares of :func:`calibrate` in dimensionless parameters ``z``.

    ``p = p0 + z * scale`` on the free parameters (the others stay at ``p0``, the nominal
    layout with zero offset and Earth); residuals ``(B_model(q; p) - B) / sigma``,
    ``(3 N,)``; bounds ``z_lo, z_hi`` from :data:`_PARAM_MAX_DEV` around ``p0``.
    """

    def __init__(
        self,
        layout0: Layout,
        names_fixed: set[str],
        B: np.ndarray,
        q: np.ndarray,
        sigma: np.ndarray,
        arc: float | None,
        R_prev: np.ndarray | None,
    ) -> None:
        self.layout0, self.B, self.q, self.sigma = layout0, B, q, sigma
        self.arc, self.R_prev = arc, R_prev
        self.p0 = _params_of(layout0, np.zeros(3))
        self.free = np.array([n not in names_fixed for n in PARAM_NAMES])
        self.scale = _PARAM_SCALE
        self.cols = np.flatnonzero(self.free)  # parameter index of each column
        self.z_lo, self.z_hi = self._bounds()

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        p0, scale, free = self.p0, self.scale, self.free
        dev = _PARAM_MAX_DEV.copy()
        dev[3] *= self.layout0.polarization
        lo = p0 - dev
        hi = p0 + dev
        lo[0] = max(lo[0], 0.0)
        hi[2] = min(hi[2], np.pi / 2)
        lo[2] = max(lo[2], 0.0)
        lo[1] = max(lo[1], 1e-4)
        return ((lo - p0) / scale)[free], ((hi - p0) / scale)[free]

    def params(self, z: np.ndarray) -> np.ndarray:
        """The parameter vector (SI, :data:`PARAM_NAMES` order) of ``z``."""
        p = self.p0.copy()
        p[self.free] = self.p0[self.free] + z * self.scale[self.free]
        return p

    def model(self, p: np.ndarray) -> np.ndarray:
        """Modelled reading ``(N, 3)`` T of the fitted frames at parameters ``p``."""
        lay = _layout_of(self.layout0, p)
        return model_field(
            lay, p[7:10], self.q, earth=p[10:], sensor_arc=self.arc, R_prev=self.R_prev
        )

    def residual(self, z: np.ndarray) -> np.ndarray:
        """Whitened residuals ``(3 N,)``."""
        return ((self.model(self.params(z)) - self.B) / self.sigma).ravel()

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """``d residual / d z``, ``(3 N, free)``: geometric columns by forward differences
        (one model call each); offset and Earth enter linearly, so their columns are exact."""
        scale, sigma, qc = self.scale, self.sigma, self.q
        p = self.params(z)
        F0 = self.model(p)
        lay = _layout_of(self.layout0, p)
        Jz = np.zeros((3 * len(qc), z.size))
        for c, k in enumerate(self.cols):
            if k < 7:
                pk = p.copy()
                step = _FIT_STEP * scale[k]
                pk[k] += step
                Jz[:, c] = ((self.model(pk) - F0) / sigma).ravel() * (scale[k] / step)
            elif k < 10:
                col = np.zeros((len(qc), 3))
                col[:, k - 7] = scale[k] / sigma[k - 7]
                Jz[:, c] = col.ravel()
            else:
                e = np.zeros(3)
                e[k - 10] = scale[k]
                Jz[:, c] = (_earth_in_sensor(lay, e, self.arc, qc, self.R_prev) / sigma).ravel()
        return Jz

    def calibration(self, res: Any, settings: MLX90393Settings) -> Calibration:
        """The :class:`Calibration` of a ``least_squares`` result: fitted values and the
        covariance ``s^2 (J^T J)^-1`` in SI units."""
        free, scale = self.free, self.scale
        p = self.params(res.x)
        dof = max(res.fun.size - res.x.size, 1)
        s2 = 2.0 * res.cost / dof
        cov_z = s2 * np.linalg.pinv(res.jac.T @ res.jac)
        cov = np.zeros((_N_PARAMS, _N_PARAMS))
        cov[np.ix_(free, free)] = cov_z * np.outer(scale[free], scale[free])
        stderr = dict(zip(PARAM_NAMES, np.sqrt(np.clip(np.diag(cov), 0.0, None)).tolist()))
        r = res.fun.reshape(-1, 3) * self.sigma
        return Calibration(
            layout=_layout_of(self.layout0, p),
            offset=p[7:10].copy(),
            stderr=stderr,
            residual_rms=np.sqrt(np.mean(r**2, axis=0)),
            n_frames=len(self.q),
            settings=settings,
            cov=cov,
            earth=p[10:].copy(),
            sensor_arc=self.arc,
        )


def calibrate_pairs(
    B: np.ndarray,
    q: np.ndarray,
    *,
    layouts0: Layout | Sequence[Layout] = RIG_LAYOUT,
    lengths: Sequence[float] | None = None,
    sensor_arcs: float | Sequence[float] | None = None,
    **kwargs: Any,
) -> list[Calibration]:
    """:func:`calibrate` for every pair of a rod.

    Parameters
    ----------
    B : (N, n_segments, 3) array
        Measured field of every pair in its sensor frame (T), in time order.
    q : (N, n_segments, 3) array
        Ground-truth strains of every segment (rad/m).
    layouts0 : Layout or sequence of Layout
        One nominal layout for all pairs or one per pair.
    lengths : sequence of float, optional
        Segment lengths (m); needed with ``sensor_arcs`` for more than one segment, to
        turn each segment's base by the previous segments' ground truth
        (:meth:`~hallnb.kernels.rod.Rod.segment_base_poses`, eq. (4)).
    sensor_arcs : float or sequence of float, optional
        Arc length (m) of each sensor from its segment's base, one for all pairs or one
        per pair: the Earth's field is then modelled as turning with each sensor
        (``sensor_arc`` of :func:`calibrate`). None: it is part of each offset; a
        None entry: that pair's only (for example ``[None, 0.04, 0.04]``: the Earth
        turned through the chain behind segment 1, docs/strainnet.md).
    **kwargs
        Passed to :func:`calibrate` (``duration``, ``t``, ``settings``, ``fixed``,
        ``max_frames``...).

    Returns
    -------
    list of Calibration
        One per pair, base to tip.
    """
    B = as_batch(B, (None, 3), "B (field, T)")
    q = as_batch(q, (None, 3), "q (strains, rad/m)")
    if B.ndim != 3 or q.shape != B.shape:
        raise InputError(
            f"calibrate_pairs: expected B and q of the same shape (N, n_segments, 3), got B "
            f"{B.shape}, q {q.shape}"
        )
    n_pairs = B.shape[1]
    lays = _per_pair(layouts0, n_pairs, "layouts0")
    arcs, R_prev = _earth_setup(q, n_pairs, lengths, sensor_arcs)
    return [
        calibrate(
            B[:, i],
            q[:, i],
            layout0=lays[i],
            sensor_arc=arcs[i],
            R_prev=None if R_prev is None or i == 0 else R_prev[:, i],
            **kwargs,
        )
        for i in range(n_pairs)
    ]


def _earth_setup(
    q: np.ndarray | None,
    n_pairs: int,
    lengths: Sequence[float] | None,
    sensor_arcs: float | Sequence[float] | None,
) -> tuple[list[float | None], np.ndarray | None]:
    """Per-pair sensor arcs and (from ground truth ``q``) base rotations."""
    if sensor_arcs is None:
        return [None] * n_pairs, None
    arcs = [sensor_arcs] * n_pairs if np.isscalar(sensor_arcs) else list(sensor_arcs)
    if len(arcs) != n_pairs:
        raise InputError(f"sensor_arcs: expected one per pair ({n_pairs}), got {len(arcs)}")
    if n_pairs > 1 and lengths is None:
        raise InputError(
            "lengths: expected the segment lengths (m) to turn the Earth's field through the "
            "previous segments, got None"
        )
    rod = None if q is None or n_pairs == 1 else Rod(lengths)
    R_prev = None if rod is None else rod.segment_base_poses(q)[..., :3, :3]  # eq. (4)
    return [None if a is None else float(a) for a in arcs], R_prev


def _per_pair(x: Any, n: int, name: str) -> list[Any]:
    if isinstance(x, (Layout, Calibration)):
        return [x] * n
    x = list(x)
    if len(x) != n:
        raise InputError(f"{name}: expected one per pair ({n}), got {len(x)}")
    return x


def calibration_table(
    calibration: Calibration,
    true_layout: Layout | None = None,
    true_offset: np.ndarray | Sequence[float] | None = None,
    nominal: Layout | None = None,
    true_earth: np.ndarray | Sequence[float] | None = None,
) -> pd.DataFrame:
    """The fitted parameters in display units (mm, deg, T, microtesla).

    Parameters
    ----------
    calibration : Calibration
        From :func:`calibrate`.
    true_layout : Layout, optional
        The true fabrication of a simulated device.
    true_offset : (3,) array, optional
        Its true field offset (T).
    nominal : Layout, optional
        The nominal layout the fit started from.
    true_earth : (3,) array, optional
        The true Earth's field in the base frame (T).

    Returns
    -------
    pandas.DataFrame
        Columns: ``unit``, ``nominal`` (if given), ``fitted``, ``stderr``, and with any
        truth ``true``, ``error`` (fitted - true) and ``error_sigmas`` (error / stderr;
        NaN for a fixed parameter). Index: :data:`PARAM_NAMES`; the ``earth_*`` rows
        only when the calibration modelled the Earth's field.
    """
    units = {
        "h": ("mm", 1e3),
        "d": ("mm", 1e3),
        "theta": ("deg", 180 / np.pi),
        "polarization": ("T", 1.0),
        "sensor_rx": ("deg", 180 / np.pi),
        "sensor_ry": ("deg", 180 / np.pi),
        "sensor_rz": ("deg", 180 / np.pi),
        "offset_x": ("uT", 1e6),
        "offset_y": ("uT", 1e6),
        "offset_z": ("uT", 1e6),
        "earth_x": ("uT", 1e6),
        "earth_y": ("uT", 1e6),
        "earth_z": ("uT", 1e6),
    }
    k = np.array([units[n][1] for n in PARAM_NAMES])
    fitted = _params_of(calibration.layout, calibration.offset, calibration.earth)
    cols: dict[str, Any] = {"unit": [units[n][0] for n in PARAM_NAMES]}
    if nominal is not None:
        cols["nominal"] = _params_of(nominal, np.zeros(3)) * k
    cols["fitted"] = fitted * k
    se = np.array([calibration.stderr[n] for n in PARAM_NAMES])
    cols["stderr"] = se * k
    if true_layout is not None or true_offset is not None or true_earth is not None:
        nan3 = np.full(3, np.nan)
        lay = calibration.layout if true_layout is None else true_layout
        off = nan3 if true_offset is None else np.asarray(true_offset, float)
        ear = nan3 if true_earth is None else np.asarray(true_earth, float)
        true = _params_of(lay, off, ear)
        if true_layout is None:
            true[:7] = np.nan
        cols["true"] = true * k
        cols["error"] = (fitted - true) * k
        with np.errstate(divide="ignore", invalid="ignore"):
            cols["error_sigmas"] = np.where(
                se > 0, (fitted - true) / np.where(se > 0, se, 1), np.nan
            )
    df = pd.DataFrame(cols, index=pd.Index(PARAM_NAMES, name="parameter"))
    if calibration.sensor_arc is None:
        df = df.drop(index=["earth_x", "earth_y", "earth_z"])
    return df


# ----------------------------------------------------------------------------- inversion
@dataclass(frozen=True, eq=False)  # holds arrays: identity equality
class Inversion:
    """Result of :func:`invert` for ``N`` frames (leading shape ``(...)`` of ``B``).

    Attributes
    ----------
    q : (..., 3) array
        Estimated strains (rad/m), inside the bounds.
    cov : (..., 3, 3) array
        Covariance of ``q`` from the measurement noise, linearised at the solution:
        ``J^-1 Sigma J^-T`` with ``J = dB/dq`` (T per rad/m) and ``Sigma`` the diagonal
        of :func:`measurement_sigma` squared ((rad/m)^2).
    std : (..., 3) array
        1-sigma per strain axis, ``sqrt(diag(cov))`` (rad/m).
    worst_std : (...) array
        1-sigma along the worst direction, ``1 / s_min(Sigma^-1/2 J)`` (rad/m).
    cond : (...) array
        Condition number of the whitened Jacobian ``Sigma^-1/2 J``.
    ill_conditioned : (...) bool array
        ``worst_std > max_std`` or ``cond > max_cond`` (see :func:`invert`).
    residual : (..., 3) array
        Modelled minus measured field at the solution (T). Near zero unless the solution
        sits at a bound or the field is outside what the model can produce.
    at_bound : (...) bool array
        Some axis of ``q`` is at the strain bound (the estimate is clipped).
    converged : (...) bool array
        The step fell below ``xtol`` (or the residual vanished) within ``max_iter``.
    n_iter : (...) int array
        Levenberg-Marquardt iterations used (the last solve of the frame).
    """

    q: np.ndarray
    cov: np.ndarray
    std: np.ndarray
    worst_std: np.ndarray
    cond: np.ndarray
    ill_conditioned: np.ndarray
    residual: np.ndarray
    at_bound: np.ndarray
    converged: np.ndarray
    n_iter: np.ndarray


class _Model:
    """A calibration's reading model with its forward-difference Jacobian."""

    def __init__(self, cal: Calibration, sigma: np.ndarray, R_prev: np.ndarray | None) -> None:
        self.layout = cal.layout
        self.offset = np.asarray(cal.offset, dtype=float)
        self.earth = np.asarray(cal.earth, dtype=float)
        self.arc = cal.sensor_arc
        self.sigma = sigma
        self.R_prev = R_prev

    def eval_jac(self, q: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field ``(n, 3)`` and Jacobian ``(n, 3, 3)`` (T, T per rad/m) of frames
        ``rows`` at strains ``q (n, 3)``, with one Magpylib call."""
        n = len(q)
        Q = np.concatenate([q[None], q[None] + FD_STEP * np.eye(3)[:, None, :]], axis=0)
        Q = Q.reshape(-1, 3)
        F = field_at_sensor(self.layout, Q) + self.offset
        if self.arc is not None:
            R = None if self.R_prev is None else np.tile(self.R_prev[rows], (4, 1, 1))
            F = F + _earth_in_sensor(self.layout, self.earth, self.arc, Q, R)
        F = F.reshape(4, n, 3)
        J = np.moveaxis((F[1:] - F[0]) / FD_STEP, 0, -1)  # (n, 3 field, 3 strain)
        return F[0], J


def _lm(
    model: _Model,
    rows: np.ndarray,
    B: np.ndarray,
    q0: np.ndarray,
    lo: float,
    hi: float,
    max_iter: int,
    xtol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Batched projected Levenberg-Marquardt on ``n`` independent 3x3 problems
    (:func:`hallnb.kernels.lm.least_squares_batch` on the whitened residual).

    Parameters
    ----------
    model : _Model
        The calibration's reading model.
    rows : (n,) int array
        Frames of the take (for ``R_prev``).
    B : (n, 3) array
        Measured field (T).
    q0 : (n, 3) array
        Starts (rad/m), clipped into ``[lo, hi]``.
    lo, hi : float
        Strain bounds (rad/m).
    max_iter : int
        Iterations at most.
    xtol : float
        Step (rad/m) below which a frame has converged.

    Returns
    -------
    q : (n, 3) array
        Strains (rad/m).
    F : (n, 3) array
        Modelled field at the last evaluated point (T).
    J : (n, 3, 3) array
        Its Jacobian (T per rad/m).
    cost : (n,) array
        Whitened cost ``|(F - B) / sigma|^2``.
    converged : (n,) bool array
    n_iter : (n,) int array
    """
    sigma = model.sigma

    def whitened(q: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        F, J = model.eval_jac(q, rows[lanes])
        return (F - B[lanes]) / sigma, J / sigma[:, None]

    tiny = 1e-24  # whitened cost below which a frame is solved (|r| < 1e-12 sigma)
    res = least_squares_batch(
        whitened,
        q0,
        lower=lo,
        upper=hi,
        max_iter=max_iter,
        xtol=xtol,
        cost_tol=tiny,
        damping=1e-3,
        shrink=1.0 / 3.0,
        grow=5.0,
        floor=1e-9,
        max_damping=1e8,
    )
    F = B + res.residual * sigma
    J = res.jacobian * sigma[:, None]
    return res.x, F, J, res.cost, res.converged, res.n_iter


def _lookup(model: _Model, lo: float, hi: float, n_grid: int) -> tuple[cKDTree, np.ndarray]:
    g = np.linspace(lo, hi, n_grid)
    Q = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    F = field_at_sensor(model.layout, Q) + model.offset  # the Earth term is left out here
    return cKDTree(F / model.sigma), Q


def invert(
    calibration: Calibration | Layout,
    B: np.ndarray,
    *,
    bound: float | None = STRAIN_LIMIT,
    warm_start: bool = True,
    chain: int = 32,
    max_iter: int = 30,
    xtol: float = 1e-8,
    max_std: float = 0.5,
    max_cond: float = 1e3,
    n_grid: int = 21,
    R_prev: np.ndarray | None = None,
) -> Inversion:
    """Strains from fields: solve ``B_model(q) = B`` per frame, batched.

    Parameters
    ----------
    calibration : Calibration or Layout
        The pair's calibration (a bare Layout means zero offset, default settings).
    B : (..., 3) array
        Measured field in the sensor frame (T). The leading axes are flattened in C order
        and taken as time order for the warm start.
    bound : float or None
        Clip every strain to ``[-bound, bound]`` rad/m (default the Table I range);
        None: +-3 x 30 rad/m (the lookup grid then spans it too).
    warm_start : bool
        Start each frame from the previous frame's solution (see Notes). False: every
        frame starts from the nearest point of a lookup grid.
    chain : int
        Frames per warm-started chain; the take is cut into ``ceil(N / chain)``
        consecutive chains that advance together, one frame per step.
    max_iter : int
        Levenberg-Marquardt iterations per frame and solve.
    xtol : float
        Step size (rad/m) below which a frame has converged.
    max_std, max_cond : float
        Ill-conditioning thresholds: a frame is flagged when its worst-direction
        1-sigma ``1 / s_min(Sigma^-1/2 J)`` exceeds ``max_std`` rad/m (default 0.5), or
        the condition number of ``Sigma^-1/2 J`` exceeds ``max_cond`` (default 1000).
    n_grid : int
        Points per axis of the lookup grid used for chain starts and fallbacks.
    R_prev : (..., 3, 3) array, optional
        Only for a calibration that models the Earth's field (``sensor_arc``): rotation
        of the segment's base relative to the rod's base per frame (None: identity).

    Returns
    -------
    Inversion
        Strains ``(..., 3)`` rad/m with covariance, 1-sigma, flags.

    Notes
    -----
    Each Levenberg-Marquardt iteration makes one Magpylib call for all active frames:
    the trial point and its three forward-difference neighbours (step ``1e-4`` rad/m),
    so an accepted step already holds the next Jacobian. Damping is per frame
    (Marquardt scaling, divided by 3 on success, times 5 on failure); steps are
    projected on the bounds. Chain starts begin at the nearest of ``n_grid^3``
    precomputed fields; frames whose misfit stays above the noise (whitened residual
    norm > 1) or that did not converge are solved again from the lookup grid and keep
    the better solution (the lookup grid leaves out the Earth term: it is only a
    start). ``B_model`` is :meth:`Calibration.field`. The covariance assumes Gaussian
    noise and a locally linear map; quantisation is treated as uniform noise of variance
    ``LSB^2 / 12``.
    """
    cal = calibration if isinstance(calibration, Calibration) else Calibration.nominal(calibration)
    B = as_batch(B, (3,), "B (field, T)")
    batch = B.shape[:-1]
    Bf = B.reshape(-1, 3)
    if bound is None:
        bound = 3 * STRAIN_LIMIT
    if not np.isfinite(bound) or bound <= 0:
        raise InputError(f"bound: expected a positive strain limit in rad/m, got {bound!r}")
    if int(chain) < 1:
        raise InputError(f"chain: expected a positive number of frames, got {chain!r}")
    if int(max_iter) < 1:
        raise InputError(f"max_iter: expected a positive number of iterations, got {max_iter!r}")
    lo, hi = -float(bound), float(bound)
    sigma = measurement_sigma(cal.settings)
    model = _Model(cal, sigma, _check_R_prev_batch(R_prev, batch))
    q, F, J, conv, nit = _solve_chains(
        model,
        Bf,
        lo,
        hi,
        warm_start=warm_start,
        chain=int(chain),
        max_iter=max_iter,
        xtol=xtol,
        n_grid=n_grid,
    )
    cov, std, worst, cond = _uncertainty(J, sigma)
    ill = (worst > max_std) | (cond > max_cond) | ~np.isfinite(worst)
    at_bound = np.any((q <= lo + 1e-12) | (q >= hi - 1e-12), axis=-1)
    return Inversion(
        q=q.reshape(*batch, 3),
        cov=cov.reshape(*batch, 3, 3),
        std=std.reshape(*batch, 3),
        worst_std=worst.reshape(batch),
        cond=cond.reshape(batch),
        ill_conditioned=ill.reshape(batch),
        residual=(F - Bf).reshape(*batch, 3),
        at_bound=at_bound.reshape(batch),
        converged=conv.reshape(batch),
        n_iter=nit.reshape(batch),
    )


def _check_R_prev_batch(R_prev: np.ndarray | None, batch: tuple[int, ...]) -> np.ndarray | None:
    """``R_prev (*batch, 3, 3)`` of :func:`invert`, flattened to ``(N, 3, 3)``."""
    if R_prev is None:
        return None
    R_prev = as_batch(R_prev, (3, 3), "R_prev (rotation of the segment's base)")
    if R_prev.shape[:-2] != batch:
        raise InputError(
            f"R_prev (rotation of the segment's base): expected shape {(*batch, 3, 3)}, got "
            f"{R_prev.shape}"
        )
    return R_prev.reshape(-1, 3, 3)


def _solve_chains(
    model: _Model,
    Bf: np.ndarray,
    lo: float,
    hi: float,
    *,
    warm_start: bool,
    chain: int,
    max_iter: int,
    xtol: float,
    n_grid: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The solves of :func:`invert` for fields ``Bf (N, 3)``: warm-started chains, then the
    frames that stayed above the noise again from the lookup grid (see its Notes).

    Returns strains ``(N, 3)``, fields ``(N, 3)``, Jacobians ``(N, 3, 3)``, converged and
    iterations ``(N,)``.
    """
    n = len(Bf)
    sigma = model.sigma
    q = np.zeros((n, 3))
    F = np.zeros((n, 3))
    J = np.zeros((n, 3, 3))
    cost = np.zeros(n)
    conv = np.zeros(n, dtype=bool)
    nit = np.zeros(n, dtype=np.int64)
    if n:
        tree, Qg = _lookup(model, lo, hi, n_grid)
        step = chain if warm_start else 1
        n_chains = -(-n // step)
        starts = np.arange(n_chains) * step
        for j in range(step):
            idx = starts + j
            idx = idx[idx < n]
            if idx.size == 0:
                break
            if j == 0:
                q0 = Qg[tree.query(Bf[idx] / sigma)[1]]
            elif j == 1:
                q0 = q[idx - 1]
            else:  # linear predictor from the two previous frames
                q0 = 2.0 * q[idx - 1] - q[idx - 2]
            out = _lm(model, idx, Bf[idx], q0, lo, hi, max_iter, xtol)
            q[idx], F[idx], J[idx], cost[idx], conv[idx], nit[idx] = out
        redo = np.flatnonzero((cost > 1.0) | ~conv)
        if warm_start and redo.size:
            q0 = Qg[tree.query(Bf[redo] / sigma)[1]]
            out = _lm(model, redo, Bf[redo], q0, lo, hi, max_iter, xtol)
            better = out[3] < cost[redo]
            b = redo[better]
            q[b], F[b], J[b], cost[b], conv[b], nit[b] = (o[better] for o in out)
    return q, F, J, conv, nit


def _uncertainty(
    J: np.ndarray, sigma: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Covariance ``(J^T Sigma^-1 J)^-1``, per-axis std, worst std and condition number."""
    Jw = J / sigma[:, None]
    if len(J):
        _, s, vt = np.linalg.svd(Jw)
    else:
        s, vt = np.zeros((0, 3)), np.zeros((0, 3, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        worst = 1.0 / s[:, -1]
        cond = s[:, 0] / s[:, -1]
    cov = np.full((len(J), 3, 3), np.inf)
    ok = np.isfinite(cond) & (cond < 1e12)
    if ok.any():
        # (Jw^T Jw)^-1 = V diag(1/s^2) V^T: from the SVD, so that a nearly singular
        # (cond up to 1e12) Jacobian does not fail in a matrix inverse of cond^2
        v = vt[ok]
        cov[ok] = np.einsum("nki,nk,nkj->nij", v, 1.0 / s[ok] ** 2, v)
    std = np.sqrt(np.einsum("nii->ni", cov))
    return cov, std, worst, cond


def invert_pairs(
    calibrations: Sequence[Calibration | Layout],
    B: np.ndarray,
    *,
    lengths: Sequence[float] | None = None,
    **kwargs: Any,
) -> Inversion:
    """:func:`invert` for every pair of a rod.

    Pairs are solved from the base to the tip. Where a calibration models the Earth's
    field (``sensor_arc``) behind the first segment, the segment lengths turn it
    through the previous segments' *estimated* strains (eq. (4), as
    :meth:`~hallnb.kernels.rod.Rod.segment_base_poses`).

    Parameters
    ----------
    calibrations : sequence of Calibration or Layout
        One per pair (a bare Layout: zero offset, default settings).
    B : (N, n_segments, 3) array
        Measured field of every pair in its sensor frame (T), in time order.
    lengths : sequence of float, optional
        Segment lengths (m); needed where a pair behind the first models the Earth's field.
    **kwargs
        Passed to :func:`invert` (``bound``, ``warm_start``, ``chain``...).

    Returns
    -------
    Inversion
        Its arrays with a segment axis: ``q (N, n_segments, 3)`` rad/m,
        ``cov (N, n_segments, 3, 3)``, flags ``(N, n_segments)``...
    """
    B = as_batch(B, (None, 3), "B (field, T)")
    if B.ndim != 3:
        raise InputError(f"B (field, T): expected shape (N, n_segments, 3), got {B.shape}")
    n_pairs = B.shape[1]
    cals = _per_pair(calibrations, n_pairs, "calibrations")
    earthy = [
        i for i, c in enumerate(cals) if isinstance(c, Calibration) and c.sensor_arc is not None
    ]
    if any(i > 0 for i in earthy) and lengths is None:
        raise InputError(
            "lengths: expected the segment lengths (m) to turn the Earth's field through the "
            "previous segments, got None"
        )
    if lengths is not None:
        lengths = positive_lengths(lengths)
        if len(lengths) != n_pairs:
            raise InputError(f"lengths: expected one per pair ({n_pairs}), got {len(lengths)}")
    parts: list[Inversion] = []
    R = np.broadcast_to(np.eye(3), (len(B), 3, 3))
    for i in range(n_pairs):
        R_prev = R if i in earthy and i > 0 else None
        parts.append(invert(cals[i], B[:, i], R_prev=R_prev, **kwargs))
        if lengths is not None:
            R = R @ exp_so3(lengths[i] * parts[-1].q)
    return Inversion(
        **{
            k: np.stack([getattr(p, k) for p in parts], axis=1)
            for k in Inversion.__dataclass_fields__
        }
    )


# ----------------------------------------------------------------------------- estimators
class Estimator(Protocol):
    """What :func:`learning_curve` needs of a fitted estimator: ``predict(B) -> q``.

    Parameters
    ----------
    B : (N, 3) or (N, n_segments, 3) array
        Measured field (T) given to ``predict``.
    """

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains of the fields ``B``.

        Parameters
        ----------
        B : (N, 3) or (N, n_segments, 3) array
            Measured field (T).

        Returns
        -------
        array shaped like ``B``
            Strains (rad/m).
        """
        ...


def _pairs_view(x: np.ndarray, name: str) -> tuple[np.ndarray, bool]:
    """``(N, 3)`` -> ``(N, 1, 3)``; ``(N, S, 3)`` as is; the flag says it was 2-D."""
    x = as_batch(x, (3,), name)
    if x.ndim == 2:
        return x[:, None, :], True
    if x.ndim == 3:
        return x, False
    raise InputError(f"{name}: expected shape (N, 3) or (N, n_segments, 3), got {x.shape}")


@dataclass
class InversionEstimator:
    """Calibrate on a training take, then invert: the physics-based estimator.

    ``fit(B, q)`` calibrates every pair on the training frames (all of them, or the
    first ``duration`` seconds; at most ``max_frames`` evenly spaced), ``predict(B)``
    inverts. Arrays ``(N, 3)`` for one pair or ``(N, n_segments, 3)``. With
    ``sensor_arcs`` (and, for several segments, ``lengths``) the Earth's field is
    modelled as turning with each sensor (:func:`calibrate_pairs`, :func:`invert_pairs`).

    Parameters
    ----------
    layout0 : Layout or sequence of Layout
        Nominal layout of every pair, or one per pair.
    settings : MLX90393Settings, optional
        Sensor settings (noise weights); default the banner's.
    duration : float, optional
        Calibrate on the first ``duration`` seconds of the training take (90 Hz frames);
        None: all of it.
    max_frames : int, optional
        At most this many calibration frames, evenly spaced.
    sensor_arcs : float or sequence of float, optional
        Arc length (m) of each sensor from its segment's base (:func:`calibrate_pairs`).
    lengths : sequence of float, optional
        Segment lengths (m).
    invert_kwargs : dict
        Passed to :func:`invert_pairs` (``bound``, ``warm_start``...).

    Attributes
    ----------
    calibrations : list of Calibration
        Set by :meth:`fit`, one per pair.
    """

    layout0: Layout | Sequence[Layout] = RIG_LAYOUT
    settings: MLX90393Settings | None = None
    duration: float | None = None
    max_frames: int | None = 3000
    sensor_arcs: float | Sequence[float] | None = None
    lengths: Sequence[float] | None = None
    invert_kwargs: dict[str, Any] = field(default_factory=dict)
    calibrations: list[Calibration] = field(default_factory=list, init=False)

    def fit(self, B: np.ndarray, q: np.ndarray) -> InversionEstimator:
        """Calibrate every pair on a training take (:func:`calibrate_pairs`).

        Parameters
        ----------
        B : (N, 3) or (N, n_segments, 3) array
            Measured field (T), in time order.
        q : array shaped like ``B``
            Ground-truth strains (rad/m).

        Returns
        -------
        InversionEstimator
            ``self``, with :attr:`calibrations` set.
        """
        B3, _ = _pairs_view(B, "B (field, T)")
        q3, _ = _pairs_view(q, "q (strains, rad/m)")
        if q3.shape != B3.shape:
            raise InputError(f"fit: expected B and q of one shape, got {B3.shape} and {q3.shape}")
        self.calibrations = calibrate_pairs(
            B3,
            q3,
            layouts0=self.layout0,
            lengths=self.lengths,
            sensor_arcs=self.sensor_arcs,
            duration=self.duration,
            settings=self.settings,
            max_frames=self.max_frames,
        )
        return self

    def invert(self, B: np.ndarray) -> Inversion:
        """The full :class:`Inversion` (with uncertainty) of ``B``.

        Parameters
        ----------
        B : (N, 3) or (N, n_segments, 3) array
            Measured field (T), as many pairs as were fitted.

        Returns
        -------
        Inversion
            Shaped like ``B``: ``q`` in rad/m, its covariance and flags.
        """
        if not self.calibrations:
            raise InputError("InversionEstimator: call fit(B, q) before predict")
        B3, flat = _pairs_view(B, "B (field, T)")
        if B3.shape[1] != len(self.calibrations):
            raise InputError(
                f"B (field, T): expected {len(self.calibrations)} pairs, got {B3.shape[1]}"
            )
        inv = invert_pairs(self.calibrations, B3, lengths=self.lengths, **self.invert_kwargs)
        if flat:
            inv = Inversion(**{k: getattr(inv, k)[:, 0] for k in Inversion.__dataclass_fields__})
        return inv

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains of the fields ``B``.

        Parameters
        ----------
        B : (N, 3) or (N, n_segments, 3) array
            Measured field (T).

        Returns
        -------
        array shaped like ``B``
            Strains (rad/m), the ``q`` of :meth:`invert`.
        """
        return self.invert(B).q


@dataclass
class ResidualModel:
    """Polynomial ridge regression from ``(B, q_inv)`` to ``q_true - q_inv``.

    Inputs are standardised (training mean and std), features are every monomial up to
    ``degree``, the fit is ridge least squares with penalty ``ridge`` (on standardised
    features, the constant unpenalised). Per pair: ``(N, 3)`` arrays.

    Parameters
    ----------
    degree : int
        Largest total degree of the monomials, at least 1.
    ridge : float
        Ridge penalty per frame (on standardised features).
    """

    degree: int = 2
    ridge: float = 1e-3
    _mu: np.ndarray = field(default_factory=lambda: np.zeros(6), init=False, repr=False)
    _sd: np.ndarray = field(default_factory=lambda: np.ones(6), init=False, repr=False)
    _W: np.ndarray | None = field(default=None, init=False, repr=False)

    def _features(self, B: np.ndarray, q_inv: np.ndarray) -> np.ndarray:
        X = (np.concatenate([B, q_inv], axis=1) - self._mu) / self._sd
        return poly_features(X, self.degree)

    def fit(self, B: np.ndarray, q_inv: np.ndarray, q_true: np.ndarray) -> ResidualModel:
        """Fit the correction ``q_true - q_inv``.

        Parameters
        ----------
        B : (N, 3) array
            Measured field (T).
        q_inv : (N, 3) array
            Strains of the inversion (rad/m).
        q_true : (N, 3) array
            Ground-truth strains (rad/m).

        Returns
        -------
        ResidualModel
            ``self``.
        """
        if int(self.degree) < 1:
            raise InputError(f"ResidualModel.degree: expected >= 1, got {self.degree!r}")
        X = np.concatenate([B, q_inv], axis=1)
        self._mu = X.mean(axis=0)
        self._sd = np.where(X.std(axis=0) > 0, X.std(axis=0), 1.0)
        Phi = self._features(B, q_inv)
        P = self.ridge * len(Phi) * np.eye(Phi.shape[1])
        P[0, 0] = 0.0
        self._W = np.linalg.solve(Phi.T @ Phi + P, Phi.T @ (q_true - q_inv))
        return self

    def predict(self, B: np.ndarray, q_inv: np.ndarray) -> np.ndarray:
        """The correction to add to ``q_inv``.

        Parameters
        ----------
        B : (N, 3) array
            Measured field (T).
        q_inv : (N, 3) array
            Strains of the inversion (rad/m).

        Returns
        -------
        (N, 3) array
            The correction (rad/m).
        """
        if self._W is None:
            raise InputError("ResidualModel: call fit before predict")
        return self._features(B, q_inv) @ self._W


@dataclass
class HybridEstimator:
    """The calibrated inversion refined by a :class:`ResidualModel` per pair.

    ``fit(B, q)`` calibrates (as :class:`InversionEstimator`), inverts the training
    fields and fits the residual model on ``q - q_inv``; ``predict(B)`` returns
    ``q_inv + correction``, clipped to the strain bound.

    Parameters
    ----------
    inversion : InversionEstimator
        The inversion it refines.
    degree, ridge : int, float
        Of each pair's :class:`ResidualModel`.

    Attributes
    ----------
    models : list of ResidualModel
        Set by :meth:`fit`, one per pair.
    """

    inversion: InversionEstimator = field(default_factory=InversionEstimator)
    degree: int = 2
    ridge: float = 1e-3
    models: list[ResidualModel] = field(default_factory=list, init=False)

    def fit(self, B: np.ndarray, q: np.ndarray) -> HybridEstimator:
        """Calibrate, invert the training fields and fit the residual model per pair.

        Parameters
        ----------
        B : (N, 3) or (N, n_segments, 3) array
            Measured field (T), in time order.
        q : array shaped like ``B``
            Ground-truth strains (rad/m).

        Returns
        -------
        HybridEstimator
            ``self``.
        """
        self.inversion.fit(B, q)
        B3, _ = _pairs_view(B, "B (field, T)")
        q3, _ = _pairs_view(q, "q (strains, rad/m)")
        q_inv, _ = _pairs_view(self.inversion.predict(B), "q_inv")
        self.models = [
            ResidualModel(self.degree, self.ridge).fit(B3[:, i], q_inv[:, i], q3[:, i])
            for i in range(B3.shape[1])
        ]
        return self

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains of the fields ``B``: the inversion plus each pair's correction.

        Parameters
        ----------
        B : (N, 3) or (N, n_segments, 3) array
            Measured field (T).

        Returns
        -------
        array shaped like ``B``
            Strains (rad/m), clipped to the inversion's ``bound``.
        """
        B3, flat = _pairs_view(B, "B (field, T)")
        q_inv, _ = _pairs_view(self.inversion.predict(B), "q_inv")
        bound = self.inversion.invert_kwargs.get("bound", STRAIN_LIMIT) or 3 * STRAIN_LIMIT
        out = np.stack(
            [q_inv[:, i] + m.predict(B3[:, i], q_inv[:, i]) for i, m in enumerate(self.models)],
            axis=1,
        )
        out = np.clip(out, -bound, bound)
        return out[:, 0] if flat else out


# ----------------------------------------------------------------------------- learning curve
def learning_curve(
    B_train: np.ndarray,
    q_train: np.ndarray,
    B_test: np.ndarray,
    q_test: np.ndarray,
    estimators: Mapping[str, Callable[[np.ndarray, np.ndarray], Estimator]],
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    predictions: dict[tuple[str, float], np.ndarray] | None = None,
) -> pd.DataFrame:
    """Test error of estimators trained on growing leading parts of a training take.

    Parameters
    ----------
    B_train, q_train : (N, 3) or (N, n_segments, 3) arrays
        Training fields (T) and ground-truth strains (rad/m), in time order. Fraction
        ``f`` trains on the first ``ceil(f N)`` frames (a shorter recording, not a random
        subset).
    B_test, q_test : arrays of the same trailing shape
        The test set.
    estimators : mapping name -> callable
        ``factory(B_sub, q_sub)`` fits on a subset and returns an object with
        ``predict(B) -> q`` (for example ``lambda B, q: InversionEstimator().fit(B, q)``).
    fractions : sequence of float
        In ``(0, 1]``; default 1 %, 3 %, 10 %, 30 %, 100 %.
    predictions : dict, optional
        If given, filled with the test predictions, keyed ``(name, fraction)``, for
        further metrics (tip or marker errors through the rod).

    Returns
    -------
    pandas.DataFrame
        One row per estimator, fraction, segment and axis: ``estimator``, ``fraction``,
        ``n_train``, ``segment``, ``axis`` (:data:`hallnb.kernels.rod.STRAIN_AXES`), ``mean_abs``,
        ``max_abs``, ``rmse`` (rad/m), ``fit_s``, ``predict_s`` (wall time, s).
    """
    Btr, _ = _pairs_view(B_train, "B_train (field, T)")
    qtr, _ = _pairs_view(q_train, "q_train (strains, rad/m)")
    Bte, _ = _pairs_view(B_test, "B_test (field, T)")
    qte, _ = _pairs_view(q_test, "q_test (strains, rad/m)")
    if qtr.shape != Btr.shape or qte.shape != Bte.shape or Btr.shape[1:] != Bte.shape[1:]:
        raise InputError(
            f"learning_curve: expected B and q of matching shapes, got train {Btr.shape} / "
            f"{qtr.shape}, test {Bte.shape} / {qte.shape}"
        )
    fr = _check_fractions(fractions)
    if not estimators:
        raise InputError("estimators: expected at least one name -> factory")
    n = len(Btr)
    rows = []
    for name, factory in estimators.items():
        for f in fr:
            k = max(int(np.ceil(f * n)), 1)
            t0 = time.perf_counter()
            est = factory(B_train[:k], q_train[:k])
            t1 = time.perf_counter()
            pred = np.asarray(est.predict(B_test), dtype=float)
            t2 = time.perf_counter()
            if predictions is not None:
                predictions[(name, float(f))] = pred
            p3, _ = _pairs_view(pred, f"prediction of {name!r}")
            if p3.shape != qte.shape:
                raise InputError(
                    f"estimator {name!r}: expected predictions of shape {qte.shape}, got "
                    f"{pred.shape}"
                )
            run = {"estimator": name, "fraction": float(f), "n_train": k}
            rows += _error_rows(run, np.abs(p3 - qte), {"fit_s": t1 - t0, "predict_s": t2 - t1})
    return pd.DataFrame(rows)


def _check_fractions(fractions: Sequence[float]) -> np.ndarray:
    fr = np.asarray(fractions, dtype=float)
    if fr.ndim != 1 or fr.size == 0 or np.any(~np.isfinite(fr)) or np.any((fr <= 0) | (fr > 1)):
        raise InputError(f"fractions: expected values in (0, 1], got {list(fractions)}")
    return fr


def _error_rows(run: dict, err: np.ndarray, timing: dict) -> list[dict]:
    """Rows of :func:`learning_curve` for one estimator and fraction: ``run`` and
    ``timing`` with the statistics of the absolute errors ``err (N, S, 3)`` per segment and
    axis."""
    rows = []
    for s in range(err.shape[1]):
        for a, axis in enumerate(STRAIN_AXES):
            e = err[:, s, a]
            rows.append(
                {
                    **run,
                    "segment": s,
                    "axis": axis,
                    "mean_abs": float(e.mean()),
                    "max_abs": float(e.max()),
                    "rmse": float(np.sqrt(np.mean(e**2))),
                    **timing,
                }
            )
    return rows


def learning_curve_table(df: pd.DataFrame, stat: str = "mean_abs") -> pd.DataFrame:
    """Wide table of :func:`learning_curve`.

    Parameters
    ----------
    df : pandas.DataFrame
        From :func:`learning_curve`.
    stat : {"mean_abs", "max_abs", "rmse"}
        The statistic shown (rad/m).

    Returns
    -------
    pandas.DataFrame
        Index (estimator, fraction, n_train, segment); one column per strain axis of
        :data:`hallnb.kernels.rod.STRAIN_AXES`.
    """
    if stat not in ("mean_abs", "max_abs", "rmse"):
        raise InputError(f"stat: expected 'mean_abs', 'max_abs' or 'rmse', got {stat!r}")
    wide = df.pivot_table(
        index=["estimator", "fraction", "n_train", "segment"], columns="axis", values=stat
    )
    return wide[[a for a in STRAIN_AXES if a in wide.columns]]
