"""Notebook 05's steps: every test take reconstructed from its field, against the tracking.

Wiring only (ARCHITECTURE.md): a take's capture, its motion capture and notebook 03's
clock map and base frame (:func:`hallnb.data.takes.process_take`) align the tracked shape
with the sensor samples; notebook 04's networks (:func:`hallnb.face.pipeline.load_model`)
predict the strains; :mod:`hallnb.shape.reconstruct` makes the shape and the paper's error
tables (tip error for one segment, Table III for several). The scores against the
simulator's truth are :mod:`hallnb.evaluation.shape`'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb import paper
from hallnb.data.folder import Rig, Take
from hallnb.errors import InputError
from hallnb.face import pipeline
from hallnb.face.outputs import leaf
from hallnb.shape.reconstruct import MODE_LABELS, TABLE3_KEYS, TakeShape


def reconstruct_take(take: Take, rig: Rig, model: Any, clock: Any, n_points: int = 50) -> TakeShape:
    """Reconstruct a take from its sensor samples and align the tracked shape to them.

    The tracked markers (or, with one segment, the ``Tip`` body) are brought into the
    rod's base frame with the base frame of the ground truth and onto the sensor samples
    with ``clock``, interpolated without bridging occlusion gaps
    (:func:`hallnb.data.takes.resample`), exactly as the training tables were made.

    Parameters
    ----------
    take : Take
    rig : Rig
    model : object
        ``predict((n, S, 3) T) -> (n, N, 3) rad/m``, e.g. a StrainNetSet.
    clock : hallnb.data.clock.ClockMap
        The take's clock map (notebook 03's).
    n_points : int
        Backbone points.

    Returns
    -------
    hallnb.shape.reconstruct.TakeShape
    """
    from hallnb.data.baseframe import markers_in_rod_frame
    from hallnb.data.mocap import read_motive
    from hallnb.data.takes import process_take, resample
    from hallnb.rig.board.capture import read_capture
    from hallnb.shape.reconstruct import reconstruct as reconstruct_shape

    man = rig.manipulator
    cap = read_capture(take.path / "serial.log")
    mo = read_motive(take.path / "motive.csv")
    ok = np.all(np.isfinite(cap.B.reshape(cap.n_frames, -1)), axis=1)
    ok &= np.all((cap.status.astype(np.int64) & 0x10) == 0, axis=1)  # ERROR bit
    if not ok.any():
        raise InputError(f"{take.path / 'serial.log'}: no intact sensor sample")
    # the base frame of the ground truth; a board reset restarts micros(): then each board
    # session has its own clock map (process_take aligns them), else notebook 03's
    reset = cap.counters.resets > 0
    pt = process_take(take.path, clock=None if reset else clock, manipulator=take.manipulator_path)
    frame = pt.base_frame
    tq_all = np.full(cap.n_frames, np.nan)
    for session in pt.sessions:
        if session.clock is not None:
            tq_all[session.rows] = session.clock.to_mocap(cap.t_board_s[session.rows])
    ok &= np.isfinite(tq_all)
    g_base = mo.rigid_body_poses(man.base_body)
    t, B, seq = cap.t_board_s[ok], cap.B[ok], cap.seq[ok]
    q_pred = np.asarray(model.predict(B), dtype=float)
    if q_pred.shape != (len(t), man.n_segments, 3):
        raise InputError(
            f"model: expected strains of shape {(len(t), man.n_segments, 3)} for {rig.name}, "
            f"got {q_pred.shape}"
        )
    tq = tq_all[ok]
    tracked_markers = tracked_tip = None
    if man.markers is not None:
        x = markers_in_rod_frame(g_base, mo.marker_positions(man.markers.names), frame)
        tracked_markers, _ = resample(tq, mo.time, x)
    else:
        D = np.eye(4) if frame.tip_to_rod_tip is None else frame.tip_to_rod_tip
        tip_w = (mo.rigid_body_poses(man.tip_body) @ D)[:, :3, 3]
        tip = markers_in_rod_frame(g_base, tip_w[:, None, :], frame)[:, 0]
        tracked_tip, _ = resample(tq, mo.time, tip)
    shape = reconstruct_shape(man, q_pred, n_points=n_points)
    return TakeShape(
        take.name, man, t, seq, B, q_pred, shape, tracked_markers, tracked_tip, pt.clock, tq
    )


def reconstruct(
    rigs: list[Rig], out_dir: str | Path | None = None, *, seed: int = 0, quick: bool = True
) -> dict[tuple[str, str], TakeShape]:
    """Every test take with ground truth of every rig, reconstructed with its networks.

    The networks are notebook 04's (trained here where missing), the clock maps notebook
    03's. Writes ``tables/predictions/<rig>/<take>.csv`` under the results root: ``seq``,
    ``t_us``, ``t_mocap_s``, ``q{i}_k1..k3`` (rad/m) and ``tip_x``, ``tip_y``, ``tip_z``
    (m, the rod's base frame). Prints one line per take.

    Parameters
    ----------
    rigs : list of Rig
    out_dir : str or Path, optional
        The results root.
    seed, quick
        For networks trained here.

    Returns
    -------
    dict
        ``(rig, take)`` -> :class:`hallnb.shape.reconstruct.TakeShape`.
    """
    from hallnb.data.clock import read_clock_json

    out = {}
    for rig in rigs:
        model = pipeline.load_model(rig, out_dir, seed=seed, quick=quick)
        o = pipeline.rig_outputs(rig, out_dir)
        o.predictions.mkdir(parents=True, exist_ok=True)
        for take in rig.test:
            if not (o.clock / f"{take.name}.json").is_file():
                continue  # no ground truth (notebook 03 said why)
            clock = read_clock_json(o.clock / f"{take.name}.json")
            ev = reconstruct_take(take, rig, model, clock)
            q = {
                f"q{i + 1}_k{k + 1}": ev.q_pred[:, i, k]
                for i in range(ev.n_segments)
                for k in range(3)
            }
            tip = {f"tip_{ax}": ev.shape.tip[:, a] for a, ax in enumerate("xyz")}
            t_us = np.rint(ev.t * 1e6).astype(np.int64) % (1 << 32)
            df = pd.DataFrame({"seq": ev.seq, "t_us": t_us, "t_mocap_s": ev.t_mocap, **q, **tip})
            df.to_csv(o.predictions / f"{take.name}.csv", index=False)
            out[rig.name, take.name] = ev
            print(f"{rig.name}/{take.name}: {ev.t.size} samples reconstructed")
    return out


def tip_table(shapes: dict[tuple[str, str], TakeShape]) -> pd.DataFrame:
    """The tip error of every one-segment take against its tracked tip (Sec. IV-A).

    Parameters
    ----------
    shapes : dict
        :func:`reconstruct`.

    Returns
    -------
    pandas.DataFrame
        Index ``(rig, take)``; :func:`hallnb.shape.reconstruct.tip_error_summary`'s
        ``ours`` as columns (mm, % of the rod length, frames).
    """
    from hallnb.shape.reconstruct import tip_error_summary

    rows = {
        key: tip_error_summary(ev.shape.tip, ev.tracked_tip, ev.manipulator.rod.total_length)[
            "ours"
        ]
        for key, ev in shapes.items()
        if ev.tracked_tip is not None
    }
    return pd.DataFrame(rows).T.rename_axis(["rig", "take"]) if rows else pd.DataFrame()


def results(rigs: list[Rig], tips: pd.DataFrame, t3: dict[str, Any]) -> dict[str, Any]:
    """The headline numbers of notebook 05 beside the paper's, and each rig's rows.

    The first one-segment rig's tip error (its ``twist-circle`` take where it has one, else
    its test takes pooled by their frames) and the first three-segment rig's Table III
    (its takes named like the paper's modes; the largest cell of those, else of all its
    takes, is ``three_segments.marker_error_max``).

    Parameters
    ----------
    rigs : list of Rig
    tips : pandas.DataFrame
        :func:`tip_table`.
    t3 : dict
        :func:`hallnb.shape.reconstruct.takes_table_iii`.

    Returns
    -------
    dict
        ``one_segment`` (``tip_error_mean``, ``tip_error_max``, their % of the rod
        length), ``table3`` (the paper's row keys, m1..m5, mm), ``three_segments``
        (``marker_error_max`` and its % of the length), each with its ``source``; and
        ``rigs`` -> rig -> take -> the tip row or the Table III row (mm).
    """
    P1, P3 = paper.TIP_ERROR, paper.THREE_SEGMENT
    res: dict[str, Any] = {"rigs": {}}
    for rig in rigs:
        n = rig.manipulator.n_segments
        L = 1e3 * rig.manipulator.rod.total_length
        if len(tips) and rig.name in tips.index.get_level_values(0):
            rows = tips.loc[rig.name]
            res["rigs"][rig.name] = rows.to_dict("index")
            if n == 1 and "one_segment" not in res:
                take = "twist-circle" if "twist-circle" in rows.index else None
                if take:
                    mean, mx = float(rows.loc[take, "mean"]), float(rows.loc[take, "max"])
                else:
                    mean = float(np.average(rows["mean"], weights=rows["frames"]))
                    mx = float(rows["max"].max())
                src = rig.source(
                    tuple(t for t in rig.test if take in (None, t.name) and t.name in rows.index)
                )
                pct = f"% of the rod length ({L:g} mm"
                pct_max = f"{pct}; paper: {P1.max_mm:g} of {P1.length_mm:g} mm)"
                res["one_segment"] = {
                    "tip_error_mean": leaf(mean, P1.mean_mm, "mm", src),
                    "tip_error_max": leaf(mx, P1.max_mm, "mm", src),
                    "tip_error_mean_percent_of_length": leaf(
                        100 * mean / L, f"< {P1.pct_of_length:g}", f"{pct})", src
                    ),
                    "tip_error_max_percent_of_length": leaf(
                        100 * mx / L, P1.max_pct_of_length, pct_max, src
                    ),
                }
        if rig.name not in t3:
            continue
        mean = t3[rig.name]["mean"]
        ours = mean[[c for c in mean.columns if c.endswith(" ours") and c != "max ours"]]
        ours = ours.dropna(how="all")
        res["rigs"][rig.name] = {mode: row.dropna().tolist() for mode, row in ours.iterrows()}
        if n != 3 or "table3" in res:
            continue
        paper_rows = [lab for lab in paper.TABLE3 if lab in ours.index]
        used = [t for t in rig.test if MODE_LABELS.get(t.name, t.name) in ours.index]
        by_row = {MODE_LABELS.get(t.name, t.name): t for t in used}
        res["table3"] = {
            TABLE3_KEYS[lab]: leaf(
                ours.loc[lab].tolist()[:5],
                list(paper.TABLE3[lab]),
                "mm",
                rig.source((by_row[lab],)),
            )
            for lab in paper_rows
        }
        src = rig.source(tuple(by_row[lab] for lab in paper_rows) or tuple(used))
        res["not_recorded"] = {
            f"table3.{key}": f"{rig.name} has no test take of this mode (name one "
            f"{' or '.join(n for n, lab2 in MODE_LABELS.items() if lab2 == lab)})"
            for lab, key in TABLE3_KEYS.items()
            if lab not in paper_rows
        }
        cells = ours.loc[paper_rows] if paper_rows else ours
        top = float(np.nanmax(cells.to_numpy()))
        res["three_segments"] = {
            "marker_error_max": leaf(top, P3.max_marker_mm, "mm", src),
            "marker_error_max_percent_of_length": leaf(
                100 * top / L, f"< {P3.pct_of_length:g}", f"% of the rod length ({L:g} mm)", src
            ),
        }
    return res
