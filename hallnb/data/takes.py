"""Take processing: resampling onto the sensor samples, training tables, whole takes."""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from hallnb.data.baseframe import (
    BASE_MAX_CONDITION,
    BASE_MAX_STD_DEG,
    BASE_MAX_STD_MM,
    BaseFrame,
    _finite_poses,
    base_frame_from_bodies,
    base_frame_from_markers,
    markers_in_rod_frame,
    reference_frames,
    strains_from_tip,
)
from hallnb.data.clock import DRIFT_FITTED, ClockMap, estimate_clock_map, write_clock_json
from hallnb.data.markerfit import (
    LABEL_BRIDGED,
    LABEL_NONE,
    LABEL_OK,
    LABEL_UNCERTAIN,
    MarkerFit,
    fit_strains,
)
from hallnb.errors import HallnbWarning, InputError, ProtocolError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lie import inverse_se3
from hallnb.kernels.manipulator import Manipulator

__all__ = [
    "BODY_SCALE_WARN",
    "MARKER_SCALE_WARN",
    "MAX_HOLDOUT_MISFIT",
    "MIN_CLOCK_CORRELATION",
    "MIN_HOLDOUT_S",
    "MIN_SESSION_S",
    "SCALE_REFUSE",
    "WARN_CLOCK_CORRELATION",
    "WARN_HOLDOUT_MISFIT",
    "BoardSession",
    "ProcessedTake",
    "ground_truth_frame",
    "process_rig_takes",
    "process_take",
    "resample",
    "training_table",
]


def resample(
    t_target: np.ndarray,
    t_source: np.ndarray,
    values: np.ndarray,
    *,
    max_gap: float | None = None,
) -> tuple[np.ndarray, int]:
    """Linear interpolation of ``values`` onto ``t_target`` that never bridges a gap.

    Parameters
    ----------
    t_target : (k,) times on the source's clock (s): map board times first with
        :meth:`ClockMap.to_mocap`.
    t_source : (n,) increasing source times (s).
    values : (n, ...) samples; NaN marks an occluded or unfitted sample.
    max_gap : largest source spacing to interpolate across (s); default 1.5 times the
        median spacing, so dropped frames count as gaps.

    Returns
    -------
    out : (k, ...) array
        NaN where a bracketing sample is NaN, the bracketing samples are further apart
        than ``max_gap``, or ``t_target`` lies outside the source's span.
    n_missing : int
        Number of target samples with any NaN.
    """
    tt = as_batch(t_target, (), "t_target (s)", finite=False).ravel()
    ts = as_batch(t_source, (), "t_source (s)").ravel()
    v = np.asarray(values, dtype=float)
    if v.shape[0] != ts.size:
        raise InputError(f"values: expected {ts.size} rows (one per source time), got {v.shape}")
    if ts.size < 2 or np.any(np.diff(ts) <= 0):
        raise InputError("t_source (s): expected at least two strictly increasing times")
    gap = 1.5 * float(np.median(np.diff(ts))) if max_gap is None else float(max_gap)
    i = np.clip(np.searchsorted(ts, tt, side="right") - 1, 0, ts.size - 2)
    w = (tt - ts[i]) / (ts[i + 1] - ts[i])
    inside = np.isfinite(tt) & (tt >= ts[0]) & (tt <= ts[-1]) & (ts[i + 1] - ts[i] <= gap)
    wb = w.reshape(-1, *([1] * (v.ndim - 1)))
    with np.errstate(invalid="ignore"):
        out = (1.0 - wb) * v[i] + wb * v[i + 1]
    # a NaN neighbour poisons the sample even with weight 0
    nan_nb = ~np.isfinite(v[i]) | ~np.isfinite(v[i + 1])
    out = np.where(nan_nb, np.nan, out)
    out[~inside] = np.nan
    missing = ~np.all(np.isfinite(out.reshape(out.shape[0], -1)), axis=1)
    return out, int(missing.sum())


# =============================================================================== tables
def training_table(
    t: np.ndarray,
    B: np.ndarray,
    q: np.ndarray,
    *,
    seq: np.ndarray | None = None,
    sensor_status: np.ndarray | None = None,
    fit_status: np.ndarray | None = None,
    fit_rms_m: np.ndarray | None = None,
    q_sd: np.ndarray | None = None,
    label_status: np.ndarray | None = None,
) -> pd.DataFrame:
    """The processed training table (docs/groundtruth.md), one row per sensor sample.

    Parameters
    ----------
    t : (n,) sensor time on the board clock (s).
    B : (n, S, 3) field per sensor (T).
    q : (n, N, 3) strains per segment (rad/m), NaN where there is no ground truth.
    seq, sensor_status, fit_status, fit_rms_m : optional quality columns, (n,), (n, S),
        (n,) and (n,).
    q_sd : (n, N, 3), optional
        Standard deviation of each strain label (rad/m): columns ``q{i}_{a}_sd``.
    label_status : (n,), optional
        :data:`LABEL_OK`, :data:`LABEL_UNCERTAIN`, :data:`LABEL_BRIDGED` or
        :data:`LABEL_NONE` per row (column ``label_status``); ``label_ok`` is
        ``truth_ok`` and the status :data:`LABEL_OK` or :data:`LABEL_BRIDGED`. Without
        it ``label_ok`` equals ``truth_ok``.

    Returns
    -------
    DataFrame
        ``t``, ``seq``, ``B{i}_{x,y,z}`` (T), ``q{i}_{1,2,3}`` (rad/m), ``st{i}``,
        ``fit_status``, ``fit_rms_m`` (m), ``q{i}_{a}_sd`` (rad/m), ``label_status``
        (where given), then ``sensor_ok``, ``truth_ok``, ``valid`` and ``label_ok``.
    """
    t = np.asarray(t, dtype=float).ravel()
    B = np.asarray(B, dtype=float)
    q = np.asarray(q, dtype=float)
    n = t.size
    if B.shape[0] != n or B.ndim != 3 or B.shape[-1] != 3:
        raise InputError(f"B (T): expected shape ({n}, S, 3), got {B.shape}")
    if q.shape[0] != n or q.ndim != 3 or q.shape[-1] != 3:
        raise InputError(f"q (rad/m): expected shape ({n}, N, 3), got {q.shape}")
    cols: dict[str, np.ndarray] = {"t": t}
    if seq is not None:
        cols["seq"] = np.asarray(seq).astype(np.int64)
    for i in range(B.shape[1]):
        for a, ax in enumerate("xyz"):
            cols[f"B{i + 1}_{ax}"] = B[:, i, a]
    for i in range(q.shape[1]):
        for a in range(3):
            cols[f"q{i + 1}_{a + 1}"] = q[:, i, a]
    sensor_ok = np.all(np.isfinite(B), axis=(1, 2))
    if sensor_status is not None:
        st = np.asarray(sensor_status).astype(np.uint8).reshape(n, B.shape[1])
        for i in range(st.shape[1]):
            cols[f"st{i + 1}"] = st[:, i]
        sensor_ok &= np.all((st & 0x10) == 0, axis=1)  # ERROR bit (SPEC section 4)
    truth_ok = np.all(np.isfinite(q), axis=(1, 2))
    if fit_status is not None:
        cols["fit_status"] = np.asarray(fit_status).astype(np.int8)
    if fit_rms_m is not None:
        cols["fit_rms_m"] = np.asarray(fit_rms_m, dtype=float)
    if q_sd is not None:
        sd = np.asarray(q_sd, dtype=float)
        if sd.shape != q.shape:
            raise InputError(f"q_sd (rad/m): expected shape {q.shape}, got {sd.shape}")
        for i in range(q.shape[1]):
            for a in range(3):
                cols[f"q{i + 1}_{a + 1}_sd"] = sd[:, i, a]
    label_ok = truth_ok.copy()
    if label_status is not None:
        ls = np.asarray(label_status).astype(np.int8).ravel()
        if ls.shape != (n,):
            raise InputError(f"label_status: expected shape ({n},), got {ls.shape}")
        cols["label_status"] = ls
        label_ok &= (ls == LABEL_OK) | (ls == LABEL_BRIDGED)
    cols["sensor_ok"] = sensor_ok
    cols["truth_ok"] = truth_ok
    cols["valid"] = sensor_ok & truth_ok
    cols["label_ok"] = label_ok
    return pd.DataFrame(cols)


