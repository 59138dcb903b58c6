"""How good is the ground truth of a simulated take? Clock map and strains against the truth.

Evaluation only (ARCHITECTURE.md): the only readers of ``truth.npz``; the ground-truth
stage itself (:mod:`hallnb.data`) never reads it. Notebook 03's section "against the
simulator's truth" runs these on the takes of its data folder that have a truth file:

- :func:`sample_time_clock_map` / :func:`clock_error`: the board-to-mocap map that the truth
  implies (board stamp -> mocap time at which the field was sampled) and the error of an
  estimated :class:`~hallnb.data.clock.ClockMap` against it;
- :func:`truth_comparison`: per segment and axis, the error of the processed table's
  strains against the true segment strains (``sensor_pcas``: eq. (6) on each segment's
  true end-to-end pose; ``sensor_u``: the segment-mean strain), beside the Cramér-Rao
  bound of the marker fit for the take's marker noise;
- :func:`error_budget`: the error of the eq. (7) strains split into its causes: the PCAS
  model error (the same fit on the noiseless markers), the base frame (Base body noise,
  calibration) and the marker noise, beside the Cramér-Rao bound;
- :func:`truth_takes` and the tables over a data folder: :func:`clock_table`,
  :func:`truth_comparison_table`, :func:`error_budget_table`, :func:`truth_results`.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.baseframe import markers_in_rod_frame
from hallnb.data.clock import ClockMap
from hallnb.data.folder import Rig, Take
from hallnb.data.markerfit import MarkerFit, fit_strains
from hallnb.data.tables import table_strains, tagged
from hallnb.data.takes import ProcessedTake
from hallnb.errors import InputError
from hallnb.evaluation.truth import (
    NO_TRUTH,
    axis_table,
    column_mean,
    stacked,
    truth_of,
    truth_rows,
)
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.sim import Truth


def sample_time_clock_map(truth: Truth) -> ClockMap:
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


def clock_error(clock: ClockMap, truth: Truth) -> dict[str, Any]:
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


def _marker_sigma(truth: Truth) -> float:
    """RMS of the take's per-marker noise (m, per coordinate)."""
    return float(np.sqrt(np.mean(np.asarray(truth["mocap_marker_noise"]) ** 2)))


