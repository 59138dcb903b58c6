"""Errors of strain predictions and the paper's numbers beside ours.

Per-axis maximum and mean absolute error and RMSE in rad/m (Sec. III-C and III-D of
the paper report the first two), with the median and the 95th and 99th percentile of the
absolute error beside them (one wrong label can make the maximum), and a comparison frame
with the paper's values (SPEC section 8). The figures (true against predicted strain over
time in the style of the paper's Fig. 6 and Fig. 8, an error histogram, the training curve,
the strain-rate check) are in :mod:`hallnb.learn.plot`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.paper import STRAIN_ERRORS

#: Columns of :func:`error_rows`.
ERROR_COLUMNS = (
    "case",
    "axis",
    "max_abs",
    "mean_abs",
    "median_abs",
    "p95_abs",
    "p99_abs",
    "rmse",
    "n",
    "label_flagged",
)

#: What :func:`error_rows` appends to a case's label for its errors over the frames whose
#: label is not flagged.
UNFLAGGED = " (unflagged labels)"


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
        per = {s + 1: strain_errors(a[:, s], b[:, s]) for s in range(e.shape[1])}
        return pd.concat(per, names=["segment"])
    e = e.reshape(-1, 3)
    a = np.abs(e)
    p50, p95, p99 = np.percentile(a, [50.0, 95.0, 99.0], axis=0)
    return pd.DataFrame(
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


def error_rows(
    cases: Mapping[str, tuple[Any, ...]], *, unflagged: bool = True, per_segment: bool = False
) -> pd.DataFrame:
    """Per-axis errors of several comparisons in one long table.

    Parameters
    ----------
    cases : mapping
        A label to ``(q_reference, q_predicted)`` or ``(q_reference, q_predicted,
        flagged)``: strains ``(n, N, 3)`` (rad/m) and, where the label flags are known,
        ``flagged`` (n,) bool, true where the reference's label is flagged
        (``label_status`` 1 in the processed table, docs/groundtruth.md; ``None``:
        unknown). Rows where either strain has a NaN are left out (and counted in ``n``).
    unflagged : bool
        Where some scored frame of a case is flagged, add the case again over its
        unflagged frames only, labelled ``"<label> (unflagged labels)"``
        (:data:`UNFLAGGED`), so that a label outlier cannot pass for a network error.
    per_segment : bool
        Also one row per (segment, axis) after the pooled rows: column ``segment``,
        ``"all"`` for the pooled rows (the paper pools the segments), else 1, 2, ...

    Returns
    -------
    pandas.DataFrame
        One row per (case, axis): ``max_abs``, ``mean_abs``, ``median_abs``, ``p95_abs``,
        ``p99_abs``, ``rmse`` (rad/m, segments pooled as the paper does,
        :func:`strain_errors`), ``n`` frames and ``label_flagged``, the fraction of those
        frames whose label is flagged (NaN where unknown); with ``per_segment`` the column
        ``segment`` after ``case``.
    """
    out = []
    for label, pair in cases.items():
        if len(pair) not in (2, 3):
            raise InputError(
                f"cases[{label!r}]: expected (q_reference, q_predicted[, flagged]), "
                f"got {len(pair)} items"
            )
        qt = np.asarray(pair[0], dtype=float)
        qp = np.asarray(pair[1], dtype=float)
        flagged = pair[2] if len(pair) == 3 else None
        ok = np.all(np.isfinite(qt) & np.isfinite(qp), axis=tuple(range(1, qt.ndim)))
        if flagged is not None:
            flagged = np.asarray(flagged, dtype=bool)
            if flagged.shape != ok.shape:
                raise InputError(
                    f"flags of {label!r}: expected shape {ok.shape} like the strains, "
                    f"got {flagged.shape}"
                )
        if not ok.any():
            continue
        subsets = [(label, ok)]
        if unflagged and flagged is not None and (ok & flagged).any() and (ok & ~flagged).any():
            subsets.append((f"{label}{UNFLAGGED}", ok & ~flagged))
        for name, rows in subsets:
            df = strain_errors(qt[rows], qp[rows]).reset_index()
            if per_segment:
                df.insert(0, "segment", "all")
                if qt.ndim == 3:
                    each = strain_errors(qt[rows], qp[rows], per_segment=True).reset_index()
                    df = pd.concat([df, each.astype({"segment": object})], ignore_index=True)
            df.insert(0, "case", name)
            df["label_flagged"] = np.nan if flagged is None else float(flagged[rows].mean())
            out.append(df)
    if not out:
        cols = list(ERROR_COLUMNS)
        return pd.DataFrame(columns=[*cols[:1], "segment", *cols[1:]] if per_segment else cols)
    return pd.concat(out, ignore_index=True)


def motion_blocks(
    t: Any, reference: Any, *, rest_fraction: float = 0.05, min_rest_s: float = 0.3
) -> list[tuple[int, int, float]]:
    """Blocks of motion separated by rests, with the period of each.

    Parameters
    ----------
    t : (n,)
        Time (s), increasing.
    reference : (n,)
        A strain that moves in every block (rad/m), e.g. bending y of the ``rate``
        program.
    rest_fraction : float
        ``|reference|`` below this fraction of its maximum counts as rest.
    min_rest_s : float
        Shorter stretches of rest are zero crossings inside a block, not rests.

    Returns
    -------
    list of ``(start, stop, period_s)``: sample index range of each block and its period,
    ``2 * duration / (zero crossings + 1)``.
    """
    t = np.asarray(t, dtype=float)
    r = np.asarray(reference, dtype=float)
    if t.shape != r.shape or t.ndim != 1:
        raise InputError(f"t and reference: expected the same shape (n,), got {t.shape}, {r.shape}")
    ok = np.isfinite(r)
    peak = np.max(np.abs(r[ok])) if ok.any() else 0.0
    if peak <= 0:
        return []
    active = ok & (np.abs(r) > rest_fraction * peak)
    # fill short inactive gaps (zero crossings)
    idx = np.flatnonzero(active)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(t[idx]) > min_rest_s)
    starts = np.concatenate([[idx[0]], idx[cut + 1]])
    stops = np.concatenate([idx[cut] + 1, [idx[-1] + 1]])
    out = []
    for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
        seg = r[a:b]
        s = np.sign(seg[np.abs(seg) > rest_fraction * peak])
        n_cross = int(np.count_nonzero(s[1:] != s[:-1]))
        dur = float(t[b - 1] - t[a])
        if dur <= 0:
            continue
        out.append((int(a), int(b), 2.0 * dur / (n_cross + 1)))
    return out


def rate_check(
    t: Any,
    q_reference: Any,
    predictions: dict[str, Any],
    *,
    axis: int = 1,
    segment: int = 0,
    blocks: list[tuple[int, int, float]] | None = None,
) -> pd.DataFrame:
    """Error of the predicted strain at each speed of a ``rate`` take (Fig. 7).

    Parameters
    ----------
    t : (n,)
        Time (s).
    q_reference : (n, N, 3)
        The strains the blocks are found in (rad/m), e.g. the simulator's truth.
    predictions : dict name -> (q_pred (n, N, 3), q_true (n, N, 3))
        Each pair is compared per block: e.g. ``{"vs truth": (q_hat, q_truth),
        "vs mocap": (q_hat, q_mocap)}``.
    axis, segment : int
        The strain whose blocks are found (default bending y of segment 1).
    blocks : list, optional
        From :func:`motion_blocks` (default: found on ``q_reference``).

    Returns
    -------
    DataFrame, one row per block and comparison: ``period_s``, ``peak_rate`` (largest
    ``|dq/dt|`` of the reference, rad/m/s), ``mean_abs`` and ``max_abs`` error over all
    axes and segments (rad/m), ``mean_abs_axis`` (the chosen axis), ``peak_ratio``
    (largest ``|q_pred|`` over largest ``|q_true|`` of that axis; 1 = same amplitude).
    """
    t = np.asarray(t, dtype=float)
    qr = np.asarray(q_reference, dtype=float)
    if qr.ndim != 3 or len(qr) != len(t):
        raise InputError(f"q_reference: expected shape ({len(t)}, N, 3), got {qr.shape}")
    ref = qr[:, segment, axis]
    if blocks is None:
        blocks = motion_blocks(t, ref)
    rate = np.gradient(ref, t)
    rows = []
    for k, (a, b, period) in enumerate(blocks):
        for name, (qp, qt) in predictions.items():
            qp = np.asarray(qp, dtype=float)[a:b]
            qt = np.asarray(qt, dtype=float)[a:b]
            ok = np.all(np.isfinite(qp) & np.isfinite(qt), axis=(1, 2))
            if not ok.any():
                continue
            e = np.abs(qp[ok] - qt[ok])
            rows.append(
                {
                    "block": k + 1,
                    "compared": name,
                    "period_s": period,
                    "peak_rate": float(np.nanmax(np.abs(rate[a:b]))),
                    "mean_abs": float(e.mean()),
                    "max_abs": float(e.max()),
                    "mean_abs_axis": float(e[:, segment, axis].mean()),
                    "peak_ratio": float(
                        np.max(np.abs(qp[ok][:, segment, axis]))
                        / max(np.max(np.abs(qt[ok][:, segment, axis])), 1e-12)
                    ),
                    "n": int(ok.sum()),
                }
            )
    return pd.DataFrame(rows)
