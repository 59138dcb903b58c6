"""Clock alignment: the board-to-mocap clock map and its file."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import correlate

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.poly import poly_features

if TYPE_CHECKING:
    from hallnb.data.takes import ProcessedTake


# =============================================================================== clocks
#: :attr:`ClockMap.drift_source` of a drift fitted on the take's own window lags.
DRIFT_FITTED = "fitted on this take"
#: :attr:`ClockMap.drift_source` of a map without drift (not fitted, no prior).
DRIFT_NONE = "none"
#: :attr:`ClockMap.drift_source` of a map made by hand (``ClockMap(offset, drift)``).
DRIFT_GIVEN = "given"


def drift_from_take(name: str) -> str:
    """:attr:`ClockMap.drift_source` of a drift taken from another take.

    Parameters
    ----------
    name : str
        The other take's name (its folder's).

    Returns
    -------
    str
        ``"from take <name>"``.
    """
    return f"from take {name}"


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
        :data:`DRIFT_FITTED` (``"fitted on this take"``), ``"from take <name>"``
        (:func:`drift_from_take`, a prior from a longer take of the same board),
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
        into :data:`HOLDOUT_BLOCKS` contiguous blocks of equal duration, an affine model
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

    def to_mocap(self, t_board: np.ndarray) -> np.ndarray:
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

    def to_board(self, t_mocap: np.ndarray) -> np.ndarray:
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
        from dataclasses import replace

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


def _activity_field(t: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dB = np.diff(B.reshape(B.shape[0], -1, 3), axis=0)
    dt = np.diff(t)
    rate = np.nansum(np.linalg.norm(dB, axis=-1), axis=1) / np.where(dt > 0, dt, np.nan)
    return 0.5 * (t[1:] + t[:-1]), rate


def _activity_motion(t: np.ndarray, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if motion.ndim == 1:
        return t, motion
    pts = motion.reshape(motion.shape[0], -1, 3)
    v = np.linalg.norm(np.diff(pts, axis=0), axis=-1) / np.diff(t)[:, None]
    with np.errstate(invalid="ignore"):
        cnt = np.sum(np.isfinite(v), axis=1)
        speed = np.where(cnt > 0, np.nansum(v, axis=1) / np.maximum(cnt, 1), np.nan)
    return 0.5 * (t[1:] + t[:-1]), speed


def _on_grid(t: np.ndarray, x: np.ndarray, grid: np.ndarray, sigma: float) -> np.ndarray:
    ok = np.isfinite(x) & np.isfinite(t)
    g = np.interp(grid, t[ok], x[ok])
    g = np.log(np.maximum(g, 1e-12 * max(float(np.max(g)), 1e-300)))
    g = gaussian_filter1d(g, sigma) - gaussian_filter1d(g, 10.0 * sigma) if sigma > 0 else g
    g = g - g.mean()
    s = g.std()
    return g / s if s > 0 else g


def _smooth_nan(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (``sigma`` in samples) that skips NaN samples and
    leaves NaN where less than half of the kernel's weight is data."""
    ok = np.isfinite(x)
    num = gaussian_filter1d(np.where(ok, x, 0.0), sigma, axis=0, mode="nearest")
    den = gaussian_filter1d(ok.astype(float), sigma, axis=0, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[den < 0.5] = np.nan
    return out


def _default_degree(k: int) -> int:
    """Polynomial degree of the field model in ``k`` features: 3 up to three features
    (a sensor on its own segment's strains), 2 up to nine, else 1."""
    return 3 if k <= 3 else 2 if k <= 9 else 1


class _FieldModel:
    """Least-squares polynomial maps from mocap-side features to the field, and the field
    they predict on the mocap timeline (used to align the two clocks).

    ``groups`` is a list of ``(field columns, feature columns)``: each group of field
    columns (a sensor's three axes, say) is fitted on its own features only.
    """

    def __init__(self, t_mocap, feats, degree, groups):
        self.t = t_mocap
        ok = np.all(np.isfinite(feats), axis=1)
        self.mu = feats[ok].mean(axis=0)
        self.sd = feats[ok].std(axis=0) + 1e-300
        self.z = (feats - self.mu) / self.sd
        self.degree = degree
        self.groups = groups
        self.phi_m = []
        for _, fc in groups:
            zg = self.z[:, fc]
            okm = np.all(np.isfinite(zg), axis=1)
            Phi = np.full((zg.shape[0], _n_terms(len(fc), degree)), np.nan)
            Phi[okm] = poly_features(zg[okm], degree)
            self.phi_m.append(Phi)

    def fit(self, t_query, Y, stride=1):
        """Fit ``Y (n, c)`` at mocap times ``t_query``; return the prediction on the mocap
        timeline ``(m, c)`` (NaN where a feature is missing)."""
        tq, Yq = t_query[::stride], Y[::stride]
        P = np.full((self.z.shape[0], Y.shape[1]), np.nan)
        for (yc, _), Phi_m in zip(self.groups, self.phi_m, strict=True):
            Phi = _interp_rows(tq, self.t, Phi_m)
            ok = np.all(np.isfinite(Phi), axis=1) & np.all(np.isfinite(Yq[:, yc]), axis=1)
            if ok.sum() < 4 * Phi.shape[1]:
                raise InputError(
                    "estimate_clock_map: too few samples where both streams overlap to fit "
                    "the field against the mocap features"
                )
            A, Yo = Phi[ok], Yq[ok][:, yc]
            G = A.T @ A
            G[np.diag_indices_from(G)] += 1e-9 * np.trace(G) / G.shape[0]  # tiny ridge
            W = np.linalg.solve(G, A.T @ Yo)
            P[:, yc] = Phi_m @ W
        return P


def _n_terms(k: int, degree: int) -> int:
    from math import comb

    return comb(k + degree, degree)


def _interp_rows(tq: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Linear interpolation of the rows of ``v`` (m, c) at ``tq``; NaN outside ``t`` or
    next to a NaN sample."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    w = ((tq - t[i]) / (t[i + 1] - t[i]))[:, None]
    out = (1.0 - w) * v[i] + w * v[i + 1]
    out[(tq < t[0]) | (tq > t[-1])] = np.nan
    return out


def _sse_lag(tq, Y, tP, P, lags):
    """Mean squared misfit ``|Y - P(tq + lag)|^2`` per lag, over the samples valid at all
    lags (so that the curves compare the same samples)."""
    preds = [_interp_rows(tq + d, tP, P) for d in lags]
    ok = np.all(np.isfinite(Y), axis=1)
    for p in preds:
        ok &= np.all(np.isfinite(p), axis=1)
    if ok.sum() < 10:
        return np.full(len(lags), np.nan), int(ok.sum())
    return np.array([np.mean(np.sum((Y[ok] - p[ok]) ** 2, axis=1)) for p in preds]), int(ok.sum())


def _parabola_min(x: np.ndarray, y: np.ndarray) -> float:
    k = int(np.nanargmin(y))
    if 0 < k < len(y) - 1 and np.all(np.isfinite(y[k - 1 : k + 2])):
        den = y[k - 1] - 2 * y[k] + y[k + 1]
        if den > 0:
            return float(x[k] + 0.5 * (y[k - 1] - y[k + 1]) / den * (x[1] - x[0]))
    return float(x[k])


def _refine_by_field_model(
    ts,
    Bv,
    tm,
    feats,
    offset,
    *,
    degree,
    groups,
    window_s,
    search_s,
    fit_drift,
    min_drift_span_s,
    max_lag_s=None,
    max_drift=5e-4,
    max_samples=16000,
    drift_sigmas=3.0,
    drift_prior=None,
    prior_source=DRIFT_GIVEN,
):
    """Offset and drift refined by matching the field to its polynomial model in the mocap
    features (see :func:`estimate_clock_map`). Returns ``offset, drift, residual, lags,
    correlation, drift_se, drift_source``."""
    Y = Bv.reshape(Bv.shape[0], -1)
    Y = (Y - np.nanmean(Y, axis=0)) / (np.nanstd(Y, axis=0) + 1e-300)
    feats = feats.reshape(feats.shape[0], -1)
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
    return a - b * tc, b, resid, W, corr, se, source, holdout


class _ModelLagFit:
    """The field ``Y (n, c)`` (standardised, board times ``ts``) against its model in the
    mocap features at trial maps ``t_mocap = t + a + b (t - tc)``, ``tc`` the take's
    centre: the misfit of the whole take and the lags of windows along it. The model is
    refitted at every trial map (a model fitted at a wrong lag absorbs part of it and
    pulls the minimum towards that lag)."""

    def __init__(self, ts, Y, tm, model: _FieldModel, window_s: float, max_samples: int):
        self.ts, self.Y, self.tm, self.model = ts, Y, tm, model
        self.tc = 0.5 * (ts[0] + ts[-1])
        self.stride = max(1, ts.size // max_samples)
        self.tsub, self.Ysub = ts[:: self.stride], Y[:: self.stride]
        self.window_s = window_s
        self._window_lags: dict = {}  # the drift test, its fit and the diagnostic share maps

    def cost(self, a_, b_, sub=1, with_rows=False):
        """Mean squared misfit at the map ``(a_, b_)`` on every ``sub``-th subsample (and
        the number of samples it compares, with ``with_rows``); NaN without overlap."""
        tq = self.tsub[::sub] + a_ + b_ * (self.tsub[::sub] - self.tc)
        try:
            P = self.model.fit(tq, self.Ysub[::sub])
        except InputError:  # too little overlap at this trial map
            return (np.nan, 0) if with_rows else np.nan
        sse, rows = _sse_lag(tq, self.Ysub[::sub], self.tm, P, [0.0])
        return (sse[0], rows) if with_rows else sse[0]

    def window_lags(self, a_, b_):
        """Rows ``(t_board, lag, score)`` of the windows (50 % overlap) against the model
        fitted at the map ``(a_, b_)``."""
        key = (a_, b_)
        if key not in self._window_lags:
            self._window_lags[key] = self._lags_of_windows(a_, b_)
        return self._window_lags[key]

    def _lags_of_windows(self, a_, b_):
        ts, Y, tc, window_s = self.ts, self.Y, self.tc, self.window_s
        tq = ts + a_ + b_ * (ts - tc)
        P = self.model.fit(tq[:: self.stride], Y[:: self.stride])
        lags = np.arange(-0.03, 0.0305, 0.001)
        rows = []
        w0 = ts[0]
        while w0 + window_s <= ts[-1] + 1e-9:
            sel = (ts >= w0) & (ts < w0 + window_s)
            sse, n_ok = _sse_lag(tq[sel], Y[sel], self.tm, P, lags)
            if n_ok >= 0.5 * sel.sum() and np.all(np.isfinite(sse)):
                d = _parabola_min(lags, sse)
                t_w = float(np.mean(ts[sel]))
                rows.append((t_w, a_ + b_ * (t_w - tc) + d, 1.0 - float(np.min(sse)) / Y.shape[1]))
            w0 += 0.5 * window_s
        return np.asarray(rows).reshape(-1, 3)


def _search(f, centre: float, half: float, step: float) -> float:
    """The minimum of ``f`` on a grid of ``step`` within ``half`` of ``centre``, refined
    by a parabola; ``centre`` where ``f`` is NaN everywhere (too little overlap)."""
    x = centre + np.arange(-half, half + 0.5 * step, step)
    y = np.array([f(v) for v in x])
    if not np.any(np.isfinite(y)):  # too little overlap at every trial: keep
        return float(centre)
    return _parabola_min(x, np.where(np.isfinite(y), y, np.nanmax(y)))


def _coarse_model_offset(
    fit: _ModelLagFit, offset: float, lag_start: float, max_lag_s, search_s: float
) -> float:
    """The lag at the take's centre (drift 0): the activity lag ``offset`` can pick a
    false peak on a short or slow take, so the model misfit is scanned over the whole
    plausible range about ``lag_start`` (both streams starting together) on a coarse grid
    too, then refined on finer grids."""
    ts, b = fit.ts, 0.0
    a = offset
    n_sub = max(1, fit.tsub.size // 1000)
    half = float(max_lag_s) if max_lag_s is not None else min(0.5 * (ts[-1] - ts[0]), 60.0)
    step = 0.1 if half <= 20.0 else 0.2
    grid = np.concatenate(
        [lag_start + np.arange(-half, half + 0.5 * step, step), a + np.arange(-1.0, 1.01, 0.1)]
    )
    c_grid, n_grid = np.array([fit.cost(v, b, n_sub, with_rows=True) for v in grid]).T
    # a trial that overlaps the other stream in few samples fits them too easily
    c_grid[n_grid < 0.7 * np.max(n_grid)] = np.nan
    # the true minimum is narrow (tens of ms) and the grid's steps wide, so a broad false
    # minimum can look lower on the grid than the true one: refine the best few
    starts = _grid_minima(grid, c_grid, COARSE_CANDIDATES) or [a]
    best, best_cost = a, np.inf
    for a in starts:
        a = _search(lambda v: fit.cost(v, b, 4), a, min(search_s, 0.3), 0.05)
        a = _search(lambda v: fit.cost(v, b, 2), a, 0.06, 0.01)
        a = _search(lambda v: fit.cost(v, b), a, 0.01, 0.002)
        a = _search(lambda v: fit.cost(v, b), a, 0.002, 0.0004)
        c = fit.cost(a, b)
        if np.isfinite(c) and c < best_cost:
            best, best_cost = a, c
    return best


#: Local minima of the coarse lag grid refined before the best is kept.
COARSE_CANDIDATES = 3


def _grid_minima(grid: np.ndarray, cost: np.ndarray, k: int) -> list[float]:
    """The ``k`` lowest local minima of ``cost`` over the (sorted) trial lags ``grid``
    (NaN: no trial), at least 0.3 s apart; empty where every trial is NaN."""
    order = np.argsort(grid, kind="stable")
    g, c = grid[order], np.where(np.isfinite(cost[order]), cost[order], np.inf)
    if not np.any(np.isfinite(c)):
        return []
    left = np.concatenate([[np.inf], c[:-1]])
    right = np.concatenate([c[1:], [np.inf]])
    idx = np.flatnonzero(np.isfinite(c) & (c <= left) & (c <= right))
    out: list[float] = []
    for i in idx[np.argsort(c[idx], kind="stable")]:
        if all(abs(g[i] - v) >= 0.3 for v in out):
            out.append(float(g[i]))
        if len(out) == k:
            break
    return out


def _drift_is_seen(
    fit: _ModelLagFit, a: float, span_all: float, min_drift_span_s: float, drift_sigmas: float
) -> tuple[bool, float]:
    """Whether the take shows its own drift, and the standard error of the window lags'
    slope (NaN where not tested): the drift is fitted only where the take is long enough
    and the window lags of the offset-only map show a slope of more than ``drift_sigmas``
    standard errors (a flat, noisy misfit otherwise walks the drift search to its
    bounds)."""
    se = float("nan")
    fit_own = span_all >= min_drift_span_s
    if fit_own:
        W0 = fit.window_lags(a, 0.0)
        fit_own = len(W0) >= 4
        if fit_own:
            slope, se = _slope_se(W0[:, 0], W0[:, 1])
            fit_own = abs(slope) > drift_sigmas * se
    return fit_own, se


def _drift_from_window_lags(fit: _ModelLagFit, a: float, max_drift: float) -> tuple[float, float]:
    """Offset and drift ``(a, b)``: the drift from the slope of the window lags (the
    misfit of the whole take is too flat in the drift to search it directly), the offset
    searched again at it; three rounds."""
    b = 0.0
    for _ in range(3):
        Wd = fit.window_lags(a, b)
        if len(Wd) < 3:
            break
        c1 = np.polyfit(Wd[:, 0] - fit.tc, Wd[:, 1], 1)
        b = float(np.clip(c1[0], -max_drift, max_drift))
        a = _search(lambda v, b=b: fit.cost(v, b), float(c1[1]), 0.004, 0.0004)
    return a, b


def _slope_se(t: np.ndarray, lag: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of ``lag`` on ``t`` and its standard error (NaN below three
    points)."""
    x = np.asarray(t, dtype=float) - np.mean(t)
    y = np.asarray(lag, dtype=float) - np.mean(lag)
    sxx = float(np.sum(x**2))
    if len(x) < 3 or sxx <= 0:
        return float("nan"), float("nan")
    slope = float(np.sum(x * y) / sxx)
    r = y - slope * x
    return slope, float(np.sqrt(np.sum(r**2) / (len(x) - 2) / sxx))


def _model_correlation(model: _FieldModel, tq: np.ndarray, Y: np.ndarray) -> float:
    """Correlation of the standardised field ``Y (n, c)`` at mocap times ``tq`` with the
    field the model, fitted there, predicts (all columns pooled); NaN without overlap."""
    try:
        P = _interp_rows(tq, model.t, model.fit(tq, Y))
    except InputError:
        return float("nan")
    ok = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(Y), axis=1)
    if ok.sum() < 2:
        return float("nan")
    y = Y[ok] - Y[ok].mean(axis=0)
    p = P[ok] - P[ok].mean(axis=0)
    den = float(np.sqrt(np.sum(y * y) * np.sum(p * p)))
    return float(np.sum(y * p) / den) if den > 0 else 0.0


#: Contiguous blocks of the hold-out test of the field model (:func:`_holdout_blocks`).
HOLDOUT_BLOCKS = 3
#: Polynomial degree of the field model of the hold-out test: affine. A cubic model
#: extrapolates wildly into a held-out block of a short take even for a take's own files
#: (docs/groundtruth.md, "Are serial.log and motive.csv of the same take?").
HOLDOUT_DEGREE = 1


def _holdout_blocks(
    model: _FieldModel, tq: np.ndarray, Y: np.ndarray, k: int = HOLDOUT_BLOCKS
) -> np.ndarray:
    """The field model's misfit on data it was not fitted to: the take (field ``Y (n, c)``,
    standardised, at mocap times ``tq``) is cut into ``k`` contiguous blocks of equal
    duration; the model is fitted on the other blocks and predicts each one. Rows
    ``(sum of squared misfits, number of values)`` per block whose prediction exists
    (NaN rows where a block could not be predicted)."""
    out = np.full((k, 2), np.nan)
    if tq.size < 2:
        return out
    edges = np.linspace(tq[0], tq[-1], k + 1)
    blk = np.clip(np.searchsorted(edges, tq, side="right") - 1, 0, k - 1)
    for j in range(k):
        held = blk == j
        try:
            P = model.fit(tq[~held], Y[~held])
        except InputError:  # too little overlap left to fit
            continue
        pred = _interp_rows(tq[held], model.t, P)
        ok = np.all(np.isfinite(pred), axis=1) & np.all(np.isfinite(Y[held]), axis=1)
        if ok.sum() >= 10:
            out[j] = (float(np.sum((Y[held][ok] - pred[ok]) ** 2)), float(ok.sum() * Y.shape[1]))
    return out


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
        if prior is not None:
            return _clock_at_drift(W, prior, prior_source, float("nan"), meta)
        return _clock_at_drift(W, 0.0, DRIFT_NONE, float("nan"), meta)
    keep, coef = _robust_line(W)
    drift, offset = float(coef[0]), float(coef[1])
    se = _slope_se(W[keep, 0], W[keep, 1])[1]
    if prior is not None and fit_drift is not True and not abs(drift - prior) > drift_sigmas * se:
        return _clock_at_drift(W, prior, prior_source, se, meta)
    resid = float(np.sqrt(np.mean((W[keep, 1] - np.polyval(coef, W[keep, 0])) ** 2)))
    return ClockMap(offset, drift, resid, W[keep], float("nan"), DRIFT_FITTED, se, **meta)


def _clock_by_field_model(
    ts: np.ndarray,
    Bv: np.ndarray,
    tm: np.ndarray,
    features: np.ndarray,
    offset: float,
    *,
    feature_groups: list | None,
    feature_smooth_s: float,
    degree: int | None,
    window_s: float | None,
    **refine: object,
) -> ClockMap:
    """The clock map from the field matched to its model in the mocap ``features``,
    starting from the activity lag ``offset`` (s) (:func:`_refine_by_field_model`)."""
    fv, Bm, groups = _model_streams(ts, Bv, tm, features, feature_groups, feature_smooth_s)
    k = fv.shape[1] if groups is None else max(g[1].size for g in groups)
    deg = _default_degree(k) if degree is None else int(degree)
    offset, drift, resid, W, corr, se, source, holdout = _refine_by_field_model(
        ts, Bm, tm, fv, offset, degree=deg, groups=groups, window_s=window_s, **refine
    )
    ts0 = ts[0]
    win = float(np.clip((ts[-1] - ts0) / 6.0, 5.0, 30.0)) if window_s is None else window_s
    return ClockMap(
        offset,
        drift,
        resid,
        W,
        corr,
        source,
        se,
        "field model",
        float(win),
        float(ts0),
        holdout_misfit=holdout,
    )


def _activity_on_grid(
    ts: np.ndarray, Bv: np.ndarray, tm: np.ndarray, mo: np.ndarray, grid_hz: float, smooth_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The field's activity ``A`` and the motion's ``Mg`` on ``grid_hz`` grids from each
    stream's first sample (log-compressed, band-passed, standardised), and the board
    stream's grid times ``ua`` (s from ``ts[0]``)."""
    ta, a = _activity_field(ts, Bv)
    tb, m = _activity_motion(tm, mo)
    dt = 1.0 / grid_hz
    ts0, tm0 = ts[0], tm[0]
    ua = np.arange(0.0, ts[-1] - ts0, dt)
    um = np.arange(0.0, tm[-1] - tm0, dt)
    if ua.size < 10 or um.size < 10:
        raise InputError("estimate_clock_map: expected at least 10 grid samples of each stream")
    sig = smooth_s * grid_hz
    A = _on_grid(ta - ts0, a, ua, sig)
    Mg = _on_grid(tb - tm0, m, um, sig)
    return A, Mg, ua


def _coarse_lag_steps(A: np.ndarray, Mg: np.ndarray, max_lag_s, grid_hz: float) -> int:
    """The coarse lag ``c`` (grid steps) of the full cross-correlation: ``A(u) ~ Mg(u + c)``,
    ``|c|`` at most ``max_lag_s`` (s) when given."""
    xc = correlate(Mg, A, mode="full", method="fft")
    lags = np.arange(-A.size + 1, Mg.size)
    if max_lag_s is not None:
        keep = np.abs(lags) <= max_lag_s * grid_hz
        xc, lags = xc[keep], lags[keep]
    return int(lags[np.argmax(xc)])


def _model_streams(
    ts: np.ndarray,
    Bv: np.ndarray,
    tm: np.ndarray,
    features: np.ndarray,
    feature_groups: list | None,
    feature_smooth_s: float,
) -> tuple[np.ndarray, np.ndarray, list | None]:
    """The features ``(m, k)`` and the field, both smoothed by a Gaussian of
    ``feature_smooth_s`` (s), and the per-sensor groups ``(field columns, feature
    columns)`` (None: one group)."""
    fv = np.asarray(features, dtype=float)
    if fv.shape[0] != tm.size:
        raise InputError(
            f"estimate_clock_map: expected features with {tm.size} rows (one per mocap "
            f"frame), got {fv.shape}"
        )
    fv = fv.reshape(tm.size, -1)
    Bm = Bv
    if feature_smooth_s > 0:
        fv = _smooth_nan(fv, feature_smooth_s / float(np.median(np.diff(tm))))
        Bm = _smooth_nan(
            Bv.reshape(ts.size, -1), feature_smooth_s / float(np.median(np.diff(ts)))
        ).reshape(Bv.shape)
    n_s = Bv.reshape(Bv.shape[0], -1, 3).shape[1]
    groups = None
    if feature_groups is not None:
        if len(feature_groups) != n_s:
            raise InputError(
                f"feature_groups: expected one list of feature columns per sensor "
                f"({n_s}), got {len(feature_groups)}"
            )
        groups = [
            (np.arange(3 * i, 3 * i + 3), np.asarray(fc, dtype=np.int64).ravel())
            for i, fc in enumerate(feature_groups)
        ]
    return fv, Bm, groups


def _activity_window_lags(
    A: np.ndarray,
    Mg: np.ndarray,
    c0: int,
    ts0: float,
    tm0: float,
    grid_hz: float,
    window_s: float,
    search_s: float,
    min_corr: float,
) -> np.ndarray:
    """Rows ``(t_board, lag, peak correlation)`` of the windows of ``window_s`` (50 %
    overlap) whose activity correlates with the motion's (peak at least ``min_corr``,
    within ``search_s`` of the coarse lag ``c0``, refined by a parabola)."""
    dt = 1.0 / grid_hz
    nw = round(window_s * grid_hz)
    ns = round(search_s * grid_hz)
    rows = []
    for s0 in range(0, max(1, A.size - nw + 1), max(1, nw // 2)):
        aw = A[s0 : s0 + nw]
        lo = s0 + c0 - ns
        hi = s0 + c0 + ns + aw.size
        if lo < 0 or hi > Mg.size or aw.std() == 0:
            continue
        seg = Mg[lo:hi]
        cs = np.correlate(seg, aw - aw.mean(), mode="valid")
        csum = np.cumsum(np.concatenate([[0.0], seg]))
        csq = np.cumsum(np.concatenate([[0.0], seg * seg]))
        mean = (csum[nw:] - csum[:-nw]) / nw
        var = (csq[nw:] - csq[:-nw]) / nw - mean**2
        r = cs / (nw * aw.std() * np.sqrt(np.maximum(var, 1e-300)))
        k = int(np.argmax(r))
        if k == 0 or k == r.size - 1 or r[k] < min_corr:
            continue
        den = r[k - 1] - 2 * r[k] + r[k + 1]
        frac = 0.5 * (r[k - 1] - r[k + 1]) / den if den < 0 else 0.0
        lag_steps = c0 - ns + k + frac
        tc = ts0 + (s0 + 0.5 * (aw.size - 1)) * dt
        rows.append((tc, tm0 - ts0 + lag_steps * dt, r[k]))
    if not rows:
        raise InputError(
            f"estimate_clock_map: no window of {window_s:g} s correlates (peak >= "
            f"{min_corr}); the take is too short or too still to align"
        )
    return np.asarray(rows)


def _clock_at_drift(W: np.ndarray, b: float, source: str, se: float, meta: dict) -> ClockMap:
    """The map of drift ``b`` through the window lags ``W``: the offset is the mean of the
    lags within 3 MADs of their median."""
    lag = W[:, 1] - b * W[:, 0]
    med = float(np.median(lag))
    keep = np.abs(lag - med) <= max(3 * 1.4826 * np.median(np.abs(lag - med)), 1e-4)
    off = float(np.mean(lag[keep]))
    return ClockMap(off, b, float(np.std(lag[keep])), W[keep], float("nan"), source, se, **meta)


def _robust_line(W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The line ``lag = offset + drift t_board`` through the window lags with rounds of
    3-MAD outlier rejection: the windows kept and ``(drift, offset)``."""
    keep = np.ones(len(W), dtype=bool)
    for _ in range(3):
        coef = np.polyfit(W[keep, 0], W[keep, 1], 1)
        res = W[:, 1] - np.polyval(coef, W[:, 0])
        mad = np.median(np.abs(res[keep] - np.median(res[keep])))
        new = np.abs(res) <= max(3 * 1.4826 * mad, 1e-4)
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
    return keep, np.polyfit(W[keep, 0], W[keep, 1], 1)


def _drift_prior(drift_ppm: object, drift_from: object) -> tuple[float | None, str]:
    """The checked prior drift (dimensionless, or ``None``) and its ``drift_source``."""
    if drift_ppm is None:
        return None, DRIFT_NONE
    try:
        v = float(drift_ppm)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(drift_ppm, bool) or not abs(v) <= 500.0:
        raise InputError(f"drift_ppm: expected a number of ppm in [-500, 500], got {drift_ppm!r}")
    if drift_from is None:
        return 1e-6 * v, DRIFT_GIVEN
    return 1e-6 * v, drift_from_take(str(drift_from))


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
        if c is None:
            entry["aligned"] = False
        else:
            entry.update(
                aligned=True,
                first_line_board_s=_finite_or_none(c.t_board_first),
                first_line_motive_s=_finite_or_none(c.first_line_mocap_s),
                offset_s=float(c.offset),
                drift_ppm=float(c.drift_ppm),
                correlation=_finite_or_none(c.correlation),
                holdout_misfit=_finite_or_none(c.holdout_misfit),
            )
        out.append(entry)
    return {"board_sessions": out}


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
    return ClockMap(
        offset=_clock_number(doc, "offset_s", path),
        drift=1e-6 * _clock_number(doc, "drift_ppm", path),
        residual_s=1e-3 * _clock_number(doc, "window_lag_rms_ms", path, optional=True),
        lags=lags,
        correlation=_clock_number(doc, "correlation", path, optional=True),
        drift_source=doc["drift_source"],
        drift_se=1e-6 * _clock_number(doc, "drift_se_ppm", path, optional=True),
        method=doc["method"],
        window_s=_clock_number(doc, "window_s", path, optional=True),
        t_board_first=_clock_number(doc, "first_line_board_s", path, optional=True),
        holdout_misfit=(
            _clock_number(doc, "holdout_misfit", path, optional=True)
            if "holdout_misfit" in doc
            else float("nan")  # a file written before it was recorded
        ),
    )
