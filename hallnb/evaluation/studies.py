"""Studies that need the simulator itself (notebook 08): which marker layout, which ground truth.

Evaluation code (ARCHITECTURE.md): these simulate their own three-segment takes (the same
device, motion and noise, only the markers move) and score them against the truth, so
they run where the simulator does, never on a lab's data folder:

- :func:`layout_study`: the error budget (:func:`hallnb.evaluation.groundtruth.error_budget`)
  and the clock map's error per marker layout;
- :func:`smoothing_study` / :func:`smoothing_errors`: the smoothed ground truth
  (:func:`hallnb.data.smoother.smooth_strains`) beside the per-frame eq. (7) fit and the
  per-frame fit of the noiseless markers (the PCAS model error alone), per layout;
- :func:`conditioning_summary`, :func:`layout_summary`, :func:`smoothing_rms_table`,
  :func:`smoothing_coverage_table`, :func:`study_results`: their tables and numbers.
"""

from __future__ import annotations

import contextlib
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.baseframe import markers_in_rod_frame
from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_OK, fit_strains
from hallnb.data.tables import tagged
from hallnb.data.takes import ProcessedTake, process_take
from hallnb.errors import HallnbWarning, InputError
from hallnb.evaluation.groundtruth import clock_error, error_budget
from hallnb.evaluation.truth import axis_table, column_mean
from hallnb.kernels.manipulator import DEFAULT_MARKER_LAYOUT, MARKER_LAYOUTS, Manipulator
from hallnb.progress import progress as tqdm
from hallnb.rig.sim import Truth, make_device, read_truth, simulate_take, write_take


def _layout_take(
    folder: Any, layout: str, program: str, seconds: float, seed: int, device_seed: int
) -> tuple[ProcessedTake, Truth]:
    """Simulate a three-segment take with the marker layout ``layout`` into ``folder`` and
    process it (forced: a poor layout's clock correlation is reported, not refused);
    returns the processed take and its truth."""
    dev = make_device(3, device_seed, marker_layout=layout)
    write_take(simulate_take(dev, program, seconds, seed), folder)
    truth = read_truth(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HallnbWarning)
        res = process_take(folder, force=True)
    return res, truth


def _checked_layouts(layouts: Any, where: str) -> list[str]:
    """The marker layouts named, each one of :data:`~hallnb.kernels.manipulator.MARKER_LAYOUTS`."""
    bad = [n for n in layouts if n not in MARKER_LAYOUTS]
    if bad:
        raise InputError(f"{where}: unknown layouts {bad}; offered: {sorted(MARKER_LAYOUTS)}")
    return list(layouts)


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
    names = list(MARKER_LAYOUTS) if layouts is None else _checked_layouts(layouts, "layout_study")
    rows = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        jobs = [(n, s) for n in names for s in seeds]
        for name, seed in tqdm(jobs, desc="layouts", disable=not progress):
            folder = Path(tmp) / f"{name}_{seed}"
            res, truth = _layout_take(folder, name, program, seconds, seed, device_seed)
            bud = tagged(error_budget(res, truth, folder), layout=name, seed=seed)
            bud["clock_max_ms"] = clock_error(res.clock, truth)["error_max_ms"]
            bud["clock_correlation"] = res.clock.correlation
            bud["ill_conditioned"] = res.fit.counts["ill_conditioned"]
            bud["at_bound"] = res.fit.counts["at_bound"]
            rows.append(bud)
    return pd.concat(rows, ignore_index=True)


def smoothing_errors(
    res: ProcessedTake, truth: Truth, take_dir: Any, *, threshold: float = 5.0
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
        columns: dict[str, Any] = {"rms": np.nan, "max_abs": np.nan, "over": np.nan}
        if have.any():
            columns = {
                "rms": np.sqrt(column_mean(eh**2)),
                "max_abs": eh.max(axis=0),
                "over": column_mean(eh > threshold),
            }
        if sd is not None:
            s = sd[have]
            columns["coverage"] = column_mean(eh <= s) if have.any() else np.nan
            columns["sd_median"] = np.median(s, axis=0) if have.any() else np.nan
        detail.append(tagged(axis_table(mp.shape[1], **columns), method=name))
    return pd.DataFrame(summary), pd.concat(detail, ignore_index=True)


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
    _checked_layouts(layouts, "smoothing_study")
    summaries, details, kept = [], [], {}
    kept_dir = None if workdir is None else contextlib.nullcontext(tempfile.mkdtemp(dir=workdir))
    with kept_dir or tempfile.TemporaryDirectory() as tmp:
        for name in tqdm(list(layouts), desc="layouts", disable=not progress):
            folder = Path(tmp) / f"smoothing_{name}_{seed}"
            res, truth = _layout_take(folder, name, program, seconds, seed, device_seed)
            summ, det = smoothing_errors(res, truth, folder)
            summaries.append(tagged(summ, layout=name))
            details.append(tagged(det, layout=name))
            kept[name] = (res, truth, folder)
    return pd.concat(summaries, ignore_index=True), pd.concat(details, ignore_index=True), kept


def conditioning_summary(cond: pd.DataFrame) -> pd.DataFrame:
    """Per marker layout, the conditioning of eq. (7) in one row.

    Parameters
    ----------
    cond : pandas.DataFrame
        :func:`hallnb.data.layout.conditioning_table`: per layout, segment and axis.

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


def study_results(
    conditioning: pd.DataFrame,
    study: pd.DataFrame,
    smooth_summary: pd.DataFrame,
    smooth_detail: pd.DataFrame,
) -> dict[str, Any]:
    """What notebook 08 records.

    Parameters
    ----------
    conditioning : pandas.DataFrame
        :func:`conditioning_summary`.
    study : pandas.DataFrame
        :func:`layout_study`.
    smooth_summary, smooth_detail : pandas.DataFrame
        :func:`smoothing_study`'s tables.

    Returns
    -------
    dict
        ``marker_layout`` (the default), ``conditioning_default_well_posed``,
        ``layout_study_total_rms`` (rad/m per layout), ``smoothing`` (share of frames more
        than 5 rad/m off, flagged share, 1-sigma coverage).
    """
    smoothed = smooth_detail[smooth_detail["method"] == "smoothed"]
    return {
        "marker_layout": DEFAULT_MARKER_LAYOUT,
        "conditioning_default_well_posed": bool(
            conditioning.loc[DEFAULT_MARKER_LAYOUT, "well_posed"]
        ),
        "layout_study_total_rms": {
            lay: [float(v) for v in g["total_rms"]] for lay, g in study.groupby("layout")
        },
        "smoothing": {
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
        },
    }
