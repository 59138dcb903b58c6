"""The numerics of the clock map (:func:`hallnb.data.clock.estimate_clock_map`): the
activity signals on a grid and their window lags, the field model in the tracked strains,
its lag search and hold-out blocks, and the line fits of the lags."""

from __future__ import annotations

from math import comb

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import correlate

from hallnb.errors import InputError
from hallnb.kernels.poly import poly_features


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
        z = (feats - feats[ok].mean(axis=0)) / (feats[ok].std(axis=0) + 1e-300)
        self.groups = groups
        self.phi_m = []
        for _, fc in groups:
            zg = z[:, fc]
            okm = np.all(np.isfinite(zg), axis=1)
            Phi = np.full((zg.shape[0], comb(len(fc) + degree, degree)), np.nan)
            Phi[okm] = poly_features(zg[okm], degree)
            self.phi_m.append(Phi)

    def fit(self, t_query, Y, stride=1):
        """Fit ``Y (n, c)`` at mocap times ``t_query``; return the prediction on the mocap
        timeline ``(m, c)`` (NaN where a feature is missing)."""
        tq, Yq = t_query[::stride], Y[::stride]
        P = np.full((self.t.size, Y.shape[1]), np.nan)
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
        if (a_, b_) in self._window_lags:
            return self._window_lags[a_, b_]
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
        self._window_lags[a_, b_] = np.asarray(rows).reshape(-1, 3)
        return self._window_lags[a_, b_]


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
    W0 = fit.window_lags(a, 0.0) if span_all >= min_drift_span_s else np.zeros((0, 3))
    if len(W0) < 4:
        return False, float("nan")
    slope, se = _slope_se(W0[:, 0], W0[:, 1])
    return bool(abs(slope) > drift_sigmas * se), se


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