def truth_comparison(
    res: ProcessedTake, truth: Truth, *, sigma: float | None = None
) -> pd.DataFrame:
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
    rows_i = truth_rows(truth, table["t"].to_numpy(float))
    q = table_strains(table)
    have = (rows_i >= 0) & np.all(np.isfinite(q.reshape(len(q), -1)), axis=1)
    ep = q[have] - np.asarray(truth["sensor_pcas"])[rows_i[have]]
    eu = q[have] - np.asarray(truth["sensor_u"])[rows_i[have]]
    columns = {
        "samples": int(have.sum()),
        "rms_vs_pcas": np.sqrt(column_mean(ep**2)),
        "mean_abs_vs_pcas": column_mean(np.abs(ep)),
        "max_abs_vs_pcas": np.max(np.abs(ep), axis=0),
        "bias_vs_pcas": column_mean(ep),
        "rms_vs_mean_strain": np.sqrt(column_mean(eu**2)),
        "mean_abs_vs_mean_strain": column_mean(np.abs(eu)),
    }
    fit: MarkerFit | None = res.fit
    if fit is not None:
        mp = np.asarray(truth["mocap_pcas"])
        okf = np.all(np.isfinite(fit.q.reshape(len(fit.q), -1)), axis=1)
        columns["fit_rms_vs_pcas_mocap"] = np.sqrt(np.mean((fit.q[okf] - mp[okf]) ** 2, axis=0))
        sigma = _marker_sigma(truth) if sigma is None else sigma
        columns["crb_median"] = np.nanmedian(fit.crb_std(sigma), axis=0)
    return axis_table(q.shape[1], **columns)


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
    truth: Truth,
    take_dir: Any,
    *,
    sigma: float | None = None,
    fit_options: dict | None = None,
    outlier: float = 10.0,
    basin_sigmas: float = 5.0,
    bound_stride: int = 5,
    length_units: str | None = None,
    manipulator: Manipulator | None = None,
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
    folder (its ``motive.csv`` is read, and its ``manipulator.json`` unless ``manipulator``
    is given; ``length_units``: the unit of a ``motive.csv`` without a ``Length Units`` key,
    :func:`hallnb.data.mocap.read_motive`).
    """
    from pathlib import Path

    from hallnb.data.mocap import read_motive

    fit: MarkerFit | None = res.fit
    take_dir = Path(take_dir)
    man = manipulator or Manipulator.load(take_dir / "manipulator.json")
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
    sigma = _marker_sigma(truth) if sigma is None else sigma
    crb_f = fit.crb_std(sigma)
    fits = np.stack([fit.q, oracle.q, based.q])  # (3, n, N, 3)
    ok = np.all(np.isfinite(fits.reshape(3, len(mp), -1)), axis=(0, 2))
    e_tot, e_mod = fit.q[ok] - mp[ok], oracle.q[ok] - mp[ok]
    e_base, e_noi = based.q[ok] - oracle.q[ok], fit.q[ok] - based.q[ok]
    other = np.any(np.abs(e_noi) > basin_sigmas * crb_f[ok], axis=(1, 2))
    # the bound the noise part should meet, on every bound_stride-th frame
    sub = np.flatnonzero(ok)[::bound_stride]
    crb_s, sand_s = noise_bound(man.rod, man.markers, based.q[sub], y_base[sub], sigma)

    def rms(e):
        return np.sqrt(np.mean(e**2, axis=0)) if len(e) else np.full(e.shape[1:], np.nan)

    return axis_table(
        mp.shape[1],
        frames=int(ok.sum()),
        total_rms=rms(e_tot),
        model_rms=rms(e_mod),
        base_rms=rms(e_base),
        noise_rms=rms(e_noi),
        noise_rms_same_basin=rms(e_noi[~other]),
        crb_median=np.nanmedian(crb_f, axis=0),
        crb_rms=np.sqrt(np.nanmean(crb_s**2, axis=0)),
        sandwich_rms=np.sqrt(np.nanmean(sand_s**2, axis=0)),
        other_basin=int(other.sum()),
        total_over=np.sum(np.abs(e_tot) > outlier, axis=0),
        model_over=np.sum(np.abs(e_mod) > outlier, axis=0),
    )


def truth_takes(
    rigs: list[Rig], gt: dict[str, dict]
) -> Iterator[tuple[Rig, Take, ProcessedTake, Truth]]:
    """The processed takes of a data folder that have a truth file, with it.

    Prints one line when none has one.

    Parameters
    ----------
    rigs : list of Rig
    gt : dict
        Rig name -> take name -> :class:`hallnb.data.takes.ProcessedTake`.

    Yields
    ------
    (Rig, Take, ProcessedTake, hallnb.rig.sim.Truth)
    """
    found = False
    for rig in rigs:
        for take in rig.takes:
            res = gt.get(rig.name, {}).get(take.name)
            truth = None if res is None else truth_of(take)
            if res is not None and truth is not None:
                found = True
                yield rig, take, res, truth
    if not found:
        print(NO_TRUTH)


def clock_table(rigs: list[Rig], gt: dict[str, dict]) -> pd.DataFrame:
    """:func:`clock_error` of every take with a truth file (the table ``03_clock_vs_truth``).

    Parameters
    ----------
    rigs : list of Rig
    gt : dict
        :func:`hallnb.face.pipeline.ground_truth`.

    Returns
    -------
    pandas.DataFrame
        ``rig``, ``take``, then :func:`clock_error`'s columns.
    """
    return pd.DataFrame(
        [
            {"rig": r.name, "take": t.name, **clock_error(res.clock, tr)}
            for r, t, res, tr in truth_takes(rigs, gt)
        ]
    )


def truth_comparison_table(rigs: list[Rig], gt: dict[str, dict]) -> pd.DataFrame:
    """:func:`truth_comparison` of every take with a truth file, one under the other.

    Parameters
    ----------
    rigs : list of Rig
    gt : dict
        :func:`hallnb.face.pipeline.ground_truth`.

    Returns
    -------
    pandas.DataFrame
        ``rig``, ``take``, then :func:`truth_comparison`'s columns (rad/m).
    """
    return stacked(
        [
            tagged(truth_comparison(res, tr), rig=rig.name, take=take.name)
            for rig, take, res, tr in truth_takes(rigs, gt)
        ]
    )


def error_budget_table(rigs: list[Rig], gt: dict[str, dict]) -> pd.DataFrame:
    """:func:`error_budget` of every marker take with a truth file, one under the other.

    Parameters
    ----------
    rigs : list of Rig
    gt : dict
        :func:`hallnb.face.pipeline.ground_truth`.

    Returns
    -------
    pandas.DataFrame
        ``rig``, ``take``, then :func:`error_budget`'s columns (rad/m).
    """
    parts = []
    for rig, take, res, tr in truth_takes(rigs, gt):
        if res.fit is not None:
            b = error_budget(res, tr, take.path, manipulator=rig.manipulator)
            parts.append(tagged(b, rig=rig.name, take=take.name))
    return stacked(parts)


def truth_results(clock: pd.DataFrame, comparison: pd.DataFrame) -> dict[str, Any]:
    """What notebook 03 records against the truth, per rig and take.

    Parameters
    ----------
    clock : pandas.DataFrame
        :func:`clock_table`.
    comparison : pandas.DataFrame
        :func:`truth_comparison_table`.

    Returns
    -------
    dict
        ``vs_truth`` -> rig -> take -> ``clock_error_max_ms`` (ms), ``gt_error_rms_vs_pcas``
        and ``crb_median`` (rad/m, per segment and axis); ``{}`` without truth.
    """
    out: dict[str, Any] = {}
    for row in clock.to_dict("records"):
        out.setdefault(row["rig"], {})[row["take"]] = {"clock_error_max_ms": row["error_max_ms"]}
    for (rig, take), c in (
        comparison.groupby(["rig", "take"], sort=False) if len(comparison) else ()
    ):
        item = out.setdefault(rig, {}).setdefault(take, {})
        item["gt_error_rms_vs_pcas"] = {
            "ours": c["rms_vs_pcas"].tolist(),
            "unit": "rad/m",
            "labels": [f"s{s} {ax}" for s, ax in zip(c["segment"], c["axis"])],
        }
        if "crb_median" in c and c["crb_median"].notna().any():
            item["crb_median"] = {"ours": c["crb_median"].tolist(), "unit": "rad/m"}
    return {"vs_truth": out} if out else {}
