"""Errors of strain predictions and the paper's numbers beside ours.

Per-axis maximum and mean absolute error and RMSE in rad/m (Sec. III-C and III-D of
the paper report the first two), with the median and the 95th and 99th percentile of the
absolute error beside them (one wrong label can make the maximum), and a comparison frame
with the paper's values (SPEC section 8). The figures (true against predicted strain over
time in the style of the paper's Fig. 6 and Fig. 8, an error histogram, the training curve,
the strain-rate check) are in :mod:`hallnb.learn._plot`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels._checks import as_batch
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.paper import STRAIN_ERRORS

__all__ = ["compare_with_paper", "strain_errors"]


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
        Which of the paper's results (:data:`hallnb.paper.STRAIN_ERRORS`).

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
