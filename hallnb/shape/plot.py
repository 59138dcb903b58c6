"""Figures of the reconstructed shape (Sec. IV, Fig. 9 and 10 style); each returns its figure.

- :func:`plot_snapshots`: the reconstructed rod over the tracked markers at several
  instants, one 3D panel each;
- :func:`plot_marker_errors`: the error of each marker (or of the tip) over time;
- :func:`animate_take`: an animation of one take, written to a GIF (Pillow) or returned
  as HTML (``to_jshtml``);
- :func:`scrub_figure` / :func:`update_scrub_figure`: one instant of a take, moved in
  place by a slider (notebook 05).

Inputs are in metres in the base frame (x along the straight rod); the axes are in mm.
Save figures with :func:`hallnb.face.outputs.save_figure`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.shape.reconstruct import TakeShape

if TYPE_CHECKING:
    from hallnb.shape.live import LiveState

_MM = 1e3


def _check_take(backbone: object, markers: object | None) -> tuple[np.ndarray, np.ndarray | None]:
    bb = as_batch(backbone, (None, 3), "backbone (m)")
    if bb.ndim != 3:
        raise InputError(f"backbone (m): expected shape (T, P, 3), got {bb.shape}")
    if markers is None:
        return bb, None
    mk = as_batch(markers, (None, 3), "markers (m)", finite=False)
    if mk.ndim != 3 or mk.shape[0] != bb.shape[0]:
        raise InputError(
            f"markers (m): expected shape ({bb.shape[0]}, M, 3) like the backbone's frames, got "
            f"{mk.shape}"
        )
    return bb, mk


def _limits(*arrays: np.ndarray | None) -> tuple[np.ndarray, float]:
    pts = np.concatenate([a.reshape(-1, 3) for a in arrays if a is not None]) * _MM
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.1 + 1.0


def _setup_axes(ax, centre: np.ndarray, half: float) -> None:
    for c, setter in zip(centre, (ax.set_xlim, ax.set_ylim, ax.set_zlim)):
        setter(c - half, c + half)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_box_aspect((1, 1, 1))


def _draw_snapshot(
    ax, length_mm: float, bb: np.ndarray, mt: np.ndarray | None, mp: np.ndarray | None
) -> None:
    """One panel: the straight rod (``length_mm``), the reconstructed centreline ``bb``
    ``(P, 3)`` m, its markers ``mp`` and the tracked ones ``mt`` ``(M, 3)`` m."""
    ax.plot([0, length_mm], [0, 0], [0, 0], ":", color="0.5", lw=1, label="straight rod")
    p = bb * _MM
    ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color="C0", lw=2.5, label="reconstructed rod")
    if mp is not None:
        m = mp * _MM
        ax.scatter(
            m[:, 0], m[:, 1], m[:, 2], color="C0", marker="x", s=22,
            label="reconstructed markers",
        )  # fmt: skip
    if mt is not None:
        m = mt * _MM
        ax.scatter(
            m[:, 0], m[:, 1], m[:, 2], facecolors="none", edgecolors="C3", s=30,
            label="tracked markers (mocap)",
        )  # fmt: skip


def plot_snapshots(
    backbone: object,
    frames: Sequence[int],
    markers_true: object | None = None,
    markers_pred: object | None = None,
    times: object | None = None,
    title: str = "",
    ncols: int = 2,
):
    """The reconstructed rod at several instants over the tracked markers (Fig. 9/10).

    Parameters
    ----------
    backbone : (T, P, 3) array
        Reconstructed centreline (m), base first.
    frames : sequence of int
        Frame indices to draw, one panel each.
    markers_true : (T, M, 3) array, optional
        Tracked markers (m); NaN (occluded) ones are not drawn.
    markers_pred : (T, M, 3) array, optional
        Markers of the reconstructed shape (m), drawn as crosses.
    times : (T,) array, optional
        Time of each frame (s), for the panel titles.
    title : str
        The figure's title.
    ncols : int
        Panels per row.

    Returns
    -------
    matplotlib.figure.Figure
    """
    bb, mt = _check_take(backbone, markers_true)
    _, mp = _check_take(bb, markers_pred)
    frames = [int(f) for f in frames]
    if not frames or min(frames) < -bb.shape[0] or max(frames) >= bb.shape[0]:
        raise InputError(f"frames: expected indices in [0, {bb.shape[0]}), got {frames}")
    centre, half = _limits(bb[frames], None if mt is None else mt[frames])
    ncols = max(1, min(int(ncols), len(frames)))
    nrows = -(-len(frames) // ncols)
    fig = plt.figure(figsize=(3.4 * ncols, 3.4 * nrows + 1.4))
    length = float(np.linalg.norm(np.diff(bb[frames[0]], axis=0), axis=1).sum()) * _MM
    for k, f in enumerate(frames):
        ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
        _draw_snapshot(ax, length, bb[f], None if mt is None else mt[f],
                       None if mp is None else mp[f])  # fmt: skip
        _setup_axes(ax, centre, half)
        ax.tick_params(labelsize=7, pad=0)
        ax.set_title(f"t = {float(np.asarray(times)[f]):.2f} s" if times is not None else f"#{f}")
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize="small")
    if title:
        fig.suptitle(title)
    top = 1 - 0.75 / fig.get_figheight()
    fig.subplots_adjust(left=0.02, right=0.98, top=top, bottom=0.95 / fig.get_figheight(),
                        wspace=0.1, hspace=0.3)  # fmt: skip
    return fig


def plot_marker_errors(
    t: object, errors: object, names: Sequence[str], title: str = "", ylabel: str = ""
):
    """Error of each marker over time.

    Parameters
    ----------
    t : (T,) array
        Time (s).
    errors : (T, M) array
        Euclidean error per frame and marker (m), NaN where occluded
        (:func:`hallnb.shape.reconstruct.marker_distances`); ``(T,)`` for a tip error.
    names : sequence of M str
        Marker names, for the legend.
    title : str
        The axes' title.
    ylabel : str
        What is plotted (default "position error"); the unit, mm, is added here because
        this function scales the errors to mm.

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = as_batch(t, (), "t (s)").reshape(-1)
    e = np.asarray(errors, dtype=float)
    if e.ndim == 1:
        e = e[:, None]
    if e.ndim != 2 or e.shape[0] != t.size:
        raise InputError(f"errors (m): expected shape ({t.size}, M), got {e.shape}")
    if len(names) != e.shape[1]:
        raise InputError(f"names: expected {e.shape[1]} names, got {len(names)}")
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for j, name in enumerate(names):
        ax.plot(t, e[:, j] * _MM, lw=1, label=str(name))
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{ylabel or 'position error'} (mm)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=min(5, len(names)), fontsize="small")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def animate_take(
    backbone: object,
    markers_true: object | None = None,
    times: object | None = None,
    path: str | Path | None = None,
    every: int = 5,
    fps: int = 15,
    max_frames: int = 120,
    dpi: int = 72,
):
    """An animation of one take: the reconstructed rod over the tracked markers.

    Parameters
    ----------
    backbone : (T, P, 3) array
        Reconstructed centreline (m).
    markers_true : (T, M, 3) array, optional
        Tracked markers (m), NaN where occluded.
    times : (T,) array, optional
        Time of each frame (s).
    path : str or Path, optional
        ``*.gif`` (written with Pillow) or ``*.html`` (``to_jshtml``); without a path the
        HTML text is returned.
    every : int
        Draw every ``every``-th frame; at most ``max_frames`` frames are drawn (the step
        grows to keep files small).
    fps, dpi : int
        Playback rate and resolution.

    Returns
    -------
    Path or str
        The written file, or the HTML text when ``path`` is ``None``.
    """
    bb, mt = _check_take(backbone, markers_true)
    if path is not None:
        path = Path(path)
        if path.suffix.lower() not in (".gif", ".html", ".htm"):
            raise InputError(f"path: expected a .gif or .html file, got {path.name!r}")
    step = max(int(every), 1, -(-bb.shape[0] // int(max_frames)))
    idx = np.arange(0, bb.shape[0], step)
    centre, half = _limits(bb[idx], None if mt is None else mt[idx])
    fig = plt.figure(figsize=(4, 4))
    ax = fig.add_subplot(projection="3d")
    _setup_axes(ax, centre, half)
    (line,) = ax.plot([], [], [], "-", color="C0", lw=2.5)
    (dots,) = ax.plot([], [], [], "o", color="C3", ms=4)
    label = ax.set_title("")

    def draw(k: int):
        f = idx[k]
        p = bb[f] * _MM
        line.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
        if mt is not None:
            m = mt[f] * _MM
            dots.set_data_3d(m[:, 0], m[:, 1], m[:, 2])
        label.set_text(f"t = {float(np.asarray(times)[f]):.2f} s" if times is not None else f"#{f}")
        return line, dots, label

    anim = animation.FuncAnimation(fig, draw, frames=len(idx), interval=1000 / fps, blit=False)
    try:
        if path is None:
            return anim.to_jshtml(fps=fps)
        if path.suffix.lower() == ".gif":
            anim.save(path, writer=animation.PillowWriter(fps=fps), dpi=dpi)
        else:
            path.write_text(anim.to_jshtml(fps=fps))
        return path
    finally:
        plt.close(fig)


def _legend_below(ax, handles: list) -> None:
    """A legend of ``handles`` in three columns under the axes."""
    ax.legend(handles=handles, fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.17))


def scrub_figure(ev: TakeShape, frame: int = 0):
    """One instant of a take: the measured field, the predicted (and true) strains over
    the take with a cursor at ``frame``, and the rod then over the tracked points.

    Parameters
    ----------
    ev : hallnb.shape.reconstruct.TakeShape
        The reconstructed take.
    frame : int
        The sample shown (clipped to the take).

    Returns
    -------
    matplotlib.figure.Figure
        For :func:`hallnb.face.interactive.slider_or_static`; :func:`update_scrub_figure`
        moves it to another frame in place.
    """
    from matplotlib.lines import Line2D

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
    # one line per component through the sensors' values at the frame, markers only (the
    # frame's artists are drawn by update_scrub_figure)
    for a, c in enumerate(colours):
        ax_b.plot([], [], "o", color=c, ms=4, gid=f"scrub-B{a}")
    ax_b.axvline(0.0, color="k", lw=0.8, gid="scrub-cursor-B")
    ax_b.set(xlabel="time (s)", ylabel="B (mT)", title="measured field")
    comp = [Line2D([], [], color=c, label=f"B{x}") for c, x in zip(colours, "xyz")]
    sens = [Line2D([], [], color="k", ls=styles[i % 4], label=f"sensor {i + 1}") for i in range(S)]
    _legend_below(ax_b, comp + sens)
    names = ("torsion", "bend y", "bend z")
    for a, c in enumerate(colours):
        ax_q.plot(t, ev.q_pred[:, -1, a], color=c, lw=0.9)
        if ev.q_true is not None:
            ax_q.plot(t, ev.q_true[:, -1, a], color=c, ls="--", lw=0.8)
    ax_q.axvline(0.0, color="k", lw=0.8, gid="scrub-cursor-q")
    ax_q.set(
        xlabel="time (s)", ylabel="strain (rad/m)", title=f"segment {ev.n_segments} (tip) strains"
    )
    handles = [Line2D([], [], color=c, label=n) for c, n in zip(colours, names)]
    handles.append(Line2D([], [], color="k", label="predicted (network)"))
    if ev.q_true is not None:
        handles.append(Line2D([], [], color="k", ls="--", label="true (simulator)"))
    _legend_below(ax_q, handles)
    L = 1e3 * ev.manipulator.rod.total_length
    ax_r.plot([0, L], [0, 0], [0, 0], ":", color="0.5", lw=1, label="straight rod")
    ax_r.plot([], [], [], "-", color="C0", lw=2.5, label="reconstructed rod", gid="scrub-rod")
    if ev.shape.markers is not None:
        ax_r.plot([], [], [], "x", color="C0", ms=5, label="reconstructed markers",
                  gid="scrub-markers")  # fmt: skip
    if ev.points() is not None:
        ax_r.plot([], [], [], "o", mfc="none", mec="C3", ms=6, label="tracked (mocap)",
                  gid="scrub-tracked")  # fmt: skip
    ax_r.set(xlim=(0, L), ylim=(-L / 2, L / 2), zlim=(-L / 2, L / 2))
    ax_r.set_box_aspect((1, 1, 1))
    ax_r.tick_params(labelsize=7, pad=0)
    ax_r.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)")
    ax_r.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.02))
    return update_scrub_figure(fig, ev, frame)