@dataclass(frozen=True, eq=False)
class ProcessedTake:
    """What :func:`process_take` found: the table and how it was made.

    Attributes
    ----------
    table : DataFrame
        The training table, one row per sensor line (:func:`training_table`).
    clock : ClockMap
        The board-to-mocap clock map used.
    base_frame : BaseFrame
        The rod's base frame (and, one segment, the body offsets).
    fit : MarkerFit or None
        The per-frame eq. (7) fit (marker takes), else None.
    counts : dict
        Samples, frames, samples without ground truth, reference frames, the fit's and
        the smoother's counts (``fit_*``, ``smooth_*``).
    smoothed : SmoothedStrains or None
        The smoothed eq. (7) ground truth (:func:`hallnb.data.smoother.smooth_strains`)
        of marker takes (``ground_truth="per-frame"``: its per-frame form), else None.
    sessions : tuple of BoardSession
        The board sessions of ``serial.log`` (one, unless the board was reset during the
        take; :class:`BoardSession`): where each starts, its clock map (None for one too
        short to align, whose samples are left out of the table).
    """

    table: pd.DataFrame
    clock: ClockMap
    base_frame: BaseFrame
    fit: MarkerFit | None
    counts: dict
    smoothed: object | None = None
    sessions: tuple = ()

    def summary(self) -> dict:
        """What the take's ground truth holds, in one row.

        Returns
        -------
        dict
            ``samples``, ``valid_samples`` (with ground truth), ``flagged`` (share of them
            with a flagged label), ``first_line_motive_s``, ``drift_ppm``,
            ``drift_source``, ``window_lag_rms_ms``, ``correlation`` (the field against
            its model in the strains) and ``process_s``.
        """
        valid = self.table["valid"].to_numpy(bool)
        status = self.table["label_status"].to_numpy()[valid]
        k = self.clock
        return {
            "samples": int(self.counts["sensor_samples"]),
            "valid_samples": int(self.counts["valid_samples"]),
            "flagged": float(np.mean(status == LABEL_UNCERTAIN)) if status.size else np.nan,
            "first_line_motive_s": k.first_line_mocap_s,
            "drift_ppm": k.drift_ppm,
            "drift_source": k.drift_source,
            "window_lag_rms_ms": 1e3 * k.residual_s,
            "correlation": k.correlation,
            "process_s": self.counts.get("process_s", np.nan),
        }


@dataclass(frozen=True, eq=False)
class BoardSession:
    """The sensor lines between two resets of the board (``serial.log``, docs/data.md).

    A reset (a second banner, or ``seq`` running backwards) restarts the board's
    ``seq`` and ``micros()``, so each session has its own clock map to Motive's.

    Attributes
    ----------
    rows : (k,) int array
        The session's frames in the capture (``read_capture``'s order).
    line : int or None
        The 1-based line of ``serial.log`` where the reset that starts it is (its banner;
        its first data line after a reset without one); None for the first session.
    span_s : float
        Board time from its first line to its last (s).
    clock : ClockMap or None
        Its clock map; None where it is too short to align (:data:`MIN_SESSION_S`).
    """

    rows: np.ndarray
    line: int | None
    span_s: float
    clock: ClockMap | None = None

    def where(self) -> str:
        """``"board reset at line N"`` (or ``"the first board session"``).

        Returns
        -------
        str
        """
        return (
            "the first board session" if self.line is None else f"board reset at line {self.line}"
        )


#: Shortest board session (s) that :func:`process_take` aligns on its own after a reset;
#: a shorter one is left out of the table with a warning.
MIN_SESSION_S = 10.0


def _nearest(t_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_src, t), 1, t_src.size - 1)
    return np.where(np.abs(t - t_src[i - 1]) <= np.abs(t_src[i] - t), i - 1, i)


#: Below this correlation of the field with its model in the tracked strains
#: (:attr:`ClockMap.correlation`) :func:`process_take` refuses a take unless forced.
MIN_CLOCK_CORRELATION = 0.95
#: Below this correlation :func:`process_take` warns (docs/groundtruth.md).
WARN_CLOCK_CORRELATION = 0.98
#: Above this hold-out misfit of the field model (:attr:`ClockMap.holdout_misfit`)
#: :func:`process_take` refuses a take unless forced: its ``serial.log`` and ``motive.csv``
#: are not of the same take (docs/groundtruth.md, measured on the simulator).
MAX_HOLDOUT_MISFIT = 0.5
#: Above this hold-out misfit :func:`process_take` warns.
WARN_HOLDOUT_MISFIT = 0.3
#: The hold-out misfit is checked on takes (board sessions) whose sensor lines and mocap
#: frames both span at least this long (s); on shorter ones a take's own files fail it
#: too (docs/groundtruth.md).
MIN_HOLDOUT_S = 10.0
#: The largest hold-out misfit of a take's own files measured on the simulator, and the
#: smallest of the files of two takes whose motions are not alike (docs/groundtruth.md),
#: quoted in the messages.
RIGHT_HOLDOUT_MAX = 0.22
WRONG_HOLDOUT_MIN = 0.57


