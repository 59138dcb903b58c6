"""Notebook 03's steps: the ground truth of every take, and what a lab can see of its quality.

Wiring only (ARCHITECTURE.md): the takes are processed by
:func:`hallnb.face.pipeline.ground_truth`; these gather per take what the ground-truth
stage reports (the clock map, labels, the eq. (7) fit's residuals and counts) and check
each multi-segment rig's marker layout (:func:`hallnb.data.layout.check_marker_layout`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.folder import Rig
from hallnb.data.tables import tagged
from hallnb.face.pipeline import rig_outputs


def takes_table(
    rigs: list[Rig], gt: dict[str, dict], out_dir: str | Path | None = None
) -> pd.DataFrame:
    """One row per take (the table ``03_takes``): what its ground truth holds.

    Parameters
    ----------
    rigs : list of Rig
    gt : dict
        :func:`hallnb.face.pipeline.ground_truth`.
    out_dir : str or Path, optional
        The results root (where a failed take's reason was written).

    Returns
    -------
    pandas.DataFrame
        ``rig``, ``take``, ``role``, then :meth:`hallnb.data.takes.ProcessedTake.summary`;
        a take without ground truth has its reason in ``no_ground_truth``.
    """
    rows = []
    for rig in rigs:
        for take in rig.takes:
            res = gt[rig.name].get(take.name)
            why = rig_outputs(rig, out_dir).failed(take.name)
            more = (
                res.summary() if res is not None else {"no_ground_truth": why.read_text().strip()}
            )
            rows.append({"rig": rig.name, "take": take.name, "role": take.role, **more})
    return pd.DataFrame(rows)


def layout_checks(rigs: list[Rig], *, quick: bool = True, seed: int = 0) -> dict[str, Any]:
    """The conditioning of eq. (7) for each multi-segment rig's own markers; prints each
    one's warnings (a segment whose Cramér-Rao bound exceeds 1 rad/m, and the marker that
    would help most).

    Parameters
    ----------
    rigs : list of Rig
    quick : bool
        50 random strain samples instead of 200.
    seed : int
        Their seed.

    Returns
    -------
    dict
        Rig name -> :func:`hallnb.data.layout.check_marker_layout`'s ``LayoutCheck``.
    """
    from hallnb.data.layout import check_marker_layout

    checks = {}
    for rig in rigs:
        if rig.manipulator.markers is None:
            continue
        check = check_marker_layout(rig.manipulator, n_samples=50 if quick else 200, seed=seed)
        checks[rig.name] = check
        print(f"marker layout of {rig.name}:", "no warning" if check.ok else "WARNING")
        for msg in check.messages:
            print("  " + msg)
    return checks


def marker_residual_table(rigs: list[Rig], gt: dict[str, dict]) -> pd.DataFrame:
    """Distance of each tracked marker from the fitted PCAS model (eq. (7)), per take and
    marker (:meth:`hallnb.data.markerfit.MarkerFit.residual_table`, mm).

    Parameters
    ----------
    rigs : list of Rig
    gt : dict
        :func:`hallnb.face.pipeline.ground_truth`.

    Returns
    -------
    pandas.DataFrame
        ``rig``, ``take``, then the residual table's columns; empty without marker takes.
    """
    parts = [
        tagged(res.fit.residual_table(rig.manipulator.markers.names), rig=rig.name, take=name)
        for rig in rigs
        for name, res in gt[rig.name].items()
        if res.fit is not None
    ]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def fit_counts_table(gt: dict[str, dict]) -> pd.DataFrame:
    """The eq. (7) fit's counts (``fit_*`` of each processed take's counts) per marker take.

    Parameters
    ----------
    gt : dict
        :func:`hallnb.face.pipeline.ground_truth`.

    Returns
    -------
    pandas.DataFrame
        Index ``(rig, take)``, one column per count; empty without marker takes.
    """
    rows = {
        (rig, name): {k: v for k, v in res.counts.items() if k.startswith("fit_")}
        for rig, takes in gt.items()
        for name, res in takes.items()
        if res.fit is not None
    }
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis(["rig", "take"])


def results(rigs: list[Rig], table: pd.DataFrame, checks: dict[str, Any]) -> dict[str, Any]:
    """What notebook 03 records of any data folder.

    Parameters
    ----------
    rigs : list of Rig
    table : pandas.DataFrame
        :func:`takes_table`.
    checks : dict
        :func:`layout_checks`.

    Returns
    -------
    dict
        ``rigs`` -> rig -> ``source`` and per take ``samples``, ``valid_samples``,
        ``flagged``, ``drift_ppm``, ``process_s`` (or ``no_ground_truth``);
        ``marker_layout_check`` -> rig -> :meth:`LayoutCheck.results`.
    """
    keys = ("samples", "valid_samples", "flagged", "drift_ppm", "process_s", "no_ground_truth")
    out: dict[str, Any] = {"rigs": {r.name: {"source": r.source()} for r in rigs}}
    for row in table.to_dict("records"):
        out["rigs"][row["rig"]][row["take"]] = {
            k: row[k]
            for k in keys
            if k in row and not (isinstance(row[k], float) and np.isnan(row[k]))
        }
    out["marker_layout_check"] = {rig: c.results() for rig, c in checks.items()}
    return out
