"""Layout design: Omega of eq. (5) per layout, Table II and the grid search of Table I's box.

A layout (:class:`~hallnb.physics.magnetics.Layout`) is scored by Omega, the worst-case
sensitivity of its strain-to-field map (eq. (5), :func:`hallnb.physics.omega.omega`), over
a regular grid of strains in the cube of Table I (:func:`strain_grid`). This module holds
the readings of the geometry the paper leaves open (:data:`INTERPRETATIONS`), the field
range against the MLX90393's (:func:`field_range`, :func:`worst_case_peak_field` over the
fabrication tolerances), the ten rows of Table II (:func:`table2`), the grid search over
(h, d, theta) (:func:`grid_search`) and the studies of notebook 01. Figures are in
:mod:`hallnb.physics.plot`.
"""

from __future__ import annotations

import concurrent.futures as cf
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.paper import TABLE1_RANGES, table2_frame
from hallnb.physics.magnetics import Layout, field_at_sensor
from hallnb.physics.mlx90393 import ANALOG_RANGE_T
from hallnb.physics.omega import omega
from hallnb.progress import progress as progress_bar

# --------------------------------------------------------------------------- layouts


def strain_grid(
    n_per_axis: int = 31, strain_range: tuple[float, float] = TABLE1_RANGES["strain"]
) -> np.ndarray:
    """Regular grid of strains over the cube of Table I.

    Parameters
    ----------
    n_per_axis : int
        Points per strain axis, at least 2.
    strain_range : (lo, hi)
        Range of every axis (rad/m); default Table I's ``[-30, 30]``.

    Returns
    -------
    (n_per_axis**3, 3) array
        Strains ``(torsion, bending y, bending z)`` (rad/m), the last axis fastest.
    """
    if int(n_per_axis) != n_per_axis or n_per_axis < 2:
        raise InputError(f"strain_grid: expected n_per_axis >= 2 (an int), got {n_per_axis!r}")
    lo, hi = (float(v) for v in strain_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"strain_grid: expected a range lo < hi, got {strain_range!r}")
    g = np.linspace(lo, hi, int(n_per_axis))
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


@dataclass(frozen=True)
class Interpretation:
    """A reading of the geometry that the paper leaves open (SPEC section 3).

    Parameters
    ----------
    name : str
        Its name in the tables of notebook 01.
    tilt_from : {"axis", "plane"}
        Passed to :class:`~hallnb.physics.magnetics.Layout`: ``theta`` measured from
        the rod axis or from the cross-section plane.
    tilt_azimuth_deg : float
        Direction in the cross-section towards which the axis tips (deg), passed to
        ``Layout.tilt_azimuth`` in radians: 0 towards the offset, 90 tangential.
    """

    name: str
    tilt_from: str = "axis"
    tilt_azimuth_deg: float = 90.0

    def layout(self, h_mm: float, d_mm: float, theta_deg: float, **kw: object) -> Layout:
        """The layout of a design in the paper's units under this reading.

        Parameters
        ----------
        h_mm, d_mm : float
            Offset and gap (mm).
        theta_deg : float
            Tilt (deg).
        **kw
            Other :class:`~hallnb.physics.magnetics.Layout` fields (SI).

        Returns
        -------
        Layout
            Raises :class:`~hallnb.errors.InputError` where the design is not buildable.
        """
        return Layout.from_mm_deg(
            h_mm,
            d_mm,
            theta_deg,
            tilt_from=self.tilt_from,
            tilt_azimuth=float(np.deg2rad(self.tilt_azimuth_deg)),
            **kw,
        )


#: The readings compared in notebook 01. "axis-tangential" is the package default.
INTERPRETATIONS = (
    Interpretation("axis-tangential", "axis", 90.0),
    Interpretation("axis-offset-plane", "axis", 0.0),
    Interpretation("plane-tangential", "plane", 90.0),
    Interpretation("plane-offset-plane", "plane", 0.0),
    Interpretation("axis-az20", "axis", 20.0),
    Interpretation("axis-az70", "axis", 70.0),
)


