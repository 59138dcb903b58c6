"""Notebook 03's steps: the ground truth of every take, and what a lab can see of its quality.

Wiring only (ARCHITECTURE.md): the takes are processed by
:func:`hallnb.face.pipeline.ground_truth`; these gather per take what the ground-truth
stage reports (the clock map, labels, the eq. (7) fit's residuals and counts) and check
each multi-segment rig's marker layout (:func:`hallnb.data.markerfit.check_marker_layout`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.folder import Rig
from hallnb.data.markerfit import LABEL_UNCERTAIN
from hallnb.face.pipeline import rig_outputs

__all__ = ["fit_counts_table", "layout_checks", "marker_residual_table", "results", "takes_table"]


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
        ``rig``, ``take``, ``role``, ``samples``, ``valid_samples`` (with ground truth),
        ``flagged`` (share of them with a flagged label), ``first_line_motive_s``,
        ``drift_ppm``, ``drift_source``, ``window_lag_rms_ms``, ``correlation`` (the field
        against its model in the strains), ``process_s``; a take without ground truth has
        its reason in ``no_ground_truth``.
    """
    rows = []
    for rig in rigs:
        for take in rig.takes:
            row: dict[str, Any] = {"rig": rig.name, "take": take.name, "role": take.role}
            res = gt[rig.name].get(take.name)
            if res is None:
                why = rig_outputs(rig, out_dir).failed(take.name)
                row["no_ground_truth"] = why.read_text().strip() if why.is_file() else "?"
                rows.append(row)
                continue
            c, k, tab = res.counts, res.clock, res.table
            valid = tab["valid"].to_numpy(bool)
            row.update(
                samples=int(c["sensor_samples"]),
                valid_samples=int(c["valid_samples"]),
                flagged=float(np.mean(tab["label_status"].to_numpy()[valid] == LABEL_UNCERTAIN)),
                first_line_motive_s=k.first_line_mocap_s,
                drift_ppm=k.drift_ppm,
                drift_source=k.drift_source,
                window_lag_rms_ms=1e3 * k.residual_s,
                correlation=k.correlation,
                process_s=c["process_s"],
            )
            rows.append(row)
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
        Rig name -> :func:`hallnb.data.markerfit.check_marker_layout`'s ``LayoutCheck``.
    """
    from hallnb.data.markerfit import check_marker_layout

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
    marker: mean, RMS, 95th percentile and maximum (mm) over the fitted frames.

    Parameters
    ----------
    rigs : list of Rig
    gt : dict
        :func:`hallnb.face.pipeline.ground_truth`.

    Returns
    -------
    pandas.DataFrame
        ``rig``, ``take``, ``marker``, ``frames``, ``mean_mm``, ``rms_mm``, ``p95_mm``,
        ``max_mm``; empty without marker takes.
    """
    rows = []
    for rig in rigs:
        for name, res in gt[rig.name].items():
            if res.fit is None:
                continue
            r = 1e3 * np.asarray(res.fit.residual)
            for j, marker in enumerate(rig.manipulator.markers.names):
                v = r[:, j][np.isfinite(r[:, j])]
                rows.append(
                    {
                        "rig": rig.name,
                        "take": name,
                        "marker": marker,
                        "frames": int(v.size),
                        "mean_mm": float(v.mean()) if v.size else np.nan,
                        "rms_mm": float(np.sqrt(np.mean(v**2))) if v.size else np.nan,
                        "p95_mm": float(np.percentile(v, 95)) if v.size else np.nan,
                        "max_mm": float(v.max()) if v.size else np.nan,
                    }
                )
    return pd.DataFrame(rows)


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
