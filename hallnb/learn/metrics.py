"""Errors of strain predictions, the paper's numbers beside ours, and the figures.

Per-axis maximum and mean absolute error and RMSE in rad/m (Sec. III-C and III-D of
the paper report the first two), with the median and the 95th and 99th percentile of the
absolute error beside them (one wrong label can make the maximum), a comparison frame
with the paper's values (SPEC section 8), and matplotlib figures in the style of the
paper's Fig. 6 and Fig. 8 (true against predicted strain over time), an error histogram
and the training curve. The figures are :class:`matplotlib.figure.Figure` objects built
without pyplot; save them with :func:`hallnb.face.outputs.save_figure`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from hallnb.errors import InputError
from hallnb.kernels._checks import as_batch
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.paper import STRAIN_ERRORS

__all__ = [
    "compare_with_paper",
    "plot_error_histogram",
    "plot_rate_check",
    "plot_strain_timeseries",
    "plot_training_curve",
    "strain_errors",
]


def _pair(q_true: Any, q_pred: Any) -> tuple[np.ndarray, np.ndarray]:
    a = as_batch(q_true, (3,), "q_true (strains, rad/m)")
    b = as_batch(q_pred, (3,), "q_pred (strains, rad/m)")
    if a.shape != b.shape:
        raise InputError(f"q_true and q_pred: expected the same shape, got {a.shape} and {b.shape}")
    if a.size == 0:
        raise InputError("q_true: expected at least one frame, got none")
    return a, b


def strain_errors(q_true: Any, q_pred: Any, *, per_segment: bool = False) -> pd.DataFrame:
    """Per-axis error of predicted strains.

    Parameters
    ----------
    q_true, q_pred : (n, 3) or (n, n_segments, 3)
        Reference and predicted strains (rad/m).
    per_segment : bool
        With ``(n, n_segments, 3)`` input: one row per (segment, axis) instead of pooling
        all segments (the paper pools the three segments' errors).

    Returns
    -------
    pandas.DataFrame
        Index: axis names (torsion, bending y, bending z), or (segment, axis); columns
        ``max_abs``, ``mean_abs``, ``median_abs``, ``p95_abs``, ``p99_abs`` (the median
        and the 95th and 99th percentile of the absolute error, numpy's linear
        interpolation), ``rmse`` in rad/m, and ``n`` frames.
    """
    a, b = _pair(q_true, q_pred)
    e = b - a
    if per_segment and e.ndim == 3:
        rows = []
        for s in range(e.shape[1]):
            df = strain_errors(a[:, s], b[:, s])
            df.index = pd.MultiIndex.from_product([[s + 1], df.index], names=["segment", "axis"])
            rows.append(df)
        return pd.concat(rows)
    e = e.reshape(-1, 3)
    a = np.abs(e)
    p50, p95, p99 = np.percentile(a, [50.0, 95.0, 99.0], axis=0)
    df = pd.DataFrame(
        {
            "max_abs": a.max(axis=0),
            "mean_abs": a.mean(axis=0),
            "median_abs": p50,
            "p95_abs": p95,
            "p99_abs": p99,
            "rmse": np.sqrt(np.mean(e**2, axis=0)),
            "n": np.full(3, len(e)),
        },
        index=pd.Index(STRAIN_AXIS_LABELS, name="axis"),
    )
    return df


def compare_with_paper(errors: pd.DataFrame, case: str) -> pd.DataFrame:
    """Our per-axis errors beside the paper's.

    Parameters
    ----------
    errors : DataFrame
        From :func:`strain_errors` (pooled over segments); only its ``max_abs``,
        ``mean_abs`` and ``rmse`` are used (the paper gives no percentiles).
    case : {"one segment", "three segments"}

    Returns
    -------
    pandas.DataFrame
        Index: axis; columns ``max_abs ours``, ``max_abs paper``, ``mean_abs ours``,
        ``mean_abs paper``, ``rmse ours`` (rad/m; the paper gives no RMSE).
    """
    if case not in STRAIN_ERRORS:
        raise InputError(f"case: expected one of {list(STRAIN_ERRORS)}, got {case!r}")
    missing = {"max_abs", "mean_abs", "rmse"} - set(errors.columns)
    if missing or list(errors.index) != list(STRAIN_AXIS_LABELS):
        raise InputError(
            "errors: expected the pooled frame of strain_errors (index "
            f"{list(STRAIN_AXIS_LABELS)}),"
            f" got index {list(errors.index)} and columns {list(errors.columns)}"
        )
    paper = STRAIN_ERRORS[case]
    return pd.DataFrame(
        {
            "max_abs ours": errors["max_abs"].to_numpy(),
            "max_abs paper": paper.max_abs,
            "mean_abs ours": errors["mean_abs"].to_numpy(),
            "mean_abs paper": paper.mean_abs,
            "rmse ours": errors["rmse"].to_numpy(),
        },
        index=pd.Index(STRAIN_AXIS_LABELS, name="axis"),
    )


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
    """Histogram of the signed error ``q_pred - q_true`` (rad/m) per axis, pooled over
    segments."""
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

    ``history`` is a :class:`hallnb.learn.strainnet.TrainHistory` (``net.history``) or a list of
    them (one per segment, ``[n.history for n in net_set.nets]``).
    """
    hs = list(history) if isinstance(history, (list, tuple)) else [history]
    if not hs or not all(hasattr(h, "train_mse") for h in hs):
        raise InputError(f"history: expected TrainHistory objects, got {history!r}")
    labels = list(labels) if labels is not None else [f"segment {i + 1}" for i in range(len(hs))]
    from matplotlib.lines import Line2D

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
    from matplotlib.ticker import NullFormatter, ScalarFormatter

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