def _check_correlation(
    clock: ClockMap,
    serial: Path,
    motive: Path,
    min_correlation: float,
    force: bool,
    session: str = "",
    max_holdout: float | None = None,
    span_s: float = np.inf,
) -> None:
    """Refuse (or, forced, warn about) a take whose field does not follow its strains, or
    whose field model does not carry over from one part of the take to another (the two
    files are not of the same take); warn where either is short of the usual."""
    r, h = clock.correlation, clock.holdout_misfit
    if span_s < MIN_HOLDOUT_S:  # too short for the test: a take's own files fail it too
        h = float("nan")
    h_max = MAX_HOLDOUT_MISFIT if max_holdout is None else max_holdout
    refuse, warn = [], []
    if np.isfinite(r) and r < min_correlation:
        refuse.append(
            f"the field does not follow the tracked strains (expected a correlation of at "
            f"least {min_correlation:g} of the field with its model in the strains at the "
            f"clock map, got {r:.3f})"
        )
    elif np.isfinite(r) and r < WARN_CLOCK_CORRELATION:
        warn.append(
            f"the field follows the tracked strains less well than usual (correlation "
            f"{r:.3f}, below {WARN_CLOCK_CORRELATION:g})"
        )
    holdout = (
        f"an affine model of the field in the tracked strains, fitted on two thirds of the "
        f"take, leaves {h:.0%} of the field's variance in the other third unexplained"
    )
    if np.isfinite(h) and h > h_max:
        refuse.append(
            f"{holdout} (expected at most {h_max:.0%}; on the simulator a take's own files "
            f"leave at most {RIGHT_HOLDOUT_MAX:.0%}, the files of two takes {WRONG_HOLDOUT_MIN:.0%}"
            " or more unless their motions are alike; docs/groundtruth.md)"
        )
    elif np.isfinite(h) and h > min(WARN_HOLDOUT_MISFIT, h_max):
        warn.append(f"{holdout} (usually at most {WARN_HOLDOUT_MISFIT:.0%})")
    if not refuse and not warn:
        return
    head = f"{serial}{session} and {motive}: "
    if refuse:
        what = head + "; ".join(refuse + warn) + ": are they of the same take?"
        if not force:
            raise InputError(f"{what} process_take(..., force=True) processes it anyway")
        what += " Processed anyway (force=True)."
    else:
        what = head + "; ".join(warn) + "; check that they are of the same take"
    warnings.warn(what, HallnbWarning, stacklevel=3)


def _warn_poor_base_frame(frame: BaseFrame, motive: Path) -> None:
    """Warn about a take whose body offsets its motion does not determine."""
    if not frame.poorly_determined:
        return
    sd = np.concatenate([v for _, v in sorted(frame.offset_std.items())])
    rot = float(np.nanmax(np.concatenate([sd[:3], sd[6:9], [0.0]])))
    piv = float(np.nanmax(np.concatenate([sd[3:6], sd[9:12], [0.0]])))
    warnings.warn(
        f"{motive}: the rigid bodies' offsets from the rod are poorly determined by this "
        f"take (expected standard deviations up to {BASE_MAX_STD_DEG:g} deg and "
        f"{BASE_MAX_STD_MM:g} mm and a condition number up to {BASE_MAX_CONDITION:g}, "
        f"got {rot:.3g} deg, {piv:.3g} mm and {frame.condition:.3g} from "
        f"{frame.n_motion_frames} frames of motion): the take bends the rod too little or "
        "in too few directions, so the tip position (and, with a large rotation "
        "uncertainty, the strains) may be off; give the offsets in manipulator.json "
        "(rigid_bodies, docs/data.md) or estimate them from a take that bends the rod every way",
        HallnbWarning,
        stacklevel=3,
    )


def _no_data_line(cap) -> ProtocolError:
    """The error for a capture with a banner but no frame, with what its lines were."""
    c = cap.counters
    seen = ", ".join(
        f"{getattr(c, k)} {what}"
        for k, what in (
            ("bad_checksum", "with a bad check"),
            ("malformed", "malformed"),
            ("wrong_sensor_count", "with another number of sensors"),
            ("diagnostics", "diagnostics"),
        )
        if getattr(c, k)
    )
    return ProtocolError(
        f"{cap.path}: no intact data line after the banner ({c.lines} line(s) in all"
        + (f": {seen}" if seen else "")
        + "); expected '$seq,t_us,...*check' lines (docs/protocol.md)"
    )


