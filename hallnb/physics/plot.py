"""Figures of the layout design (notebook 01); each returns its figure.

- :func:`plot_layout`: the sensor and the magnet at rest, side and end view;
- :func:`plot_field_vs_strain`: the field components against each strain alone, with the
  MLX90393's range;
- :func:`plot_omega_slices`: Omega over (h, d) at a few tilts, from a
  :func:`~hallnb.physics.design.grid_search` table;
- :func:`plot_strain_state` and :func:`update_strain_state`: the rod of one constant strain
  and the field at its sensor, redrawn in place for a slider.

Inputs are in SI units (m, rad, rad/m); the axes are in mm and mT. Save figures with
:func:`hallnb.face.outputs.save_figure`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_se3
from hallnb.kernels.rod import STRAIN_AXIS_LABELS, screw_strain
from hallnb.paper import TABLE1_RANGES
from hallnb.physics.magnetics import Layout, field_at_sensor, magnet_rotation
from hallnb.physics.mlx90393 import ANALOG_RANGE_T


def _cylinder_outline(layout: Layout, n: int = 60) -> np.ndarray:
    """Points ``(2, n, 3)`` on the two rims of the magnet at rest, sensor frame (m)."""
    R = magnet_rotation(layout)
    t = np.linspace(0, 2 * np.pi, n)
    r = layout.magnet_diameter / 2
    rims = []
    for z in (-layout.magnet_height / 2, layout.magnet_height / 2):
        local = np.stack([r * np.cos(t), r * np.sin(t), np.full_like(t, z)], -1)
        rims.append(local @ R.T + [layout.d, layout.h, 0.0])
    return np.array(rims)


def plot_layout(layout: Layout, ax: Sequence[Any] | None = None) -> Figure:
    """Drawing of the layout at rest: side view (x-y) and end view (z-y), in mm.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair (m, rad).
    ax : pair of Axes, optional
        Where to draw the two views; default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        The sensor (black), the magnet's rims (red), its axis (blue arrow) and the gap
        ``d`` and offset ``h`` marked.
    """
    if ax is None:
        _, ax = plt.subplots(1, 2, figsize=(9, 4))
    rims = _cylinder_outline(layout) * 1e3
    axis = magnet_rotation(layout)[:, 2]
    c = np.array([layout.d, layout.h, 0.0]) * 1e3
    for a, (i, j), title in zip(ax, ((0, 1), (2, 1)), ("side view", "end view")):
        for rim in rims:
            a.plot(rim[:, i], rim[:, j], color="tab:red")
        for k in range(0, rims.shape[1], 10):
            a.plot(rims[:, k, i], rims[:, k, j], color="tab:red", lw=0.5)
        a.add_patch(plt.Rectangle((-1.5, -0.5), 3, 1, color="k", alpha=0.6))
        a.annotate(
            "",
            c[[i, j]] + 2 * axis[[i, j]],
            c[[i, j]],
            arrowprops=dict(arrowstyle="->", color="tab:blue"),
        )
        a.axhline(0, color="0.6", lw=0.8, ls="--")
        a.set_aspect("equal")
        a.set_title(title)
        a.set_xlabel(["x (rod axis), mm", "y, mm", "z, mm"][i])
        a.set_ylabel("y (offset), mm")
    ax[0].annotate(
        "", (layout.d * 1e3, -1.0), (0.0, -1.0), arrowprops=dict(arrowstyle="<->", color="0.3")
    )
    ax[0].text(layout.d * 500, -1.4, f"d = {layout.d * 1e3:g} mm", ha="center", va="top")
    ax[0].text(layout.d * 1e3 + 0.2, 0.3, f"h = {layout.h * 1e3:g} mm", color="tab:red")
    ax[0].set_ylim(min(-2.5, layout.h * 1e3 - 4.5), layout.h * 1e3 + 4.5)
    ax[0].figure.suptitle(
        f"sensor (black) and magnet (red), tilt {np.rad2deg(layout.theta):g} deg "
        f"from the {layout.tilt_from}, azimuth {np.rad2deg(layout.tilt_azimuth):g} deg"
    )
    return ax[0].figure


def plot_field_vs_strain(
    layout: Layout,
    n: int = 121,
    strain_range: tuple[float, float] = TABLE1_RANGES["strain"],
) -> Figure:
    """Field components against each strain axis, the other two at zero.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    n : int
        Strain values per axis.
    strain_range : (lo, hi)
        Range of each strain (rad/m); default Table I's.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels (torsion, bending y, bending z): ``Bx, By, Bz`` (mT) of
        :func:`~hallnb.physics.magnetics.field_at_sensor` with the sensor's range; the
        title names the layout.
    """
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True, layout="constrained")
    s = np.linspace(*strain_range, n)
    names = tuple(f"{label} k{i + 1}" for i, label in enumerate(STRAIN_AXIS_LABELS))
    lim = ANALOG_RANGE_T * 1e3
    for i, a in enumerate(ax):
        q = np.zeros((n, 3))
        q[:, i] = s
        B = field_at_sensor(layout, q) * 1e3
        for c, lab in enumerate("xyz"):
            a.plot(s, B[:, c], label=f"B{lab}")
        for sign in (1, -1):
            a.axhline(sign * lim, color="r", ls="--", lw=0.8,
                      label=f"sensor range +-{lim:g} mT" if sign > 0 else None)  # fmt: skip
        a.set_xlabel(f"{names[i]} (rad/m)")
        a.grid(alpha=0.3)
    ax[0].set_ylabel("field at the sensor (mT)")
    ax[0].legend(fontsize=8, loc="center left")
    fig.suptitle(
        f"layout h = {layout.h * 1e3:.2g} mm, d = {layout.d * 1e3:.2g} mm, "
        f"theta = {np.rad2deg(layout.theta):.0f} deg: field against each strain alone",
        fontsize=10,
    )
    return fig


def plot_omega_slices(df: pd.DataFrame, n_panels: int = 4) -> Figure:
    """Omega (eq. (5)) over (h, d) at a few tilts, from a grid search table.

    The panels share one logarithmic colour scale from the 2nd to the 98th percentile of
    Omega (one extreme cell would otherwise leave the other panels uniformly dark), and
    a cross marks each infeasible design (``feasible`` column, when present).

    Parameters
    ----------
    df : pandas.DataFrame
        A table of :func:`hallnb.physics.design.grid_search` (``h_mm``, ``d_mm``,
        ``theta_deg``, ``omega_uT_per_rad_m``, optionally ``feasible``).
    n_panels : int
        Tilts shown, evenly picked among the table's.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per tilt, Omega in microtesla per rad/m.
    """
    thetas = np.unique(df["theta_deg"])
    pick = thetas[np.linspace(0, len(thetas) - 1, min(n_panels, len(thetas))).round().astype(int)]
    fig, ax = plt.subplots(
        1,
        len(pick),
        figsize=(2.9 * len(pick) + 1.2, 3.3),
        squeeze=False,
        sharey=True,
        layout="constrained",
    )
    om = df["omega_uT_per_rad_m"].to_numpy(dtype=float)
    pos = om[np.isfinite(om) & (om > 0)]
    lo, hi = np.percentile(pos, [2, 98]) if pos.size else (1e-3, 1.0)
    norm = LogNorm(vmin=lo, vmax=max(hi, lo * 1.01), clip=True)
    im = None
    for a, t in zip(ax[0], pick):
        sub = df[df.theta_deg == t]
        grid = sub.pivot(index="h_mm", columns="d_mm", values="omega_uT_per_rad_m")
        im = a.pcolormesh(grid.columns, grid.index, grid.values, norm=norm, shading="nearest")
        if "feasible" in sub:
            bad = sub[~sub["feasible"].astype(bool)]
            a.scatter(bad.d_mm, bad.h_mm, marker="x", color="w", s=18, lw=1)
        a.set_title(f"theta = {t:g} deg", fontsize=10)
        a.set_xlabel("d (mm)")
    ax[0, 0].set_ylabel("h (mm)")
    if im is not None:  # (pick holds at least one tilt)
        fig.colorbar(im, ax=ax[0].tolist(), label="Omega (uT per rad/m), log scale")
    if "feasible" in df:
        fig.suptitle(
            "x: infeasible (field beyond the sensor's range)", fontsize=9, x=0.01, ha="left"
        )
    return fig


def _strain_state_data(
    layout: Layout, q: np.ndarray, length: float
) -> tuple[np.ndarray, list[tuple[float, float]], np.ndarray]:
    """Rod points (40, 3) mm, the equal-scale axis limits and the field (3,) mT."""
    X = np.linspace(0, length, 40)
    p = exp_se3(screw_strain(q)[None] * X[:, None])[:, :3, 3] * 1e3
    span = max(float(np.ptp(p, axis=0).max()), 1.0)
    mid = (p.max(axis=0) + p.min(axis=0)) / 2
    limits = [(m - span / 2, m + span / 2) for m in mid]
    return p, limits, field_at_sensor(layout, q) * 1e3


def plot_strain_state(
    layout: Layout, q: np.ndarray, length: float = 50e-3, ax: Sequence[Any] | None = None
) -> Figure:
    """The rod (PCAS, constant strain, eq. (2)) and the field at its sensor for one strain.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    q : array_like, shape (3,)
        Torsion, bending y and bending z (rad/m).
    length : float
        Rod length (m).
    ax : pair of Axes, optional
        A 3D axes for the rod and an axes for the field; default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        Redraw it for another strain with :func:`update_strain_state`.
    """
    q = np.asarray(q, dtype=float)
    if ax is None:
        fig = plt.figure(figsize=(10, 4.2))
        gs = fig.add_gridspec(1, 2, width_ratios=(1.25, 1), wspace=0.3)
        ax = (fig.add_subplot(gs[0], projection="3d"), fig.add_subplot(gs[1]))
    ax[0].plot([], [], [], lw=3, gid="strain-state-rod")  # drawn by update_strain_state
    ax[0].scatter(0.0, 0.0, 0.0, color="k", s=20, label="clamped base")
    ax[0].set_xlabel("x (mm)", labelpad=2)
    ax[0].set_ylabel("y (mm)", labelpad=2)
    ax[0].set_zlabel("z (mm)", labelpad=2)
    ax[0].tick_params(labelsize=7, pad=0)
    ax[0].set_gid("strain-state-rod-axes")
    bars = ax[1].bar(["Bx", "By", "Bz"], np.zeros(3), color=["tab:blue", "tab:orange", "tab:green"])
    for i, bar in enumerate(bars):
        bar.set_gid(f"strain-state-B{i}")
    range_mt = ANALOG_RANGE_T * 1e3
    ax[1].axhline(range_mt, color="r", ls="--", lw=0.8, label=f"sensor range +-{range_mt:g} mT")
    ax[1].axhline(-range_mt, color="r", ls="--", lw=0.8)
    ax[1].set_ylim(-1.2 * range_mt, 1.2 * range_mt)
    ax[1].set_ylabel("field (mT)")
    ax[1].set_title("field at the sensor", fontsize=10)
    ax[1].legend(loc="lower left", fontsize=8)
    ax[1].grid(axis="y", alpha=0.3)
    return update_strain_state(ax[0].figure, layout, q, length)


def _by_gid(fig: Figure, gid: str) -> Any:
    found = fig.findobj(lambda a: a.get_gid() == gid)
    if not found:
        raise InputError(f"fig: expected a figure of plot_strain_state, found no {gid!r}")
    return found[0]


def update_strain_state(
    fig: Figure, layout: Layout, q: np.ndarray, length: float = 50e-3
) -> Figure:
    """Redraw a figure of :func:`plot_strain_state` in place for the strain ``q``.

    One field evaluation and the rod's 40 points; the artists are moved, not rebuilt
    (for a live canvas: :func:`hallnb.face.interactive.slider_or_static` with ``update``).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        A figure of :func:`plot_strain_state`
        (:class:`~hallnb.errors.InputError` otherwise).
    layout : Layout
        The sensor/magnet pair.
    q : array_like, shape (3,)
        Torsion, bending y and bending z (rad/m).
    length : float
        Rod length (m).

    Returns
    -------
    matplotlib.figure.Figure
        ``fig`` itself.
    """
    q = np.asarray(q, dtype=float)
    p, limits, B = _strain_state_data(layout, q, length)
    rod = _by_gid(fig, "strain-state-rod")
    rod.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
    ax = _by_gid(fig, "strain-state-rod-axes")
    for set_lim, lim in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), limits):
        set_lim(*lim)  # equal scale on the three axes
    title = f"rod, q = ({q[0]:.0f}, {q[1]:.0f}, {q[2]:.0f}) rad/m\n(torsion, bend y, bend z)"
    ax.set_title(title, fontsize=10)
    for i in range(3):
        _by_gid(fig, f"strain-state-B{i}").set_height(B[i])
    return fig