def _samples(q: np.ndarray | None, n_per_axis: int) -> np.ndarray:
    return strain_grid(n_per_axis) if q is None else as_batch(q, (3,), "q (strains, rad/m)")


def omega_of_layout(layout: Layout, q: np.ndarray | None = None, n_per_axis: int = 11) -> float:
    """Omega of eq. (5) for one layout.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    q : (n, 3) array, optional
        Strain samples (rad/m); default :func:`strain_grid` of ``n_per_axis``.
    n_per_axis : int
        Grid points per axis when ``q`` is not given (``n_per_axis**3`` samples).

    Returns
    -------
    float
        Omega (T per rad/m) of :func:`~hallnb.physics.magnetics.field_at_sensor` over the
        samples.
    """
    q = _samples(q, n_per_axis)
    return omega(field_at_sensor(layout, q), q)


def field_range(layout: Layout, q: np.ndarray | None = None, n_per_axis: int = 11) -> dict:
    """Field statistics of a layout over the strain samples.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    q : (n, 3) array, optional
        Strain samples (rad/m); default :func:`strain_grid` of ``n_per_axis``.
    n_per_axis : int
        Grid points per axis when ``q`` is not given.

    Returns
    -------
    dict
        ``peak_component_T`` (largest |field component|), ``peak_norm_T`` and
        ``min_norm_T`` (largest and least |B|), ``mean_change_T`` (mean |B - B_rest|),
        all floats in T, and ``rest_field_T``, the field at zero strain, ``(3,)`` T.
    """
    q = _samples(q, n_per_axis)
    B = field_at_sensor(layout, q)
    B0 = field_at_sensor(layout, np.zeros(3))
    norm = np.linalg.norm(B, axis=1)
    return {
        "peak_component_T": float(np.abs(B).max()),
        "peak_norm_T": float(norm.max()),
        "min_norm_T": float(norm.min()),
        "mean_change_T": float(np.linalg.norm(B - B0, axis=1).mean()),
        "rest_field_T": B0,
    }


def fabrication_corners(
    layout: Layout,
    dh: float = 0.3e-3,
    dd: float = 0.3e-3,
    dtheta: float = float(np.deg2rad(3.0)),
    dJ: float = 0.05,
) -> list[Layout]:
    """The layout and the 16 corners of its fabrication tolerance box (h, d, theta, J).

    Parameters
    ----------
    layout : Layout
        The nominal design.
    dh, dd : float
        Tolerance of the offset and of the gap (m).
    dtheta : float
        Tolerance of the tilt (rad).
    dJ : float
        Relative tolerance of the magnet's polarisation.

    Returns
    -------
    list of Layout
        The nominal layout first, then the buildable corners (``h`` floored at 0, the
        tilt clipped to [0, 90] deg; corners where the magnet overlaps the sensor are
        left out).
    """
    out = [layout]
    for sh, sd, st, sj in itertools.product((-1, 1), repeat=4):
        try:
            out.append(
                layout.with_(
                    h=max(layout.h + sh * dh, 0.0),
                    d=layout.d + sd * dd,
                    theta=float(np.clip(layout.theta + st * dtheta, 0.0, np.pi / 2)),
                    polarization=layout.polarization * (1 + sj * dJ),
                )
            )
        except InputError:
            continue
    return out


def worst_case_peak_field(layout: Layout, n_per_axis: int = 11, **tolerances: float) -> float:
    """Largest |field component| over the strain cube and the fabrication corners.

    Parameters
    ----------
    layout : Layout
        The nominal design.
    n_per_axis : int
        Grid points per strain axis (:func:`strain_grid`).
    **tolerances
        ``dh``, ``dd``, ``dtheta``, ``dJ`` of :func:`fabrication_corners`.

    Returns
    -------
    float
        The peak component (T) over all samples and corners.
    """
    return _worst_peak(layout, strain_grid(n_per_axis), **tolerances)


