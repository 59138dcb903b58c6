"""Figures of the learning stage; each returns its :class:`matplotlib.figure.Figure`.

- :func:`plot_strain_timeseries`: true against predicted strain over time (the paper's
  Fig. 6 and Fig. 8 style);
- :func:`plot_error_histogram`: the signed error per strain axis;
- :func:`plot_training_curve`: the strain network's training and validation loss;
- :func:`plot_rate_check`: the error against the speed of the motion (notebook 04);
- :func:`plot_learning_curve`: test error against the share of the training take
  (:func:`hallnb.learn.calibration.learning_curve`, notebook 06).

Strains are in rad/m, times in s. All but :func:`plot_learning_curve` build their figure
without pyplot. Save figures with :func:`hallnb.face.outputs.save_figure`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import NullFormatter, ScalarFormatter

from hallnb.errors import InputError
from hallnb.kernels.rod import STRAIN_AXES, STRAIN_AXIS_LABELS
from hallnb.learn.metrics import _pair

__all__ = [
    "plot_error_histogram",
    "plot_learning_curve",
    "plot_rate_check",
    "plot_strain_timeseries",
    "plot_training_curve",
]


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
    history: Any | Sequence[Any], *, labels: Sequence[str] | None = None
) -> Figure:
    """Training and validation MSE (scaled units) per epoch, log scale.

    Parameters
    ----------
    history : TrainHistory or sequence of TrainHistory
        A :class:`hallnb.learn.strainnet.TrainHistory` (``net.history``) or a list of them
        (one per segment, ``[n.history for n in net_set.nets]``).
    labels : sequence of str, optional
        One per history; default ``segment 1``, ``segment 2``...

    Returns
    -------
    matplotlib.figure.Figure
        Solid: training, dashed: validation; a thin vertical line at each best epoch.
    """
    hs = list(history) if isinstance(history, (list, tuple)) else [history]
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


def plot_learning_curve(df: pd.DataFrame, segment: int | None = None) -> Figure:
    """Test error against training fraction, one panel per strain axis.

    Parameters
    ----------
    df : pandas.DataFrame
        From :func:`hallnb.learn.calibration.learning_curve` (``estimator``,
        ``fraction``, ``segment``, ``axis``, ``mean_abs``, ``max_abs``).
    segment : int, optional
        One pair; None averages the means (and takes the largest maximum) over pairs.

    Returns
    -------
    matplotlib.figure.Figure
        Solid lines: mean absolute error; dashed: maximum (rad/m, log-log), against the
        share of the training take (%).
    """
    d = df if segment is None else df[df["segment"] == segment]
    agg = d.groupby(["estimator", "fraction", "axis"], as_index=False).agg(
        mean_abs=("mean_abs", "mean"), max_abs=("max_abs", "max")
    )

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.0), sharey=True, layout="constrained")
    names = list(dict.fromkeys(agg["estimator"]))
    colour = {name: f"C{i}" for i, name in enumerate(names)}
    for ax, axis in zip(axes, STRAIN_AXES):
        for name, g in agg[agg["axis"] == axis].groupby("estimator", sort=False):
            g = g.sort_values("fraction")
            c = colour[name]
            ax.plot(g["fraction"] * 100, g["mean_abs"], "o-", color=c)
            ax.plot(g["fraction"] * 100, g["max_abs"], "s--", color=c, alpha=0.6, ms=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("share of the training take used (%)")
        ax.set_title(axis.replace("_", " "))
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("absolute strain error (rad/m)")
    handles = [Line2D([], [], color=colour[n], lw=2, label=n) for n in names]
    handles += [
        Line2D([], [], color="k", marker="o", label="mean"),
        Line2D([], [], color="k", marker="s", ls="--", alpha=0.6, label="max"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8)
    return fig
