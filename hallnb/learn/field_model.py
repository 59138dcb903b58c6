"""The reading model of a sensor/magnet pair, and a pair's fabrication (:class:`Calibration`).

What a pair's sensor reads for its segment's strains: the magnet's field of
:mod:`hallnb.physics.magnetics` for the pair's layout, a constant offset in the sensor
frame and, where modelled, the Earth's field turned with the sensor (eq. (2), (4));
and the MLX90393's 1-sigma measurement error. :mod:`hallnb.learn.calibration` fits a
:class:`Calibration`, :mod:`hallnb.learn.inversion` inverts it (docs/calibration.md).

Conventions: SI units (T, rad/m, m, rad), strains ``q = (torsion, bending y,
bending z)``; a pair's field depends only on its own segment's constant strain
(eq. (2): the magnet's section sits at ``exp(d xi^)`` from the sensor's).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lie import exp_so3
from hallnb.paper import TABLE1_RANGES
from hallnb.physics.magnetics import Layout, field_at_sensor
from hallnb.physics.mlx90393 import MLX90393Settings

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


def _check_R_prev(R_prev: np.ndarray | None, batch: tuple[int, ...]) -> np.ndarray | None:
    """``R_prev (*batch, 3, 3)``, flattened to ``(N, 3, 3)``."""
    if R_prev is None:
        return None
    R_prev = as_batch(R_prev, (3, 3), "R_prev (rotation of the segment's base)")
    if R_prev.shape[:-2] != batch:
        raise InputError(
            f"R_prev (rotation of the segment's base): expected shape {(*batch, 3, 3)}, got "
            f"{R_prev.shape}"
        )
    return R_prev.reshape(-1, 3, 3)


def _params_of(layout: Layout, offset: np.ndarray, earth: np.ndarray | None = None) -> np.ndarray:
    e = np.zeros(3) if earth is None else earth
    lay = layout
    return np.array(
        [lay.h, lay.d, lay.theta, lay.polarization, *lay.sensor_rotvec, *offset, *e], dtype=float
    )


def _layout_of(base: Layout, p: np.ndarray) -> Layout:
    h, d, theta, polarization = (float(v) for v in p[:4])
    rotvec = (float(p[4]), float(p[5]), float(p[6]))
    return base.with_(h=h, d=d, theta=theta, polarization=polarization, sensor_rotvec=rotvec)


def per_pair(x: Any, n: int, name: str) -> list[Any]:
    """One entry per pair: ``x`` repeated if it is one Layout or Calibration.

    Parameters
    ----------
    x : Layout, Calibration or sequence
    n : int
        Pairs.
    name : str
        The argument, named in errors.

    Returns
    -------
    list
    """
    if isinstance(x, (Layout, Calibration)):
        return [x] * n
    x = list(x)
    if len(x) != n:
        raise InputError(f"{name}: expected one per pair ({n}), got {len(x)}")
    return x
