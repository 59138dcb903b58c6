"""Reader for OptiTrack Motive CSV exports (format 1.21, 1.23 and later).

The layout of an export (SPEC section 6):

- line 1: ``key,value`` pairs (``Format Version``, ``Export Frame Rate``, ``Rotation Type``,
  ``Length Units``, ...);
- line 2: empty;
- header rows ``Type``, ``Name``, ``ID`` and, in later versions, ``Parent``; format 1.23
  writes these words in the second cell (the first is empty), format 1.21 leaves both
  cells empty and the rows are recognised by their order;
- a quantity row (``Rotation``, ``Position``, ``Mean Marker Error``, ``Marker Quality``;
  1.21 writes ``Error Per Marker`` for ``Mean Marker Error`` and is read under that name);
- the axis row, ``Frame,Time (Seconds),X,Y,Z,W,...`` (1.21: ``Frame,Time,...``);
- one data row per frame; occluded values are blank cells. Frame numbers are integers
  that increase from row to row; they may start anywhere and jump (stitched segments).

The file is UTF-8 (a byte-order mark is skipped) or UTF-16 (with a byte-order mark, or
without one when it starts with ``Format Version``), with CRLF, LF or CR-only line ends; a
carriage return inside a line is an error. ``Length Units`` is required: a file without
the key is read only with the unit passed as ``read_motive(path, length_units=...)``.

Every data column is keyed by ``(type, name, id, quantity, axis)``: names repeat across
types (a rigid body marker ``Box:Marker1`` and the labelled marker ``Box:Marker1``), so
the name alone is not a key. Lengths (``Position``, ``Mean Marker Error``) are converted
to metres; rotations are kept as exported (quaternion ``X, Y, Z, W`` or Euler angles in
degrees) and :meth:`MotiveTake.rotations` turns them into
:class:`scipy.spatial.transform.Rotation` objects. Time is ``Frame / Export Frame Rate``
(some exports round the ``Time`` column to milliseconds; the column is kept as
``time_column``).

The data rows are checked block by block, each block at once, then parsed by pandas' C
parser in one go, its array kept as it is; a file whose blocks do not all pass the checks
is parsed block by block, a failing block checked line by line to name the bad line. A
150,000-frame take of dozens of columns needs about the memory of its float array twice
(see ``benchmarks/bench_mocap_read.py``).

What is read before it is checked is bounded: a header line longer than
:data:`MAX_HEADER_LINE`, or a data row longer than :data:`MAX_ROW` without a line end, is
refused. Error messages quote at most :data:`EXCERPT` characters of the file, escaped. A
last line without a line end that looks cut short is dropped with a
:class:`~hallnb.errors.HallnbWarning` (the rows before it are kept), and values beyond
:data:`MAX_ABS_VALUE` are read as occluded, with a warning (docs/groundtruth.md).

Euler convention
----------------
For ``Rotation Type`` ``XYZ`` (or another order), the three angles are read in the order
the columns give them (the ``X``, ``Y`` and ``Z`` columns) and composed as rotations about
the fixed world axes in the named order (extrinsic), i.e.
``Rotation.from_euler("xyz", [x, y, z], degrees=True)`` for ``XYZ``: ``R = Rz Ry Rx``.
Pass ``euler="intrinsic"`` to :func:`read_motive` for rotations about the moving axes
(``from_euler("XYZ", ...)``, ``R = Rx Ry Rz``). Quaternions need no convention: Motive
writes ``X, Y, Z, W`` (scalar last), the order scipy uses.
"""

from __future__ import annotations

import codecs
import csv
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from hallnb.data._motive_rows import (
    _excerpt,
    _read_rows,
    _Recoded,
    _stray_cr,
)
from hallnb.errors import MocapFormatError

