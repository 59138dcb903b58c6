"""The figures of the evaluation (notebooks 02, 03 and 05): the only evaluation module that
imports matplotlib. :mod:`hallnb.evaluation.groundtruth` and :mod:`hallnb.evaluation.shape`
re-export them under their own names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure

from hallnb.data.clock import ClockMap
from hallnb.data.tables import table_strains
from hallnb.data.takes import ProcessedTake
from hallnb.errors import InputError
from hallnb.kernels.rod import STRAIN_AXIS_LABELS

if TYPE_CHECKING:
    from hallnb.evaluation.shape import ShapeEvaluation
    from hallnb.rig.board.reader import Capture
    from hallnb.rig.board.recorder import Recording

__all__ = [
    "plot_alignment",
    "plot_recording",
    "plot_smoothing",
    "plot_strain_error_over_take",
    "plot_strain_truth",
    "plot_train_fields",
    "scrub_figure",
    "update_scrub_figure",
]


def plot_smoothing(
    res: ProcessedTake,
    truth: Any,
    *,
    segment: int = 3,
    start_s: float = 0.0,
    seconds: float = 20.0,
    title: str = "",
) -> Figure:
    """One segment's three strains over a stretch of the take (mocap frames): the true
    PCAS strain, the per-frame eq. (7) fit (dots), the smoothed ground truth with its
    1-sigma band, and the flagged frames shaded."""
    from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_OK

    sm = res.smoothed
    if res.fit is None or sm is None:
        raise InputError("plot_smoothing: expected a marker take processed with smoothing")
    t = np.asarray(truth["mocap_t"], dtype=float)
    t = t - t[0]
    keep = (t >= start_s) & (t <= start_s + seconds)
    mp = np.asarray(truth["mocap_pcas"], dtype=float)
    i = int(segment) - 1
    flagged = ~((sm.status == LABEL_OK) | (sm.status == LABEL_BRIDGED))
    fig = Figure(figsize=(9, 6), constrained_layout=True)
    axs = fig.subplots(3, 1, sharex=True)
    for a, ax in enumerate(axs):
        tk = t[keep]
        q, s = sm.q[keep, i, a], sm.sd[keep, i, a]
        ax.fill_between(tk, q - s, q + s, color="tab:green", alpha=0.2, lw=0, label="1 sigma")
        ax.plot(tk, mp[keep, i, a], color="k", lw=1.4, label="truth (PCAS)")
        ax.plot(tk, res.fit.q[keep, i, a], ".", ms=1.5, color="tab:red", label="per-frame")
        ax.plot(tk, q, color="tab:green", lw=1.0, label="smoothed")
        lo, hi = np.nanmin(mp[keep, i, a]), np.nanmax(mp[keep, i, a])
        pad = 0.3 * (hi - lo) + 3.0
        ax.set_ylim(lo - pad, hi + pad)
        fk = flagged[keep]
        if fk.any():
            ax.fill_between(tk, lo - pad, hi + pad, where=fk, color="0.85", lw=0,
                            label="flagged", zorder=0)  # fmt: skip
        ax.set_ylabel(f"{STRAIN_AXIS_LABELS[a]} (rad/m)", fontsize=8)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, ncol=5, loc="upper right")
    axs[-1].set_xlabel("mocap time (s)")
    fig.suptitle(
        (f"{title}: " if title else "") + f"segment {segment}, per-frame and smoothed ground "
        "truth against the true PCAS strain",
        fontsize=10,
    )
    return fig


def plot_alignment(clock: ClockMap, truth: Any | None = None, title: str = "") -> Figure:
    """Window lags ``t_mocap - t_board`` (ms) against board time since the first sensor
    line, relative to the estimated lag at that line (the board clock is never rebased:
    the lag itself is about -4.2e3 s on a board that had been running for 70 minutes),
    with the estimated line and, when given, the true one."""
    from hallnb.evaluation.groundtruth import sample_time_clock_map

    fig = Figure(figsize=(6.4, 3.2), constrained_layout=True)
    ax = fig.add_subplot()
    W = np.asarray(clock.lags).reshape(-1, 3)
    tb = (
        np.asarray(truth["sensor_t_us"], dtype=float) * 1e-6
        if truth is not None
        else (W[:, 0] if len(W) else np.zeros(2))
    )
    t0 = float(clock.t_board_first) if np.isfinite(clock.t_board_first) else float(tb[0])
    lag0 = float(clock.to_mocap(t0)) - t0  # the estimated lag at the first line
    if len(W):
        ax.plot(W[:, 0] - t0, 1e3 * (W[:, 1] - lag0), "o", ms=4, label="window lags")
    ax.plot(tb - t0, 1e3 * (clock.to_mocap(tb) - tb - lag0), "-", label="estimated map")
    if truth is not None:
        tr = sample_time_clock_map(truth)
        ax.plot(tb - t0, 1e3 * (tr.to_mocap(tb) - tb - lag0), "--", label="true map")
    ax.set_xlabel("board time since the first sensor line (s)")
    ax.set_ylabel("lag - lag at the first line (ms)")
    ax.set_title(
        (f"{title}\n" if title else "")
        + f"first line at Motive {clock.to_mocap(t0):.4f} s, drift {1e6 * clock.drift:+.1f} ppm "
        f"({clock.drift_source})",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    return fig


def plot_strain_error_over_take(
    res: ProcessedTake, truth: Any, title: str = "", threshold: float = 5.0
) -> Figure:
    """Ground truth minus the true PCAS strain (``sensor_pcas``) over the *whole* take,
    one panel per segment and axis, with its RMS and the share of frames more than
    ``threshold`` rad/m off: where the eq. (7) fit switched minima shows as spikes."""
    from hallnb.evaluation.groundtruth import truth_rows

    table = res.table
    q = table_strains(table)
    rows_i = truth_rows(table, truth)
    t = table["t"].to_numpy(float)
    t = t - t[0]
    keep = rows_i >= 0
    err = q[keep] - np.asarray(truth["sensor_pcas"])[rows_i[keep]]
    tk = t[keep]
    N = q.shape[1]
    fig = Figure(figsize=(9, 1.7 * N + 0.8), constrained_layout=True)
    axs = fig.subplots(N, 3, squeeze=False, sharex=True, sharey=True)
    for i in range(N):
        for a in range(3):
            ax = axs[i, a]
            e = err[:, i, a]
            ok = np.isfinite(e)
            ax.plot(tk, e, lw=0.5, color="tab:red")
            ax.axhline(0, color="k", lw=0.5)
            rms = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan")
            far = float(np.mean(np.abs(e[ok]) > threshold)) if ok.any() else float("nan")
            ax.set_title(
                f"segment {i + 1}, {STRAIN_AXIS_LABELS[a]}: RMS {rms:.2f}, "
                f"{100 * far:.1f} % > {threshold:g}",
                fontsize=8,
            )
            ax.grid(alpha=0.3)
            if a == 0:
                ax.set_ylabel("error (rad/m)")
    for a in range(3):
        axs[-1, a].set_xlabel("board time (s)")
    lim = np.nanpercentile(np.abs(err), 99.9) if np.isfinite(err).any() else 1.0
    axs[0, 0].set_ylim(-1.2 * lim, 1.2 * lim)
    span = f"the whole {tk[-1] - tk[0]:.0f} s take" if tk.size else "the take"
    fig.suptitle(
        (f"{title}: " if title else "") + f"ground truth minus the true PCAS strain over {span}",
        fontsize=10,
    )
    return fig


def plot_strain_truth(
    res: ProcessedTake, truth: Any, seconds: float = 20.0, title: str = ""
) -> Figure:
    """Ground-truth strains of the table against the truth (``sensor_pcas``, and
    ``sensor_u`` dotted) over the first ``seconds`` of the take, one panel per segment
    and axis."""
    from hallnb.evaluation.groundtruth import truth_rows

    table = res.table
    q = table_strains(table)
    rows_i = truth_rows(table, truth)
    t = table["t"].to_numpy(float)
    t = t - t[0]
    keep = (t <= seconds) & (rows_i >= 0)
    N = q.shape[1]
    fig = Figure(figsize=(9, 1.9 * N + 0.6), constrained_layout=True)
    axs = fig.subplots(N, 3, squeeze=False, sharex=True)
    for i in range(N):
        for a in range(3):
            ax = axs[i, a]
            ax.plot(
                t[keep],
                np.asarray(truth["sensor_pcas"])[rows_i[keep], i, a],
                lw=1.5,
                label="truth (PCAS)",
            )
            ax.plot(
                t[keep],
                np.asarray(truth["sensor_u"])[rows_i[keep], i, a],
                ":",
                lw=1,
                label="truth (mean)",
            )
            ax.plot(t[keep], q[keep, i, a], lw=0.8, label="ground truth")
            ax.set_title(f"segment {i + 1}, {STRAIN_AXIS_LABELS[a]}", fontsize=8)
            if a == 0:
                ax.set_ylabel("rad/m")
    for a in range(3):
        axs[-1, a].set_xlabel("board time (s)")
    axs[0, 0].legend(fontsize=7)
    fig.suptitle(
        (f"{title}: " if title else "") + f"the first {seconds:g} s of the take", fontsize=10
    )
    return fig


def scrub_figure(ev: ShapeEvaluation, frame: int = 0):
    """One instant of a take: the measured field, the predicted (and true) strains over
    the take with a cursor at ``frame``, and the rod then over the tracked points.

    Parameters
    ----------
    ev : ShapeEvaluation
        The evaluated take (:func:`evaluate_take`).
    frame : int
        The sample shown (clipped to the take).

    Returns
    -------
    matplotlib.figure.Figure
        For :func:`hallnb.face.interactive.slider_or_static`; :func:`update_scrub_figure`
        moves it to another frame in place.
    """
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from hallnb.evaluation.shape import tracked_points

    k = int(np.clip(frame, 0, ev.t.size - 1))
    t = ev.t - ev.t[0]
    fig = plt.figure(figsize=(13, 4.6))
    gs = fig.add_gridspec(1, 3, width_ratios=(1, 1, 1.05), wspace=0.28, bottom=0.27)
    ax_b = fig.add_subplot(gs[0])
    ax_q = fig.add_subplot(gs[1])
    ax_r = fig.add_subplot(gs[2], projection="3d", gid="scrub-rod-axes")
    colours = ("C0", "C1", "C2")
    styles = ("-", "--", ":", "-.")
    S = ev.B.shape[1]
    for i in range(S):
        for a, c in enumerate(colours):
            ax_b.plot(t, 1e3 * ev.B[:, i, a], color=c, ls=styles[i % 4], lw=0.8)
    # one line per component through the sensors' values at the frame, markers only
    for a, c in enumerate(colours):
        ax_b.plot(np.full(S, t[k]), 1e3 * ev.B[k, :, a], "o", color=c, ms=4, gid=f"scrub-B{a}")
    ax_b.axvline(t[k], color="k", lw=0.8, gid="scrub-cursor-B")
    ax_b.set(xlabel="time (s)", ylabel="B (mT)", title="measured field")
    comp = [Line2D([], [], color=c, label=f"B{x}") for c, x in zip(colours, "xyz")]
    sens = [Line2D([], [], color="k", ls=styles[i % 4], label=f"sensor {i + 1}") for i in range(S)]
    ax_b.legend(
        handles=comp + sens, fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.17)
    )
    names = ("torsion", "bend y", "bend z")
    for a, c in enumerate(colours):
        ax_q.plot(t, ev.q_pred[:, -1, a], color=c, lw=0.9)
        if ev.q_true is not None:
            ax_q.plot(t, ev.q_true[:, -1, a], color=c, ls="--", lw=0.8)
    ax_q.axvline(t[k], color="k", lw=0.8, gid="scrub-cursor-q")
    ax_q.set(
        xlabel="time (s)", ylabel="strain (rad/m)", title=f"segment {ev.n_segments} (tip) strains"
    )
    handles = [Line2D([], [], color=c, label=n) for c, n in zip(colours, names)]
    handles.append(Line2D([], [], color="k", label="predicted (network)"))
    if ev.q_true is not None:
        handles.append(Line2D([], [], color="k", ls="--", label="true (simulator)"))
    ax_q.legend(
        handles=handles, fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.17)
    )
    L = 1e3 * ev.manipulator.rod.total_length
    ax_r.plot([0, L], [0, 0], [0, 0], ":", color="0.5", lw=1, label="straight rod")
    bb = 1e3 * ev.shape.backbone[k]
    ax_r.plot(bb[:, 0], bb[:, 1], bb[:, 2], "-", color="C0", lw=2.5, label="reconstructed rod",
              gid="scrub-rod")  # fmt: skip
    if ev.shape.markers is not None:
        m = 1e3 * ev.shape.markers[k]
        ax_r.plot(m[:, 0], m[:, 1], m[:, 2], "x", color="C0", ms=5,
                  label="reconstructed markers", gid="scrub-markers")  # fmt: skip
    pts = tracked_points(ev)
    if pts is not None:
        p = 1e3 * pts[k]
        ax_r.plot(p[:, 0], p[:, 1], p[:, 2], "o", mfc="none", mec="C3", ms=6,
                  label="tracked (mocap)", gid="scrub-tracked")  # fmt: skip
    ax_r.set(xlim=(0, L), ylim=(-L / 2, L / 2), zlim=(-L / 2, L / 2))
    ax_r.set_box_aspect((1, 1, 1))
    ax_r.tick_params(labelsize=7, pad=0)
    ax_r.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title=f"t = {t[k]:.2f} s")
    ax_r.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.02))
    return fig


def update_scrub_figure(fig, ev: ShapeEvaluation, frame: int):
    """Move a figure of :func:`scrub_figure` to another ``frame`` of the same take.

    Everything it shows is in ``ev`` already (the reconstructed rod of every sample):
    the cursors, the field markers, the rod and the points move; nothing is computed
    or rebuilt. Returns the figure.
    """
    from hallnb.evaluation.shape import tracked_points

    found = {a.get_gid(): a for a in fig.findobj(lambda a: a.get_gid() is not None)}
    if "scrub-rod" not in found:
        raise InputError("fig: expected a figure of scrub_figure (no reconstructed rod in it)")
    k = int(np.clip(frame, 0, ev.t.size - 1))
    tk = float(ev.t[k] - ev.t[0])
    for a in range(3):
        found[f"scrub-B{a}"].set_data(np.full(ev.B.shape[1], tk), 1e3 * ev.B[k, :, a])
    for name in ("scrub-cursor-B", "scrub-cursor-q"):
        found[name].set_xdata([tk, tk])
    bb = 1e3 * ev.shape.backbone[k]
    found["scrub-rod"].set_data_3d(bb[:, 0], bb[:, 1], bb[:, 2])
    if "scrub-markers" in found:
        m = 1e3 * ev.shape.markers[k]
        found["scrub-markers"].set_data_3d(m[:, 0], m[:, 1], m[:, 2])
    if "scrub-tracked" in found:
        p = 1e3 * tracked_points(ev)[k]
        found["scrub-tracked"].set_data_3d(p[:, 0], p[:, 1], p[:, 2])
    found["scrub-rod-axes"].set_title(f"t = {tk:.2f} s")
    return fig


# ----------------------------------------------------------------------------- notebook 02


def plot_recording(recording: Recording, port: str) -> Figure:
    """The field of a recording against board time, one panel per sensor
    (:func:`hallnb.rig._plot.plot_fields`), titled with the port and how many seconds of
    wall time gave how many seconds of board time.

    Parameters
    ----------
    recording : Recording
        What :func:`hallnb.rig.board.recorder.record_take` returned.
    port : str
        The port or URL it was recorded from.

    Returns
    -------
    matplotlib.figure.Figure
        Field in mT, one panel per sensor.
    """
    from hallnb.rig._plot import plot_fields

    cap, s = recording.capture, recording.summary
    span = float(cap.t_board_s[-1] - cap.t_board_s[0]) if cap.n_frames else 0.0
    return plot_fields(
        cap,
        title=f"recorded from {port}\n{s.elapsed_s:.0f} s of wall time gave "
        f"{span:.0f} s of board time"
        + (" (speed=0: as fast as it is read)" if "speed=0" in port else ""),
    )


def plot_train_fields(capture: Capture, segments: int, seconds: float = 60.0) -> Figure:
    """The field of a training take over its first ``seconds`` of board time, one panel
    per sensor (:func:`hallnb.rig._plot.plot_fields`).

    Parameters
    ----------
    capture : Capture
        The take's ``serial.log`` read back (:func:`hallnb.rig.board.reader.read_capture`).
    segments : int
        The manipulator's segments (for the title).
    seconds : float
        The stretch shown, from the first frame (s).

    Returns
    -------
    matplotlib.figure.Figure
        Field in mT, one panel per sensor.
    """
    from hallnb.rig._plot import plot_fields

    first = capture.t_board_s <= capture.t_board_s[0] + seconds
    return plot_fields(
        capture.t_board_s[first],
        capture.B[first],
        title=f"{segments} segment(s): training take, first {seconds:g} s",
    )