def process_take(
    take_dir: str | Path,
    out: str | Path | None = None,
    *,
    ref_s: float | None = None,
    base: str = "tracked",
    clock: ClockMap | None = None,
    fit_options: dict | None = None,
    clock_options: dict | None = None,
    clock_max_strain: float = 60.0,
    length_units: str | None = None,
    min_correlation: float = MIN_CLOCK_CORRELATION,
    max_holdout_misfit: float = MAX_HOLDOUT_MISFIT,
    force: bool = False,
    drift_ppm: float | None = None,
    drift_from: str | None = None,
    manipulator: str | Path | Manipulator | None = None,
    ground_truth: str = "smoothed",
    smooth_options: dict | None = None,
) -> ProcessedTake:
    """Turn a take folder into the training table (docs/groundtruth.md).

    Reads ``manipulator.json`` (:class:`~hallnb.kernels.manipulator.Manipulator`; or
    ``manipulator``, a file or a Manipulator, when given: a rig's, docs/data.md), ``motive.csv``
    (:func:`hallnb.data.mocap.read_motive`) and ``serial.log``
    (``hallnb.rig.board.capture.read_capture``: ``t_board_s`` (n,), ``B`` (n, S, 3) T, ``seq``,
    ``status``); finds the base frame from the first ``ref_s`` seconds (straight
    reference pose; by default the frames before the rod first moves,
    :func:`reference_frames`) and, for one segment, the rigid bodies' offsets from the
    whole take (:func:`base_frame_from_bodies`; offsets given in ``manipulator.json`` are used
    as they are; a :class:`~hallnb.errors.HallnbWarning` naming ``motive.csv`` when the
    take determines them poorly, :attr:`BaseFrame.poorly_determined`); finds the
    strains per mocap frame by eq. (6) (one segment, ``Tip`` rigid body) or eq. (7)
    (markers); estimates the clock map (unless ``clock`` is given);
    resamples the strains onto the sensor timestamps without bridging gaps; and writes the
    table to ``out`` (Parquet) when given.

    ``base="tracked"`` uses the Base body's pose of every frame; ``"static"`` its mean over
    the take (a clamp that does not move; less noise). ``length_units`` is the unit of a
    ``motive.csv`` without a ``Length Units`` key (:func:`hallnb.data.mocap.read_motive`).

    The estimated clock map tells whether ``serial.log`` and ``motive.csv`` are of the
    same take: its :attr:`ClockMap.correlation` (the field against its model in the
    tracked strains) below ``min_correlation`` (default :data:`MIN_CLOCK_CORRELATION`,
    0.95), or its :attr:`ClockMap.holdout_misfit` (an affine model fitted on two thirds of
    the take predicting the third) above ``max_holdout_misfit`` (default
    :data:`MAX_HOLDOUT_MISFIT`, 0.5), and the take is refused with an
    :class:`~hallnb.errors.InputError` naming both files, unless ``force``; below
    :data:`WARN_CLOCK_CORRELATION` (0.98), above :data:`WARN_HOLDOUT_MISFIT` (0.3), or
    forced, a :class:`~hallnb.errors.HallnbWarning` is given. A ``clock`` passed in is not
    checked. A board reset splits ``serial.log`` into sessions aligned and checked one by
    one (:class:`BoardSession`, docs/groundtruth.md); the take's lengths are checked
    against the rig's first (bodies or markers at rest against ``manipulator.json``;
    beyond a factor of 5 refused unless ``force``).

    ``drift_ppm`` (and ``drift_from``, the name of the take it was found on) is the board's
    clock drift from a longer take of the same rig, for a take too short to measure its own
    (:func:`estimate_clock_map`; :func:`process_rig_takes` does this for a rig's takes).

    ``ground_truth`` (marker takes): ``"smoothed"`` (default) estimates the strains of the
    whole take at once with a motion prior (:func:`hallnb.data.smoother.smooth_strains`, options
    ``smooth_options``), starting from the per-frame eq. (7) fit; ``"per-frame"`` keeps the
    per-frame fit, as the paper does. Either way the table gets each label's standard
    deviation (``q{i}_{a}_sd``) and ``label_status`` (docs/groundtruth.md); for the
    per-frame fit the standard deviation is the smoother's covariance model at the
    per-frame strains and no frame is bridged. One-segment (eq. (6)) takes have no
    standard deviation (NaN) and status ok wherever there is a strain.

    Parameters
    ----------
    take_dir : str or Path
        The take folder (docs/data.md).
    out : str or Path, optional
        Where to write the table (Parquet).
    ref_s : float, optional
        Seconds of straight reference pose at the start; found by default.
    base : {"tracked", "static"}
        The Base body's pose of every frame, or its mean.
    clock : ClockMap, optional
        A clock map to use instead of estimating one.
    fit_options : dict, optional
        Passed to :func:`~hallnb.data.markerfit.fit_strains` (``bound`` defaults to the
        manipulator's strain bound).
    clock_options : dict, optional
        Passed to :func:`~hallnb.data.clock.estimate_clock_map`.
    clock_max_strain : float
        Frames with a strain beyond this (rad/m) are left out of the clock map's field
        model.
    length_units : {"Millimeters", "Centimeters", "Meters"}, optional
        The unit of a ``motive.csv`` without ``Length Units``.
    min_correlation : float
        In ``[-1, 1]``: below it the take is refused.
    max_holdout_misfit : float
        At least 0: above it (:attr:`ClockMap.holdout_misfit`) the take is refused.
    force : bool
        Process a take refused by the checks of its two files (``min_correlation``,
        ``max_holdout_misfit``) or of its lengths against the rig anyway (with a warning).
    drift_ppm : float, optional
        The board's clock drift from a longer take (ppm).
    drift_from : str, optional
        The name of that take.
    manipulator : str, Path or Manipulator, optional
        The rig; the take folder's ``manipulator.json`` by default.
    ground_truth : {"smoothed", "per-frame"}
        The marker takes' ground truth.
    smooth_options : dict, optional
        Passed to :func:`hallnb.data.smoother.smooth_strains`.

    Returns
    -------
    ProcessedTake

    Raises
    ------
    InputError
        For bad options, a take that is not of one recording (above), a manipulator with
        neither markers nor a tip body, or a marker take too short to smooth.
    MocapFormatError
        ``motive.csv`` is malformed or has no frames (:func:`hallnb.data.mocap.read_motive`).
    ProtocolError
        ``serial.log`` has no banner, or no intact data line after it.
    """
    from hallnb.data.mocap import read_motive
    from hallnb.rig.board.capture import read_capture  # the capture reader (rig stage)

    take_dir = Path(take_dir)
    r_min = _checked_min_correlation(min_correlation)
    try:
        h_max = float(max_holdout_misfit)
    except (TypeError, ValueError):
        h_max = float("nan")
    if not h_max >= 0:
        raise InputError(f"max_holdout_misfit: expected a number >= 0, got {max_holdout_misfit!r}")
    if ground_truth not in ("smoothed", "per-frame"):
        raise InputError(f"ground_truth: expected 'smoothed' or 'per-frame', got {ground_truth!r}")
    man = _manipulator_of(take_dir, manipulator)
    mo = read_motive(take_dir / "motive.csv", length_units=length_units)
    serial, motive = take_dir / "serial.log", take_dir / "motive.csv"
    cap = read_capture(serial)
    if cap.n_frames == 0:
        raise _no_data_line(cap)
    t_board = np.asarray(cap.t_board_s, dtype=float)
    B = np.asarray(cap.B, dtype=float)
    _check_sensor_samples(cap, B, serial)
    sessions = _board_sessions(cap, t_board, serial)
    if clock is not None and len(sessions) > 1:
        raise InputError(
            f"{serial}: {sessions[1].where()}: the board's clock restarted, so one given clock "
            "map cannot map every line; process the take without clock= (each board session "
            "is then aligned on its own)"
        )

    g_base = _base_poses(mo, man.base_body, base)
    if man.markers is None:
        if man.tip_body is None:
            raise InputError(f"{take_dir}: manipulator has neither markers nor a tip body")
        st = _tip_body_strains(mo, man, g_base, ref_s, take_dir, bool(force))
    else:
        st = _marker_strains(
            mo, man, g_base, ref_s, take_dir, fit_options, ground_truth, smooth_options, bool(force)
        )
    clock_args = (clock_max_strain, drift_ppm, drift_from, clock_options)
    if len(sessions) > 1:
        sessions = _align_sessions(
            man,
            st,
            t_board,
            B,
            mo.time,
            sessions,
            clock_args,
            (r_min, h_max),
            bool(force),
            serial,
            motive,
        )
        clock, rows, t_table, tq = _session_times(sessions, t_board)
    else:
        if clock is None:
            clock = _estimate_take_clock(man, st, t_board, B, mo.time, *clock_args)
            span = min(np.ptp(t_board), np.ptp(mo.time)) if mo.n_frames else 0.0
            _check_correlation(clock, serial, motive, r_min, bool(force), "", h_max, span)
        elif not np.isfinite(clock.t_board_first) and t_board.size:
            clock = clock.with_first_line(float(t_board[0]))
        sessions = (replace(sessions[0], clock=clock),)
        rows, t_table, tq = np.arange(t_board.size), t_board, clock.to_mocap(t_board)
    table, n_missing = _table_on_board_clock(st, tq, t_table, B[rows], mo.time, cap, rows)
    if len(sessions) > 1:
        table.insert(2, "board_session", _session_of_rows(sessions, rows))
    counts = _take_counts(st, table, t_board, mo.n_frames, n_missing, ground_truth)
    counts["board_sessions"] = len(sessions)
    counts["samples_left_out"] = int(t_board.size - rows.size)
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        table.to_parquet(out, index=False)
    return ProcessedTake(table, clock, st.frame, st.fit, counts, st.smoothed, tuple(sessions))