#: Length units Motive writes, and their size in metres.
LENGTH_UNITS: dict[str, float] = {"Millimeters": 1e-3, "Centimeters": 1e-2, "Meters": 1.0}
#: Euler rotation types Motive offers (besides ``Quaternion``).
EULER_ORDERS: tuple[str, ...] = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
#: Quantities whose values are lengths (converted to metres).
LENGTH_QUANTITIES = frozenset({"Position", "Mean Marker Error"})
#: Quantity names of older formats and the name they are read under (Motive 1.21).
QUANTITY_ALIASES: dict[str, str] = {"Error Per Marker": "Mean Marker Error"}
COLUMN_LEVELS = ("type", "name", "id", "quantity", "axis")
_HEADER_WORDS = ("Type", "Name", "ID", "Parent")
_HEAD_BYTES = 64 << 10  # what is looked at to find the encoding and the line ends
_MAX_NAMES_SHOWN = 20
#: Longest header line read (bytes): a longer one is refused before it is parsed.
MAX_HEADER_LINE = 4 << 20
#: How a file starts, and its encoding ("F": "Format Version" without a byte-order mark).
_ENCODINGS = {
    codecs.BOM_UTF8: "utf-8-sig",
    codecs.BOM_UTF16_LE: "utf-16",
    codecs.BOM_UTF16_BE: "utf-16",
    b"F\x00": "utf-16-le",
    b"\x00F": "utf-16-be",
}
#: The frame rates (Hz) an export may state.
FRAME_RATES = (1.0, 10_000.0)