def _worst_peak(layout: Layout, q: np.ndarray, **tolerances: float) -> float:
    """Largest |field component| (T) over the strains ``q`` and the fabrication corners."""
    return max(
        float(np.abs(field_at_sensor(c, q)).max())
        for c in fabrication_corners(layout, **tolerances)
    )


# --------------------------------------------------------------------------- Table II


def table2(
    interp: Interpretation = INTERPRETATIONS[0], n_per_axis: int = 11
) -> tuple[pd.DataFrame, float]:
    """Our Omega (eq. (5)) beside the paper's for the ten rows of Table II.

    Parameters
    ----------
    interp : Interpretation
        The geometry reading.
    n_per_axis : int
        Strain grid points per axis (:func:`strain_grid`).

    Returns
    -------
    pandas.DataFrame
        The columns of :func:`hallnb.paper.table2_frame` (h, d in mm, theta in deg, the
        paper's Omega in microtesla per rad/m), with
        ``omega_ours_uT_per_rad_m`` (microtesla per rad/m, the paper's unit ``1e-3 mT``
        per rad/m), ``ratio_ours_over_paper`` and ``peak_component_mT`` (NaN where not
        buildable), ``note`` last (why a row is not buildable).
    float
        Spearman's rank correlation of ours against the paper's over the buildable rows.
    """
    from scipy.stats import spearmanr

    q = strain_grid(n_per_axis)
    rows = []
    for rec in table2_frame().itertuples(index=False):
        row = {**rec._asdict(), "omega_ours_uT_per_rad_m": np.nan, "peak_component_mT": np.nan}
        try:
            lay = interp.layout(rec.h_mm, rec.d_mm, rec.theta_deg)
        except InputError as exc:
            rows.append({**row, "note": str(exc)})
            continue
        B = field_at_sensor(lay, q)
        row.update(
            omega_ours_uT_per_rad_m=omega(B, q) * 1e6, peak_component_mT=np.abs(B).max() * 1e3
        )
        rows.append({**row, "note": ""})
    df = pd.DataFrame(rows)
    ratio = df["omega_ours_uT_per_rad_m"] / df["omega_paper_uT_per_rad_m"]
    df.insert(df.columns.get_loc("peak_component_mT"), "ratio_ours_over_paper", ratio)
    ok = df["omega_ours_uT_per_rad_m"].notna()
    rho = float(
        spearmanr(df.loc[ok, "omega_paper_uT_per_rad_m"], df.loc[ok, "omega_ours_uT_per_rad_m"])[0]
    )
    return df, rho


# --------------------------------------------------------------------------- grid search


#: The values of a :func:`grid_search` row, NaN for a design that cannot be built.
_DESIGN_VALUES = ("omega_uT_per_rad_m", "peak_component_mT", "worst_case_peak_mT")


def _design_row(rec: dict, interp: Interpretation, layout_kw: dict, q: np.ndarray) -> dict:
    """A :func:`grid_search` row: Omega, nominal and worst-case peak field, feasibility
    (NaN, and why, for a design that cannot be built)."""
    try:
        lay = interp.layout(rec["h_mm"], rec["d_mm"], rec["theta_deg"], **layout_kw)
    except InputError as exc:
        unknown = dict.fromkeys(_DESIGN_VALUES, np.nan)
        return {**rec, **unknown, "feasible": False, "note": str(exc)}
    B = field_at_sensor(lay, q)
    worst = _worst_peak(lay, q)
    feasible = worst < ANALOG_RANGE_T
    return {
        **rec,
        "omega_uT_per_rad_m": omega(B, q) * 1e6,
        "peak_component_mT": float(np.abs(B).max() * 1e3),
        "worst_case_peak_mT": worst * 1e3,
        "feasible": feasible,
        "note": ""
        if feasible
        else (
            f"field beyond the sensor's {ANALOG_RANGE_T * 1e3:g} mT range "
            f"({worst * 1e3:.1f} mT worst case over the fabrication tolerances)"
        ),
    }


