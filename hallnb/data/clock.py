"""Clock alignment: the board-to-mocap clock map and its file."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hallnb.data._lags import (
    HOLDOUT_DEGREE,
    _activity_on_grid,
    _activity_window_lags,
    _coarse_lag_steps,
    _coarse_model_offset,
    _default_degree,
    _drift_from_window_lags,
    _drift_is_seen,
    _FieldModel,
    _holdout_blocks,
    _model_correlation,
    _model_streams,
    _ModelLagFit,
    _robust_line,
    _search,
    _slope_se,
)
from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch

if TYPE_CHECKING:
    from hallnb.data.takes import ProcessedTake


# =============================================================================== clocks
#: :attr:`ClockMap.drift_source` of a drift fitted on the take's own window lags.
DRIFT_FITTED = "fitted on this take"
#: :attr:`ClockMap.drift_source` of a map without drift (not fitted, no prior).
DRIFT_NONE = "none"
#: :attr:`ClockMap.drift_source` of a map made by hand (``ClockMap(offset, drift)``).
DRIFT_GIVEN = "given"


@dataclass(frozen=True)
class ClockMap:
    """Affine map from the board clock to the mocap clock,
    ``t_mocap = offset + (1 + drift) * t_board`` (s).

    Attributes
    ----------
    offset : float
        Mocap time at board time 0 (s).
    drift : float
        ``d t_mocap / d t_board - 1`` (dimensionless; :attr:`drift_ppm` in ppm).
    residual_s : float
        RMS misfit of the window lags to the line (s).
    lags : (w, 3) array
        Per window used: the board time of its centre (s), the measured lag
        ``t_mocap - t_board`` (s) and its score (the model's explained fraction, or the
        peak correlation).
    correlation : float
        Correlation of the field with the field its model in the mocap features predicts
        at the map, over the whole take (NaN when the map was found without features):
        near 1 when the field follows the tracked strains, lower when the two files are
        not of the same take (:func:`~hallnb.data.takes.process_take` checks it).
    drift_source : str
        :data:`DRIFT_FITTED` (``"fitted on this take"``), ``"from take <name>"`` (a prior
        from a longer take of the same board),
        :data:`DRIFT_NONE` (``"none"``: drift 0) or :data:`DRIFT_GIVEN` (made by hand).
    drift_se : float
        Standard error of the slope of the take's own window lags (NaN where it was not
        tested).
    method : str
        ``"field model"``, ``"activity correlation"`` or ``"given"``.
    window_s : float
        The window length (s).
    t_board_first : float
        Board time of the take's first sensor line (s), so that
        :attr:`first_line_mocap_s` gives the offset in a form that does not depend on how
        long the board had been running.
    holdout_misfit : float
        A field model's misfit on data it was not fitted to, at the map: the take is cut
        into ``HOLDOUT_BLOCKS`` (3) contiguous blocks of equal duration, an affine model
        of the field in the strains (per sensor, its own segment's), fitted on the other
        blocks, predicts each, and this is the median over the blocks of the fraction of
        the (standardised) field's variance it leaves unexplained (NaN without features).
        Near 0 when the field follows the tracked strains; about 1 (no better than the
        field's mean) when what was fitted was a coincidence, the two files not of the same
        take (:func:`~hallnb.data.takes.process_take` checks it).
    """

    offset: float
    drift: float
    residual_s: float = float("nan")
    lags: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    correlation: float = float("nan")
    drift_source: str = DRIFT_GIVEN
    drift_se: float = float("nan")
    method: str = "given"
    window_s: float = float("nan")
    t_board_first: float = float("nan")
    holdout_misfit: float = float("nan")

    def to_mocap(self, t_board: float | np.ndarray) -> np.ndarray:
        """Mocap times of board times.

        Parameters
        ----------
        t_board : (...) array
            Board times (s, ``t_us * 1e-6`` unwrapped).

        Returns
        -------
        (...) array
            ``offset + (1 + drift) t_board`` (s).
        """
        return self.offset + (1.0 + self.drift) * np.asarray(t_board, dtype=float)

    def to_board(self, t_mocap: float | np.ndarray) -> np.ndarray:
        """Board times of mocap times, the inverse of :meth:`to_mocap`.

        Parameters
        ----------
        t_mocap : (...) array
            Mocap times (s, ``Frame / Export Frame Rate``).

        Returns
        -------
        (...) array
            ``(t_mocap - offset) / (1 + drift)`` (s).
        """
        return (np.asarray(t_mocap, dtype=float) - self.offset) / (1.0 + self.drift)

    def with_first_line(self, t_board_first: float) -> ClockMap:
        """The same map with the board time of the first line set.

        Parameters
        ----------
        t_board_first : float
            Board time of the take's first sensor line (s).

        Returns
        -------
        ClockMap
        """
        return replace(self, t_board_first=float(t_board_first))

    @property
    def drift_ppm(self) -> float:
        """The drift in parts per million, ``1e6 drift``."""
        return 1e6 * self.drift

    @property
    def first_line_mocap_s(self) -> float:
        """Mocap (Motive) time of the take's first sensor line (s; NaN when
        ``t_board_first`` is unknown): the offset relative to the first line. ``offset``
        itself is the mocap time at board time 0, the board's start, and reads as about
        -4.2e3 s on a board that had been running for 70 minutes."""
        return float(self.to_mocap(self.t_board_first))

    def summary(self) -> str:
        """The map in one line for people.

        Returns
        -------
        str
            The Motive time of the first sensor line (or the offset), the drift (ppm) and
            where it came from, the window-lag misfit (ms).
        """
        first = self.first_line_mocap_s
        head = (
            f"Motive time of the first sensor line {first:.4f} s"
            if np.isfinite(first)
            else f"offset {self.offset:.4f} s (first sensor line unknown)"
        )
        text = f"{head}, drift {self.drift_ppm:+.1f} ppm ({self.drift_source})"
        if np.isfinite(self.residual_s):
            text += f", window lags {1e3 * self.residual_s:.2f} ms RMS about the line"
        return text


def _clock_by_field_model(
    ts,
    Bv,
    tm,
    features,
    offset,
    *,
    feature_groups,
    feature_smooth_s,
    degree,
    window_s,
    search_s,
    fit_drift,
    min_drift_span_s,
    max_lag_s,
    drift_sigmas,
    drift_prior,
    prior_source,
    max_drift=5e-4,
    max_samples=16000,
) -> ClockMap:
    """The clock map from the field matched to its polynomial model in the mocap
    ``features``, starting from the activity lag ``offset`` (s) (see
    :func:`estimate_clock_map`)."""
    feats, Bm, groups = _model_streams(ts, Bv, tm, features, feature_groups, feature_smooth_s)
    k = feats.shape[1] if groups is None else max(g[1].size for g in groups)
    degree = _default_degree(k) if degree is None else int(degree)
    Y = Bm.reshape(Bm.shape[0], -1)
    Y = (Y - np.nanmean(Y, axis=0)) / (np.nanstd(Y, axis=0) + 1e-300)
    if groups is None:
        groups = [(np.arange(Y.shape[1]), np.arange(feats.shape[1]))]
    model = _FieldModel(tm, feats, degree, groups)
    span_all = float(ts[-1] - ts[0])
    if window_s is None:
        window_s = float(np.clip(span_all / 6.0, 5.0, 30.0))
    fit = _ModelLagFit(ts, Y, tm, model, window_s, max_samples)
    # lag(t) = a + b (t - tc): a and b decouple; b = 0 until the drift is fitted
    a = _coarse_model_offset(fit, offset, float(tm[0] - ts[0]), max_lag_s, search_s)
    se = float("nan")
    if fit_drift is None:
        fit_own, se = _drift_is_seen(fit, a, span_all, min_drift_span_s, drift_sigmas)
    else:
        fit_own = bool(fit_drift)
    a0 = a
    b = 0.0
    if fit_own:
        a, b = _drift_from_window_lags(fit, a, max_drift)
    source = DRIFT_FITTED if fit_own else DRIFT_NONE
    # the prior (the board's drift from a longer take) unless the drift was asked for, or
    # the take's own drift is significant and differs from it by drift_sigmas errors
    if drift_prior is not None and fit_drift is not True:
        if not fit_own or abs(b - drift_prior) <= drift_sigmas * se:
            b, source = float(drift_prior), prior_source
            a = _search(lambda v: fit.cost(v, b), a0, 0.004, 0.0004)
    # window lags against the final model (a diagnostic of the line's fit)
    W = fit.window_lags(a, b)
    tc = fit.tc
    line = a + b * (W[:, 0] - tc)
    resid = float(np.sqrt(np.mean((W[:, 1] - line) ** 2))) if len(W) else float("nan")
    tq = fit.tsub + a + b * (fit.tsub - tc)
    corr = _model_correlation(model, tq, fit.Ysub)
    affine = model if degree == HOLDOUT_DEGREE else _FieldModel(tm, feats, HOLDOUT_DEGREE, groups)
    blocks = _holdout_blocks(affine, tq, fit.Ysub)
    ok = np.isfinite(blocks[:, 0])
    holdout = float(np.median(blocks[ok, 0] / blocks[ok, 1])) if ok.any() else float("nan")
    return ClockMap(
        a - b * tc,
        b,
        resid,
        W,
        corr,
        source,
        se,
        "field model",
        float(window_s),
        float(ts[0]),
        holdout_misfit=holdout,
    )


def estimate_clock_map(
    t_sensor: np.ndarray,
    B: np.ndarray,
    t_mocap: np.ndarray,
    motion: np.ndarray,
    *,
    window_s: float | None = None,
    search_s: float = 1.0,
    max_lag_s: float | None = None,
    grid_hz: float = 50.0,
    smooth_s: float = 0.1,
    min_corr: float = 0.3,
    fit_drift: bool | None = None,
    min_drift_span_s: float = 120.0,
    min_drift_span_model_s: float = 90.0,
    features: np.ndarray | None = None,
    feature_groups: list | None = None,
    degree: int | None = None,
    feature_smooth_s: float = 0.04,
    drift_sigmas: float = 3.0,
    drift_ppm: float | None = None,
    drift_from: str | None = None,
) -> ClockMap:
    """Offset and drift of the mocap clock against the board clock.

    The field's rate of change ``sum_sensors |dB/dt|`` (board clock) and the mocap motion
    (mocap clock) rise and fall together. Both are put on a ``grid_hz`` grid,
    log-compressed, band-passed (Gaussian ``smooth_s`` minus Gaussian ``10 smooth_s``) and
    standardised; a full cross-correlation gives a coarse lag,
    then windows of ``window_s`` along the take each give a lag (searched within
    ``search_s`` of the coarse one, refined by a parabola through the peak); the line
    ``lag = t_mocap - t_board = offset + drift t_board`` is fitted to the window lags by
    least squares with rounds of 3-MAD outlier rejection. ``window_s`` defaults to a sixth
    of the take, between 5 and 30 s. The drift is fitted when ``fit_drift`` is true, or by
    default when the windows span at least ``min_drift_span_s`` (a crystal's 1e-4 moves the
    lag by only 12 ms over 120 s, less than the scatter of one window's lag); otherwise,
    and with fewer than three windows, only the offset is estimated (drift 0).

    With ``features`` (m, k), mocap-side quantities that the field is a smooth function of
    (the strains, eq. (6)/(7)), the coarse lag is refined by matching the field to a
    polynomial in them (degree ``degree``, default 3 up to three features per group; per
    sensor the columns ``feature_groups[i]``), refitted at every trial map; the map with
    the smallest misfit wins (docs/groundtruth.md). The drift is then fitted when the
    take spans ``min_drift_span_model_s`` or more and the lags of windows along the take
    (against the offset-only map) have a slope of more than ``drift_sigmas`` standard
    errors; it is the slope of the window lags (the misfit of the whole take is too flat
    in the drift to search directly), refined twice. Before that, the features and the field
    are both smoothed by a Gaussian of ``feature_smooth_s`` (zero phase, so no lag of its
    own): frame-to-frame scatter of fitted strains (marker noise through eq. (7)) flattens
    the misfit curve until its minimum wanders by several ms, and the motion is far slower
    than the smoothing.

    The drift is the board crystal's, the same on every take of a board, but a short take
    cannot measure it (100 ppm moves the lag by 6 ms over 60 s, the scatter of a few window
    lags). ``drift_ppm`` gives it from a longer take of the same board (``drift_from``: that
    take's name, recorded as ``drift_source = "from take <name>"``; :func:`process_rig_takes`
    passes the longest take's): the offset is still found on this take, at that drift. The
    take's own drift is used instead only where it is fitted by the rule above (long enough,
    significant slope) and differs from ``drift_ppm`` by more than ``drift_sigmas`` of its
    standard errors, or where ``fit_drift`` is true. ``fit_drift=False`` with ``drift_ppm``
    uses the prior. Without the features the same holds with ``min_drift_span_s`` for the
    rule (the line through the window lags, no significance test; it is used in place of
    the prior only where it differs from it by ``drift_sigmas`` standard errors).

    Parameters
    ----------
    t_sensor : (n,) board timestamps (s), increasing.
    B : (n, n_sensors, 3) field (T); NaN rows are skipped.
    t_mocap : (m,) mocap timestamps (s), increasing.
    motion : (m,) motion signal (for example marker speed, m/s) or (m, k, 3) positions
        (m) whose mean speed is used.
    window_s : length of the windows along the take (s); a sixth of the take, between 5
        and 30 s, by default.
    search_s : how far from the coarse lag a window's lag is searched (s).
    max_lag_s : bound on the coarse lag ``|t_mocap - t_board - (t_mocap[0] - t_sensor[0])|``
        (s); the whole take by default.
    grid_hz : rate of the activity grids (Hz).
    smooth_s : the activity's band-pass, Gaussian ``smooth_s`` minus ``10 smooth_s`` (s).
    min_corr : smallest peak correlation of a window that counts (activity correlation).
    fit_drift : fit the drift (True), never (False) or by the rules above (None).
    min_drift_span_s : span of the windows (s) from which the activity correlation fits
        the drift.
    min_drift_span_model_s : span of the take (s) from which the field model tests and
        fits the drift.
    features : (m, k) mocap-side quantities the field is a smooth function of (the
        strains, rad/m), NaN where unknown; None: activity correlation only.
    feature_groups : per sensor, the feature columns its field is fitted on.
    degree : polynomial degree of the field model (default: 3 up to three features per
        group, 2 up to nine, else 1).
    feature_smooth_s : zero-phase Gaussian smoothing of the features and the field (s).
    drift_sigmas : standard errors a slope must exceed to count (the drift test), and a
        take's own drift must differ from ``drift_ppm`` by to replace it.
    drift_ppm : prior drift of the board (ppm of ``drift``: ``t_mocap = offset + (1 +
        drift_ppm 1e-6) t_board``), within +-500 ppm; ``None``: none.
    drift_from : name of the take ``drift_ppm`` was estimated on (``drift_source``
        ``"from take <name>"``; without it ``"given"``).

    Returns
    -------
    ClockMap
        With ``drift_source``, ``drift_se``, ``method``, ``window_s`` and
        ``t_board_first = t_sensor[0]``.
    """
    ts = as_batch(t_sensor, (), "t_sensor (s)").ravel()
    tm = as_batch(t_mocap, (), "t_mocap (s)").ravel()
    prior, prior_source = _drift_prior(drift_ppm, drift_from)
    Bv = as_batch(B, (3,), "B (T)", finite=False)
    mo = as_batch(motion, (), "motion", finite=False)
    if Bv.shape[0] != ts.size or mo.shape[0] != tm.size:
        raise InputError(
            f"estimate_clock_map: expected B with {ts.size} rows and motion with {tm.size}, "
            f"got {Bv.shape[0]} and {mo.shape[0]}"
        )
    A, Mg, ua = _activity_on_grid(ts, Bv, tm, mo, grid_hz, smooth_s)
    c0 = _coarse_lag_steps(A, Mg, max_lag_s, grid_hz)
    if features is not None:
        return _clock_by_field_model(
            ts,
            Bv,
            tm,
            features,
            tm[0] - ts[0] + c0 * (1.0 / grid_hz),
            feature_groups=feature_groups,
            feature_smooth_s=feature_smooth_s,
            degree=degree,
            max_lag_s=max_lag_s,
            window_s=window_s,
            search_s=search_s,
            fit_drift=fit_drift,
            min_drift_span_s=min_drift_span_model_s,
            drift_sigmas=drift_sigmas,
            drift_prior=prior,
            prior_source=prior_source,
        )
    if window_s is None:
        window_s = float(np.clip(ua[-1] / 6.0, 5.0, 30.0))
    W = _activity_window_lags(A, Mg, c0, ts[0], tm[0], grid_hz, window_s, search_s, min_corr)
    meta = {"method": "activity correlation", "window_s": float(window_s), "t_board_first": ts[0]}
    span = float(W[:, 0].max() - W[:, 0].min())
    fit_own = span >= min_drift_span_s if fit_drift is None else bool(fit_drift)
    if len(W) < 3 or not fit_own:
        b = 0.0 if prior is None else prior  # prior_source is DRIFT_NONE without a prior
        return _clock_at_drift(W, b, prior_source, float("nan"), meta)
    keep, coef = _robust_line(W)
    drift, offset = float(coef[0]), float(coef[1])
    se = _slope_se(W[keep, 0], W[keep, 1])[1]
    if prior is not None and fit_drift is not True and not abs(drift - prior) > drift_sigmas * se:
        return _clock_at_drift(W, prior, prior_source, se, meta)
    resid = float(np.sqrt(np.mean((W[keep, 1] - np.polyval(coef, W[keep, 0])) ** 2)))
    return ClockMap(offset, drift, resid, W[keep], float("nan"), DRIFT_FITTED, se, **meta)


def _clock_at_drift(W: np.ndarray, b: float, source: str, se: float, meta: dict) -> ClockMap:
    """The map of drift ``b`` through the window lags ``W``: the offset is the mean of the
    lags within 3 MADs of their median."""
    lag = W[:, 1] - b * W[:, 0]
    med = float(np.median(lag))
    keep = np.abs(lag - med) <= max(3 * 1.4826 * np.median(np.abs(lag - med)), 1e-4)
    off = float(np.mean(lag[keep]))
    return ClockMap(off, b, float(np.std(lag[keep])), W[keep], float("nan"), source, se, **meta)


def _drift_prior(drift_ppm: float | None, drift_from: str | None) -> tuple[float | None, str]:
    """The checked prior drift (dimensionless, or ``None``) and its ``drift_source``."""
    if drift_ppm is None:
        return None, DRIFT_NONE
    try:
        v = float(drift_ppm)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(drift_ppm, bool) or not abs(v) <= 500.0:
        raise InputError(f"drift_ppm: expected a number of ppm in [-500, 500], got {drift_ppm!r}")
    if drift_from is None:
        return 1e-6 * v, DRIFT_GIVEN
    return 1e-6 * v, f"from take {drift_from}"


# =============================================================================== clock.json
#: The ``format`` of a clock file (docs/data.md).
CLOCK_FORMAT = "hallnb-clock 1"


def _finite_or_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def write_clock_json(
    processed: ProcessedTake | ClockMap, path: str | Path, *, take: str | None = None
) -> Path:
    """Write the clock map of a processed take to a JSON file (format in docs/data.md).

    The relation is ``t_motive = offset_s + (1 + drift_ppm 1e-6) t_board`` with ``t_board``
    the ``t_us`` of serial.log in seconds (unwrapped) and ``t_motive`` in the Motive CSV's
    own time base, ``Frame / Export Frame Rate``; ``first_line_motive_s`` is the Motive time
    of the first sensor line (``first_line_board_s``), the offset a person can check
    against the recording. How the map was found: ``method``, ``window_s``, the window lags
    ``windows``, their RMS ``window_lag_rms_ms`` about the line, ``correlation``, and where
    the drift came from (``drift_source``, ``drift_se_ppm``).

    Parameters
    ----------
    processed : a :class:`ProcessedTake` (the board time of the first line is its
        table's first ``t`` when the map does not hold it) or a :class:`ClockMap`.
    path : the file to write (its folder is made).
    take : the take's name, recorded as ``take``.

    Returns
    -------
    Path
        ``path``.
    """
    if isinstance(processed, ClockMap):
        clock = processed
    elif isinstance(getattr(processed, "clock", None), ClockMap) and hasattr(processed, "table"):
        clock = processed.clock  # a ProcessedTake (data.takes, which imports this module)
        if not np.isfinite(clock.t_board_first) and len(processed.table):
            clock = clock.with_first_line(float(processed.table["t"].iloc[0]))
    else:
        raise InputError(
            f"write_clock_json: expected a ProcessedTake or a ClockMap, got {type(processed)}"
        )
    W = np.asarray(clock.lags, dtype=float).reshape(-1, 3)
    doc = {
        "format": CLOCK_FORMAT,
        "take": take,
        "relation": "t_motive = offset_s + (1 + drift_ppm * 1e-6) * t_board",
        "t_board": "serial.log t_us * 1e-6 (s), unwrapped",
        "t_motive": "motive.csv Frame / Export Frame Rate (s)",
        "first_line_board_s": _finite_or_none(clock.t_board_first),
        "first_line_motive_s": _finite_or_none(clock.first_line_mocap_s),
        "offset_s": float(clock.offset),
        "drift_ppm": float(clock.drift_ppm),
        "drift_source": clock.drift_source,
        "drift_se_ppm": _finite_or_none(1e6 * clock.drift_se),
        "method": clock.method,
        "window_s": _finite_or_none(clock.window_s),
        "window_lag_rms_ms": _finite_or_none(1e3 * clock.residual_s),
        "correlation": _finite_or_none(clock.correlation),
        "holdout_misfit": _finite_or_none(clock.holdout_misfit),
        **_sessions_doc(processed),
        "windows_columns": ["t_board_s", "lag_s", "score"],
        "windows": [[_finite_or_none(v) for v in row] for row in W],
    }
    # one key per line, one window per line
    lines = [f" {json.dumps(k)}: {json.dumps(v)}" for k, v in doc.items() if k != "windows"]
    rows = ",\n".join(f"  {json.dumps(r)}" for r in doc["windows"])
    lines.append(f' "windows": [\n{rows}\n ]' if rows else ' "windows": []')
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("{\n" + ",\n".join(lines) + "\n}\n")
    return path


def _sessions_doc(processed: object) -> dict:
    """``{"board_sessions": [...]}`` for a processed take whose board was reset (one entry
    per board session: where it starts, its samples and its own map), else ``{}``."""
    sessions = getattr(processed, "sessions", ())
    if len(sessions) < 2:
        return {}
    out = []
    for s in sessions:
        c = s.clock
        entry = {"reset_line": s.line, "samples": int(s.rows.size), "span_s": float(s.span_s)}
        entry["aligned"] = c is not None
        if c is not None:
            entry.update(
                first_line_board_s=_finite_or_none(c.t_board_first),
                first_line_motive_s=_finite_or_none(c.first_line_mocap_s),
                offset_s=float(c.offset),
                drift_ppm=float(c.drift_ppm),
                correlation=_finite_or_none(c.correlation),
                holdout_misfit=_finite_or_none(c.holdout_misfit),
            )
        out.append(entry)
    return {"board_sessions": out}


#: The numbers of a clock file read back: its key, the :class:`ClockMap` field, the factor
#: to the field's unit, and whether null (NaN) is allowed.
_CLOCK_NUMBERS = (
    ("offset_s", "offset", 1.0, False),
    ("drift_ppm", "drift", 1e-6, False),
    ("window_lag_rms_ms", "residual_s", 1e-3, True),
    ("correlation", "correlation", 1.0, True),
    ("drift_se_ppm", "drift_se", 1e-6, True),
    ("window_s", "window_s", 1.0, True),
    ("first_line_board_s", "t_board_first", 1.0, True),
    ("holdout_misfit", "holdout_misfit", 1.0, True),
)


def _clock_number(doc: dict, key: str, path: Path, *, optional: bool = False) -> float:
    if key not in doc:
        raise InputError(f"{path}: field {key!r}: expected a number, got nothing (missing)")
    v = doc[key]
    if v is None and optional:
        return float("nan")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        want = "a number or null" if optional else "a number"
        raise InputError(f"{path}: field {key!r}: expected {want}, got {v!r}")
    return float(v)


def read_clock_json(path: str | Path) -> ClockMap:
    """The :class:`ClockMap` of a clock file written by :func:`write_clock_json`.

    Every field the map needs is checked; a message names the file and the field.

    Parameters
    ----------
    path : str or Path
        The clock file (format ``hallnb-clock 1``, docs/data.md).

    Returns
    -------
    ClockMap
        With the file's offset, drift, window lags, correlation, drift source and its
        standard error, method, window length and first line's board time (NaN where the
        file has null).

    Raises
    ------
    InputError
        For a missing file, text that is not JSON, another format or a field of the
        wrong type.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such clock file") from None
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{path}: line {exc.lineno}: expected JSON (a clock file, docs/data.md), got {exc.msg}"
        ) from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: expected UTF-8 JSON text, got binary data") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    if doc.get("format") != CLOCK_FORMAT:
        raise InputError(
            f"{path}: field 'format': expected {CLOCK_FORMAT!r}, got {doc.get('format')!r}"
        )
    W = doc.get("windows", [])
    try:
        lags = np.asarray(W, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        raise InputError(
            f"{path}: field 'windows': expected rows of 3 numbers [t_board_s, lag_s, score]"
        ) from None
    for key in ("drift_source", "method"):
        if not isinstance(doc.get(key), str):
            raise InputError(f"{path}: field {key!r}: expected a string, got {doc.get(key)!r}")
    numbers = {
        name: scale * _clock_number(doc, key, path, optional=optional)
        for key, name, scale, optional in _CLOCK_NUMBERS
        if key in doc or key != "holdout_misfit"  # a file written before it was recorded
    }
    return ClockMap(lags=lags, drift_source=doc["drift_source"], method=doc["method"], **numbers)