@dataclass(frozen=True, eq=False)
class MotiveTake:
    """One Motive CSV export, in SI units.

    Attributes
    ----------
    path : Path
        The file read.
    meta : dict of str to str
        Line 1 as key/value pairs, verbatim (``"Format Version"``, ``"Export Frame Rate"``,
        ``"Capture Start Time"``, ...).
    format_version : str
    frame_rate : float
        Export frame rate (Hz).
    rotation_type : str
        ``"Quaternion"`` or an Euler order such as ``"XYZ"``.
    length_unit : str
        The unit of the file (values here are already in metres).
    euler : str
        ``"extrinsic"`` or ``"intrinsic"``; how Euler angles compose (module docstring).
    frame : (n,) int64 array
        Frame numbers as exported, increasing (they may start anywhere and jump).
    time : (n,) float array
        ``frame / frame_rate`` (s), Motive's clock.
    time_column : (n,) float array
        The export's own time column (s), which some exports round.
    data : DataFrame
        All value columns, ``(n, n_columns)`` floats, index ``frame``, columns a
        MultiIndex ``(type, name, id, quantity, axis)``; lengths in metres, Euler angles
        in degrees, NaN where Motive left the cell blank (occlusion). The axis of a
        single-valued quantity (``Mean Marker Error``) is ``""``.

    The accessors raise :class:`~hallnb.errors.MocapFormatError` for a name the file
    lacks (the message names the file and the names it has) or an asset without the
    columns asked for.
    """

    path: Path
    meta: dict[str, str]
    format_version: str
    frame_rate: float
    rotation_type: str
    length_unit: str
    euler: str
    frame: np.ndarray
    time: np.ndarray
    time_column: np.ndarray
    data: pd.DataFrame = field(repr=False)

    # ------------------------------------------------------------------ selection
    @property
    def n_frames(self) -> int:
        """Number of frames (data rows)."""
        return int(self.frame.size)

    def names(self, type_: str) -> list[str]:
        """Names of the assets of one type.

        Parameters
        ----------
        type_ : str
            ``"Rigid Body"``, ``"Marker"``, ``"Rigid Body Marker"``, ...

        Returns
        -------
        list of str
            In file order; a name repeated within the type with another ID becomes
            ``"name [ID]"``.
        """
        return list(self._assets(type_))

    def _assets(self, type_: str) -> dict[str, tuple[str, str]]:
        cols = self.data.columns
        out: dict[str, tuple[str, str]] = {}
        for t, n, i in dict.fromkeys(
            zip(cols.get_level_values(0), cols.get_level_values(1), cols.get_level_values(2))
        ):
            if t != type_:
                continue
            key = n if n not in out else f"{n} [{i}]"
            out[key] = (n, i)
        return out

    def _missing(self, type_: str, key: str, assets: dict) -> MocapFormatError:
        types = list(dict.fromkeys(self.data.columns.get_level_values(0)))
        if assets:
            shown = [_excerpt(k) for k in list(assets)[:_MAX_NAMES_SHOWN]]
            more = f" ... ({len(assets)} in all)" if len(assets) > _MAX_NAMES_SHOWN else ""
            have = f"its {type_} names are {', '.join(shown)}{more}"
        else:
            have = f"the file has no {type_} (its types: {', '.join(types) or 'none'})"
        other = [t for t in types if t != type_ and key in self._assets(t)]
        also = f"; {key!r} is a {' and a '.join(other)}, not a {type_}" if other else ""
        return MocapFormatError(f"{self.path}: no {type_} named {key!r}{also}; {have}")

    def _asset_frame(self, type_: str, key: str) -> pd.DataFrame:
        assets = self._assets(type_)
        if key not in assets:
            raise self._missing(type_, key, assets)
        name, id_ = assets[key]
        sub = self.data.xs((type_, name, id_), axis=1, level=(0, 1, 2))
        sub = sub.copy()
        sub.columns = [_short(qty, ax, self.rotation_type) for qty, ax in sub.columns]
        return sub

    def _values(self, df: pd.DataFrame, type_: str, key: str, quantity: str, cols: list[str]):
        """``df[cols]`` as an array, or an error naming the file, the asset and the columns."""
        if not all(c in df.columns for c in cols):
            raise MocapFormatError(
                f"{self.path}: {type_} {key!r}: expected the {quantity} columns "
                f"{', '.join(cols)}, got columns "
                f"{', '.join(_excerpt(c, 30) for c in df.columns[:20]) or 'none'}"
            )
        return df[cols].to_numpy()

    def rigid_body(self, name: str) -> pd.DataFrame:
        """One rigid body's columns.

        Parameters
        ----------
        name : str
            The rigid body's name (:meth:`names`).

        Returns
        -------
        DataFrame
            Columns ``qx qy qz qw`` (quaternion) or ``rx ry rz`` (Euler, degrees),
            ``x y z`` (m) and, where exported, ``mean_marker_error`` (m); index ``frame``.
        """
        return self._asset_frame("Rigid Body", name)

    def _every(self, type_: str) -> dict[str, pd.DataFrame]:
        return {k: self._asset_frame(type_, k) for k in self._assets(type_)}

    @property
    def rigid_bodies(self) -> dict[str, pd.DataFrame]:
        """Every rigid body, by name (:meth:`rigid_body`)."""
        return self._every("Rigid Body")

    @property
    def markers(self) -> dict[str, pd.DataFrame]:
        """Labelled and unlabelled markers (type ``Marker``), by name: ``x y z`` (m)."""
        return self._every("Marker")

    @property
    def rigid_body_markers(self) -> dict[str, pd.DataFrame]:
        """Rigid-body markers (type ``Rigid Body Marker``, the markers' ideal positions on
        their body), by name: ``x y z`` (m) and, where exported, ``marker_quality``."""
        return self._every("Rigid Body Marker")

    def marker_positions(self, names: list[str] | tuple[str, ...]) -> np.ndarray:
        """Positions of labelled markers.

        Parameters
        ----------
        names : list or tuple of str
            The markers (type ``Marker``), in the order wanted.

        Returns
        -------
        (n_frames, len(names), 3) array
            Positions in the Motive world (m), NaN if occluded.

        Raises
        ------
        MocapFormatError
            Naming the file, the missing marker and the markers the file has.
        """
        out = np.full((self.n_frames, len(names), 3), np.nan)
        for k, nm in enumerate(names):
            df = self._asset_frame("Marker", nm)
            out[:, k] = self._values(df, "Marker", nm, "Position", ["x", "y", "z"])
        return out

    def rotations(self, name: str) -> tuple[Rotation, np.ndarray]:
        """Orientation of a rigid body.

        Parameters
        ----------
        name : str
            The rigid body's name.

        Returns
        -------
        rotation : scipy.spatial.transform.Rotation
            ``n`` rotations, body to Motive world (identity where missing).
        valid : (n,) bool array
            The frames where the rotation was exported.
        """
        df = self.rigid_body(name)
        if self.rotation_type == "Quaternion":
            q = self._values(df, "Rigid Body", name, "Rotation", ["qx", "qy", "qz", "qw"])
            ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
            q = np.where(ok[:, None], q, [0.0, 0.0, 0.0, 1.0])
            return Rotation.from_quat(q), ok
        ang = self._values(df, "Rigid Body", name, "Rotation", ["rx", "ry", "rz"])
        ok = np.all(np.isfinite(ang), axis=1)
        ang = np.where(ok[:, None], ang, 0.0)
        order = self.rotation_type.lower() if self.euler == "extrinsic" else self.rotation_type
        # the columns are X, Y, Z; from_euler wants the angles in the order of `order`
        idx = ["XYZ".index(c) for c in self.rotation_type]
        return Rotation.from_euler(order, ang[:, idx], degrees=True), ok

    def rigid_body_poses(self, name: str) -> np.ndarray:
        """Poses of a rigid body in the Motive world (right-handed, Y-up).

        Parameters
        ----------
        name : str
            The rigid body's name.

        Returns
        -------
        (n, 4, 4) array
            Homogeneous poses (m); NaN where occluded.
        """
        rot, ok = self.rotations(name)
        df = self.rigid_body(name)
        pos = self._values(df, "Rigid Body", name, "Position", ["x", "y", "z"])
        ok = ok & np.all(np.isfinite(pos), axis=1)
        g = np.zeros((self.n_frames, 4, 4))
        g[:, :3, :3] = rot.as_matrix()
        g[:, :3, 3] = pos
        g[:, 3, 3] = 1.0
        g[~ok] = np.nan
        return g


