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

For a rig (a :class:`~hallnb.kernels.manipulator.Manipulator` whose ``manipulator.json``
gives ``magnet_layout``, docs/data.md): :func:`calibrate_rig` starts every pair at its
designed magnet (:func:`nominal_layouts`); :func:`coverage_table` checks the stated
1-sigma against any reference strains; :func:`learning_curve` fits the paper's network,
the calibrated inversion and the hybrid (the inversion refined by a
:class:`ResidualModel`) on growing leading parts of a training take, and
:func:`curve_errors` scores their predictions on test takes (its figure:
:func:`hallnb.learn.plot.plot_learning_curve`). Nothing here reads files or a truth.

Conventions: SI units (T, rad/m, m, rad), strains ``q = (torsion, bending y,
bending z)``; a pair's field depends only on its own segment's constant strain
(eq. (2): the magnet's section sits at ``exp(d xi^)`` from the sensor's).
"""

from __future__ import annotations

import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch, positive_lengths
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.lm import least_squares_batch
from hallnb.kernels.manipulator import Manipulator
from hallnb.kernels.poly import poly_features
from hallnb.kernels.rod import STRAIN_AXIS_LABELS, Rod
from hallnb.paper import TABLE1_RANGES
from hallnb.physics.magnetics import Layout, field_at_sensor, layout_from_placement
from hallnb.physics.mlx90393 import MLX90393Settings

__all__ = [
    "ALL_TAKES",
    "DEFAULT_FRACTIONS",
    "ESTIMATORS",
    "PARAM_NAMES",
    "STRAIN_LIMIT",
    "Calibration",
    "Inversion",
    "LearningCurve",
    "ResidualModel",
    "calibrate",
    "calibrate_pairs",
    "calibrate_rig",
    "calibration_table",
    "calibration_tables",
    "coverage",
    "coverage_table",
    "curve_errors",
    "curve_results",
    "invert",
    "invert_pairs",
    "learning_curve",
    "learning_curve_summary",
    "measurement_sigma",
    "model_field",
    "nominal_layouts",
    "sensor_arcs",
    "winners",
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
        layout: Layout,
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
    layout0: Layout,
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
    layouts0: Layout | Sequence[Layout],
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


# ----------------------------------------------------------------------------- hybrid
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


# ----------------------------------------------------------------------------- a rig
def nominal_layouts(manipulator: Manipulator) -> list[Layout] | None:
    """The designed layout of every pair, from the rig's ``manipulator.json``.

    Its ``magnet_layout`` (docs/data.md) mapped onto the field model by
    :func:`hallnb.physics.magnetics.layout_from_placement`: the start of each pair's
    calibration, which then fits the fabrication errors.

    Parameters
    ----------
    manipulator : Manipulator
        The rig.

    Returns
    -------
    list of Layout or None
        One per sensor, base to tip; ``None`` where the rig gives no ``magnet_layout``.
    """
    if manipulator.magnet_layout is None:
        return None
    return [layout_from_placement(p) for p in manipulator.magnet_layout]


def sensor_arcs(manipulator: Manipulator) -> list[float]:
    """Arc length of each sensor from the base of its segment (m), one per sensor.

    Parameters
    ----------
    manipulator : Manipulator
        The rig (``sensor_s``: arc length of each sensor from the rod's base, m).

    Returns
    -------
    list of float
    """
    return [float(a) for a in manipulator.rod.segment_of(np.asarray(manipulator.sensor_s))[1]]


def calibrate_rig(
    manipulator: Manipulator,
    B: np.ndarray,
    q: np.ndarray,
    *,
    layouts0: Sequence[Layout] | None = None,
    **kwargs: Any,
) -> list[Calibration]:
    """:func:`calibrate_pairs` for a rig, set up from its own description.

    Every pair starts from its designed magnet (:func:`nominal_layouts`), and the Earth's
    field turns with each sensor (:func:`sensor_arcs`) through the previous segments
    (the rig's segment lengths).

    Parameters
    ----------
    manipulator : Manipulator
        The rig; it must give ``magnet_layout`` unless ``layouts0`` does.
    B : (N, n_segments, 3) array
        Measured field of every pair (T), in time order.
    q : (N, n_segments, 3) array
        Ground-truth strains (rad/m).
    layouts0 : sequence of Layout, optional
        Another start than the rig's design (one per pair).
    **kwargs
        To :func:`calibrate` (``t``, ``duration``, ``max_frames``, ``fixed``...).

    Returns
    -------
    list of Calibration
        One per pair, base to tip.
    """
    layouts0 = nominal_layouts(manipulator) if layouts0 is None else list(layouts0)
    if layouts0 is None:
        raise InputError(
            f"{manipulator.name}: no magnet_layout in its manipulator.json; a calibration "
            "starts from each sensor's designed magnet (docs/data.md)"
        )
    return calibrate_pairs(
        B,
        q,
        layouts0=layouts0,
        lengths=manipulator.lengths,
        sensor_arcs=sensor_arcs(manipulator),
        **kwargs,
    )


def calibration_tables(
    calibrations: Sequence[Calibration],
    nominal: Sequence[Layout] | None = None,
    true_layouts: Sequence[Layout] | None = None,
) -> pd.DataFrame:
    """:func:`calibration_table` of every pair, stacked with a ``pair`` level (1-based).

    Parameters
    ----------
    calibrations : sequence of Calibration
        One per pair.
    nominal, true_layouts : sequence of Layout, optional
        One per pair: where the fit started, and the true fabrication (a simulated rig's).

    Returns
    -------
    pandas.DataFrame
        Index ``(pair, parameter)``; the columns of :func:`calibration_table`.
    """
    parts = []
    for i, cal in enumerate(calibrations):
        df = calibration_table(
            cal,
            true_layout=None if true_layouts is None else true_layouts[i],
            nominal=None if nominal is None else nominal[i],
        )
        parts.append(df.assign(pair=i + 1).set_index("pair", append=True))
    return pd.concat(parts).reorder_levels(["pair", "parameter"])


# ----------------------------------------------------------------------------- coverage
def _pairs(x: Any, name: str) -> np.ndarray:
    """``x`` as ``(N, n_segments, 3)``; ``(N, 3)`` is one pair."""
    a = as_batch(x, (3,), name, finite=False)
    if a.ndim not in (2, 3):
        raise InputError(f"{name}: expected shape (N, 3) or (N, n_segments, 3), got {a.shape}")
    return a[:, None, :] if a.ndim == 2 else a


def coverage(err: np.ndarray, std: np.ndarray, k: float = 1.0) -> np.ndarray:
    """Fraction of frames with ``|err| <= k std``, per segment and axis.

    Parameters
    ----------
    err, std : (N, n_segments, 3) or (N, 3) arrays
        Errors and stated standard deviations (rad/m); non-finite errors are left out.
    k : float
        In standard deviations: 0.683 of Gaussian errors fall within ``k = 1``, 0.954
        within ``k = 2``.

    Returns
    -------
    (n_segments, 3) array
    """
    e, s = _pairs(err, "err"), _pairs(std, "std")
    if e.shape != s.shape:
        raise InputError(f"coverage: expected err and std of one shape, got {e.shape}, {s.shape}")
    ok = np.isfinite(e)
    inside = (np.abs(e) <= k * s) & ok
    return inside.sum(axis=0) / np.maximum(ok.sum(axis=0), 1)


def coverage_table(inv: Inversion, errors: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """How often an inversion's stated 1-sigma (and 2-sigma) holds, for several errors.

    Parameters
    ----------
    inv : Inversion
        ``std (N, n_segments, 3)`` rad/m.
    errors : mapping
        A reference's name (``"mocap"``, ``"noise only"``...) to ``q_estimate -
        q_reference`` ``(N, n_segments, 3)``.

    Returns
    -------
    pandas.DataFrame
        Index ``(reference, segment, axis)``; ``within_1sigma``, ``within_2sigma``
        (fractions; 0.683 and 0.954 for Gaussian errors), ``rms_z`` (RMS of err / std;
        1 if the stated sigma is right), ``mean_std`` and ``mean_abs_err`` (rad/m).
    """
    std = _pairs(inv.std, "inv.std")
    rows = []
    for ref, err in errors.items():
        e = _pairs(err, f"errors[{ref!r}]")
        c1, c2 = coverage(e, std, 1.0), coverage(e, std, 2.0)
        z = e / std
        for s, a in np.ndindex(e.shape[1], 3):
            zs = z[:, s, a][np.isfinite(z[:, s, a])]
            rows.append(
                {
                    "reference": ref,
                    "segment": s + 1,
                    "axis": STRAIN_AXIS_LABELS[a],
                    "within_1sigma": float(c1[s, a]),
                    "within_2sigma": float(c2[s, a]),
                    "rms_z": float(np.sqrt(np.mean(zs**2))) if zs.size else np.nan,
                    "mean_std": float(np.mean(std[:, s, a])),
                    "mean_abs_err": float(np.nanmean(np.abs(e[:, s, a]))),
                }
            )
    return pd.DataFrame(rows).set_index(["reference", "segment", "axis"])


# ----------------------------------------------------------------------------- learning curve
#: The estimators of :func:`learning_curve`.
ESTIMATORS = ("inversion", "hybrid", "network")
#: The ``take`` of :func:`curve_errors`' rows over every test take at once.
ALL_TAKES = "all test takes"


@dataclass(frozen=True, eq=False)
class LearningCurve:
    """What :func:`learning_curve` fitted and predicted.

    Attributes
    ----------
    predictions : dict
        ``(estimator, fraction)`` -> test take -> strains ``(M, n_segments, 3)`` rad/m on
        every ``test_stride``-th frame of the take.
    runs : pandas.DataFrame
        One row per estimator and fraction: ``n_train`` (training frames), ``fit_s`` and
        ``predict_s`` (wall time, s).
    calibrations : dict
        Fraction -> the inversion's calibrations (one per pair).
    options : dict
        The keywords it ran with (not the arrays, estimators or fractions): a twin on
        other strains of the same frames runs with the same.
    seconds : float
        Wall time (s).
    """

    predictions: dict[tuple[str, float], dict[str, np.ndarray]]
    runs: pd.DataFrame
    calibrations: dict[float, list[Calibration]]
    options: dict[str, Any]
    seconds: float


def learning_curve(
    B_train: np.ndarray,
    q_train: np.ndarray,
    tests: Mapping[str, np.ndarray],
    *,
    layouts0: Sequence[Layout],
    estimators: Sequence[str] = ESTIMATORS,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    suffix: str = "",
    network: Mapping[str, Any] | None = None,
    seed: int = 0,
    sensor_arcs: Sequence[float] | None = None,
    lengths: Sequence[float] | None = None,
    max_frames: int | None = 3000,
    degree: int = 2,
    ridge: float = 1e-3,
    residual_frames: int | None = 20000,
    test_stride: int = 1,
    invert_kwargs: Mapping[str, Any] | None = None,
) -> LearningCurve:
    """The network, the calibrated inversion and the hybrid fitted on the first 1 %, 3 %,
    10 %, 30 % and 100 % of a training take, and their predictions on test takes.

    Fraction ``f`` uses the first ``ceil(f N)`` training frames (a shorter recording, not
    a random subset). ``inversion``: :func:`calibrate_pairs` on those frames (at most
    ``max_frames``, evenly spaced), then :func:`invert_pairs`; ``hybrid``: the same
    calibration and test inversion plus a :class:`ResidualModel` per pair, fitted on at
    most ``residual_frames`` of the training frames; ``network``: the paper's network
    (:func:`hallnb.learn.strainnet.train_strainnet` with ``network``'s keywords).

    Parameters
    ----------
    B_train, q_train : (N, n_segments, 3) arrays
        Training fields (T) and the strains the estimators learn (rad/m), in time order.
    tests : mapping
        Test take name -> its fields ``(M, n_segments, 3)`` (T), in time order.
    layouts0 : sequence of Layout
        Every pair's designed layout (:func:`nominal_layouts`).
    estimators : sequence of str
        Some of :data:`ESTIMATORS`.
    fractions : sequence of float
        In ``(0, 1]``.
    suffix : str
        Appended to each estimator's name (e.g. ``" (truth)"`` for a twin on other strains).
    network : mapping, optional
        Keywords of ``train_strainnet`` (``epochs``, ``time_limit``...); required with
        ``"network"``.
    seed : int
        The networks' initial weights.
    sensor_arcs, lengths : sequence of float, optional
        The Earth's-field model of :func:`calibrate_pairs` (m).
    max_frames : int, optional
        Calibration frames at most.
    degree, ridge : int, float
        The hybrid's :class:`ResidualModel`.
    residual_frames : int, optional
        Training frames at most that the hybrid inverts to fit its residual model.
    test_stride : int
        Predict every ``test_stride``-th test frame only.
    invert_kwargs : mapping, optional
        To :func:`invert` (``max_iter``, ``bound``...).

    Returns
    -------
    LearningCurve
    """
    t_start = time.perf_counter()
    Btr, qtr = _pairs(B_train, "B_train (field, T)"), _pairs(q_train, "q_train (strains, rad/m)")
    stride = int(test_stride)
    if stride < 1:
        raise InputError(f"test_stride: expected an integer >= 1, got {test_stride!r}")
    Bte = {k: _pairs(v, f"tests[{k!r}] (field, T)")[::stride] for k, v in tests.items()}
    if qtr.shape != Btr.shape or any(v.shape[1:] != Btr.shape[1:] for v in Bte.values()):
        raise InputError(
            f"learning_curve: expected B_train, q_train (N, S, 3) and tests (M, S, 3), got "
            f"{Btr.shape}, {qtr.shape}, {[v.shape for v in Bte.values()]}"
        )
    fr = np.asarray(list(fractions), dtype=float)
    if fr.ndim != 1 or fr.size == 0 or np.any(~np.isfinite(fr)) or np.any((fr <= 0) | (fr > 1)):
        raise InputError(f"fractions: expected values in (0, 1], got {list(fractions)}")
    unknown = set(estimators) - set(ESTIMATORS)
    if unknown or ("network" in estimators and network is None):
        raise InputError(
            f"estimators: expected some of {ESTIMATORS} (the network with its options), got "
            f"{list(estimators)}"
        )
    options = dict(
        layouts0=list(layouts0), network=network, seed=seed, sensor_arcs=sensor_arcs,
        lengths=lengths, max_frames=max_frames, degree=degree, ridge=ridge,
        residual_frames=residual_frames, test_stride=stride, invert_kwargs=invert_kwargs,
    )  # fmt: skip
    ikw = dict(invert_kwargs or {})
    bound = ikw.get("bound", STRAIN_LIMIT) or 3 * STRAIN_LIMIT
    preds: dict[tuple[str, float], dict[str, np.ndarray]] = {}
    runs, cals = [], {}
    n, n_seg = len(Btr), Btr.shape[1]

    def record(name: str, f: float, k: int, fit_s: float, predict_s: float, out: dict) -> None:
        if name in estimators:
            preds[(name + suffix, f)] = out
            runs.append(dict(estimator=name + suffix, fraction=f, n_train=k, fit_s=fit_s,
                             predict_s=predict_s))  # fmt: skip

    for f in map(float, fr):
        k = max(int(np.ceil(f * n)), 1)
        if "inversion" in estimators or "hybrid" in estimators:
            t0 = time.perf_counter()
            cals[f] = calibrate_pairs(
                Btr[:k], qtr[:k], layouts0=options["layouts0"], lengths=lengths,
                sensor_arcs=sensor_arcs, duration=None, max_frames=max_frames,
            )  # fmt: skip
            t1 = time.perf_counter()
            q_inv = {
                take: invert_pairs(cals[f], B, lengths=lengths, **ikw).q for take, B in Bte.items()
            }
            t2 = time.perf_counter()
            record("inversion", f, k, t1 - t0, t2 - t1, q_inv)
        if "hybrid" in estimators:
            sel = np.arange(k)
            if residual_frames is not None and k > residual_frames:
                sel = np.unique(np.linspace(0, k - 1, int(residual_frames)).round().astype(int))
            t3 = time.perf_counter()
            q_sel = invert_pairs(cals[f], Btr[sel], lengths=lengths, **ikw).q
            models = [
                ResidualModel(degree, ridge).fit(Btr[sel, i], q_sel[:, i], qtr[sel, i])
                for i in range(n_seg)
            ]
            t4 = time.perf_counter()

            hyb = {take: _corrected(models, B, q_inv[take], bound) for take, B in Bte.items()}
            t5 = time.perf_counter()
            record("hybrid", f, k, (t1 - t0) + (t4 - t3), (t2 - t1) + (t5 - t4), hyb)
        if "network" in estimators:
            from hallnb.learn.strainnet import train_strainnet

            t0 = time.perf_counter()
            one = n_seg == 1  # a single pair trains one StrainNet on (k, 3) arrays
            net, _ = train_strainnet(
                Btr[:k, 0] if one else Btr[:k], qtr[:k, 0] if one else qtr[:k],
                **{"seed": seed, **dict(network)},
            )  # fmt: skip
            t1 = time.perf_counter()
            q_net = {
                take: _pairs(net.predict(B[:, 0] if one else B), "network prediction")
                for take, B in Bte.items()
            }
            record("network", f, k, t1 - t0, time.perf_counter() - t1, q_net)
    runs_df = pd.DataFrame(runs, columns=["estimator", "fraction", "n_train", "fit_s", "predict_s"])
    return LearningCurve(preds, runs_df, cals, options, time.perf_counter() - t_start)


def _corrected(models: Sequence[ResidualModel], B: np.ndarray, q: np.ndarray, bound: float):
    """The hybrid's strains: ``q`` plus each pair's residual model, clipped to ``bound``."""
    dq = np.stack([m.predict(B[:, i], q[:, i]) for i, m in enumerate(models)], axis=1)
    return np.clip(q + dq, -bound, bound)


def curve_errors(
    curve: LearningCurve, references: Mapping[str, Mapping[str, np.ndarray]]
) -> pd.DataFrame:
    """The errors of a :class:`LearningCurve`'s predictions against reference strains.

    Parameters
    ----------
    curve : LearningCurve
    references : mapping
        A reference's name (``"mocap"``, ``"truth"``...) -> test take -> strains
        ``(M, n_segments, 3)`` (rad/m) on the predicted frames (every ``test_stride``-th).

    Returns
    -------
    pandas.DataFrame
        One row per reference, estimator, fraction, take (each take, then
        :data:`ALL_TAKES`: all of them at once), segment (``all`` pooled, then 1, 2...)
        and axis: :func:`hallnb.learn.metrics.error_rows`' columns (rad/m), then
        ``n_train``, ``fit_s`` and ``predict_s``.
    """
    from hallnb.learn.metrics import error_rows

    parts = []
    for (est, f), preds in curve.predictions.items():
        for ref, qs in references.items():
            takes = [take for take in preds if take in qs]
            cases = {take: (qs[take], preds[take]) for take in takes}
            if takes:
                cases[ALL_TAKES] = tuple(
                    np.concatenate([c[j] for c in cases.values()]) for j in (0, 1)
                )
            df = error_rows(cases, unflagged=False, per_segment=True)
            df = df.rename(columns={"case": "take"}).drop(columns="label_flagged")
            parts.append(df.assign(reference=ref, estimator=est, fraction=f))
    if not parts:
        return pd.DataFrame()
    out = pd.concat(parts, ignore_index=True)
    first = ["reference", "estimator", "fraction", "take"]
    out = out[first + [c for c in out.columns if c not in first]]
    return out.merge(curve.runs, on=["estimator", "fraction"], how="left")


def winners(errors: pd.DataFrame, reference: str, stat: str = "mean_abs") -> pd.DataFrame:
    """The estimator with the lowest error at each fraction and axis, all test takes at once.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`curve_errors` (rows ``take`` :data:`ALL_TAKES`, ``segment`` ``all`` used).
    reference : str
        Scored against this reference.
    stat : str
        ``mean_abs``, ``max_abs``, ``rmse``...

    Returns
    -------
    pandas.DataFrame
        Indexed by ``fraction``; one column per axis naming the winner and its error
        (``"hybrid 0.41"``); empty without rows for ``reference``.
    """
    if errors.empty:
        return pd.DataFrame()
    d = errors[
        (errors.reference == reference) & (errors["take"] == ALL_TAKES) & (errors.segment == "all")
    ]
    if d.empty:
        return pd.DataFrame()
    best = d.loc[d.groupby(["fraction", "axis"])[stat].idxmin()]
    best = best.assign(winner=[f"{e} {v:.3g}" for e, v in zip(best.estimator, best[stat])])
    wide = best.pivot(index="fraction", columns="axis", values="winner")
    return wide[[a for a in STRAIN_AXIS_LABELS if a in wide.columns]]


def learning_curve_summary(errors: pd.DataFrame) -> pd.DataFrame:
    """Mean and largest error of every estimator at every fraction, per take.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`curve_errors` with, optionally, more first columns (``rig``).

    Returns
    -------
    pandas.DataFrame
        Indexed by the columns before ``fraction`` and ``take``; columns ``mean_abs``
        (mean over the axes, segments pooled) and ``max_abs`` (largest) per fraction,
        rad/m.
    """
    if errors.empty:
        return pd.DataFrame()
    cols = list(errors.columns)
    keys = [*cols[: cols.index("fraction")], "take", "fraction"]
    d = errors[errors.segment == "all"]
    return (
        d.groupby(keys, sort=False)
        .agg(mean_abs=("mean_abs", "mean"), max_abs=("max_abs", "max"))
        .unstack("fraction")
    )


def curve_results(errors: pd.DataFrame) -> dict[str, Any]:
    """The per-axis numbers of :func:`curve_errors` as nested dicts (recorded results).

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`curve_errors` (its ``segment`` ``all`` rows are used).

    Returns
    -------
    dict
        Estimator -> reference -> take -> fraction (``"0.01"``..``"1"``) ->
        ``strain_error_mean`` and ``strain_error_max``: ``{"ours": [torsion, bending y,
        bending z], "unit": "rad/m"}``.
    """
    out: dict[str, Any] = {}
    if errors.empty:
        return out
    keys = ["estimator", "reference", "take", "fraction"]
    for (est, ref, take, f), g in errors[errors.segment == "all"].groupby(keys, sort=False):
        g = g.set_index("axis").loc[list(STRAIN_AXIS_LABELS)]
        out.setdefault(est, {}).setdefault(ref, {}).setdefault(take, {})[f"{f:g}"] = {
            f"strain_error_{k}": {"ours": g[f"{k}_abs"].tolist(), "unit": "rad/m"}
            for k in ("mean", "max")
        }
    return out
