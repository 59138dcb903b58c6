"""``hallnb design``: grid search of the sensor/magnet layout (Table II) to a CSV file."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hallnb.errors import InputError
from hallnb.face.cli._args import check_output_file, integer, real
from hallnb.physics.mlx90393 import ANALOG_RANGE_T

if TYPE_CHECKING:
    import pandas as pd

    from hallnb.physics.design import Interpretation


#: Largest count of an axis of the grid (``--h-count``, ...).
MAX_COUNT = 1000
#: Largest offset or gap (mm) ``--h-mm`` and ``--d-mm`` take.
MAX_GEOMETRY_MM = 100.0
#: Largest ``--n-per-axis`` (its cube of strain samples per design).
MAX_N_PER_AXIS = 101
#: Largest ``--workers``.
MAX_WORKERS = 1024


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hallnb design`` and its options to the CLI's subcommands.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The subcommands of the ``hallnb`` parser.

    Returns
    -------
    None
    """
    p = subparsers.add_parser(
        "design",
        help="grid search of the layout (h, d, theta) by Omega, eq. (5)",
        description=(
            "Evaluate Omega of eq. (5) (exact) over a grid of designs in the box of Table I "
            "and write a tidy CSV (h_mm, d_mm, theta_deg, omega_uT_per_rad_m, "
            "peak_component_mT, worst_case_peak_mT, feasible, rank, note). A design whose "
            "field leaves the MLX90393's range anywhere over the fabrication tolerances is "
            "infeasible and not ranked; the best feasible one is printed."
        ),
    )
    # ``--h-count`` / ``--h-mm`` and the same for d and theta: the grid's axes.
    for name, (lo, hi), unit, n, (vlo, vhi) in (
        ("h", (1.5, 3.0), "mm", 4, (0.0, MAX_GEOMETRY_MM)),
        ("d", (4.0, 6.0), "mm", 5, (0.0, MAX_GEOMETRY_MM)),
        ("theta", (10.0, 90.0), "deg", 9, (0.0, 90.0)),
    ):
        g = p.add_mutually_exclusive_group()
        g.add_argument(
            f"--{name}-count",
            type=integer(1, MAX_COUNT),
            metavar="N",
            help=f"how many values of {name} (1 to {MAX_COUNT}), evenly spread over Table I's "
            f"[{lo:g}, {hi:g}] {unit} (default {n})",
        )
        g.add_argument(
            f"--{name}-{unit}",
            type=real(vlo, vhi, unit, low_open=name != "theta"),
            nargs="+",
            metavar="V",
            help=f"the values of {name} themselves, in {unit} "
            f"({'above ' if name != 'theta' else ''}{vlo:g} to {vhi:g}; instead of "
            f"--{name}-count)",
        )
        p.set_defaults(**{f"{name}_default": n})
    # ``--n-per-axis`` and ``--interpretation``: how Omega is evaluated.
    p.add_argument(
        "--n-per-axis",
        type=integer(2, MAX_N_PER_AXIS),
        default=11,
        help=f"strain samples per axis, 2 to {MAX_N_PER_AXIS} (default 11)",
    )
    p.add_argument(
        "--interpretation",
        default="axis-tangential",
        help=(
            "geometry reading (see hallnb.physics.design.INTERPRETATIONS; default axis-tangential)"
        ),
    )
    # ``--workers`` and ``--scheduler``: where the designs are evaluated.
    p.add_argument(
        "--workers",
        type=integer(1, MAX_WORKERS),
        default=None,
        metavar="N",
        help=f"processes, 1 to {MAX_WORKERS} (default: all cores); with --scheduler local, the "
        "local cluster's workers",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="evaluate the designs on a dask.distributed cluster: its scheduler's address "
        "(tcp://host:8786), or 'local' to start one here; needs the cluster extra "
        '(pip install -e ".[cluster]"); see docs/design.md',
    )
    # ``--output`` and ``--quiet``.
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        default=Path("design_grid.csv"),
        help="CSV file to write (default design_grid.csv); checked before the search, an "
        "existing one is refused unless --force",
    )
    p.add_argument("--force", action="store_true", help="replace an existing --output file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Evaluate the grid, write the CSV and print the best feasible design.

    Parameters
    ----------
    args : argparse.Namespace
        The options of ``hallnb design`` (:func:`register`).

    Returns
    -------
    int
        The exit status: 0, or 1 when no design of the grid is feasible.
    """
    from hallnb.physics import design

    interp = _interpretation(args.interpretation)
    axes = _grid_axes(args)
    check_output_file(args.output, "--output", args.force)  # before the search, not after
    with _pool(args.scheduler, args.workers) as ex:
        df = design.grid_search(
            axes["h"],
            axes["d"],
            axes["theta"],
            interp=interp,
            n_per_axis=args.n_per_axis,
            executor=ex,
            progress=not args.quiet,
        )
    df.to_csv(args.output, index=False)
    return _print_outcome(df, args.output)


def _interpretation(name: str) -> Interpretation:
    """The geometry reading named by ``--interpretation``."""
    from hallnb.physics import design

    names = {it.name: it for it in design.INTERPRETATIONS}
    if name not in names:
        raise InputError(f"--interpretation: expected one of {sorted(names)}, got {name!r}")
    return names[name]


def _grid_axes(args: argparse.Namespace) -> dict[str, list[float] | int]:
    """Each axis (h, d, theta): its values (mm, deg) or how many of them."""
    return {
        name: getattr(args, f"{name}_{unit}")
        or getattr(args, f"{name}_count")
        or getattr(args, f"{name}_default")
        for name, unit in (("h", "mm"), ("d", "mm"), ("theta", "deg"))
    }


def _pool(scheduler: str | None, workers: int | None) -> Any:
    """A dask client on ``--scheduler``, else a pool of ``--workers`` processes."""
    if scheduler is not None:
        from hallnb.face.cluster import connect

        return connect(scheduler, workers=workers)
    import concurrent.futures as cf

    return cf.ProcessPoolExecutor(workers)


def _print_outcome(df: pd.DataFrame, output: Path) -> int:
    """Print the CSV's size, the best feasible design, the largest Omega if infeasible."""
    from hallnb.physics import design

    n_bad = int((~df.feasible).sum())
    print(
        f"{len(df)} designs -> {output}; {n_bad} infeasible (field beyond the sensor's "
        f"{ANALOG_RANGE_T * 1e3:g} mT range over the fabrication tolerances, or not buildable)"
    )
    best = design.best_feasible(df)
    if best is None:
        print("no feasible design in the grid: widen the gap d or lower the magnet strength")
        return 1
    print(
        f"best feasible design: Omega {best.omega_uT_per_rad_m:.3g} uT/(rad/m) at "
        f"h={best.h_mm:g} mm, d={best.d_mm:g} mm, theta={best.theta_deg:g} deg "
        f"(peak field {best.peak_component_mT:.1f} mT, worst case {best.worst_case_peak_mT:.1f} mT)"
    )
    top = df.loc[df.omega_uT_per_rad_m.idxmax()] if df.omega_uT_per_rad_m.notna().any() else None
    if top is not None and not top.feasible:
        print(
            f"(the largest Omega, {top.omega_uT_per_rad_m:.3g} at h={top.h_mm:g}, d={top.d_mm:g},"
            f" theta={top.theta_deg:g}, is infeasible: {top.note})"
        )
    return 0