def _short(quantity: str, axis: str, rotation_type: str) -> str:
    if quantity == "Rotation":
        return ("q" if rotation_type == "Quaternion" else "r") + axis.lower()
    if quantity == "Position":
        return axis.lower()
    base = re.sub(r"[^0-9a-z]+", "_", quantity.lower()).strip("_")
    return base if not axis else f"{base}_{axis.lower()}"


def _header_cells(text: str, path: Path, line: int) -> list[str]:
    try:
        return next(csv.reader([text]), [])
    except csv.Error as exc:
        raise MocapFormatError(
            f"{path}: line {line}: expected comma-separated text, got a line the csv module "
            f"refuses ({exc})"
        ) from exc


def read_motive(
    path: str | Path, *, euler: str = "extrinsic", length_units: str | None = None
) -> MotiveTake:
    """Read a Motive CSV export (format 1.21, 1.23 or later) into a :class:`MotiveTake`.

    Parameters
    ----------
    path : str or Path
        The ``.csv`` file: UTF-8 (with or without a byte-order mark) or UTF-16; CRLF, LF
        or CR-only line ends.
    euler : {"extrinsic", "intrinsic"}
        How Euler angles compose when ``Rotation Type`` is an order such as ``XYZ``.
    length_units : {"Millimeters", "Centimeters", "Meters"}, optional
        The unit of a file whose first line has no ``Length Units`` key (such a file is
        refused without it). Where the file has the key, the two must agree.

    Returns
    -------
    MotiveTake
        Lengths in metres, time ``frame / frame_rate`` (s).

    Raises
    ------
    MocapFormatError
        For a truncated header, a header line or data row longer than the bounds, a row
        with the wrong number of cells, a missing or unknown length unit, an unknown
        rotation type, a frame rate outside 1-10,000 Hz, a non-numeric cell, a frame
        number that is not a finite integer or does not increase, a carriage return
        inside a line, or no data row at all; the message names the file and the 1-based
        line number.

    Warns
    -----
    HallnbWarning
        A torn last line (dropped), or values beyond :data:`MAX_ABS_VALUE` (read as
        occluded).
    """
    path = Path(path)
    if euler not in ("extrinsic", "intrinsic"):
        raise MocapFormatError(f"euler: expected 'extrinsic' or 'intrinsic', got {euler!r}")
    if length_units is not None and length_units not in LENGTH_UNITS:
        raise MocapFormatError(
            f"length_units: expected one of {', '.join(LENGTH_UNITS)}, got {length_units!r}"
        )
    with _open(path) as fh:
        src = _source(fh)
        meta, (fmt, rate, rot_type, unit), cols, n_header_lines, n_cols = _read_header(
            src, path, length_units
        )
        scale = np.array([LENGTH_UNITS[unit] if c[3] in LENGTH_QUANTITIES else 1.0 for c in cols])
        frames, times, values = _read_rows(src, path, n_header_lines, n_cols, scale)
    if frames.size == 0:
        raise MocapFormatError(
            f"{path}: no frames: no data row after the header (line {n_header_lines}); "
            "expected one row per frame (an empty take, or a file cut after its header?)"
        )
    frame = frames.astype(np.int64)  # finite integers, checked block by block
    data = pd.DataFrame(
        values,
        index=pd.Index(frame, name="frame"),
        columns=pd.MultiIndex.from_tuples(cols, names=COLUMN_LEVELS),
        copy=False,
    )
    return MotiveTake(
        path=path,
        meta=meta,
        format_version=fmt,
        frame_rate=rate,
        rotation_type=rot_type,
        length_unit=unit,
        euler=euler,
        frame=frame,
        time=frame / rate,
        time_column=times,
        data=data,
    )