def update_scrub_figure(fig, ev: TakeShape, frame: int):
    """Move a figure of :func:`scrub_figure` to another ``frame`` of the same take.

    Everything it shows is in ``ev`` already (the reconstructed rod of every sample):
    the cursors, the field markers, the rod and the points move; nothing is computed
    or rebuilt.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A figure of :func:`scrub_figure`.
    ev : hallnb.shape.reconstruct.TakeShape
        The same take.
    frame : int
        The sample to show (clipped to the take).

    Returns
    -------
    matplotlib.figure.Figure
        ``fig``.
    """
    found = {a.get_gid(): a for a in fig.findobj(lambda a: a.get_gid() is not None)}
    if "scrub-rod" not in found:
        raise InputError("fig: expected a figure of scrub_figure (no reconstructed rod in it)")
    k = int(np.clip(frame, 0, ev.t.size - 1))
    tk = float(ev.t[k] - ev.t[0])
    for a in range(3):
        found[f"scrub-B{a}"].set_data(np.full(ev.B.shape[1], tk), 1e3 * ev.B[k, :, a])
    for name in ("scrub-cursor-B", "scrub-cursor-q"):
        found[name].set_xdata([tk, tk])
    shown = {"rod": ev.shape.backbone, "markers": ev.shape.markers, "tracked": ev.points()}
    for name, pts in shown.items():
        if f"scrub-{name}" in found and pts is not None:
            found[f"scrub-{name}"].set_data_3d(*(1e3 * pts[k]).T)
    found["scrub-rod-axes"].set_title(f"t = {tk:.2f} s")
    return fig


