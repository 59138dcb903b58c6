"""The ground-truth stage's figures (notebook 03): the hard parts, for the notebook's cells.

The only module of the data stage that imports matplotlib. Each returns a
:class:`matplotlib.figure.Figure`; the notebook picks the takes, sets limits and saves.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from hallnb.data.clock import ClockMap
from hallnb.data.markerfit import LABEL_UNCERTAIN
from hallnb.data.tables import _stacked, strain_sd_columns, table_sizes, table_strains
from hallnb.kernels.rod import STRAIN_AXIS_LABELS


def plot_alignment(
    clock: ClockMap,
    title: str = "",
    true_clock: ClockMap | None = None,
    t_board: np.ndarray | None = None,
) -> Figure:
    """The clock map of a take: window lags ``t_mocap - t_board`` (ms) against board time
    since the first sensor line, relative to the estimated lag at that line (the board
    clock is never rebased), with the estimated line and, when given, a true one.

    Parameters
    ----------
    clock : hallnb.data.clock.ClockMap
        The estimated map (its window lags are drawn).
    title : str
    true_clock : hallnb.data.clock.ClockMap, optional
        A reference map to draw dashed (the simulator's).
    t_board : (n,) array, optional
        Board times (s) to draw the lines over; default the windows' span.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(6.4, 3.2), constrained_layout=True)
    ax = fig.add_subplot()
    W = np.asarray(clock.lags).reshape(-1, 3)
    tb = np.asarray(t_board, dtype=float) if t_board is not None else W[:, 0]
    if tb.size < 2:
        tb = np.array([0.0, 1.0]) + (W[0, 0] if len(W) else 0.0)
    t0 = float(clock.t_board_first) if np.isfinite(clock.t_board_first) else float(tb[0])
    lag0 = float(clock.to_mocap(t0)) - t0
    if len(W):
        ax.plot(W[:, 0] - t0, 1e3 * (W[:, 1] - lag0), "o", ms=4, label="window lags")
    ax.plot(tb - t0, 1e3 * (clock.to_mocap(tb) - tb - lag0), "-", label="estimated map")
    if true_clock is not None:
        ax.plot(tb - t0, 1e3 * (true_clock.to_mocap(tb) - tb - lag0), "--", label="true map")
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


def plot_labels(table: pd.DataFrame, title: str = "", seconds: float | None = None) -> Figure:
    """The ground truth of a processed take: each segment's strains over the take with
    the labels' 1-sigma band, the flagged labels (left out of training) in red.

    Parameters
    ----------
    table : pandas.DataFrame
        A processed table (docs/groundtruth.md).
    title : str
    seconds : float, optional
        Only the first ``seconds`` of the take.

    Returns
    -------
    matplotlib.figure.Figure
        One row per segment, one column per strain axis (rad/m against board seconds).
    """
    t = table["t"].to_numpy(float)
    t = t - t[0]
    keep = t <= seconds if seconds is not None else np.ones(t.size, bool)
    q = table_strains(table)[keep]
    n_seg = table_sizes(table)[1]
    has_sd = strain_sd_columns(1)[0] in table
    sd = _stacked(table, strain_sd_columns, n_seg)[keep] if has_sd else np.zeros_like(q)
    flagged = (table["label_status"].to_numpy() == LABEL_UNCERTAIN)[keep]
    t = t[keep]
    fig = Figure(figsize=(9, 1.7 * n_seg + 0.8), constrained_layout=True)
    axs = fig.subplots(n_seg, 3, squeeze=False, sharex=True)
    for i in range(n_seg):
        for a in range(3):
            ax = axs[i, a]
            ax.fill_between(t, q[:, i, a] - sd[:, i, a], q[:, i, a] + sd[:, i, a],
                            color="tab:blue", alpha=0.25, lw=0, label="1 sigma")  # fmt: skip
            ax.plot(t, q[:, i, a], lw=0.6, color="tab:blue", label="ground truth")
            ax.plot(t[flagged], q[flagged, i, a], ".", ms=1.5, color="tab:red", label="flagged")
            ax.set_title(f"segment {i + 1}, {STRAIN_AXIS_LABELS[a]}", fontsize=8)
            ax.grid(alpha=0.3)
            if a == 0:
                ax.set_ylabel("rad/m")
    for a in range(3):
        axs[-1, a].set_xlabel("board time since the first line (s)")
    axs[0, 0].legend(fontsize=7)
    share = f"{100 * flagged.mean():.1f} % of the labels flagged" if flagged.size else ""
    fig.suptitle((f"{title}: " if title else "") + share, fontsize=10)
    return fig
