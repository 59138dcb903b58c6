"""A simulated take's truth and the one lookup of it at a table's rows.

The only place that reads ``truth.npz`` (:func:`hallnb.rig.sim.read_truth`): every score
against the truth starts from :func:`truth_of` and finds the truth of a row, by the board
stamp of the sample it came from, with :func:`truth_rows` (no clock map involved).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.folder import Take
from hallnb.kernels.rod import STRAIN_AXES
from hallnb.rig.sim import Truth, read_truth

#: What a notebook's truth section prints where no take has a truth file.
NO_TRUTH = "no take has a truth file (truth.npz): only a simulated rig's takes can be scored so"


def truth_of(take: Take) -> Truth | None:
    """The take's truth, ``None`` where it has no truth file (a recorded take)."""
    return read_truth(take.path) if (take.path / "truth.npz").is_file() else None


def truth_rows(truth: Truth, t_board_s: np.ndarray, tol_us: float = 1.0) -> np.ndarray:
    """Row of ``sensor_*`` of the sample each board time came from, ``-1`` for none.

    ``t_board_s`` (n,) is the unwrapped ``micros()`` stamp in seconds (the ``t`` column
    of a processed table, ``Capture.t_board_s``); it is matched to ``sensor_t_us``
    within ``tol_us`` microseconds. No clock map is involved.
    """
    stamps = np.asarray(truth["sensor_t_us"], dtype=np.int64)
    us = np.rint(np.asarray(t_board_s, dtype=float) * 1e6).astype(np.int64)
    order = np.argsort(stamps, kind="stable")
    sorted_stamps = stamps[order]
    pos = np.clip(np.searchsorted(sorted_stamps, us), 1, max(len(stamps) - 1, 1))
    lo, hi = sorted_stamps[pos - 1], sorted_stamps[np.minimum(pos, len(stamps) - 1)]
    best = np.where(np.abs(hi - us) < np.abs(lo - us), pos, pos - 1)
    ok = np.abs(sorted_stamps[best] - us) <= tol_us
    return np.where(ok, order[best], -1)


def truth_at(truth: Truth, key: str, t_board_s: np.ndarray) -> np.ndarray:
    """The truth's ``sensor_*`` array ``key`` at the rows of board time ``t_board_s`` (n,):
    ``(n, ...)``, NaN for a row that matches no sample (:func:`truth_rows`)."""
    values = np.asarray(truth[key], dtype=float)
    index = truth_rows(truth, t_board_s)
    out = np.full((len(index), *values.shape[1:]), np.nan)
    out[index >= 0] = values[index[index >= 0]]
    return out


def column_mean(x: np.ndarray) -> np.ndarray:
    """Mean over the first axis of ``x`` (n, ...), each column summed as a 1-D array (the
    sums of a loop over the columns, to the last bit, which ``np.mean(x, axis=0)`` is not)."""
    return np.apply_along_axis(np.mean, 0, x)


def axis_table(
    n_segments: int, labels: Sequence[str] = STRAIN_AXES, **columns: Any
) -> pd.DataFrame:
    """One row per segment and strain axis: ``segment`` (from 1), ``axis`` (``labels``),
    then ``columns``, each an ``(n_segments, 3)`` array or one value for every row."""
    return pd.DataFrame(
        {
            "segment": np.repeat(np.arange(1, n_segments + 1), 3),
            "axis": list(labels) * n_segments,
            **{k: np.ravel(v) if np.ndim(v) else v for k, v in columns.items()},
        }
    )


def stacked(parts: Sequence[pd.DataFrame]) -> pd.DataFrame:
    """The tables one under the other; an empty table for none."""
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