def live_figure(state: LiveState, n_segments: int, history_s: float = 10.0) -> plt.Figure:
    """The rod of a live stream's latest frame in 3D, its strains over time beside it.

    Parameters
    ----------
    state : hallnb.shape.live.LiveState
        What :meth:`hallnb.shape.live.LiveStream.run` returned.
    n_segments : int
        Segments of the rod.
    history_s : float
        The strains of the last this many seconds (s).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = plt.figure(figsize=(11, 4.2))
    gs = fig.add_gridspec(n_segments, 3)
    ax = fig.add_subplot(gs[:, 0], projection="3d")
    if state.backbone is not None:
        bb = np.asarray(state.backbone)
        centre, half = _limits(bb)
        ax.plot(*(bb * _MM).T, "-", color="0.25", lw=3)
        ax.plot(*(bb[-1:] * _MM).T, "o", color="tab:red")
        _setup_axes(ax, centre, half)
        ax.set_title(f"frame {state.n_frames} (board {state.t_board_s:.2f} s)", fontsize=9)
    else:
        ax.set_title("no frame came")
    t = np.asarray(state.history_t)
    q = np.asarray(state.history_q).reshape(t.size, n_segments, 3)
    keep = t >= t[-1] - history_s if t.size else np.zeros(0, bool)
    names = ("torsion", "bending y", "bending z")
    for i in range(n_segments):
        a = fig.add_subplot(gs[i, 1:])
        for c in range(3):
            a.plot(t[keep], q[keep, i, c], lw=1, label=names[c])
        a.set_ylabel(f"segment {i + 1}\n(rad/m)", fontsize=8)
        if i == 0:
            a.legend(fontsize=7, ncol=3, loc="upper left")
        if i == n_segments - 1:
            a.set_xlabel("board time (s)")
    fig.tight_layout()
    return fig
