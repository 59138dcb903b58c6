"""Self-calibration: each pair's actual fabrication fitted from a short take with
ground-truth strains (default: its first 30 s).

:func:`calibrate` is one least-squares fit of modelled against measured field
(:mod:`hallnb.learn.field_model`) over all frames of the take at once: offset ``h``, gap
``d``, tilt ``theta``, magnet polarisation ``J``, the sensor's mounting rotation (3) and
a constant field offset (3, sensor frame; it absorbs the Earth's field for a fixed base
and the sensor's own offsets), optionally the Earth's field in the base frame. It
returns a :class:`~hallnb.learn.field_model.Calibration` with standard errors. For a
rig (a :class:`~hallnb.kernels.manipulator.Manipulator` whose ``manipulator.json`` gives
``magnet_layout``, docs/data.md), :func:`calibrate_rig` starts every pair at its
designed magnet (:func:`nominal_layouts`). Nothing here reads files or a truth
(docs/calibration.md).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.manipulator import Manipulator
from hallnb.kernels.rod import Rod
from hallnb.learn.earth_field import sensor_arcs
from hallnb.learn.field_model import (
    _FIT_STEP,
    _N_PARAMS,
    _PARAM_MAX_DEV,
    _PARAM_SCALE,
    PARAM_NAMES,
    Calibration,
    _check_arc,
    _check_R_prev,
    _earth_in_sensor,
    _layout_of,
    _params_of,
    measurement_sigma,
    model_field,
    per_pair,
)
from hallnb.physics.magnetics import Layout, layout_from_placement
from hallnb.physics.mlx90393 import MLX90393Settings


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
    R_prev = _check_R_prev(R_prev, (len(B),))
    settings = MLX90393Settings() if settings is None else settings
    names_fixed = _fixed_names(fixed, arc)
    idx = _calibration_frames(
        len(B), t, duration, rate_hz, max_frames, n_free=_N_PARAMS - len(names_fixed)
    )
    R_fit = None if R_prev is None else R_prev[idx]
    sigma = measurement_sigma(settings)
    problem = _FitProblem(layout0, names_fixed, B[idx], q[idx], sigma, arc, R_fit)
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
    """Indices of the frames :func:`calibrate` fits: the first ``duration`` seconds (all
    frames for None; ``t`` or uniform at ``rate_hz``), at most ``max_frames`` of them evenly
    spaced, more residuals than ``n_free`` parameters."""
    idx = np.arange(n)
    if duration is not None:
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
        idx = np.flatnonzero((t - t[0]) < duration)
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
                assert self.arc is not None  # earth_* are free only with an arc (_fixed_names)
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
    sensor_arcs: float | Sequence[float] | np.ndarray | None = None,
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
    lays = per_pair(layouts0, n_pairs, "layouts0")
    if sensor_arcs is None:
        arcs: list[Any] = [None] * n_pairs
    elif isinstance(sensor_arcs, (int, float, np.number)):  # np.isscalar, for numbers
        arcs = [float(sensor_arcs)] * n_pairs
    else:
        arcs = [None if a is None else float(a) for a in sensor_arcs]
    if len(arcs) != n_pairs:
        raise InputError(f"sensor_arcs: expected one per pair ({n_pairs}), got {len(arcs)}")
    R_prev = None
    if sensor_arcs is not None and n_pairs > 1:
        if lengths is None:
            raise InputError(
                "lengths: expected the segment lengths (m) to turn the Earth's field through "
                "the previous segments, got None"
            )
        R_prev = Rod(tuple(lengths)).segment_base_poses(q)[..., :3, :3]  # eq. (4)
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
    deg, uT = ("deg", 180 / np.pi), ("uT", 1e6)
    units = dict(zip(PARAM_NAMES, [("mm", 1e3)] * 2 + [deg, ("T", 1.0)] + [deg] * 3 + [uT] * 6))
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
    tables = {
        i + 1: calibration_table(
            cal,
            true_layout=None if true_layouts is None else true_layouts[i],
            nominal=None if nominal is None else nominal[i],
        )
        for i, cal in enumerate(calibrations)
    }
    return pd.concat(tables, names=["pair"])