def _evaluate_designs(args: tuple) -> list[dict]:
    """Worker of :func:`grid_search`: the rows of a batch of designs (picklable)."""
    designs, interp, n_per_axis, layout_kw = args
    q = strain_grid(n_per_axis)
    keys = ("h_mm", "d_mm", "theta_deg")
    return [_design_row(dict(zip(keys, d)), interp, layout_kw, q) for d in designs]


def _design_axes(
    h_mm: Sequence[float] | int, d_mm: Sequence[float] | int, theta_deg: Sequence[float] | int
) -> list[np.ndarray]:
    """The values of h, d and theta of :func:`grid_search` (a count: evenly over Table I)."""
    axes = []
    for name, v in (("h_mm", h_mm), ("d_mm", d_mm), ("theta_deg", theta_deg)):
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            if v < 1:
                raise InputError(f"grid_search: expected {name} >= 1 values, got {v}")
            lo, hi = TABLE1_RANGES[name]
            axes.append(np.linspace(lo, hi, int(v)) if v > 1 else np.array([(lo + hi) / 2]))
        else:
            arr = np.atleast_1d(np.asarray(v, dtype=float))
            if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
                raise InputError(f"grid_search: expected {name} as finite values, got {v!r}")
            axes.append(arr)
    return axes


def _is_dask_client(obj: object) -> bool:
    """Whether ``obj`` looks like a ``distributed.Client`` (not its executor)."""
    return all(hasattr(obj, a) for a in ("submit", "gather", "scheduler_info", "get_executor"))


def _run_batches(ex: Any, tasks: list[tuple], n_designs: int, progress: bool) -> list[dict]:
    """Submit the batches of :func:`grid_search` to ``ex`` and gather their rows."""
    rows: list[dict] = []
    futures = [ex.submit(_evaluate_designs, t) for t in tasks]
    with progress_bar(total=n_designs, desc="grid search", disable=not progress) as bar:
        for fut in cf.as_completed(futures):
            res = fut.result()
            rows.extend(res)
            bar.update(len(res))
    return rows


def _ranked(rows: list[dict]) -> pd.DataFrame:
    """The rows of :func:`grid_search` sorted by design, with the ``rank`` of the feasible."""
    df = pd.DataFrame(rows).sort_values(["h_mm", "d_mm", "theta_deg"]).reset_index(drop=True)
    df["feasible"] = df["feasible"].astype(bool)
    om = df["omega_uT_per_rad_m"].where(df["feasible"])
    df.insert(len(df.columns) - 1, "rank", om.rank(ascending=False, method="min"))
    return df