def _check_sensor_samples(cap, B: np.ndarray, serial: Path) -> None:
    """Refuse a capture without one sample to label: no data line, or every line with a
    sensor's ERROR bit (SPEC section 4) or no field."""
    n = int(B.shape[0])
    if n == 0:
        raise InputError(
            f"{serial}: no intact data line (docs/data.md, serial.log): nothing to process"
        )
    err = np.any((np.asarray(cap.status) & 0x10) != 0, axis=1)
    finite = np.all(np.isfinite(B), axis=(1, 2))
    if not np.any(finite & ~err):
        raise InputError(
            f"{serial}: every one of its {n} data lines reports a sensor error (the ERROR bit "
            f"0x10 of the status byte, SPEC section 4: {int(err.sum())} lines) or has no "
            "field: no sample has a field to label; check the sensors' wiring and settings"
        )


def _board_sessions(cap, t_board: np.ndarray, serial: Path) -> list[BoardSession]:
    """The capture cut at every board reset (``cap.segment`` changes), each session with
    the line of ``serial.log`` where its reset is."""
    seg = np.asarray(cap.segment)
    n = seg.size
    starts = np.flatnonzero(np.diff(seg) != 0) + 1 if n else np.zeros(0, int)
    bounds = [0, *starts.tolist(), n]
    lines = _reset_lines(cap, starts, serial) if starts.size else []
    out = []
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        span = float(t_board[b - 1] - t_board[a]) if b > a else 0.0
        out.append(BoardSession(np.arange(a, b), None if i == 0 else lines[i - 1], span))
    return out


def _reset_lines(cap, starts: np.ndarray, serial: Path) -> list[int | None]:
    """The 1-based line of ``serial.log`` of each reset before the frames ``starts``: the
    last banner between the previous session's first line and the session's first data
    line, or that data line itself (a reset whose banner was lost)."""
    data = serial.read_bytes()
    out: list[int | None] = []
    pos = 0
    for k in starts:
        # the first frame of a session: seq and t_us as printed (unwrapping starts there)
        at = data.find(b"$%d,%d," % (int(cap.seq[k]), int(cap.t_us[k])), pos)
        if at < 0:
            out.append(None)
            continue
        banner = data.rfind(b"# hallnb-fw", pos, at)
        mark = banner if banner >= 0 else at
        out.append(data.count(b"\n", 0, mark) + 1)
        pos = at + 1
    return out


def _align_sessions(
    man: Manipulator,
    st: _MocapStrains,
    t_board: np.ndarray,
    B: np.ndarray,
    t_mocap: np.ndarray,
    sessions: list[BoardSession],
    clock_args: tuple,
    limits: tuple[float, float],
    force: bool,
    serial: Path,
    motive: Path,
) -> list[BoardSession]:
    """Each board session's own clock map (docs/groundtruth.md, "Board resets"): sessions
    of :data:`MIN_SESSION_S` or more are aligned on the mocap frames from where the
    previous one ended; shorter ones are left out with a warning."""
    done = []
    lower = float(t_mocap[0])  # no session starts before the previous one ended
    for s in sessions:
        if s.span_s < MIN_SESSION_S:
            warnings.warn(
                f"{serial}: {s.where() if s.line is not None else 'before the first reset'}: "
                f"the {s.span_s:.1f} s of sensor lines of this board session "
                f"({s.rows.size} samples) are too short to align on their own (at least "
                f"{MIN_SESSION_S:g} s) and are left out of the table",
                HallnbWarning,
                stacklevel=3,
            )
            done.append(s)
            lower += s.span_s
            continue
        m0 = int(np.searchsorted(t_mocap, lower - 1.0))
        if t_mocap.size - m0 < 10:
            raise InputError(
                f"{serial}: {s.where()}: {motive} ends before this board session starts"
            )
        sub = replace(st, q=st.q[m0:], motion=st.motion[m0:])
        ts = t_board[s.rows]
        cm = _estimate_take_clock(man, sub, ts, B[s.rows], t_mocap[m0:], *clock_args)
        label = f" ({s.where()}, board session {len(done) + 1} of {len(sessions)})"
        span = min(s.span_s, float(np.ptp(t_mocap)))
        _check_correlation(cm, serial, motive, limits[0], force, label, limits[1], span)
        done.append(replace(s, clock=cm))
        lower = float(cm.to_mocap(ts[-1]))
    if all(s.clock is None for s in done):
        raise InputError(
            f"{serial}: {sessions[1].where()}: no board session is long enough to align on "
            f"its own (at least {MIN_SESSION_S:g} s; got "
            f"{', '.join(f'{s.span_s:.1f}' for s in sessions)} s)"
        )
    return done


def _session_times(
    sessions: list[BoardSession], t_board: np.ndarray
) -> tuple[ClockMap, np.ndarray, np.ndarray, np.ndarray]:
    """The rows of the aligned sessions, their Motive times through each session's own map,
    and their times on the first aligned session's board clock (the table's ``t``: one
    clock for the whole take, increasing across the resets), with that session's map."""
    aligned = [s for s in sessions if s.clock is not None]
    ref = aligned[0].clock
    rows = np.concatenate([s.rows for s in aligned])
    tq = np.concatenate([s.clock.to_mocap(t_board[s.rows]) for s in aligned])
    t_table = ref.to_board(tq)
    return ref.with_first_line(float(t_table[0])), rows, t_table, tq


def _session_of_rows(sessions: list[BoardSession], rows: np.ndarray) -> np.ndarray:
    """The 0-based board session of each capture row in ``rows``."""
    of = np.empty(sum(s.rows.size for s in sessions), dtype=np.int16)
    for i, s in enumerate(sessions):
        of[s.rows] = i
    return of[rows]


def _checked_min_correlation(min_correlation: object) -> float:
    """``min_correlation`` as a float in ``[-1, 1]``, or an :class:`InputError`."""
    try:
        r_min = float(min_correlation)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        r_min = float("nan")
    if not -1.0 <= r_min <= 1.0:
        raise InputError(f"min_correlation: expected a number in [-1, 1], got {min_correlation!r}")
    return r_min


