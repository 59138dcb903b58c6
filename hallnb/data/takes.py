"""Take processing: resampling onto the sensor samples, training tables, whole takes."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hallnb.data._take_strains import (
    _base_poses,
    _marker_strains,
    _MocapStrains,
    _tip_body_strains,
)
from hallnb.data.baseframe import BaseFrame
from hallnb.data.clock import DRIFT_FITTED, ClockMap, write_clock_json
from hallnb.data.markerfit import (
    LABEL_BRIDGED,
    LABEL_NONE,
    LABEL_OK,
    LABEL_UNCERTAIN,
    MarkerFit,
)
from hallnb.data.sessions import (
    MAX_HOLDOUT_MISFIT,
    MIN_CLOCK_CORRELATION,
    BoardSession,
    _align_sessions,
    _board_sessions,
    _check_correlation,
    _checked_limit,
    _estimate_take_clock,
    _session_of_rows,
    _session_times,
)
from hallnb.data.tables import (
    _stacked,
    field_columns,
    strain_columns,
    strain_sd_columns,
    table_sizes,
)
from hallnb.errors import InputError, ProtocolError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.manipulator import Manipulator

if TYPE_CHECKING:
    from hallnb.data.smoother import SmoothedStrains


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
        cols.update(zip(field_columns(i + 1), B[:, i].T, strict=True))
    for i in range(q.shape[1]):
        cols.update(zip(strain_columns(i + 1), q[:, i].T, strict=True))
    sensor_ok = np.all(np.isfinite(B), axis=(1, 2))
    if sensor_status is not None:
        st = np.asarray(sensor_status).astype(np.uint8).reshape(n, B.shape[1])
        cols.update((f"st{i + 1}", st[:, i]) for i in range(st.shape[1]))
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
            cols.update(zip(strain_sd_columns(i + 1), sd[:, i].T, strict=True))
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
        take; :class:`~hallnb.data.sessions.BoardSession`): where each starts, its clock
        map (None for one too short to align, whose samples are left out of the table).
    """

    table: pd.DataFrame
    clock: ClockMap
    base_frame: BaseFrame
    fit: MarkerFit | None
    counts: dict
    smoothed: SmoothedStrains | None = None
    sessions: tuple[BoardSession, ...] = ()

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


def _nearest(t_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_src, t), 1, t_src.size - 1)
    return np.where(np.abs(t - t_src[i - 1]) <= np.abs(t_src[i] - t), i - 1, i)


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
    one (:class:`~hallnb.data.sessions.BoardSession`, docs/groundtruth.md); the take's
    lengths are checked against the rig's first (bodies or markers at rest against
    ``manipulator.json``; beyond a factor of 5 refused unless ``force``).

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
    r_min = _checked_limit(min_correlation, "min_correlation", -1.0, 1.0, "a number in [-1, 1]")
    h_max = _checked_limit(max_holdout_misfit, "max_holdout_misfit", 0.0, np.inf, "a number >= 0")
    if ground_truth not in ("smoothed", "per-frame"):
        raise InputError(f"ground_truth: expected 'smoothed' or 'per-frame', got {ground_truth!r}")
    man = manipulator
    if not isinstance(man, Manipulator):
        man = Manipulator.load(take_dir / "manipulator.json" if man is None else man)
    serial, motive = take_dir / "serial.log", take_dir / "motive.csv"
    mo = read_motive(motive, length_units=length_units)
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
            _check_correlation(clock, serial, motive, (r_min, h_max), bool(force), "", span)
        elif not np.isfinite(clock.t_board_first) and t_board.size:
            clock = clock.with_first_line(float(t_board[0]))
        sessions = [replace(sessions[0], clock=clock)]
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
    """Refuse a capture (with data lines) without one sample to label: every line with a
    sensor's ERROR bit (SPEC section 4) or no field."""
    n = int(B.shape[0])
    err = np.any((np.asarray(cap.status) & 0x10) != 0, axis=1)
    finite = np.all(np.isfinite(B), axis=(1, 2))
    if not np.any(finite & ~err):
        raise InputError(
            f"{serial}: every one of its {n} data lines reports a sensor error (the ERROR bit "
            f"0x10 of the status byte, SPEC section 4: {int(err.sum())} lines) or has no "
            "field: no sample has a field to label; check the sensors' wiring and settings"
        )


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
    **options: Any,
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
    drift_ppm: float | None = None  # the longest take's, once fitted
    drift_from: str | None = None
    for i in order:
        folder = folders[i]
        out = None if out_dir is None else Path(out_dir) / f"{folder.name}.parquet"
        t0 = time.perf_counter()
        try:
            res = process_take(
                folder,
                out,
                manipulator=mans[i],
                drift_ppm=drift_ppm,
                drift_from=drift_from,
                **options,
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
            drift_ppm, drift_from = res.clock.drift_ppm, folder.name
        done[folder.name] = res
    return {n: done[n] for n in names if n in done}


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
            "t_us": np.rint(printed * 1e6).astype(np.int64) % (1 << 32),
            "t_mocap_s": tq,
        }
    )
    n_seg = table_sizes(tab)[1]
    for suffix, names in (("", strain_columns), ("_sd", strain_sd_columns)):
        v = _stacked(tab, names, n_seg)
        for i, k in np.ndindex(n_seg, 3):
            out[f"q{i + 1}_k{k + 1}{suffix}"] = v[:, i, k]
    labels = np.array(["ok", "uncertain", "bridged", "none"])
    out["label"] = labels[np.clip(tab["label_status"].to_numpy(np.int64), 0, 3)]
    fit_bad = tab["fit_status"].to_numpy() != 0 if "fit_status" in tab else np.zeros(t.size, bool)
    valid, sensor_ok = tab["valid"].to_numpy(bool), tab["sensor_ok"].to_numpy(bool)
    out["status"] = np.select(
        [valid, ~sensor_ok, fit_bad], ["ok", "sensor_error", "fit_failed"], "no_mocap"
    )
    return out