def grid_search(
    h_mm: Sequence[float] | int = 4,
    d_mm: Sequence[float] | int = 4,
    theta_deg: Sequence[float] | int = 5,
    *,
    interp: Interpretation = INTERPRETATIONS[0],
    n_per_axis: int = 11,
    executor: cf.Executor | Any | None = None,
    batch: int = 4,
    progress: bool = True,
    layout_kw: dict | None = None,
) -> pd.DataFrame:
    """Omega of eq. (5) over a grid of designs in the box of Table I.

    Parameters
    ----------
    h_mm, d_mm, theta_deg : sequence of floats, or int
        Values of each design parameter (mm, mm, deg); an int ``k`` means ``k`` values
        evenly spaced over Table I's range.
    interp : Interpretation
        The geometry reading.
    n_per_axis : int
        Strain samples per axis (``n_per_axis**3`` samples over Table I's cube).
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where to run the batches: any Executor (a process pool, a thread pool, a cluster
        executor such as dask.distributed's ``Client.get_executor()``) or a
        ``distributed.Client`` itself (its executor is used); neither is shut down here.
        By default a ``ProcessPoolExecutor`` is created and shut down here. The batches
        and their results travel by pickle; the workers need the same ``hallnb``.
    batch : int
        Designs per task.
    progress : bool
        Show a tqdm progress bar.
    layout_kw : dict, optional
        Extra :class:`~hallnb.physics.magnetics.Layout` fields (magnet size, polarization...).

    Returns
    -------
    pandas.DataFrame
        One row per design, sorted by the design: ``h_mm, d_mm, theta_deg,
        omega_uT_per_rad_m`` (microtesla per rad/m, the paper's unit),
        ``peak_component_mT`` (largest field component over the strain samples, nominal
        design), ``worst_case_peak_mT`` (the same over the fabrication tolerances of
        :func:`fabrication_corners`), ``feasible`` (buildable and the worst case inside the
        MLX90393's range, :data:`~hallnb.physics.mlx90393.ANALOG_RANGE_T`), ``rank`` (1 for the
        feasible design of largest Omega, 2 for the next...; NaN for infeasible designs,
        which are never ranked) and ``note`` (why a design is infeasible).
    """
    axes = _design_axes(h_mm, d_mm, theta_deg)
    if batch < 1:
        raise InputError(f"grid_search: expected batch >= 1, got {batch}")
    designs = [tuple(float(x) for x in t) for t in itertools.product(*axes)]
    tasks = [
        (designs[i : i + batch], interp, int(n_per_axis), dict(layout_kw or {}))
        for i in range(0, len(designs), batch)
    ]
    own = cf.ProcessPoolExecutor() if executor is None else None
    ex: Any = executor if own is None else own
    if _is_dask_client(ex):
        ex = ex.get_executor(pure=False)
    try:
        rows = _run_batches(ex, tasks, len(designs), progress)
    finally:
        if own is not None:
            own.shutdown()
    return _ranked(rows)


def best_feasible(grid: pd.DataFrame) -> pd.Series | None:
    """The feasible design of largest Omega in a :func:`grid_search` table.

    Parameters
    ----------
    grid : pandas.DataFrame
        A table of :func:`grid_search` (``feasible``, ``omega_uT_per_rad_m``).

    Returns
    -------
    pandas.Series or None
        Its row; ``None`` if no design is feasible.
    """
    ok = grid[grid["feasible"]]
    return None if ok.empty else ok.loc[ok["omega_uT_per_rad_m"].idxmax()]


# --------------------------------------------------------------------------- studies


def omega_vs_tilt(
    h_mm: float,
    d_mm: float,
    theta_deg: Sequence[float],
    interp: Interpretation = INTERPRETATIONS[0],
    n_per_axis: int = 11,
) -> pd.DataFrame:
    """Omega against the tilt at fixed h and d (Fig. 3f style).

    Parameters
    ----------
    h_mm, d_mm : float
        Offset and gap (mm).
    theta_deg : sequence of float
        Tilts (deg).
    interp : Interpretation
        The geometry reading.
    n_per_axis : int
        Strain grid points per axis (:func:`strain_grid`).

    Returns
    -------
    pandas.DataFrame
        ``theta_deg`` and ``omega_uT_per_rad_m`` (microtesla per rad/m; NaN where the
        design is not buildable), one row per tilt.
    """
    q = strain_grid(n_per_axis)
    rows = []
    for t in theta_deg:
        try:
            w = omega_of_layout(interp.layout(h_mm, d_mm, float(t)), q) * 1e6
        except InputError:
            w = np.nan
        rows.append({"theta_deg": float(t), "omega_uT_per_rad_m": w})
    return pd.DataFrame(rows)