def _base_poses(mo, base_body: str, base: str) -> np.ndarray:
    """The Base body's poses ``(n, 4, 4)`` (m): tracked (``base="tracked"``) or their mean
    over the take in every frame (``"static"``)."""
    g_base = mo.rigid_body_poses(base_body)
    if base == "static":
        ok = _finite_poses(g_base)
        if not np.any(ok):
            raise InputError(f"{mo.path}: the {base_body} rigid body is never tracked")
        mean = np.eye(4)
        mean[:3, :3] = Rotation.from_matrix(g_base[ok, :3, :3]).mean().as_matrix()
        mean[:3, 3] = g_base[ok, :3, 3].mean(axis=0)
        g_base = np.broadcast_to(mean, g_base.shape).copy()
    elif base != "tracked":
        raise InputError(f"base: expected 'tracked' or 'static', got {base!r}")
    return g_base


def _n_reference(mo, g_base: np.ndarray, points_world: np.ndarray, ref_s: float | None) -> int:
    """Frames of the straight reference pose: those of the first ``ref_s`` seconds, or
    :func:`reference_frames` of the points ``(n, k, 3)`` seen in the Base body's frame
    (at most 5 s)."""
    if ref_s is not None:
        return max(1, int(np.sum(mo.time < mo.time[0] + ref_s)))
    gi = np.full_like(g_base, np.nan)
    okb = _finite_poses(g_base)
    gi[okb] = inverse_se3(g_base[okb])
    pb = np.einsum("kab,kmb->kma", gi[:, :3, :3], points_world) + gi[:, None, :3, 3]
    return reference_frames(pb, max_frames=int(np.sum(mo.time < mo.time[0] + 5.0)))


#: At rest the Tip body sits about a rod's length from the Base body (both bodies sit
#: near the rod's ends, their pivots millimetres off): beyond this factor either way
#: :func:`process_take` warns (docs/groundtruth.md, "Units and scales").
BODY_SCALE_WARN = 2.0
#: At rest the markers sit as far apart as ``manipulator.json`` places them on the straight
#: rod: beyond this factor either way :func:`process_take` warns.
MARKER_SCALE_WARN = 1.25
#: Beyond this factor either way (a unit error is 10 or more) :func:`process_take`
#: refuses the take unless forced.
SCALE_REFUSE = 5.0


def _check_body_scale(
    mo, man: Manipulator, g_base: np.ndarray, g_tip: np.ndarray, motive: Path, force: bool
) -> None:
    """One segment: the Tip body's distance from the Base body at rest against the rod's
    length."""
    d = np.linalg.norm(g_tip[:, :3, 3] - g_base[:, :3, 3], axis=1)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return
    dist, L = float(np.median(d)), float(man.lengths[0])
    seen = (
        f"at rest the {man.tip_body} body sits {dist:.4g} m from the {man.base_body} body, "
        f"{dist / L:.3g} times the rod's length (manipulator.json lengths_m: {L:g} m; "
        f"expected within a factor of {BODY_SCALE_WARN:g}: the bodies sit near the rod's ends)"
    )
    _check_scale(dist / L, BODY_SCALE_WARN, mo, motive, seen, "lengths_m", force)