def read_motive_assets(path: str | Path, *, length_units: str | None = None) -> dict[str, list]:
    """The assets a Motive CSV export tracks, from its header alone (the rows are not read).

    Parameters
    ----------
    path : str or Path
        The ``.csv`` file.
    length_units : {"Millimeters", "Centimeters", "Meters"}, optional
        As :func:`read_motive`.

    Returns
    -------
    dict of str to list of str
        ``{type: [name, ...]}`` in file order (``"Rigid Body"``, ``"Marker"``, ...).

    Raises
    ------
    MocapFormatError
        Naming the file and line for a header that :func:`read_motive` would refuse.
    """
    path = Path(path)
    with _open(path) as fh:
        columns = _read_header(_source(fh), path, length_units)[2]
    out: dict[str, dict] = {}
    for type_, name, *_ in columns:
        out.setdefault(type_, {})[name] = None
    return {type_: list(names) for type_, names in out.items()}


def _open(path: Path) -> io.BufferedReader:
    try:
        return open(path, "rb")
    except OSError as exc:
        raise MocapFormatError(f"{path}: cannot open ({exc.strerror})") from exc


def _source(fh: io.BufferedReader) -> io.BufferedReader | _Recoded:
    """The open file as UTF-8 bytes with CRLF or LF line ends: ``fh`` itself for UTF-8
    (past a byte-order mark), a re-encoding reader for UTF-16 or CR-only line ends."""
    head = fh.read(_HEAD_BYTES)
    fh.seek(0)
    encoding = next((e for start, e in _ENCODINGS.items() if head.startswith(start)), None)
    utf16 = encoding is not None and encoding.startswith("utf-16")
    sample = (
        head[: len(head) // 2 * 2].decode(encoding or "", "replace").encode() if utf16 else head
    )
    cr_only = b"\r" in sample and b"\n" not in sample
    if not utf16 and not cr_only:
        fh.seek(len(codecs.BOM_UTF8) if encoding else 0)
        return fh
    text = io.TextIOWrapper(
        fh,
        encoding=encoding or "utf-8",
        errors="replace" if utf16 else "surrogateescape",
        newline=None if cr_only else "\n",  # None: CR read as LF; "\n": kept as it is
    )
    return _Recoded(text)


def _read_header(
    fh: io.BufferedReader | _Recoded, path: Path, length_units: str | None
) -> tuple[dict[str, str], tuple[str, float, str, str], list[tuple], int, int]:
    """The header of an export: line 1 as a dict, its checked format / rate / rotation
    type / unit, one ``(type, name, id, quantity, axis)`` key per value column, the number
    of header lines and of cells per row."""
    lines = _header_lines(fh, path)
    n_header = len(lines)
    meta = _parse_meta(lines[0], path)
    info = _check_meta(meta, path, length_units)

    axis_row = lines[-1]
    n_cols = len(axis_row)
    if len(axis_row) < 2 or not axis_row[1].strip().startswith("Time"):
        raise MocapFormatError(
            f"{path}: line {n_header}: expected 'Frame,Time (Seconds),...' or 'Frame,Time,...', "
            f"got {_excerpt(','.join(axis_row[:3]))}"
        )
    rows = _header_rows(lines[2:-1], path, n_header, n_cols)
    quantities = [rows["Quantity"][c].strip() for c in range(n_cols)]
    columns = [
        (
            rows["Type"][c].strip(),
            rows["Name"][c].strip(),
            rows["ID"][c].strip().strip('"'),
            QUANTITY_ALIASES.get(quantities[c], quantities[c]),
            axis_row[c].strip(),
        )
        for c in range(2, n_cols)
    ]
    _check_rotation_axes(columns, info[2], path, n_header)
    return meta, info, columns, n_header, n_cols


def _header_lines(fh: io.BufferedReader | _Recoded, path: Path) -> list[list[str]]:
    """The cells of the header lines, up to and including the ``Frame,Time...`` row."""
    lines: list[list[str]] = []
    while True:
        raw = fh.readline(MAX_HEADER_LINE + 2)
        if len(raw) > MAX_HEADER_LINE + 1 and not raw.endswith(b"\n"):
            raise MocapFormatError(
                f"{path}: line {len(lines) + 1}: longer than {MAX_HEADER_LINE} bytes without a "
                "line end; expected a header line of a Motive CSV export"
            )
        if not raw:
            raise MocapFormatError(
                f"{path}: line {len(lines) + 1}: the header ends before the "
                "'Frame,Time...' row (truncated file?)"
            )
        text = raw.decode("utf-8", errors="replace").removesuffix("\n").removesuffix("\r")
        if "\r" in text:
            raise _stray_cr(path, len(lines) + 1)
        cells = _header_cells(text, path, len(lines) + 1)
        lines.append(cells)
        if len(lines) == 1:
            _parse_meta(cells, path)  # fail early on a file that is not an export
        if len(lines) >= 3 and cells and cells[0].strip() == "Frame":
            return lines
        if len(lines) > 12:
            raise MocapFormatError(
                f"{path}: line {len(lines)}: expected the 'Frame,Time...' row within the "
                "first 12 lines, not found (not a Motive CSV export?)"
            )


def _header_rows(
    body: list[list[str]], path: Path, n_header: int, n_cols: int
) -> dict[str, list[str]]:
    """The Type / Name / ID / (Parent) rows by their label (1.21 leaves the labels out:
    then by their order) and the quantity row (``"Quantity"``), each of ``n_cols`` cells."""
    if len(body) < 4:
        raise MocapFormatError(
            f"{path}: line {n_header}: expected Type, Name, ID and quantity rows before the "
            f"axis row, got {len(body)} row(s)"
        )
    rows: dict[str, list[str]] = {}
    unlabelled = 0
    for k, cells in enumerate(body[:-1]):
        label = next((c.strip() for c in cells[:2] if c.strip()), "")
        if label not in _HEADER_WORDS:
            if label:
                raise MocapFormatError(
                    f"{path}: line {3 + k}: expected a Type, Name, ID or Parent row, got "
                    f"{_excerpt(label)}"
                )
            label = _HEADER_WORDS[unlabelled] if unlabelled < len(_HEADER_WORDS) else "?"
            unlabelled += 1
        rows[label] = cells
    rows["Quantity"] = body[-1]
    for req in ("Type", "Name", "ID"):
        if req not in rows:
            raise MocapFormatError(f"{path}: header: no {req} row")
    for label, cells in rows.items():
        if len(cells) != n_cols:
            line = 3 + list(rows).index(label)
            raise MocapFormatError(
                f"{path}: line {line}: expected {n_cols} cells in the {label} row (as in the "
                f"axis row, line {n_header}), got {len(cells)}"
            )
    return rows


def _check_rotation_axes(columns: list[tuple], rot_type: str, path: Path, n_header: int) -> None:
    """Every Rotation column's axis fits the rotation type (X Y Z W or X Y Z)."""
    n_rot = 4 if rot_type == "Quaternion" else 3
    for c, col in enumerate(columns):
        if col[3] == "Rotation" and col[4] not in ("X", "Y", "Z", "W")[:n_rot]:
            raise MocapFormatError(
                f"{path}: line {n_header}, column {c + 3}: rotation axis "
                f"{_excerpt(col[4])} does not fit Rotation Type {rot_type}"
            )


def _parse_meta(cells: list[str], path: Path) -> dict[str, str]:
    if not cells or cells[0].strip() != "Format Version":
        raise MocapFormatError(
            f"{path}: line 1: expected 'Format Version,...' key/value pairs, got "
            f"{_excerpt(','.join(cells[:2]))}"
        )
    return {k.strip(): v.strip() for k, v in zip(cells[::2], cells[1::2]) if k.strip()}


_RATE_KEYS = ("Export Frame Rate", "Capture Frame Rate")


def _frame_rate(meta: dict[str, str], key: str, path: Path) -> float:
    """The rate of field ``key`` of line 1: a finite number of Hz in :data:`FRAME_RATES`."""
    text = meta[key]
    try:
        rate = float(text)
    except ValueError:
        rate = float("nan")
    lo, hi = FRAME_RATES
    if not (lo <= rate <= hi):  # NaN too
        raise MocapFormatError(
            f"{path}: line 1: field '{key}': expected a frame rate from {lo:g} to {hi:g} Hz, "
            f"got {_excerpt(text)}"
        )
    return rate


def _check_meta(
    meta: dict[str, str], path: Path, length_units: str | None
) -> tuple[str, float, str, str]:
    fmt = meta.get("Format Version", "")
    rates = {k: _frame_rate(meta, k, path) for k in _RATE_KEYS if k in meta}
    if not rates:
        raise MocapFormatError(
            f"{path}: line 1: no 'Export Frame Rate' (nor 'Capture Frame Rate'); expected "
            "'Export Frame Rate,<Hz>'"
        )
    rate = next(iter(rates.values()))  # the export's rate, else the capture's
    rot = meta.get("Rotation Type", "Quaternion")
    if rot != "Quaternion" and rot not in EULER_ORDERS:
        raise MocapFormatError(
            f"{path}: line 1: unknown Rotation Type {_excerpt(rot)}; expected Quaternion or "
            f"one of {', '.join(EULER_ORDERS)}"
        )
    unit = meta.get("Length Units") or None
    if unit is None:
        if length_units is None:
            raise MocapFormatError(
                f"{path}: line 1: no 'Length Units' key; expected 'Length Units,<unit>' with "
                f"<unit> one of {', '.join(LENGTH_UNITS)}, or the unit passed as "
                "read_motive(path, length_units='Millimeters') (process_take, evaluate_take "
                "and error_budget take the same length_units argument)"
            )
        unit = length_units
    elif length_units is not None and unit != length_units:
        raise MocapFormatError(
            f"{path}: line 1: Length Units is {_excerpt(unit)} but "
            f"length_units={length_units!r} was passed; expected the two to agree (or no "
            "length_units argument)"
        )
    if unit not in LENGTH_UNITS:
        raise MocapFormatError(
            f"{path}: line 1: unknown Length Units {_excerpt(unit)}; expected one of "
            f"{', '.join(LENGTH_UNITS)}"
        )
    return fmt, rate, rot, unit
