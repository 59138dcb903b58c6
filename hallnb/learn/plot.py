"""Figures of the learning stage; each returns its :class:`matplotlib.figure.Figure`.

- :func:`plot_strain_timeseries`: true against predicted strain over time (the paper's
  Fig. 6 and Fig. 8 style);
- :func:`plot_error_histogram`: the signed error per strain axis;
- :func:`plot_training_curve`: the strain network's training and validation loss;
- :func:`plot_rate_check`: the error against the speed of the motion (notebook 04);
- :func:`plot_learning_curve`: test error against the share of the training take
  (:func:`hallnb.learn.estimators.curve_errors`, notebook 06);
- :func:`plot_coverage`: how often the inversion's stated sigma covers its error;
- :func:`plot_inversion_timeseries`: the inversion with its 1-sigma band over a take.

Strains are in rad/m, times in s. Every figure is built without pyplot. Save figures with
:func:`hallnb.face.outputs.save_figure`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import NullFormatter, ScalarFormatter

from hallnb.errors import InputError
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.learn._training import TrainHistory
from hallnb.learn.metrics import _pair


def plot_strain_timeseries(
    t: Any,
    q_true: Any,
    q_pred: Any,
    *,
    labels: tuple[str, str] = ("tracking", "network"),
    title: str | None = None,
) -> Figure:
    """True against predicted strains over time, one panel per axis (Fig. 6 style) or
    a grid of axes x segments for ``(n, n_segments, 3)`` input (Fig. 8 style).

    Parameters
    ----------
    t : (n,)
        Time (s).
    q_true, q_pred : (n, 3) or (n, n_segments, 3)
        Strains (rad/m).
    labels : (str, str)
        Legend of the true and the predicted strain.
    title : str, optional
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        3 x n_segments panels, time (s) against strain (rad/m).
    """
    a, b = _pair(q_true, q_pred)
    t = np.asarray(t, dtype=float)
    if t.shape != (a.shape[0],):
        raise InputError(f"t: expected shape ({a.shape[0]},) like the strains, got {t.shape}")
    if a.ndim == 2:
        a, b = a[:, None], b[:, None]
    n_seg = a.shape[1]
    fig = Figure(figsize=(4.0 * n_seg, 6.0), layout="constrained")
    axs = fig.subplots(3, n_seg, sharex=True, squeeze=False)
    for s in range(n_seg):
        for k in range(3):
            ax = axs[k, s]
            ax.plot(t, a[:, s, k], color="k", lw=1.0, label=labels[0])
            ax.plot(t, b[:, s, k], color="tab:red", lw=0.8, ls="--", label=labels[1])
            if s == 0:
                ax.set_ylabel(f"{STRAIN_AXIS_LABELS[k]} (rad/m)")
            if k == 0 and n_seg > 1:
                ax.set_title(f"segment {s + 1}")
            ax.grid(alpha=0.3)
        axs[-1, s].set_xlabel("time (s)")
    axs[0, 0].legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def plot_error_histogram(q_true: Any, q_pred: Any, *, bins: int = 60) -> Figure:
    """Histogram of the signed error ``q_pred - q_true`` per axis, pooled over segments.

    Parameters
    ----------
    q_true, q_pred : (n, 3) or (n, n_segments, 3)
        Reference and predicted strains (rad/m).
    bins : int
        Histogram bins.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per strain axis, error in rad/m, titled with the mean |error|.
    """
    a, b = _pair(q_true, q_pred)
    e = (b - a).reshape(-1, 3)
    fig = Figure(figsize=(10.0, 3.0), layout="constrained")
    axs = fig.subplots(1, 3, sharey=True)
    for k, ax in enumerate(axs):
        ax.hist(e[:, k], bins=bins, color="tab:blue", alpha=0.8)
        ax.set_title(f"{STRAIN_AXIS_LABELS[k]}: mean |e| {np.abs(e[:, k]).mean():.3g}")
        ax.set_xlabel("error (rad/m)")
    axs[0].set_ylabel("frames")
    return fig


def plot_training_curve(
    history: TrainHistory | Sequence[TrainHistory], *, labels: Sequence[str] | None = None
) -> Figure:
    """Training and validation MSE (scaled units) per epoch, log scale.

    Parameters
    ----------
    history : TrainHistory or sequence of TrainHistory
        A :class:`hallnb.learn._training.TrainHistory` (``net.history``) or a list of them
        (one per segment, ``[n.history for n in net_set.nets]``).
    labels : sequence of str, optional
        One per history; default ``segment 1``, ``segment 2``...

    Returns
    -------
    matplotlib.figure.Figure
        Solid: training, dashed: validation; a thin vertical line at each best epoch.
    """
    hs: list[Any] = list(history) if isinstance(history, (list, tuple)) else [history]
    if not hs or not all(hasattr(h, "train_mse") for h in hs):
        raise InputError(f"history: expected TrainHistory objects, got {history!r}")
    labels = list(labels) if labels is not None else [f"segment {i + 1}" for i in range(len(hs))]

    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.subplots()
    handles = []
    for i, h in enumerate(hs):
        ep = np.arange(1, len(h.train_mse) + 1)
        line = ax.semilogy(ep, h.train_mse)[0]
        c = line.get_color()
        ax.semilogy(ep, h.val_mse, ls="--", color=c)
        if h.best_epoch:
            ax.axvline(h.best_epoch, color=c, lw=0.6, alpha=0.5)
        stop = f", stopped by {h.stop_reason}" if getattr(h, "stop_reason", None) else ""
        handles.append(Line2D([], [], color=c, label=f"{labels[i]}{stop}"))
    handles += [
        Line2D([], [], color="k", label="train"),
        Line2D([], [], color="k", ls="--", label="validation"),
        Line2D([], [], color="k", lw=0.6, alpha=0.5, label="best validation epoch"),
    ]
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (scaled)")
    ax.set_title(f"{hs[0].method.upper()} training", fontsize=9)
    ax.legend(handles=handles, fontsize="small")
    ax.grid(alpha=0.3, which="both")
    return fig


def plot_rate_check(rate_table: pd.DataFrame, title: str = "") -> Figure:
    """The strain-rate check of notebook 04 as a picture: mean and max absolute error
    (rad/m) of each comparison against the period of the motion block of a ``rate``
    take (shorter period = faster motion). A flat line says the error does not grow
    with the strain rate; the peak-amplitude ratio beside it says whether the network
    keeps up with the motion (1 = same amplitude).

    Parameters
    ----------
    rate_table : DataFrame
        From :func:`hallnb.evaluation.strainnet.rate_check` (``compared``, ``period_s``,
        ``mean_abs``, ``max_abs``, ``peak_ratio``).
    title : str
        Prefix of the figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        Left: error (rad/m) against period (s), log-log; right: the peak-amplitude ratio.
    """
    need = {"compared", "period_s", "mean_abs", "max_abs", "peak_ratio"}
    if not need <= set(rate_table.columns):
        raise InputError(f"rate_table: expected columns {sorted(need)}, got {list(rate_table)}")
    fig = Figure(figsize=(9, 3.4), constrained_layout=True)
    ax_e, ax_r = fig.subplots(1, 2, gridspec_kw={"width_ratios": (1.6, 1)})
    for k, (name, d) in enumerate(rate_table.groupby("compared", sort=False)):
        d = d.sort_values("period_s")
        color = f"C{k}"
        ax_e.plot(d.period_s, d.mean_abs, "o-", color=color, label=f"{name}: mean")
        ax_e.plot(d.period_s, d.max_abs, "^:", color=color, ms=4, label=f"{name}: max")
        ax_r.plot(d.period_s, d.peak_ratio, "o-", color=color, label=name)

    periods = np.unique(rate_table["period_s"].to_numpy(dtype=float))
    for ax in (ax_e, ax_r):
        ax.set_xscale("log")
        ax.set_xticks(periods)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.tick_params(axis="x", labelsize=8)
        ax.set_xlabel("period of the motion (s); left = faster")
        ax.grid(alpha=0.3, which="major")
    ax_e.set_yscale("log")
    ax_e.yaxis.set_minor_formatter(NullFormatter())
    ax_e.set_ylabel("absolute strain error (rad/m)")
    ax_e.legend(fontsize=7, ncol=2)
    ax_r.axhline(1.0, color="k", lw=0.8)
    ax_r.set_ylabel("peak amplitude, predicted / reference")
    fig.suptitle(
        (f"{title}: " if title else "")
        + "does the error grow with the strain rate? (the same motion at faster periods)",
        fontsize=10,
    )
    return fig


def plot_learning_curve(errors: pd.DataFrame, title: str = "") -> Figure:
    """Test error against the share of the training take, one panel per strain axis.

    Parameters
    ----------
    errors : pandas.DataFrame
        Rows of :func:`hallnb.learn.estimators.curve_errors` for one rig and reference
        (``estimator``, ``fraction``, ``take``, ``segment``, ``axis``, ``mean_abs``,
        ``max_abs``); the rows of all test takes at once and all segments pooled are drawn
        (``take`` :data:`hallnb.learn.estimators.ALL_TAKES`, ``segment`` ``all``).
    title : str
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        Solid lines: mean absolute error; dashed: maximum (rad/m, log-log), against the
        share of the training take (%).
    """
    from hallnb.learn.estimators import ALL_TAKES

    d = errors[(errors["take"] == ALL_TAKES) & (errors["segment"] == "all")]
    fig = Figure(figsize=(12, 4.0), layout="constrained")
    axes = fig.subplots(1, 3, sharey=True)
    names = list(dict.fromkeys(d["estimator"]))
    colour = {name: f"C{i}" for i, name in enumerate(names)}
    for ax, axis in zip(axes, STRAIN_AXIS_LABELS):
        for name, g in d[d["axis"] == axis].groupby("estimator", sort=False):
            g = g.sort_values("fraction")
            ax.plot(g["fraction"] * 100, g["mean_abs"], "o-", color=colour[name])
            ax.plot(g["fraction"] * 100, g["max_abs"], "s--", color=colour[name], alpha=0.6, ms=4)
        ax.set(xscale="log", yscale="log", xlabel="share of the training take used (%)")
        ax.set_title(axis)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("absolute strain error (rad/m)")
    handles = [Line2D([], [], color=colour[n], lw=2, label=n) for n in names]
    handles += [
        Line2D([], [], color="k", marker="o", label="mean"),
        Line2D([], [], color="k", marker="s", ls="--", alpha=0.6, label="max"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def plot_coverage(
    coverage: pd.DataFrame, x: str, hue: str | None = None, title: str = ""
) -> Figure:
    """How often an inversion's stated sigma covers its error: 1 and 2 sigma side by side.

    Parameters
    ----------
    coverage : pandas.DataFrame
        :func:`hallnb.learn.inversion.coverage_table` rows with more index levels
        (``take``, ``calibration``...): ``within_1sigma``, ``within_2sigma``.
    x, hue : str
        The index levels of the bar groups and of the bars in a group; every other level
        is averaged.
    title : str
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        Two panels (1 sigma, 2 sigma): the fraction of frames within, dashed at 68.3 % and
        95.4 % (Gaussian errors).
    """
    levels = [x] if hue is None else [x, hue]
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    for ax, (col, want) in zip(fig.subplots(1, 2, sharey=True), (("1", 0.683), ("2", 0.954))):
        m = coverage.groupby(level=levels, sort=False)[f"within_{col}sigma"].mean()
        wide = m.unstack(hue) if hue is not None else m.to_frame(f"within {col} sigma")
        pos = np.arange(len(wide))
        width = 0.8 / max(wide.shape[1], 1)
        for k, name in enumerate(wide.columns):
            ax.bar(pos + (k - (wide.shape[1] - 1) / 2) * width, wide[name], width, label=str(name))
        ax.axhline(want, color="k", ls="--", lw=1, label=f"{100 * want:.1f} % (Gaussian)")
        ax.set_xticks(pos, [str(i) for i in wide.index], rotation=20, fontsize=8)
        ax.set(ylim=(0, 1), title=f"within {col} sigma")
        ax.legend(fontsize=7)
    fig.axes[0].set_ylabel("fraction of frames")
    if title:
        fig.suptitle(title)
    return fig


def plot_inversion_timeseries(
    t: Any,
    inversions: dict[str, tuple[Any, Any]],
    references: dict[str, Any],
    *,
    segment: int = 0,
    max_frames: int = 900,
    title: str = "",
) -> Figure:
    """Inverted strains with their 1-sigma band against reference strains, over time.

    Parameters
    ----------
    t : (n,)
        Time (s).
    inversions : dict
        A label -> ``(q, std)`` (n, N, 3) rad/m, one row of panels each.
    references : dict
        A label -> strains (n, N, 3) rad/m (the labels, the truth...).
    segment : int
        The segment shown (0-based).
    max_frames : int
        The first frames shown.
    title : str
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        One row per inversion, one column per strain axis (rad/m against s).
    """
    k = slice(0, min(len(t), int(max_frames)))
    tt = np.asarray(t, dtype=float)[k]
    fig = Figure(figsize=(14, 2.8 * len(inversions) + 0.4), layout="constrained")
    axes = fig.subplots(len(inversions), 3, sharex=True, squeeze=False)
    for row, (label, (q, std)) in enumerate(inversions.items()):
        for a in range(3):
            ax = axes[row, a]
            for c, (name, ref) in enumerate(references.items()):
                ax.plot(tt, np.asarray(ref)[k, segment, a], color=("k", "0.6")[c % 2], lw=1,
                        label=name)  # fmt: skip
            qa, sa = np.asarray(q)[k, segment, a], np.asarray(std)[k, segment, a]
            ax.plot(tt, qa, "C0", lw=1, label=label)
            ax.fill_between(tt, qa - sa, qa + sa, color="C0", alpha=0.3, label="1 sigma")
            ax.set_title(f"{STRAIN_AXIS_LABELS[a]}, {label}", fontsize=9)
            ax.grid(alpha=0.3)
        axes[row, 0].set_ylabel("rad/m")
    for a in range(3):
        axes[-1, a].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle((f"{title}: " if title else "") + f"segment {segment + 1} (1-sigma band: "
                 "sensor noise only)")  # fmt: skip
    return fig
