"""Notebook 05 against the simulator's truth: the reconstructed shape against the true one.

Evaluation code (ARCHITECTURE.md): the only readers of ``truth.npz``. On a simulated
take the true marker and tip positions at the instant each sample was measured, in the
true rod base frame, and the true strains are known (:func:`with_truth`); against them the
reconstruction's error separates the estimation error from the mocap and alignment error
(marker noise, base frame, clock map), which the tracked-against-true rows measure alone,
and the shape of the true strains against the true markers is the floor of the PCAS model
under the simulator's strain profile.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.baseframe import markers_in_rod_frame
from hallnb.data.folder import Rig
from hallnb.errors import InputError
from hallnb.evaluation.truth import NO_TRUTH, truth_of, truth_rows
from hallnb.rig.sim import Truth
from hallnb.shape.reconstruct import TakeShape, reconstruct


def _truth_at(truth: Truth, ev: TakeShape, where: Path) -> TakeShape:
    """``ev`` with the truth of its samples: true markers, tip and strains, clock error."""
    from hallnb.data.takes import resample

    idx = truth_rows(truth, ev.t)
    if np.any(idx < 0):
        raise InputError(f"{where}: truth.npz does not hold every sample of serial.log")
    t_meas = np.asarray(truth.sensor_t_meas)[idx]
    g_base = np.asarray(truth.sensor_base_pose)[idx]
    mt = np.asarray(truth.mocap_t)
    tip_w, _ = resample(t_meas, mt, np.asarray(truth.mocap_tip_pose)[:, :3, 3], max_gap=1.0)
    markers = None
    if ev.manipulator.markers is not None:
        mk_w, _ = resample(t_meas, mt, np.asarray(truth.mocap_markers), max_gap=1.0)
        markers = markers_in_rod_frame(g_base, mk_w, None)
    t_stamp = np.asarray(truth.sensor_t_stamp)[idx]
    return dataclasses.replace(
        ev,
        true_markers=markers,
        true_tip=markers_in_rod_frame(g_base, tip_w[:, None, :], None)[:, 0],
        q_true=np.asarray(truth.sensor_pcas)[idx],
        clock_error_s=float(np.mean(ev.t_mocap - t_stamp)),
    )


def with_truth(
    rigs: list[Rig], shapes: dict[tuple[str, str], TakeShape]
) -> dict[tuple[str, str], TakeShape]:
    """The reconstructed takes that have a truth file, with their truth; one line says
    so where none has one.

    Parameters
    ----------
    rigs : list of Rig
    shapes : dict
        :func:`hallnb.face.steps_05.reconstruct`.

    Returns
    -------
    dict
        ``(rig, take)`` -> :class:`hallnb.shape.reconstruct.TakeShape` with ``true_*``.
    """
    takes = {(r.name, t.name): t for r in rigs for t in r.takes}
    out = {}
    for key, ev in shapes.items():
        truth = truth_of(takes[key])
        if truth is not None:
            out[key] = _truth_at(truth, ev, takes[key].path)
    if not out:
        print(NO_TRUTH)
    return out


def tip_truth_table(shapes: dict[tuple[str, str], TakeShape]) -> pd.DataFrame:
    """The tip error of every one-segment take with a truth, two more ways.

    Parameters
    ----------
    shapes : dict
        :func:`with_truth`.

    Returns
    -------
    pandas.DataFrame
        Index ``(rig, take, against)``: ``vs truth`` (the reconstruction against the true
        tip: the estimation error alone) and ``tracked vs truth`` (the tracked tip against
        the true one: mocap, base frame and clock), with
        :func:`hallnb.shape.reconstruct.tip_error_summary`'s ``ours`` as columns (mm, %).
    """
    from hallnb.shape.reconstruct import tip_error_summary

    rows = {}
    for (rig, take), ev in shapes.items():
        if ev.tracked_tip is None or ev.true_tip is None:
            continue
        L = ev.manipulator.rod.total_length
        rows[rig, take, "vs truth"] = tip_error_summary(ev.shape.tip, ev.true_tip, L)["ours"]
        ok = np.all(np.isfinite(ev.tracked_tip), axis=1)
        tt = np.where(ok[:, None], ev.true_tip, np.nan)
        tracked = tip_error_summary(np.nan_to_num(ev.tracked_tip), tt, L)["ours"]
        rows[rig, take, "tracked vs truth"] = tracked
    return pd.DataFrame(rows).T.rename_axis(["rig", "take", "against"]) if rows else pd.DataFrame()


def table3_truth(shapes: dict[tuple[str, str], TakeShape]) -> dict[str, dict[str, pd.DataFrame]]:
    """Table III of the multi-segment takes with a truth, against the true markers.

    Parameters
    ----------
    shapes : dict
        :func:`with_truth`.

    Returns
    -------
    dict
        Rig name -> ``vs_truth`` (the reconstruction against the true markers),
        ``true_strains`` (the shape of the true strains against the true markers: the
        floor of the PCAS model) and ``tracking`` (the tracked against the true markers),
        each :func:`hallnb.shape.reconstruct.table_iii` of the mean error (mm), and
        ``errors`` (:func:`hallnb.shape.reconstruct.marker_errors` against the truth).
    """
    from hallnb.shape.reconstruct import takes_table_iii

    marker = {k: ev for k, ev in shapes.items() if ev.true_markers is not None}
    floor = {
        k: dataclasses.replace(
            ev,
            q_pred=ev.q_true,
            shape=reconstruct(ev.manipulator, ev.q_true, n_points=ev.shape.s.size),
        )
        for k, ev in marker.items()
    }
    tracked = {}
    for k, ev in marker.items():  # the tracked markers as if reconstructed, against the truth
        ok = np.all(np.isfinite(ev.tracked_markers), axis=-1, keepdims=True)
        shape = dataclasses.replace(ev.shape, markers=np.nan_to_num(ev.tracked_markers))
        tracked[k] = dataclasses.replace(
            ev, shape=shape, true_markers=np.where(ok, ev.true_markers, np.nan)
        )
    vs, fl, tr = (takes_table_iii(d, "truth") for d in (marker, floor, tracked))
    return {
        rig: {
            "vs_truth": vs[rig]["mean"],
            "true_strains": fl[rig]["mean"],
            "tracking": tr[rig]["mean"],
            "errors": vs[rig]["errors"],
        }
        for rig in vs
    }


def truth_results(
    shapes: dict[tuple[str, str], TakeShape], tips: pd.DataFrame, t3: dict[str, Any]
) -> dict[str, Any]:
    """What notebook 05 records against the truth.

    Parameters
    ----------
    shapes : dict
        :func:`with_truth`.
    tips : pandas.DataFrame
        :func:`tip_truth_table`.
    t3 : dict
        :func:`table3_truth`.

    Returns
    -------
    dict
        ``vs_truth`` -> rig -> take -> the tip error against the true tip (``mean``,
        ``max``, mm) or its Table III row against the true markers (m1.., mm);
        ``clock_error_ms`` -> ``<rig>/<take>`` -> the clock map's mean error (ms).
        ``{}`` without truth.
    """
    out: dict[str, Any] = {}
    if len(tips):
        for (rig, take, against), row in tips.iterrows():
            if against == "vs truth":
                item = {"mean": row["mean"], "max": row["max"], "unit": "mm"}
                out.setdefault(rig, {})[take] = {"tip_error": item}
    for rig, tables in t3.items():
        vs = tables["vs_truth"]
        cols = [c for c in vs.columns if c.endswith(" ours") and c != "max ours"]
        for mode, row in vs[cols].dropna(how="all").iterrows():
            out.setdefault(rig, {})[mode] = {"markers_mean": row.dropna().tolist(), "unit": "mm"}
    res: dict[str, Any] = {"vs_truth": out} if out else {}
    clock = {f"{r}/{t}": 1e3 * ev.clock_error_s for (r, t), ev in shapes.items()}
    if clock:
        res["clock_error_ms"] = clock
    return res