def interpretation_study(n_per_axis: int = 11) -> pd.DataFrame:
    """Agreement with Table II of every reading in :data:`INTERPRETATIONS`.

    Parameters
    ----------
    n_per_axis : int
        Strain grid points per axis (:func:`strain_grid`).

    Returns
    -------
    pandas.DataFrame
        Index ``interpretation``; columns ``tilt_from``, ``tilt_azimuth_deg`` (deg),
        ``spearman`` (of :func:`table2`), ``median_ratio_ours_over_paper``,
        ``chosen_omega_uT_per_rad_m`` (the chosen design's Omega, microtesla per rad/m)
        and ``rank_of_chosen`` among the ten rows (1 = largest Omega).
    """
    rows = []
    for it in INTERPRETATIONS:
        df, rho = table2(it, n_per_axis)
        chosen = df.iloc[-1]
        ratio = df["ratio_ours_over_paper"].dropna()
        rows.append(
            {
                "interpretation": it.name,
                "tilt_from": it.tilt_from,
                "tilt_azimuth_deg": it.tilt_azimuth_deg,
                "spearman": rho,
                "median_ratio_ours_over_paper": float(ratio.median()),
                "chosen_omega_uT_per_rad_m": chosen["omega_ours_uT_per_rad_m"],
                "rank_of_chosen": int(df["omega_ours_uT_per_rad_m"].rank(ascending=False).iloc[-1]),
            }
        )
    return pd.DataFrame(rows).set_index("interpretation")


def rig_layout_study(
    h_mm: float = 1.8,
    theta_deg: float = 65.0,
    d_mm: Sequence[float] = (4.8, 5.5, 6.0, 6.5, 7.0),
    n_per_axis: int = 11,
    interp: Interpretation = INTERPRETATIONS[0],
) -> pd.DataFrame:
    """Field range and Omega against the gap at the paper's h and theta.

    Parameters
    ----------
    h_mm : float
        Offset (mm).
    theta_deg : float
        Tilt (deg).
    d_mm : sequence of float
        Gaps (mm).
    n_per_axis : int
        Strain grid points per axis (:func:`strain_grid`).
    interp : Interpretation
        The geometry reading.

    Returns
    -------
    pandas.DataFrame
        Index ``d_mm``; columns ``peak_component_mT`` (nominal), ``worst_case_peak_mT``
        (over :func:`fabrication_corners`), ``peak_norm_mT``, ``mean_change_mT`` (mT),
        ``omega_uT_per_rad_m`` (microtesla per rad/m) and ``clearance_mm``.
    """
    q = strain_grid(n_per_axis)
    rows = []
    for d in d_mm:
        lay = interp.layout(h_mm, d, theta_deg)
        fr = field_range(lay, q)
        rows.append(
            {
                "d_mm": float(d),
                "peak_component_mT": fr["peak_component_T"] * 1e3,
                "worst_case_peak_mT": worst_case_peak_field(lay, n_per_axis) * 1e3,
                "peak_norm_mT": fr["peak_norm_T"] * 1e3,
                "mean_change_mT": fr["mean_change_T"] * 1e3,
                "omega_uT_per_rad_m": omega(field_at_sensor(lay, q), q) * 1e6,
                "clearance_mm": lay.clearance() * 1e3,
            }
        )
    return pd.DataFrame(rows).set_index("d_mm")


def sampling_study(
    layout: Layout, n_per_axis: Sequence[int] = (5, 7, 9, 11), seed: int = 0
) -> pd.DataFrame:
    """Omega against the number of strain samples, on a grid and on random samples.

    The paper does not say how it sampled the strain cube; Omega depends on it.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    n_per_axis : sequence of int
        Grid points per axis; the random set has as many samples (``k**3``), uniform
        over Table I's cube.
    seed : int
        Seed of ``numpy.random.default_rng`` for the random samples.

    Returns
    -------
    pandas.DataFrame
        Index ``n_per_axis``; columns ``n_samples``, ``omega_grid`` and
        ``omega_random`` (microtesla per rad/m).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for k in n_per_axis:
        qg = strain_grid(k)
        qr = rng.uniform(*TABLE1_RANGES["strain"], size=qg.shape)
        rows.append(
            {
                "n_per_axis": int(k),
                "n_samples": len(qg),
                "omega_grid": omega_of_layout(layout, qg) * 1e6,
                "omega_random": omega_of_layout(layout, qr) * 1e6,
            }
        )
    return pd.DataFrame(rows).set_index("n_per_axis")