def _check_marker_scale(
    mo, man: Manipulator, x_rest: np.ndarray, motive: Path, force: bool
) -> None:
    """Markers: their distances from each other at rest against the straight rod's of
    ``manipulator.json``."""
    lay = man.markers
    model = np.array([lay.s_array, np.zeros(len(lay)), np.zeros(len(lay))]).T + lay.p_array
    i, j = np.triu_indices(len(lay), 1)
    d_model = np.linalg.norm(model[i] - model[j], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a marker occluded at rest
        d_seen = np.nanmedian(np.linalg.norm(x_rest[:, i] - x_rest[:, j], axis=2), axis=0)
    ok = np.isfinite(d_seen) & (d_model > 1e-3)
    if not ok.any():
        return
    ratio = float(np.median(d_seen[ok] / d_model[ok]))
    seen = (
        f"at rest the markers sit {ratio:.3g} times as far apart as manipulator.json places "
        f"them on the straight rod (markers.s, markers.p_local; expected within a factor of "
        f"{MARKER_SCALE_WARN:g})"
    )
    _check_scale(ratio, MARKER_SCALE_WARN, mo, motive, seen, "markers and lengths_m", force)


def _check_scale(
    ratio: float, band: float, mo, motive: Path, seen: str, fields: str, force: bool
) -> None:
    """Warn (beyond ``band``) or refuse (beyond :data:`SCALE_REFUSE`, unless ``force``) a
    take whose mocap lengths are ``ratio`` times what the rig says, naming the Length
    Units that would explain it."""
    from hallnb.data.mocap import LENGTH_UNITS

    if not np.isfinite(ratio) or ratio <= 0 or max(ratio, 1.0 / ratio) <= band:
        return
    unit = mo.length_unit
    alt = {u: ratio * m / LENGTH_UNITS[unit] for u, m in LENGTH_UNITS.items() if u != unit}
    best = min(alt, key=lambda u: abs(np.log(alt[u]))) if unit in LENGTH_UNITS else None
    if best is not None and max(alt[best], 1.0 / alt[best]) <= band:
        hint = (
            f"motive.csv says its Length Units are {unit}, but in {best} the factor would be "
            f"{alt[best]:.3g}: the file is probably in {best} (or {fields} in "
            "manipulator.json are wrong)"
        )
    else:
        hint = f"check {fields} in manipulator.json and the Length Units of motive.csv ({unit})"
    what = f"{motive}: {seen}; {hint}."
    if max(ratio, 1.0 / ratio) > SCALE_REFUSE:
        if not force:
            raise InputError(f"{what} process_take(..., force=True) processes it anyway")
        what += " Processed anyway (force=True)."
    warnings.warn(what, HallnbWarning, stacklevel=4)


@dataclass(frozen=True, eq=False)
class _MocapStrains:
    """The strains of every mocap frame of a take and what came with them."""

    frame: BaseFrame
    q: np.ndarray  # (n, N, 3) rad/m
    sd: np.ndarray  # (n, N, 3) rad/m
    label: np.ndarray  # (n,) label status
    motion: np.ndarray  # what the activity correlation of the clock map follows
    fit_status: np.ndarray  # (n,)
    fit_rms: np.ndarray  # (n,) m
    n_ref: int
    fit: MarkerFit | None = None
    smoothed: object | None = None


def _tip_body_strains(
    mo, man: Manipulator, g_base: np.ndarray, ref_s, take_dir: Path, force: bool = False
):
    """One segment: the body offsets from the whole take and eq. (6) in every frame."""
    g_tip = mo.rigid_body_poses(man.tip_body)
    # the tip body's origin and two points 20 mm off it: twisting moves only these
    arm = np.array([[0.0, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.02]])
    pts = np.einsum("kab,mb->kma", g_tip[:, :3, :3], arm) + g_tip[:, None, :3, 3]
    n_ref = _n_reference(mo, g_base, pts, ref_s)
    _check_body_scale(mo, man, g_base[:n_ref], g_tip[:n_ref], take_dir / "motive.csv", force)
    frame = base_frame_from_bodies(
        g_base,
        g_tip,
        man.lengths[0],
        n_ref,
        base_offset=man.body_offset(man.base_body),
        tip_offset=man.body_offset(man.tip_body),
    )
    _warn_poor_base_frame(frame, take_dir / "motive.csv")
    q_m = strains_from_tip(g_base, g_tip, man.lengths[0], frame)
    has_q = np.all(np.isfinite(q_m), axis=(1, 2))
    return _MocapStrains(
        frame,
        q_m,
        np.full(q_m.shape, np.nan),
        np.where(has_q, LABEL_OK, LABEL_NONE),
        g_tip[:, :3, 3],
        np.zeros(mo.n_frames, dtype=np.int8),
        np.full(mo.n_frames, np.nan),
        n_ref,
    )


def _marker_strains(
    mo,
    man: Manipulator,
    g_base: np.ndarray,
    ref_s,
    take_dir: Path,
    fit_options: dict | None,
    ground_truth: str,
    smooth_options: dict | None,
    force: bool = False,
):
    """Markers: the base frame from the reference pose, eq. (7) per frame and the
    smoothed (or per-frame) ground truth with its uncertainty."""
    from hallnb.data.smoother import smooth_strains

    x = mo.marker_positions(man.markers.names)
    n_ref = _n_reference(mo, g_base, x, ref_s)
    _check_marker_scale(mo, man, x[:n_ref], take_dir / "motive.csv", force)
    frame = base_frame_from_markers(
        g_base[:n_ref], x[:n_ref], man.rod, man.markers, man.body_offset(man.base_body)
    )
    y = markers_in_rod_frame(g_base, x, frame)
    fit = fit_strains(y, man.rod, man.markers, **{"bound": man.strain_bound, **(fit_options or {})})
    try:
        smoothed = smooth_strains(
            y,
            man.rod,
            man.markers,
            fit,
            bound=man.strain_bound,
            per_frame_only=ground_truth == "per-frame",
            **(smooth_options or {}),
        )
    except InputError as exc:
        raise InputError(f"{take_dir / 'motive.csv'}: {exc}") from None
    r2 = np.where(np.isfinite(fit.residual), fit.residual**2, 0.0)
    n_r = np.sum(np.isfinite(fit.residual), axis=1)
    fit_rms = np.where(n_r > 0, np.sqrt(r2.sum(axis=1) / np.maximum(n_r, 1)), np.nan)
    return _MocapStrains(
        frame,
        smoothed.q,
        smoothed.sd,
        smoothed.status,
        x,
        fit.status,
        fit_rms,
        n_ref,
        fit,
        smoothed,
    )


def _estimate_take_clock(
    man: Manipulator,
    st: _MocapStrains,
    t_board: np.ndarray,
    B: np.ndarray,
    t_mocap: np.ndarray,
    clock_max_strain: float,
    drift_ppm: float | None,
    drift_from: str | None,
    clock_options: dict | None,
) -> ClockMap:
    """The clock map of a take: the field matched to a polynomial in the strains of each
    sensor's own segment (:func:`estimate_clock_map`)."""
    seg_of_sensor, _ = man.rod.segment_of(np.asarray(man.sensor_s, dtype=float))
    q_m = st.q
    feats = q_m.reshape(q_m.shape[0], -1).copy()
    # frames with implausible strains (a wrong minimum) would only blur the model
    feats[np.any(np.abs(feats) > clock_max_strain, axis=1)] = np.nan
    opts = {
        "features": feats,
        "feature_groups": [[3 * j, 3 * j + 1, 3 * j + 2] for j in seg_of_sensor],
        "drift_ppm": drift_ppm,
        "drift_from": drift_from,
        **(clock_options or {}),
    }
    return estimate_clock_map(t_board, B, t_mocap, st.motion, **opts)


def _table_on_board_clock(
    st: _MocapStrains,
    tq: np.ndarray,
    t_table: np.ndarray,
    B: np.ndarray,
    t_mocap: np.ndarray,
    cap,
    rows: np.ndarray,
) -> tuple[pd.DataFrame, int]:
    """The training table of the capture's frames ``rows``: the strains resampled onto the
    sensor samples at their Motive times ``tq`` (no gap bridged), the quality columns of
    the nearest mocap frame; ``t_table`` is the table's ``t``."""
    q_s, n_missing = resample(tq, t_mocap, st.q)
    near = _nearest(t_mocap, tq)
    label_s = np.where(np.all(np.isfinite(q_s), axis=(1, 2)), st.label[near], LABEL_NONE)
    seq = getattr(cap, "seq", None)
    status = getattr(cap, "status", None)
    table = training_table(
        t_table,
        B,
        q_s,
        seq=None if seq is None else np.asarray(seq)[rows],
        sensor_status=None if status is None else np.asarray(status)[rows],
        fit_status=st.fit_status[near],
        fit_rms_m=st.fit_rms[near],
        q_sd=np.where(np.isfinite(q_s), st.sd[near], np.nan),
        label_status=label_s,
    )
    return table, n_missing


def _take_counts(
    st: _MocapStrains,
    table: pd.DataFrame,
    t_board: np.ndarray,
    n_frames: int,
    n_missing: int,
    ground_truth: str,
) -> dict:
    """:attr:`ProcessedTake.counts`."""
    fit, smoothed = st.fit, st.smoothed
    return {
        "sensor_samples": int(t_board.size),
        "mocap_frames": int(n_frames),
        "samples_without_truth": n_missing,
        "valid_samples": int(table["valid"].sum()),
        "reference_frames": int(st.n_ref),
        "ground_truth": "eq. (6)" if fit is None else ground_truth,
        "labels_flagged": int(np.sum(table["valid"] & ~table["label_ok"])),
        **({} if fit is None else {f"fit_{k}": v for k, v in fit.counts.items()}),
        **(
            {}
            if smoothed is None
            else {f"smooth_{k}": v for k, v in smoothed.counts.items() if k != "steps"}
        ),
    }


def _manipulator_of(take_dir: Path, manipulator: str | Path | Manipulator | None) -> Manipulator:
    """The take's rig: ``manipulator`` when given (a Manipulator or its file), else the
    take folder's ``manipulator.json``."""
    if isinstance(manipulator, Manipulator):
        return manipulator
    path = manipulator if manipulator is not None else take_dir / "manipulator.json"
    return Manipulator.load(path)


# =============================================================================== a rig's takes
def _take_span_s(take_dir: Path) -> float:
    """Board-time span of a take's sensor lines (s), summed over its board sessions."""
    from hallnb.rig.board.capture import read_capture

    if not (take_dir / "serial.log").exists():
        raise InputError(f"{take_dir}: not a take folder (no serial.log; see docs/data.md)")
    cap = read_capture(take_dir / "serial.log")
    t, seg = np.asarray(cap.t_board_s, dtype=float), np.asarray(cap.segment)
    # each board session's own span: a reset restarts the board's clock
    return float(sum(np.ptp(t[seg == k]) for k in np.unique(seg))) if t.size else 0.0


def process_rig_takes(
    take_dirs: list[str | Path],
    out_dir: str | Path | None = None,
    *,
    manipulators: list[str | Path | Manipulator | None] | None = None,
    errors: dict[str, str] | None = None,
    **options: object,
) -> dict[str, ProcessedTake]:
    """Process the takes of one rig, the board's clock drift measured on the longest.

    The drift is the board crystal's, the same on every take, but a take shorter than
    ``min_drift_span_model_s`` (90 s), or one whose window lags show no significant slope,
    cannot measure it and gets drift 0 (docs/groundtruth.md). So the longest take (by the
    board-time span of ``serial.log``) is processed first; where its drift was fitted
    (``drift_source == "fitted on this take"``), every other take is processed with it as
    the prior (``drift_ppm``, ``drift_from=<its folder name>``; :func:`estimate_clock_map`):
    each take still gets its own offset, and its own drift only where that is fitted and
    differs from the prior by more than ``drift_sigmas`` (3) standard errors.

    Parameters
    ----------
    take_dirs : take folders of one rig (one board), named uniquely.
    out_dir : when given, each table goes to ``<out_dir>/<name>.parquet`` and its clock
        file to ``<out_dir>/<name>.clock.json`` (:func:`write_clock_json`).
    manipulators : per take, its rig (a ``manipulator.json`` or a Manipulator; ``None``:
        the take folder's own), as :func:`process_take`'s ``manipulator``.
    errors : a dict to collect the takes that cannot be processed (folder name ->
        the :class:`InputError`'s message; e.g. a take whose field does not follow its
        tracked strains); they are left out of the result and the others go on. Without
        it the first such error is raised.
    **options : passed to :func:`process_take` for every take (not ``clock``,
        ``drift_ppm``, ``drift_from`` or ``manipulator``, which this sets).

    Returns
    -------
    dict
        Folder name -> :class:`ProcessedTake`, in the order of ``take_dirs``; each one's
        ``counts["process_s"]`` is its processing wall time (s).
    """
    import time

    folders = [Path(d) for d in take_dirs]
    if not folders:
        raise InputError("take_dirs: expected at least one take folder, got none")
    names = [f.name for f in folders]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"take_dirs: expected folders with distinct names, got {dup} twice")
    mans = list(manipulators) if manipulators is not None else [None] * len(folders)
    if len(mans) != len(folders):
        raise InputError(f"manipulators: expected one per take ({len(folders)}), got {len(mans)}")
    bad = sorted({"clock", "drift_ppm", "drift_from", "out", "manipulator"} & set(options))
    if bad:
        raise InputError(f"process_rig_takes: {bad} are set per take here; expected none of them")
    spans = [_take_span_s(f) for f in folders]
    first = int(np.argmax(spans))
    order = [first] + [i for i in range(len(folders)) if i != first]
    done: dict[str, ProcessedTake] = {}
    prior: dict[str, object] = {}
    for i in order:
        folder = folders[i]
        out = None if out_dir is None else Path(out_dir) / f"{folder.name}.parquet"
        t0 = time.perf_counter()
        try:
            res = process_take(
                folder,
                out,
                manipulator=mans[i],
                **prior,
                **options,  # type: ignore[arg-type]
            )
        except InputError as exc:
            if errors is None:
                raise
            errors[folder.name] = str(exc)
            continue
        res.counts["process_s"] = time.perf_counter() - t0
        if out is not None:
            write_clock_json(res, out.with_suffix(".clock.json"), take=folder.name)
        if i == first and res.clock.drift_source == DRIFT_FITTED:
            prior = {"drift_ppm": res.clock.drift_ppm, "drift_from": folder.name}
        done[folder.name] = res
    return {n: done[n] for n in names if n in done}


