"""The figures of the evaluation (notebooks 03 and 08): the ground truth against the
simulator's truth; the only evaluation module that imports matplotlib.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from hallnb.data.tables import table_strains
from hallnb.data.takes import ProcessedTake
from hallnb.errors import InputError
from hallnb.evaluation.truth import truth_rows
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.rig.sim import Truth


def _rows_of(res: ProcessedTake, truth: Truth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The table's board time from its first row (s), strains and rows of the truth."""
    t = res.table["t"].to_numpy(float)
    return t - t[0], table_strains(res.table), truth_rows(truth, t)


def plot_smoothing(
    res: ProcessedTake,
    truth: Truth,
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


def plot_strain_error_over_take(
    res: ProcessedTake, truth: Truth, title: str = "", threshold: float = 5.0
) -> Figure:
    """Ground truth minus the true PCAS strain (``sensor_pcas``) over the *whole* take,
    one panel per segment and axis, with its RMS and the share of frames more than
    ``threshold`` rad/m off: where the eq. (7) fit switched minima shows as spikes."""
    t, q, rows_i = _rows_of(res, truth)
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
    res: ProcessedTake, truth: Truth, seconds: float = 20.0, title: str = ""
) -> Figure:
    """Ground-truth strains of the table against the truth (``sensor_pcas``, and
    ``sensor_u`` dotted) over the first ``seconds`` of the take, one panel per segment
    and axis."""
    t, q, rows_i = _rows_of(res, truth)
    keep = (t <= seconds) & (rows_i >= 0)
    rows = rows_i[keep]
    pcas, u = np.asarray(truth["sensor_pcas"]), np.asarray(truth["sensor_u"])
    N = q.shape[1]
    fig = Figure(figsize=(9, 1.9 * N + 0.6), constrained_layout=True)
    axs = fig.subplots(N, 3, squeeze=False, sharex=True)
    for i in range(N):
        for a in range(3):
            ax = axs[i, a]
            ax.plot(t[keep], pcas[rows, i, a], lw=1.5, label="truth (PCAS)")
            ax.plot(t[keep], u[rows, i, a], ":", lw=1, label="truth (mean)")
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
