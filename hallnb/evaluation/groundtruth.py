"""How good is the ground truth of a simulated take? Clock map and strains against the truth.

Evaluation only (ARCHITECTURE.md): these functions take the simulator's truth
(:func:`hallnb.rig.sim.load_truth`, or any object with the same arrays) as an argument; the
ground-truth stage itself (:mod:`hallnb.data`) never reads it. A real rig has no
truth; there the fit residuals (:func:`marker_residuals`) and the Cramér-Rao bound are
what one can see.

- :func:`sample_time_clock_map` / :func:`clock_error`: the board-to-mocap map that the truth
  implies (board stamp -> mocap time at which the field was sampled) and the error of an
  estimated :class:`~hallnb.data.clock.ClockMap` against it.
- :func:`truth_comparison`: per segment and axis, the error of the processed table's
  strains against the true segment strains (``sensor_pcas``: eq. (6) on each segment's
  true end-to-end pose; ``sensor_u``: the segment-mean strain), beside the Cramér-Rao
  bound of the marker fit for the take's marker noise.
- :func:`error_budget`: the error of the eq. (7) strains split into its causes: the PCAS
  model error (the same fit on the noiseless markers), the base frame (Base body noise,
  calibration) and the marker noise, beside the Cramér-Rao bound.
- :func:`layout_study`: that budget and the clock map's error on a simulated take per
  marker layout (which layout to build).
- :func:`smoothing_study` / :func:`smoothing_errors`: the smoothed ground truth
  (:func:`hallnb.data.smoother.smooth_strains`) beside the per-frame eq. (7) fit and beside the
  per-frame fit of the noiseless markers (the PCAS model error alone), against the true
  PCAS strains, per marker layout; :func:`plot_smoothing` shows them over a stretch.
- :func:`marker_residuals`: the eq. (7) fit residual per marker.
- :func:`plot_alignment`, :func:`plot_strain_truth`, :func:`plot_strain_error_over_take`,
  :func:`plot_smoothing`: figures (no pyplot), from :mod:`hallnb.evaluation._plot`.

Notebook 03 gathers these over its processed takes (:class:`GroundTruthTake`):
:func:`alignment_table`, :func:`truth_comparison_table`, :func:`error_budget_table`,
:func:`marker_residual_table`, :func:`fit_counts_table` and :func:`crb_table`;
:func:`conditioning_summary`, :func:`layout_summary`, :func:`smoothing_rms_table` and
:func:`smoothing_coverage_table` condense the studies; :func:`alignment_figure` and
:func:`strain_figures` draw a take against its truth; :func:`ground_truth_results` and
:func:`rig_results` are what the notebook records.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.baseframe import markers_in_rod_frame
from hallnb.data.clock import ClockMap
from hallnb.data.markerfit import MarkerFit, fit_strains
from hallnb.data.tables import table_strains
from hallnb.data.takes import ProcessedTake
from hallnb.errors import HallnbWarning, InputError
from hallnb.evaluation._plot import (
    plot_alignment,
    plot_smoothing,
    plot_strain_error_over_take,
    plot_strain_truth,
)
from hallnb.kernels.manipulator import Manipulator
from hallnb.kernels.rod import STRAIN_AXES

__all__ = [
    "GroundTruthTake",
    "alignment_figure",
    "alignment_table",
    "clock_error",
    "conditioning_summary",
    "crb_table",
    "error_budget",
    "error_budget_table",
    "fit_counts_table",
    "ground_truth_results",
    "layout_study",
    "layout_summary",
    "marker_residual_table",
    "marker_residuals",
    "noise_bound",
    "plot_alignment",
    "plot_smoothing",
    "plot_strain_error_over_take",
    "plot_strain_truth",
    "rig_results",
    "sample_time_clock_map",
    "smoothing_coverage_table",
    "smoothing_errors",
    "smoothing_rms_table",
    "smoothing_study",
    "strain_figures",
    "truth_comparison",
    "truth_comparison_table",
    "truth_rows",
]


def sample_time_clock_map(truth: Any) -> ClockMap:
    """The affine map board stamp (s) -> mocap time at which the field was sampled (s)
    of a simulated take: a line fitted to ``(sensor_t_us * 1e-6, sensor_t_meas)`` (exact
    up to the 8 us stamp jitter). This is what the ground truth's clock alignment
    estimates (the stamp-to-sample latency included); the board clock's own map is
    :func:`hallnb.evaluation.shape.simulator_clock_map`."""
    tb = np.asarray(truth["sensor_t_us"], dtype=float) * 1e-6
    tm = np.asarray(truth["sensor_t_meas"], dtype=float)
    c = np.polyfit(tb - tb[0], tm, 1)
    drift = float(c[0] - 1.0)
    offset = float(c[1] - (1.0 + drift) * tb[0])
    resid = float(np.std(tm - np.polyval(c, tb - tb[0])))
    return ClockMap(offset, drift, resid, t_board_first=float(tb[0]))


def clock_error(clock: ClockMap, truth: Any) -> dict[str, Any]:
    """Estimated against true clock map, over the take's sensor samples.

    The offsets as the Motive time of the first sensor sample (s; the board clock is never
    rebased, so ``offset`` itself is the mocap time at the board's start), the drifts
    (ppm) and where the estimated one came from (:attr:`ClockMap.drift_source`), and the
    error of the mapped time (ms: maximum, mean and RMS of its absolute value).
    """
    true = sample_time_clock_map(truth)
    tb = np.asarray(truth["sensor_t_us"], dtype=float) * 1e-6
    err = clock.to_mocap(tb) - true.to_mocap(tb)
    return {
        "first_line_motive_s": float(clock.to_mocap(tb[0])),
        "first_line_motive_true_s": float(true.to_mocap(tb[0])),
        "drift_ppm": 1e6 * clock.drift,
        "drift_true_ppm": 1e6 * true.drift,
        "drift_source": clock.drift_source,
        "error_max_ms": 1e3 * float(np.max(np.abs(err))),
        "error_mean_ms": 1e3 * float(np.mean(np.abs(err))),
        "error_rms_ms": 1e3 * float(np.sqrt(np.mean(err**2))),
        "window_lag_rms_ms": 1e3 * clock.residual_s,
    }


def truth_rows(table: pd.DataFrame, truth: Any) -> np.ndarray:
    """Index into the truth's sensor arrays of every row of a processed table, matched by
    the board stamp (``t`` against ``sensor_t_us``); -1 where none matches."""
    return truth.sample_index(table["t"].to_numpy(float))


def _marker_sigma(truth: Any) -> float:
    """RMS of the take's per-marker noise (m, per coordinate)."""
    return float(np.sqrt(np.mean(np.asarray(truth["mocap_marker_noise"]) ** 2)))


def truth_comparison(res: ProcessedTake, truth: Any, *, sigma: float | None = None) -> pd.DataFrame:
    """Error of the extracted ground truth against the simulator's truth.

    One row per segment and strain axis, over the table's rows with ground truth:
    ``rms_vs_pcas``, ``mean_abs_vs_pcas``, ``max_abs_vs_pcas`` against ``sensor_pcas``
    (eq. (6) on the true end-to-end pose of each segment, what a perfect PCAS fit would
    give), the same against ``sensor_u`` (the segment-mean strain), and for marker fits the
    RMS error of the mocap-frame fit against ``mocap_pcas`` with the median Cramér-Rao
    bound ``crb_median`` (``MarkerFit.crb_std(sigma)``; ``sigma`` default: the RMS of the
    take's per-marker noise). All in rad/m.
    """
    table = res.table
    rows_i = truth_rows(table, truth)
    q = table_strains(table)
    have = (rows_i >= 0) & np.all(np.isfinite(q.reshape(len(q), -1)), axis=1)
    qs = q[have]
    pcas = np.asarray(truth["sensor_pcas"])[rows_i[have]]
    u = np.asarray(truth["sensor_u"])[rows_i[have]]
    fit: MarkerFit | None = res.fit
    if fit is not None:
        if sigma is None:
            sigma = _marker_sigma(truth)
        crb = np.nanmedian(fit.crb_std(sigma), axis=0)
        mp = np.asarray(truth["mocap_pcas"])
        okf = np.all(np.isfinite(fit.q.reshape(len(fit.q), -1)), axis=1)
        fit_rms = np.sqrt(np.mean((fit.q[okf] - mp[okf]) ** 2, axis=0))
    rows = []
    for i in range(q.shape[1]):
        for a, ax in enumerate(STRAIN_AXES):
            ep, eu = qs[:, i, a] - pcas[:, i, a], qs[:, i, a] - u[:, i, a]
            row = {
                "segment": i + 1,
                "axis": ax,
                "samples": int(have.sum()),
                "rms_vs_pcas": float(np.sqrt(np.mean(ep**2))),
                "mean_abs_vs_pcas": float(np.mean(np.abs(ep))),
                "max_abs_vs_pcas": float(np.max(np.abs(ep))),
                "bias_vs_pcas": float(np.mean(ep)),
                "rms_vs_mean_strain": float(np.sqrt(np.mean(eu**2))),
                "mean_abs_vs_mean_strain": float(np.mean(np.abs(eu))),
            }
            if fit is not None:
                row["fit_rms_vs_pcas_mocap"] = float(fit_rms[i, a])
                row["crb_median"] = float(crb[i, a])
            rows.append(row)
    return pd.DataFrame(rows)


def noise_bound(
    rod: Any, layout: Any, q: np.ndarray, y: np.ndarray, sigma: float, h: float = 1e-5
) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviation of the eq. (7) strains for marker noise ``sigma`` (m) about the
    minima ``q (n, N, 3)`` of markers ``y (n, M, 3)`` (NaN: missing), two ways:

    - the Cramér-Rao (Gauss-Newton) bound ``sigma^2 (J^T J)^-1``;
    - the sandwich ``sigma^2 H^-1 J^T J H^-1`` with the full Hessian ``H`` of the cost
      (``J^T J`` plus the residual's curvature, by central differences of ``J^T r``): with
      model error the residual at the minimum is not small, and ``H`` differs from
      ``J^T J`` (NaN where ``H`` is not positive definite).

    Returns ``(crb, sandwich)``, each ``(n, N, 3)`` (rad/m).
    """
    q = np.asarray(q, dtype=float)
    n, N = q.shape[:2]
    w = np.all(np.isfinite(y), axis=-1)[..., None].astype(float)  # (n, M, 1)
    y0 = np.nan_to_num(y)

    def grad(qq):
        P = rod.points(qq, layout.s_array, layout.p_array)
        J = rod.points_jacobian(qq, layout.s_array, layout.p_array).reshape(n, -1, 3 * N)
        J = J * np.repeat(w.reshape(n, -1), 3, axis=1)[..., None]
        r = ((P - y0) * w).reshape(n, -1)
        return np.einsum("kij,ki->kj", J, r), J

    _, J = grad(q)
    H = np.empty((n, 3 * N, 3 * N))
    for k in range(3 * N):
        dq = np.zeros(3 * N)
        dq[k] = h
        gp, _ = grad(q + dq.reshape(N, 3))
        gm, _ = grad(q - dq.reshape(N, 3))
        H[:, :, k] = (gp - gm) / (2 * h)
    H = 0.5 * (H + H.transpose(0, 2, 1))
    JtJ = np.einsum("kij,kil->kjl", J, J)
    crb = np.full((n, 3 * N), np.nan)
    sand = np.full((n, 3 * N), np.nan)
    okj = np.linalg.eigvalsh(JtJ)[:, 0] > 0
    crb[okj] = sigma * np.sqrt(np.einsum("kii->ki", np.linalg.inv(JtJ[okj])))
    okh = okj & (np.linalg.eigvalsh(H)[:, 0] > 0)
    Hi = np.linalg.inv(H[okh])
    sand[okh] = sigma * np.sqrt(np.einsum("kii->ki", Hi @ JtJ[okh] @ Hi))
    return crb.reshape(n, N, 3), sand.reshape(n, N, 3)


def error_budget(
    res: ProcessedTake,
    truth: Any,
    take_dir: Any,
    *,
    sigma: float | None = None,
    fit_options: dict | None = None,
    outlier: float = 10.0,
    basin_sigmas: float = 5.0,
    bound_stride: int = 5,
    length_units: str | None = None,
) -> pd.DataFrame:
    """Where the error of the eq. (7) ground truth comes from, per segment and axis.

    The take's fit (``res.fit``: noisy markers in the base frame from the tracked Base
    body and the calibration) is compared, on every mocap frame, with two more fits of the
    same function, options and strain bound: on the noiseless markers in the true base
    frame (*oracle*) and on the noiseless markers in the take's own base frame
    (*base*). Against ``mocap_pcas`` (eq. (6) on each segment's true end-to-end pose):

    - ``total_rms``: the take's fit;
    - ``model_rms``: the oracle, the PCAS model error alone (a strain that varies along the
      segment cannot be matched by one constant strain at every marker);
    - ``base_rms``: base against oracle: the tracked Base body's noise and the
      calibration's error;
    - ``noise_rms``: the take's fit against base: the marker noise alone, to compare with
      ``crb_median`` (the Cramér-Rao bound for ``sigma``, by default the RMS of the take's
      marker noise). Where model error leaves several nearby minima, the noise moves some
      frames to another one: ``other_basin`` counts the frames more than ``basin_sigmas``
      bounds off, and ``noise_rms_same_basin`` leaves them out. It compares with
      ``crb_rms`` and ``sandwich_rms`` (:func:`noise_bound` at the base fit's minima, RMS
      over every ``bound_stride``-th frame): the Gauss-Newton bound and the one with the
      residual's curvature, which model error makes larger;
    - ``total_over``/``model_over``: frames more than ``outlier`` rad/m off.

    All in rad/m, over the frames all fits give a strain for. ``take_dir`` is the take
    folder (``manipulator.json`` and ``motive.csv`` are read from it; ``length_units``: the
    unit of a ``motive.csv`` without a ``Length Units`` key, :func:`hallnb.data.mocap.read_motive`).
    """
    from pathlib import Path

    from hallnb.data.mocap import read_motive

    fit: MarkerFit | None = res.fit
    take_dir = Path(take_dir)
    man = Manipulator.load(take_dir / "manipulator.json")
    if fit is None or man.markers is None:
        raise InputError("error_budget: expected a marker (eq. (7)) take")
    gb = np.asarray(truth["mocap_base_pose"], dtype=float)
    pw = np.asarray(truth["mocap_markers"], dtype=float)
    if gb.shape[0] != fit.q.shape[0]:
        raise InputError(
            f"error_budget: the truth has {gb.shape[0]} mocap frames, the fit {fit.q.shape[0]}"
        )
    opts = {"bound": man.strain_bound, **(fit_options or {})}
    y_true = markers_in_rod_frame(gb, pw, None)
    oracle = fit_strains(y_true, man.rod, man.markers, **opts)
    mo = read_motive(take_dir / "motive.csv", length_units=length_units)
    g_base = mo.rigid_body_poses(man.base_body)
    y_base = markers_in_rod_frame(g_base, pw, res.base_frame)
    based = fit_strains(y_base, man.rod, man.markers, **opts)
    mp = np.asarray(truth["mocap_pcas"], dtype=float)
    if sigma is None:
        sigma = _marker_sigma(truth)
    crb_f = fit.crb_std(sigma)
    crb = np.nanmedian(crb_f, axis=0)
    n = len(mp)
    ok = np.ones(n, dtype=bool)
    for q in (fit.q, oracle.q, based.q):
        ok &= np.all(np.isfinite(q.reshape(n, -1)), axis=1)
    e_tot, e_mod = fit.q[ok] - mp[ok], oracle.q[ok] - mp[ok]
    e_base, e_noi = based.q[ok] - oracle.q[ok], fit.q[ok] - based.q[ok]
    other = np.any(np.abs(e_noi) > basin_sigmas * crb_f[ok], axis=(1, 2))
    # the bound the noise part should meet, on every bound_stride-th frame
    sub = np.flatnonzero(ok)[::bound_stride]
    crb_s, sand_s = noise_bound(man.rod, man.markers, based.q[sub], y_base[sub], sigma)
    b_crb = np.sqrt(np.nanmean(crb_s**2, axis=0))
    b_sand = np.sqrt(np.nanmean(sand_s**2, axis=0))

    def rms(e):
        return np.sqrt(np.mean(e**2, axis=0)) if len(e) else np.full(e.shape[1:], np.nan)

    r_tot, r_mod, r_base, r_noi = rms(e_tot), rms(e_mod), rms(e_base), rms(e_noi)
    r_same = rms(e_noi[~other])
    rows = []
    for i in range(mp.shape[1]):
        for a, ax in enumerate(STRAIN_AXES):
            rows.append(
                {
                    "segment": i + 1,
                    "axis": ax,
                    "frames": int(ok.sum()),
                    "total_rms": float(r_tot[i, a]),
                    "model_rms": float(r_mod[i, a]),
                    "base_rms": float(r_base[i, a]),
                    "noise_rms": float(r_noi[i, a]),
                    "noise_rms_same_basin": float(r_same[i, a]),
                    "crb_median": float(crb[i, a]),
                    "crb_rms": float(b_crb[i, a]),
                    "sandwich_rms": float(b_sand[i, a]),
                    "other_basin": int(other.sum()),
                    "total_over": int(np.sum(np.abs(e_tot[:, i, a]) > outlier)),
                    "model_over": int(np.sum(np.abs(e_mod[:, i, a]) > outlier)),
                }
            )
    return pd.DataFrame(rows)


def _layout_take(
    folder: Any, layout: str, program: str, seconds: float, seed: int, device_seed: int
) -> tuple[ProcessedTake, Any]:
    """Simulate a three-segment take with the marker layout ``layout`` into ``folder`` and
    process it (forced: a poor layout's clock correlation is reported, not refused);
    returns the processed take and its truth."""
    import warnings

    from hallnb.data.takes import process_take
    from hallnb.rig.sim import load_truth, make_device, simulate_take, write_take

    dev = make_device(3, device_seed, marker_layout=layout)
    write_take(simulate_take(dev, program, seconds, seed), folder)
    truth = load_truth(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HallnbWarning)
        res = process_take(folder, force=True)
    return res, truth


def layout_study(
    layouts: list[str] | None = None,
    *,
    program: str = "train",
    seconds: float = 60.0,
    seeds: tuple[int, ...] = (6,),
    device_seed: int = 0,
    workdir: str | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """:func:`error_budget` and :func:`clock_error` on simulated three-segment takes, one
    per marker layout of :data:`hallnb.kernels.manipulator.MARKER_LAYOUTS` (default: all) and
    take seed: the same device, motion and noise, only the markers move.

    One row per (layout, seed, segment, axis) with the budget's columns, ``clock_max_ms``,
    ``clock_correlation`` (:attr:`~hallnb.data.clock.ClockMap.correlation`; the poor
    layouts fall below the threshold of :func:`~hallnb.data.takes.process_take`, which is
    forced here) and ``ill_conditioned`` / ``at_bound`` (frames the fit left without a
    strain).
    """
    import tempfile
    from pathlib import Path

    from hallnb._progress import progress as tqdm
    from hallnb.kernels.manipulator import MARKER_LAYOUTS

    names = list(MARKER_LAYOUTS) if layouts is None else list(layouts)
    bad = [n for n in names if n not in MARKER_LAYOUTS]
    if bad:
        raise InputError(f"layout_study: unknown layouts {bad}; offered: {sorted(MARKER_LAYOUTS)}")
    rows = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        jobs = [(n, s) for n in names for s in seeds]
        for name, seed in tqdm(jobs, desc="layouts", disable=not progress):
            folder = Path(tmp) / f"{name}_{seed}"
            res, truth = _layout_take(folder, name, program, seconds, seed, device_seed)
            bud = error_budget(res, truth, folder)
            bud.insert(0, "seed", seed)
            bud.insert(0, "layout", name)
            bud["clock_max_ms"] = clock_error(res.clock, truth)["error_max_ms"]
            bud["clock_correlation"] = res.clock.correlation
            bud["ill_conditioned"] = res.fit.counts["ill_conditioned"]
            bud["at_bound"] = res.fit.counts["at_bound"]
            rows.append(bud)
    return pd.concat(rows, ignore_index=True)


def smoothing_errors(
    res: ProcessedTake, truth: Any, take_dir: Any, *, threshold: float = 5.0
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The ground truth of a marker take, per-frame and smoothed, against the true PCAS
    strains (``mocap_pcas``, every mocap frame).

    Methods: ``per-frame`` (eq. (7) frame by frame, as the paper: ``res.fit``),
    ``smoothed`` (``res.smoothed``), ``smoothed, unflagged`` (its frames with
    ``label_status`` ok or bridged) and ``noiseless per-frame`` (eq. (7) on the noiseless
    markers in the true base frame: the PCAS model error, which no motion prior can
    remove). ``res`` must come from :func:`hallnb.data.takes.process_take` with the
    default ``ground_truth="smoothed"``.

    Returns
    -------
    summary : DataFrame
        One row per method: ``frames`` (with a strain), ``over`` (share of them with some
        strain more than ``threshold`` rad/m off), ``max_abs`` (rad/m), ``flagged`` (share
        of the take's frames whose label is flagged, smoothed only).
    detail : DataFrame
        One row per method, segment and axis: ``rms``, ``max_abs``, ``over`` and, for the
        smoothed labels, ``coverage`` (share of frames whose error is within the stated
        standard deviation) and ``sd_median``.
    """
    from pathlib import Path

    from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_OK

    sm = res.smoothed
    if res.fit is None or sm is None:
        raise InputError("smoothing_errors: expected a marker take processed with smoothing")
    man = Manipulator.load(Path(take_dir) / "manipulator.json")
    mp = np.asarray(truth["mocap_pcas"], dtype=float)
    gb = np.asarray(truth["mocap_base_pose"], dtype=float)
    pw = np.asarray(truth["mocap_markers"], dtype=float)
    oracle = fit_strains(markers_in_rod_frame(gb, pw, None), man.rod, man.markers,
                         bound=man.strain_bound)  # fmt: skip
    ok_lab = (sm.status == LABEL_OK) | (sm.status == LABEL_BRIDGED)
    methods = {
        "per-frame": (res.fit.q, None),
        "smoothed": (sm.q, sm.sd),
        "smoothed, unflagged": (np.where(ok_lab[:, None, None], sm.q, np.nan), sm.sd),
        "noiseless per-frame": (oracle.q, None),
    }
    n = len(mp)
    summary, detail = [], []
    for name, (q, sd) in methods.items():
        e = q - mp
        have = np.all(np.isfinite(e.reshape(n, -1)), axis=1)
        eh = np.abs(e[have])
        over = np.any(eh > threshold, axis=(1, 2))
        summary.append(
            {
                "method": name,
                "frames": int(have.sum()),
                "over": float(np.mean(over)) if have.any() else np.nan,
                "max_abs": float(eh.max()) if have.any() else np.nan,
                "flagged": float(np.mean(~ok_lab)) if name == "smoothed" else np.nan,
            }
        )
        for i in range(mp.shape[1]):
            for a, ax in enumerate(STRAIN_AXES):
                ea = eh[:, i, a]
                row = {
                    "method": name,
                    "segment": i + 1,
                    "axis": ax,
                    "rms": float(np.sqrt(np.mean(ea**2))) if ea.size else np.nan,
                    "max_abs": float(ea.max()) if ea.size else np.nan,
                    "over": float(np.mean(ea > threshold)) if ea.size else np.nan,
                }
                if sd is not None:
                    s = sd[have][:, i, a]
                    row["coverage"] = float(np.mean(ea <= s)) if ea.size else np.nan
                    row["sd_median"] = float(np.median(s)) if ea.size else np.nan
                detail.append(row)
    return pd.DataFrame(summary), pd.DataFrame(detail)


def smoothing_study(
    layouts: tuple[str, ...] = ("tip-weighted", "two-distal"),
    *,
    program: str = "train",
    seconds: float = 60.0,
    seed: int = 6,
    device_seed: int = 0,
    workdir: str | None = None,
    progress: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """:func:`smoothing_errors` on simulated three-segment takes, one per marker layout:
    the same device, motion and noise, only the markers move.

    Returns the summary and detail tables (column ``layout`` first) and, per layout, the
    processed take and its truth (``{layout: (ProcessedTake, truth, folder)}``, for
    :func:`plot_smoothing`; the folders are kept in ``workdir`` when given).
    """
    import tempfile
    from pathlib import Path

    from hallnb._progress import progress as tqdm
    from hallnb.kernels.manipulator import MARKER_LAYOUTS

    bad = [n for n in layouts if n not in MARKER_LAYOUTS]
    if bad:
        raise InputError(
            f"smoothing_study: unknown layouts {bad}; offered: {sorted(MARKER_LAYOUTS)}"
        )
    tmp = tempfile.mkdtemp(dir=workdir) if workdir is not None else None
    ctx = tempfile.TemporaryDirectory() if tmp is None else None
    base = Path(tmp if tmp is not None else ctx.name)  # type: ignore[union-attr]
    summaries, details, kept = [], [], {}
    try:
        for name in tqdm(list(layouts), desc="layouts", disable=not progress):
            folder = base / f"smoothing_{name}_{seed}"
            res, truth = _layout_take(folder, name, program, seconds, seed, device_seed)
            summ, det = smoothing_errors(res, truth, folder)
            summ.insert(0, "layout", name)
            det.insert(0, "layout", name)
            summaries.append(summ)
            details.append(det)
            kept[name] = (res, truth, folder)
    finally:
        if ctx is not None:
            ctx.cleanup()
    return pd.concat(summaries, ignore_index=True), pd.concat(details, ignore_index=True), kept


def marker_residuals(fit: MarkerFit, names: list[str] | None = None) -> pd.DataFrame:
    """Distance of each measured marker from the fitted model (eq. (7)), per marker:
    mean, RMS, 95th percentile and maximum (mm) over the fitted frames."""
    r = 1e3 * np.asarray(fit.residual)
    names = names or [f"M{i + 1}" for i in range(r.shape[1])]
    rows = []
    for i, nm in enumerate(names):
        v = r[:, i][np.isfinite(r[:, i])]
        rows.append(
            {
                "marker": nm,
                "frames": int(v.size),
                "mean_mm": float(v.mean()) if v.size else np.nan,
                "rms_mm": float(np.sqrt(np.mean(v**2))) if v.size else np.nan,
                "p95_mm": float(np.percentile(v, 95)) if v.size else np.nan,
                "max_mm": float(v.max()) if v.size else np.nan,
            }
        )
    return pd.DataFrame(rows)


# notebook 03: the tables and results of its processed takes


@dataclass(frozen=True)
class GroundTruthTake:
    """One processed take of notebook 03.

    Attributes
    ----------
    name : str
        The take folder's name.
    segments : int
        The manipulator's segments.
    program : str
        The simulator's program (``"train"``, a test program) or ``"take"`` (a take by name).
    folder : Path
        The take folder (``manipulator.json``, ``motive.csv``; ``truth.npz`` when simulated).
    result : ProcessedTake
        :func:`hallnb.data.takes.process_rig_takes`' result for it.
    """

    name: str
    segments: int
    program: str
    folder: Path
    result: ProcessedTake


def _truth_of(take: GroundTruthTake) -> Any | None:
    """The simulator's truth of a take, or ``None`` for a take without one (a real rig's)."""
    from hallnb.rig.sim import load_truth

    return load_truth(take.folder) if (take.folder / "truth.npz").exists() else None


def conditioning_summary(cond: pd.DataFrame) -> pd.DataFrame:
    """Per marker layout, the conditioning of eq. (7) in one row.

    Parameters
    ----------
    cond : pandas.DataFrame
        :func:`hallnb.data.markerfit.conditioning_table`: per layout, segment and axis.

    Returns
    -------
    pandas.DataFrame
        Index ``layout``; ``sigma_min_median`` and ``sigma_min_straight`` (the smallest
        singular value of the marker Jacobian, m per rad/m: median over random strains and
        at the straight rod), ``crb_median_worst`` and ``crb_straight_worst`` (the largest
        Cramér-Rao bound over segments and axes, rad/m) and ``well_posed``.
    """
    return cond.groupby("layout").agg(
        sigma_min_median=("sigma_min_median_m_per_rad_per_m", "first"),
        sigma_min_straight=("sigma_min_straight_m_per_rad_per_m", "first"),
        crb_median_worst=("crb_std_median_rad_per_m", "max"),
        crb_straight_worst=("crb_std_straight_rad_per_m", "max"),
        well_posed=("well_posed", "first"),
    )


def layout_summary(study: pd.DataFrame) -> pd.DataFrame:
    """:func:`layout_study` per layout and segment: the error budget averaged over seeds.

    Parameters
    ----------
    study : pandas.DataFrame
        :func:`layout_study`.

    Returns
    -------
    pandas.DataFrame
        Index ``(layout, segment)``; the means over seeds and axes of ``total_rms``,
        ``model_rms``, ``noise_rms`` and ``crb_median`` (rad/m), the most frames more than
        10 rad/m off (``frames_over_10``), and ``clock_max_ms``, ``at_bound``,
        ``ill_conditioned`` of the first seed.
    """
    return study.groupby(["layout", "segment"]).agg(
        total_rms=("total_rms", "mean"),
        model_rms=("model_rms", "mean"),
        noise_rms=("noise_rms", "mean"),
        crb_median=("crb_median", "mean"),
        frames_over_10=("total_over", "max"),
        clock_max_ms=("clock_max_ms", "first"),
        at_bound=("at_bound", "first"),
        ill_conditioned=("ill_conditioned", "first"),
    )


def smoothing_rms_table(detail: pd.DataFrame) -> pd.DataFrame:
    """The RMS error (rad/m) of :func:`smoothing_study`'s detail, one column per method.

    Parameters
    ----------
    detail : pandas.DataFrame
        The detail table of :func:`smoothing_study`.

    Returns
    -------
    pandas.DataFrame
        Index ``(layout, segment, axis)``, columns the methods, in the order they come.
    """
    return detail.pivot_table(
        index=["layout", "segment", "axis"], columns="method", values="rms", sort=False
    )


def smoothing_coverage_table(detail: pd.DataFrame) -> pd.DataFrame:
    """The 1-sigma coverage of the smoothed labels' stated standard deviation.

    Parameters
    ----------
    detail : pandas.DataFrame
        The detail table of :func:`smoothing_study`.

    Returns
    -------
    pandas.DataFrame
        Index ``(layout, segment)``, one column per strain axis: the share of frames whose
        error is within the stated standard deviation.
    """
    return detail[detail["method"] == "smoothed"].pivot_table(
        index=["layout", "segment"], columns="axis", values="coverage", sort=False
    )


def alignment_table(takes: Mapping[str, GroundTruthTake]) -> pd.DataFrame:
    """The clock map of each take (the table ``03_alignment``), against the true one where
    the take is simulated.

    Parameters
    ----------
    takes : mapping of str to GroundTruthTake
        Take name -> processed take.

    Returns
    -------
    pandas.DataFrame
        One row per take: ``take``, ``segments``, ``program``, ``seconds`` (mocap frames at
        100 Hz), ``first_line_motive_s``, ``drift_ppm``, ``drift_source``,
        ``window_lag_rms_ms``, ``process_s``, ``reference_frames``; with a truth also the
        further columns of :func:`clock_error` (``first_line_motive_true_s``,
        ``drift_true_ppm``, ``error_max_ms``, ``error_mean_ms``, ``error_rms_ms``).
    """
    rows = []
    for name, take in takes.items():
        res = take.result
        row = {
            "take": name,
            "segments": take.segments,
            "program": take.program,
            "seconds": res.counts["mocap_frames"] / 100,
            "first_line_motive_s": res.clock.first_line_mocap_s,
            "drift_ppm": 1e6 * res.clock.drift,
            "drift_source": res.clock.drift_source,
            "window_lag_rms_ms": 1e3 * res.clock.residual_s,
            "process_s": res.counts["process_s"],
            "reference_frames": res.counts["reference_frames"],
        }
        tr = _truth_of(take)
        if tr is not None:
            row.update({k: v for k, v in clock_error(res.clock, tr).items() if k not in row})
        rows.append(row)
    return pd.DataFrame(rows)


def alignment_figure(take: GroundTruthTake) -> Any:
    """:func:`plot_alignment` of a take's clock map, with the true map where simulated.

    Parameters
    ----------
    take : GroundTruthTake

    Returns
    -------
    matplotlib.figure.Figure
        Titled with the take's name.
    """
    return plot_alignment(take.result.clock, _truth_of(take), title=take.name)


def strain_figures(take: GroundTruthTake, seconds: float = 20.0) -> tuple[Any, Any] | None:
    """The ground truth of a simulated take against the true strains: over its first
    ``seconds`` (:func:`plot_strain_truth`) and the error over the whole take
    (:func:`plot_strain_error_over_take`).

    Parameters
    ----------
    take : GroundTruthTake
    seconds : float
        The stretch of the first figure (s).

    Returns
    -------
    (Figure, Figure) or None
        ``None`` for a take without truth.
    """
    tr = _truth_of(take)
    if tr is None:
        return None
    return (
        plot_strain_truth(take.result, tr, seconds=seconds, title=take.name),
        plot_strain_error_over_take(take.result, tr, title=take.name),
    )


def marker_residual_table(takes: Mapping[str, GroundTruthTake]) -> pd.DataFrame:
    """:func:`marker_residuals` of every marker (eq. (7)) take, one under the other.

    Parameters
    ----------
    takes : mapping of str to GroundTruthTake

    Returns
    -------
    pandas.DataFrame
        Column ``take`` first, then :func:`marker_residuals`' (mm), markers named as in the
        take's ``manipulator.json``; empty without marker takes.
    """
    tables = []
    for name, take in takes.items():
        if take.result.fit is not None:
            man = Manipulator.load(take.folder / "manipulator.json")
            r = marker_residuals(take.result.fit, list(man.markers.names))
            r.insert(0, "take", name)
            tables.append(r)
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()


def fit_counts_table(takes: Mapping[str, GroundTruthTake]) -> pd.DataFrame:
    """The eq. (7) fit's counts (``fit_*`` of the processed take's counts) per marker take.

    Parameters
    ----------
    takes : mapping of str to GroundTruthTake

    Returns
    -------
    pandas.DataFrame
        Index ``take``, one column per count; empty without marker takes.
    """
    rows = {
        name: {k: v for k, v in take.result.counts.items() if k.startswith("fit_")}
        for name, take in takes.items()
        if take.result.fit is not None
    }
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis("take")


def crb_table(checks: Mapping[str, Any]) -> pd.DataFrame:
    """The median Cramér-Rao bound (rad/m) of eq. (7) per segment and axis, per layout check.

    Parameters
    ----------
    checks : mapping of str to LayoutCheck
        Name (a take, a rig) -> :func:`hallnb.data.markerfit.check_marker_layout`.

    Returns
    -------
    pandas.DataFrame
        Index ``(name, segment)``, one column per strain axis; empty without checks.
    """
    tables = {
        name: c.table.pivot(index="segment", columns="axis", values="crb_std_median_rad_per_m")
        for name, c in checks.items()
    }
    return pd.concat(tables, names=["check", "segment"]) if tables else pd.DataFrame()


def truth_comparison_table(takes: Mapping[str, GroundTruthTake]) -> pd.DataFrame:
    """:func:`truth_comparison` of every simulated take, one under the other (the table
    ``03_truth_comparison``).

    Parameters
    ----------
    takes : mapping of str to GroundTruthTake

    Returns
    -------
    pandas.DataFrame
        Column ``take`` first, then :func:`truth_comparison`'s (rad/m); empty without truth.
    """
    tables = []
    for name, take in takes.items():
        tr = _truth_of(take)
        if tr is None:
            continue
        c = truth_comparison(take.result, tr)
        c.insert(0, "take", name)
        tables.append(c)
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()


def error_budget_table(takes: Mapping[str, GroundTruthTake]) -> pd.DataFrame:
    """:func:`error_budget` of every simulated marker take, one under the other (the table
    ``03_error_budget``).

    Parameters
    ----------
    takes : mapping of str to GroundTruthTake

    Returns
    -------
    pandas.DataFrame
        Column ``take`` first, then :func:`error_budget`'s (rad/m); empty without such takes.
    """
    tables = []
    for name, take in takes.items():
        tr = _truth_of(take)
        if tr is None or take.result.fit is None:
            continue
        b = error_budget(take.result, tr, take.folder)
        b.insert(0, "take", name)
        tables.append(b)
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()


def ground_truth_results(
    takes: Mapping[str, GroundTruthTake],
    alignment: pd.DataFrame,
    truth_cmp: pd.DataFrame,
    conditioning: pd.DataFrame,
    study: pd.DataFrame,
    smooth_summary: pd.DataFrame,
    smooth_detail: pd.DataFrame,
    layout_checks: Mapping[str, Any],
) -> dict[str, Any]:
    """The results of notebook 03 on simulated takes (``results_03_ground_truth.json``).

    Parameters
    ----------
    takes : mapping of str to GroundTruthTake
    alignment : pandas.DataFrame
        :func:`alignment_table`.
    truth_cmp : pandas.DataFrame
        :func:`truth_comparison_table`.
    conditioning : pandas.DataFrame
        :func:`conditioning_summary`.
    study : pandas.DataFrame
        :func:`layout_study`.
    smooth_summary, smooth_detail : pandas.DataFrame
        :func:`smoothing_study`'s tables.
    layout_checks : mapping of str to LayoutCheck
        Take name -> :func:`hallnb.data.markerfit.check_marker_layout` of its manipulator.

    Returns
    -------
    dict
        ``one_segment`` / ``three_segments`` -> program -> ``process_s``, ``valid_samples``,
        ``samples``, ``clock_error_max_ms`` (ms), ``gt_error_rms_vs_pcas`` and
        ``crb_median`` (rad/m, per segment and axis); ``marker_layout``,
        ``conditioning_default_well_posed``, ``layout_study_total_rms`` (rad/m per layout),
        ``smoothing`` (share of frames more than 5 rad/m off, flagged share, 1-sigma
        coverage) and ``marker_layout_check``.
    """
    from hallnb.kernels.manipulator import DEFAULT_MARKER_LAYOUT

    out: dict[str, Any] = {}
    for name, take in takes.items():
        res = take.result
        entry = out.setdefault("one_segment" if take.segments == 1 else "three_segments", {})
        a = alignment[alignment["take"] == name].iloc[0]
        item = {
            "process_s": float(res.counts["process_s"]),
            "valid_samples": int(res.counts["valid_samples"]),
            "samples": int(res.counts["sensor_samples"]),
        }
        if "error_max_ms" in a:
            item["clock_error_max_ms"] = float(a["error_max_ms"])
        if len(truth_cmp) and name in set(truth_cmp["take"]):
            c = truth_cmp[truth_cmp["take"] == name]
            item["gt_error_rms_vs_pcas"] = {
                "ours": c["rms_vs_pcas"].tolist(),
                "unit": "rad/m",
                "labels": [f"s{s} {ax}" for s, ax in zip(c["segment"], c["axis"])],
            }
            if "crb_median" in c:
                item["crb_median"] = {"ours": c["crb_median"].tolist(), "unit": "rad/m"}
        entry[take.program] = item
    out["marker_layout"] = DEFAULT_MARKER_LAYOUT
    out["conditioning_default_well_posed"] = bool(
        conditioning.loc[DEFAULT_MARKER_LAYOUT, "well_posed"]
    )
    out["layout_study_total_rms"] = {
        lay: [float(v) for v in g["total_rms"]] for lay, g in study.groupby("layout")
    }
    smoothed = smooth_detail[smooth_detail["method"] == "smoothed"]
    out["smoothing"] = {
        "source": "simulated three-segment takes, one per layout (smoothing_study)",
        "over_5_rad_per_m": {
            f"{r.layout} / {r.method}": float(r.over) for r in smooth_summary.itertuples()
        },
        "flagged": {
            r.layout: float(r.flagged)
            for r in smooth_summary.itertuples()
            if r.method == "smoothed"
        },
        "coverage_1_sigma": {
            lay: [float(v) for v in g["coverage"]] for lay, g in smoothed.groupby("layout")
        },
    }
    out["marker_layout_check"] = {take: c.results() for take, c in layout_checks.items()}
    return out


def rig_results(
    rig_table: pd.DataFrame, layout_checks: Mapping[str, Any], data_dir: Any
) -> dict[str, Any]:
    """The results of notebook 03 on your rigs (``results_03_ground_truth.json``).

    Parameters
    ----------
    rig_table : pandas.DataFrame
        One row per take: ``rig``, ``take``, ``samples``, ``valid_samples``, ``drift_ppm``
        (the table ``03_rig_takes``).
    layout_checks : mapping of str to LayoutCheck
        Rig name -> :func:`hallnb.data.markerfit.check_marker_layout` of its manipulator.
    data_dir : str or Path
        The folder of the rigs.

    Returns
    -------
    dict
        ``source``, ``rigs`` (rig -> take -> ``samples``, ``valid_samples``, ``drift_ppm``)
        and ``marker_layout_check`` (rig -> :meth:`LayoutCheck.results`).
    """
    rigs: dict[str, dict[str, Any]] = {}
    for row in rig_table.to_dict("records"):
        rigs.setdefault(row["rig"], {})[row["take"]] = {
            k: row[k] for k in ("samples", "valid_samples", "drift_ppm")
        }
    return {
        "source": f"your takes in {data_dir}",
        "rigs": rigs,
        "marker_layout_check": {rig: c.results() for rig, c in layout_checks.items()},
    }