def _t_us_printed(t_board_s: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t_board_s, dtype=float) * 1e6).astype(np.int64) % (1 << 32)


def ground_truth_frame(processed: ProcessedTake) -> pd.DataFrame:
    """The ground-truth CSV of a processed take (:class:`hallnb.data.takes.ProcessedTake`).

    One row per intact sensor line: ``seq``, ``t_us`` (as the board printed it, modulo
    2**32), ``t_mocap_s`` (the clock map's Motive time, s, in the CSV's own time base
    Frame / rate), ``q{i}_k1..k3`` per segment (rad/m: torsion, bending y, bending z; NaN
    where there is no ground truth), ``q{i}_k1_sd..k3_sd`` (the label's standard deviation,
    rad/m; NaN where unknown), ``label`` (``ok``, ``uncertain`` (flagged: left out of
    training), ``bridged`` (over an occlusion gap by the motion prior) or ``none``) and
    ``status`` (``ok``, ``sensor_error``, ``fit_failed`` (the marker fit did not converge)
    or ``no_mocap`` (occluded, or outside the mocap recording)).

    Parameters
    ----------
    processed : ProcessedTake

    Returns
    -------
    pandas.DataFrame
    """
    from hallnb.data.tables import strain_columns, strain_sd_columns, table_sizes

    tab = processed.table
    t = tab["t"].to_numpy(float)
    tq = processed.clock.to_mocap(t)
    printed = t.copy()  # after a board reset a line's micros() is its own session's
    if "board_session" in tab:
        ks = tab["board_session"].to_numpy()
        for k, session in enumerate(processed.sessions):
            if session.clock is not None:
                printed[ks == k] = session.clock.to_board(tq[ks == k])
    out = pd.DataFrame(
        {
            "seq": tab["seq"].to_numpy(np.int64) if "seq" in tab else np.arange(t.size),
            "t_us": _t_us_printed(printed),
            "t_mocap_s": tq,
        }
    )
    n_seg = table_sizes(tab)[1]
    for i in range(1, n_seg + 1):
        for k, col in enumerate(strain_columns(i), 1):
            out[f"q{i}_k{k}"] = tab[col].to_numpy(float)
    for i in range(1, n_seg + 1):
        for k, col in enumerate(strain_sd_columns(i), 1):
            out[f"q{i}_k{k}_sd"] = tab[col].to_numpy(float) if col in tab else np.nan
    labels = np.array(["ok", "uncertain", "bridged", "none"])
    out["label"] = labels[np.clip(tab["label_status"].to_numpy(np.int64), 0, 3)]
    fit_bad = tab["fit_status"].to_numpy() != 0 if "fit_status" in tab else np.zeros(t.size, bool)
    valid, sensor_ok = tab["valid"].to_numpy(bool), tab["sensor_ok"].to_numpy(bool)
    out["status"] = np.where(
        valid,
        "ok",
        np.where(~sensor_ok, "sensor_error", np.where(fit_bad, "fit_failed", "no_mocap")),
    )
    return out
