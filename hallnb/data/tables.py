"""The processed training table (docs/groundtruth.md): its column names, and its rows as arrays.

One row per sensor sample: ``t`` (board time, s), ``B{i}_x, B{i}_y, B{i}_z`` (field of sensor
i, T), ``q{i}_1, q{i}_2, q{i}_3`` (torsion, bending y, bending z of segment i, rad/m),
``q{i}_{a}_sd`` (their standard deviations), ``label_status``, ``valid``, ``label_ok`` and
quality columns. :func:`hallnb.data.takes.training_table` writes it; :func:`table_arrays`
(a DataFrame) and :func:`read_table` (a Parquet file) read it back.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_OK
from hallnb.errors import InputError

#: Board time of each row (s, micros() unwrapped).
TIME_COLUMN = "t"
_FIELD = re.compile(r"B(\d+)_x")
_STRAIN = re.compile(r"q(\d+)_1")


def field_columns(sensor: int) -> list[str]:
    """``B{sensor}_x, _y, _z``: the field of one sensor (1-based, T, sensor axes).

    Parameters
    ----------
    sensor : int
        Sensor number, 1-based (sensor ``i`` sits on segment ``i``).

    Returns
    -------
    list of str
        The three column names, x, y, z; their values are in tesla, in the sensor's frame.
    """
    return [f"B{sensor}_{a}" for a in "xyz"]


def strain_columns(segment: int) -> list[str]:
    """``q{segment}_1, _2, _3``: torsion, bending y, bending z of one segment (1-based, rad/m).

    Parameters
    ----------
    segment : int
        Segment number, 1-based, from the base.

    Returns
    -------
    list of str
        The three column names, in the order torsion, bending y, bending z; their values
        are the segment's constant strains (rad/m), the labels of eq. (6) or eq. (7).
    """
    return [f"q{segment}_{a}" for a in (1, 2, 3)]


def strain_sd_columns(segment: int) -> list[str]:
    """``q{segment}_{a}_sd``: the standard deviations of one segment's labels (rad/m).

    Parameters
    ----------
    segment : int
        Segment number, 1-based, from the base.

    Returns
    -------
    list of str
        The three column names, ``a`` = 1, 2, 3 as in :func:`strain_columns`; their values
        are in rad/m (NaN where a label has no standard deviation).
    """
    return [f"{c}_sd" for c in strain_columns(segment)]


def table_sizes(table: pd.DataFrame) -> tuple[int, int]:
    """``(S, N)``: how many sensors (``B{i}_x`` columns) and segments (``q{i}_1``) a table has.

    Parameters
    ----------
    table : pandas.DataFrame
        A processed table, or any frame whose columns follow its names.

    Returns
    -------
    S : int
        Number of ``B{i}_x`` columns (sensors); 0 if it has none.
    N : int
        Number of ``q{i}_1`` columns (segments); 0 if it has none.
    """
    names = [str(c) for c in table.columns]
    return (
        sum(1 for c in names if _FIELD.fullmatch(c)),
        sum(1 for c in names if _STRAIN.fullmatch(c)),
    )


def table_strains(table: pd.DataFrame) -> np.ndarray:
    """The strains of every row of a table.

    Parameters
    ----------
    table : pandas.DataFrame
        A processed table, or any frame with the columns ``q{i}_1 .. q{i}_3``.

    Returns
    -------
    q : (n, N, 3) float
        Strains per segment (rad/m), in the table's row order; NaN where it has none.
    """
    n_q = table_sizes(table)[1]
    if n_q == 0:
        raise InputError("table: expected strain columns q1_1, q1_2, q1_3, ...")
    cols = [c for i in range(1, n_q + 1) for c in strain_columns(i)]
    return table[cols].to_numpy(float).reshape(len(table), n_q, 3)


def _stacked(table: pd.DataFrame, names, n: int) -> np.ndarray:
    """The columns ``names(1) + ... + names(n)`` (three each: :func:`field_columns`,
    :func:`strain_columns`, ...) as ``(len(table), n, 3)`` floats, NaN for a column the
    table lacks."""
    cols = [c for i in range(1, n + 1) for c in names(i)]
    return table.reindex(columns=cols).to_numpy(float).reshape(len(table), n, 3)


def tagged(df: pd.DataFrame, **tags: Any) -> pd.DataFrame:
    """``df`` with one column per keyword (one value for every row) before its own, in
    that order (the rig, take, ... of a step's or a score's table).

    Parameters
    ----------
    df : pandas.DataFrame
    **tags
        Column name -> the value of every row.

    Returns
    -------
    pandas.DataFrame
    """
    return df.assign(**tags)[[*tags, *df.columns]]


@dataclass
class TableArrays:
    """Rows of a processed table (docs/groundtruth.md) as arrays.

    Attributes
    ----------
    t : (n,) float
        Board time (s).
    B : (n, S, 3) float
        Field per sensor (T).
    q : (n, N, 3) float
        Strain labels per segment (rad/m).
    label_ok : (n,) bool
        ``label_ok`` of the table: a label to train on. A table without ``label_status``
        (an older one) has every label ok.
    label_status : (n,) int8 or None
        ``label_status`` (:data:`hallnb.data.markerfit.LABEL_OK` ...), None where the table
        has none.
    q_sd : (n, N, 3) float
        Standard deviation of each label (rad/m), NaN where the table does not give it.
    """

    t: np.ndarray
    B: np.ndarray
    q: np.ndarray
    label_ok: np.ndarray
    label_status: np.ndarray | None
    q_sd: np.ndarray

    @property
    def label_flagged(self) -> np.ndarray | None:
        """(n,) bool: a label that is there but not ok (flagged as uncertain); None where
        the table does not flag its labels."""
        if self.label_status is None:
            return None
        return np.all(np.isfinite(self.q), axis=(1, 2)) & ~self.label_ok


def _label_ok(df: pd.DataFrame) -> np.ndarray:
    if "label_ok" in df and "label_status" in df:
        return df["label_ok"].to_numpy(bool)
    if "label_status" in df:
        st = df["label_status"].to_numpy()
        return (st == LABEL_OK) | (st == LABEL_BRIDGED)
    return np.ones(len(df), bool)  # an older table: every label is ok


def table_arrays(
    table: pd.DataFrame,
    *,
    valid_only: bool = True,
    label_ok_only: bool = False,
    sort: bool = True,
) -> TableArrays:
    """The rows of a processed table with their label flags and standard deviations.

    Parameters
    ----------
    table : pandas.DataFrame
        A processed table (docs/groundtruth.md, :func:`hallnb.data.takes.training_table`).
    valid_only : bool
        Keep the rows with ground truth and no sensor error (``valid``).
    label_ok_only : bool
        Keep the rows whose label is ok as well (``label_ok``: not flagged; a label
        bridged over an occlusion gap is ok): the rows to train on
        (docs/strainnet.md, *Which rows train*). A table without these columns (an older
        one) counts every label as ok.
    sort : bool
        Put the rows in time order (a stable sort on ``t``); otherwise keep the table's.

    Returns
    -------
    TableArrays
        ``t`` (n,) s, ``B`` (n, S, 3) T, ``q`` and ``q_sd`` (n, N, 3) rad/m, the label flags.
    """
    df = table
    if TIME_COLUMN not in df:
        raise InputError(f"expected a processed table with a 't' column, got {list(df)}")
    if sort:
        df = df.sort_values(TIME_COLUMN, kind="stable")
    keep = np.ones(len(df), bool)
    if valid_only and "valid" in df:
        keep &= df["valid"].to_numpy(bool)
    label_ok = _label_ok(df)
    if label_ok_only:
        keep &= label_ok
    df = df[keep]
    label_ok = label_ok[keep]
    n_s, n_q = table_sizes(df)
    fields = [field_columns(i) for i in range(1, n_s + 1)]
    strains = [strain_columns(i) for i in range(1, n_q + 1)]
    missing = [c for g in fields + strains for c in g if c not in df]
    if not fields or not strains or missing:
        raise InputError(
            f"table: expected columns B{{i}}_x..z and q{{i}}_1..3, missing {missing}; "
            f"it has {[str(c) for c in df.columns]}"
        )
    B, q = _stacked(df, field_columns, n_s), _stacked(df, strain_columns, n_q)
    status = df["label_status"].to_numpy().astype(np.int8) if "label_status" in df else None
    sd = _stacked(df, strain_sd_columns, n_q)
    return TableArrays(df[TIME_COLUMN].to_numpy(float), B, q, label_ok, status, sd)


def read_table(
    path: str | Path, *, valid_only: bool = True, label_ok_only: bool = False
) -> TableArrays:
    """:func:`table_arrays` of a processed table on disk (Parquet), in time order.

    Parameters
    ----------
    path : str or Path
        A processed table (Parquet, docs/groundtruth.md).
    valid_only, label_ok_only : bool
        Which rows to keep, as in :func:`table_arrays`.

    Returns
    -------
    TableArrays
    """
    try:
        return table_arrays(
            pd.read_parquet(path), valid_only=valid_only, label_ok_only=label_ok_only
        )
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc
