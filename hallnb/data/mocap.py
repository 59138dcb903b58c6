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
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from hallnb.errors import HallnbWarning, MocapFormatError

__all__ = [
    "EULER_ORDERS",
    "LENGTH_UNITS",
    "MotiveTake",
    "read_motive",
    "read_motive_assets",
]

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
_BLOCK_BYTES = 8 << 20
_HEAD_BYTES = 64 << 10  # what is looked at to find the encoding and the line ends
_MAX_FRAME = 2.0**53  # frame numbers beyond it are not exact integers in float64
_MAX_NAMES_SHOWN = 20
#: Longest header line read (bytes): a longer one is refused before it is parsed.
MAX_HEADER_LINE = 4 << 20
#: Longest data row (bytes, at least; 256 per cell for wide files) read while looking for
#: its line end.
MAX_ROW = 1 << 20
#: Values beyond this magnitude (in SI units: metres, degrees, quaternion components) are
#: not measurements: they are read as occluded (NaN), with a warning.
MAX_ABS_VALUE = 1e6
#: The frame rates (Hz) an export may state.
FRAME_RATES = (1.0, 10_000.0)
#: Characters of file content quoted in an error message (escaped with repr).
EXCERPT = 60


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

    @property
    def rigid_bodies(self) -> dict[str, pd.DataFrame]:
        """Every rigid body, by name (:meth:`rigid_body`)."""
        return {k: self.rigid_body(k) for k in self.names("Rigid Body")}

    @property
    def markers(self) -> dict[str, pd.DataFrame]:
        """Labelled and unlabelled markers (type ``Marker``), by name: ``x y z`` (m)."""
        return {k: self._asset_frame("Marker", k) for k in self.names("Marker")}

    @property
    def rigid_body_markers(self) -> dict[str, pd.DataFrame]:
        """Rigid-body markers (type ``Rigid Body Marker``, the markers' ideal positions on
        their body), by name: ``x y z`` (m) and, where exported, ``marker_quality``."""
        return {
            k: self._asset_frame("Rigid Body Marker", k) for k in self.names("Rigid Body Marker")
        }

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


def _excerpt(text: str, n: int = EXCERPT) -> str:
    """At most ``n`` characters of file content, escaped (``repr``), ``...`` if cut."""
    return repr(text[:n]) + ("..." if len(text) > n else "")


# ---------------------------------------------------------------------------- parsing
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
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise MocapFormatError(f"{path}: cannot open ({exc.strerror})") from exc
    with fh:
        src = _source(fh)
        header, n_header_lines, n_cols = _read_header(src, path, length_units)
        meta, fmt, rate, rot_type, unit = header["meta"], *header["info"]
        cols = header["columns"]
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
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise MocapFormatError(f"{path}: cannot open ({exc.strerror})") from exc
    with fh:
        header, _, _ = _read_header(_source(fh), path, length_units)
    out: dict[str, list] = {}
    for type_, name, *_ in header["columns"]:
        names = out.setdefault(type_, [])
        if name not in names:
            names.append(name)
    return out


class _Recoded:
    """A text stream read back as UTF-8 bytes, with the two methods the parser uses."""

    def __init__(self, text: io.TextIOWrapper) -> None:
        self._text = text

    def readline(self, size: int = -1) -> bytes:
        return self._text.readline(size).encode("utf-8", "surrogateescape")

    def read(self, n: int) -> bytes:
        return self._text.read(n).encode("utf-8", "surrogateescape")


def _source(fh: io.BufferedReader) -> io.BufferedReader | _Recoded:
    """The open file as UTF-8 bytes with CRLF or LF line ends: ``fh`` itself for UTF-8
    (past a byte-order mark), a re-encoding reader for UTF-16 or CR-only line ends."""
    head = fh.read(_HEAD_BYTES)
    fh.seek(0)
    encoding = None
    if head.startswith(codecs.BOM_UTF8):
        encoding = "utf-8-sig"
    elif head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        encoding = "utf-16"
    elif head.startswith(b"F\x00"):  # "Format Version" without a byte-order mark
        encoding = "utf-16-le"
    elif head.startswith(b"\x00F"):
        encoding = "utf-16-be"
    utf16 = encoding is not None and encoding.startswith("utf-16")
    sample = head[: len(head) // 2 * 2].decode(encoding, "replace").encode() if utf16 else head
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
) -> tuple[dict, int, int]:
    """The header of an export: ``{"meta", "info", "columns"}`` (line 1 as a dict, its
    checked format / rate / rotation type / unit, one ``(type, name, id, quantity, axis)``
    key per value column), the number of header lines and of cells per row."""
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
    return {"meta": meta, "info": info, "columns": columns}, n_header, n_cols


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
        text = raw.decode("utf-8", errors="replace")
        text = text[:-1] if text.endswith("\n") else text
        text = text[:-1] if text.endswith("\r") else text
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
    meta: dict[str, str] = {}
    for k in range(0, len(cells) - 1, 2):
        key = cells[k].strip()
        if key:
            meta[key] = cells[k + 1].strip()
    return meta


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


def _stray_cr(path: Path, line: int) -> MocapFormatError:
    return MocapFormatError(
        f"{path}: line {line}: expected the line to end with CRLF or LF (or every line with "
        "CR), got a carriage return (CR) inside it"
    )


def _check_frames(frames: np.ndarray, lines: np.ndarray, last: float, path: Path) -> float:
    """Frame numbers of one block: finite integers, each larger than the one before
    (``last``: the previous block's last frame); returns the block's last frame."""
    bad = ~(np.abs(frames) <= _MAX_FRAME) | (frames != np.round(frames))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        got = "a blank cell" if np.isnan(frames[k]) else repr(float(frames[k]))
        raise MocapFormatError(
            f"{path}: line {lines[k]}: expected an integer frame number, got {got}"
        )
    prev = np.concatenate([[last], frames[:-1]])
    down = frames <= prev
    if np.any(down):
        k = int(np.flatnonzero(down)[0])
        raise MocapFormatError(
            f"{path}: line {lines[k]}: expected frame numbers that increase from row to row "
            f"(gaps are allowed), got frame {int(frames[k])} after frame {int(prev[k])}"
        )
    return float(frames[-1])


def _read_rows(
    fh: io.BufferedReader | _Recoded, path: Path, first_line: int, n_cols: int, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse the data rows; returns frame, time column and the values (times ``scale``,
    per value column), values beyond :data:`MAX_ABS_VALUE` read as NaN with one warning,
    and a torn last line (:func:`_torn`) dropped with a warning.

    A plain file is checked block by block first (:func:`_plan_rows`), then parsed by
    pandas in one go, its array used as it is; a file whose blocks do not all pass the
    checks, and a re-encoded one, is parsed block by block (:func:`_read_blocks`), which
    names the first bad line."""
    if isinstance(fh, io.BufferedReader) and fh.seekable():
        start = fh.tell()
        plan = _plan_rows(fh, first_line, n_cols)
        fh.seek(start)
        if plan is not None:
            got = _read_at_once(fh, plan, path, n_cols, scale)
            if got is not None:
                return got
            fh.seek(start)
    return _read_blocks(fh, path, first_line, n_cols, scale)


def _row_blocks(fh: io.BufferedReader | _Recoded, first_line: int, n_cols: int):
    """The data rows in blocks of whole lines: yields ``("block", buf, line0, n_lines)``
    (``buf`` ends with LF, ``line0`` the 1-based number of its first line), then possibly
    ``("torn", why, line, 0)`` for a last line without a line end that looks cut short,
    or ``("long", max_row, line, 0)`` for a row longer than the bound without a line end."""
    line0 = first_line + 1
    tail = prev = b""  # prev: the end of the last block (the rows before a torn line)
    max_row = max(MAX_ROW, 256 * n_cols)
    while True:
        chunk = fh.read(_BLOCK_BYTES)
        buf = tail + chunk
        if not chunk:
            if not buf.strip():
                return
            why = _torn(buf, prev, n_cols)
            if why:
                yield "torn", why, line0, 0
            else:
                yield "block", buf + b"\n", line0, 1  # last line without its newline
            return
        cut = buf.rfind(b"\n") + 1
        if cut == 0:
            if len(buf) > max_row:
                yield "long", max_row, line0, 0
                return
            tail = buf
            continue
        buf, tail = buf[:cut], buf[cut:]
        n_lines = int(np.count_nonzero(np.frombuffer(buf, dtype=np.uint8) == 10))
        yield "block", buf, line0, n_lines
        line0 += n_lines
        prev = buf[-(64 << 10) :]
        if len(tail) > max_row:
            yield "long", max_row, line0, 0
            return


def _torn_warning(path: Path, why: str, line: int) -> None:
    warnings.warn(
        f"{path}: line {line}: the last line has no line end and {why} (the file was cut "
        "while it was written?); dropped that frame, kept the rows before it",
        HallnbWarning,
        stacklevel=5,
    )


def _read_blocks(
    fh: io.BufferedReader | _Recoded, path: Path, first_line: int, n_cols: int, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_read_rows` block by block: each block checked (:func:`_parse_block`, which
    names the first bad line), parsed, its frames checked."""
    blocks: list[np.ndarray] = []
    last_frame = -np.inf
    absurd = _Absurd(path)
    for kind, what, line0, _ in _row_blocks(fh, first_line, n_cols):
        if kind == "long":
            raise _too_long(path, line0, what, n_cols)
        if kind == "torn":
            _torn_warning(path, what, line0)
            break
        arr, _, row_lines = _parse_block(what, path, line0, n_cols)
        if arr is not None:
            last_frame = _check_frames(arr[:, 0], row_lines, last_frame, path)
            values = arr[:, 2:]
            if np.any(scale != 1.0):
                values *= scale
            absurd.check(values, row_lines)
            blocks.append(arr)
    absurd.warn()
    return _joined(blocks, n_cols)


def _plan_rows(
    fh: io.BufferedReader, first_line: int, n_cols: int
) -> tuple[int, np.ndarray, tuple[str, int] | None] | None:
    """The checks of :func:`_parse_block` on every block, nothing parsed: the number of
    rows, their line numbers and the torn last line (why, line), or None where a block
    fails them (or a row is too long): then the file is read block by block."""
    rows = 0
    lines: list[np.ndarray] = []
    torn = None
    for kind, what, line0, _ in _row_blocks(fh, first_line, n_cols):
        if kind == "long":
            return None
        if kind == "torn":
            torn = (what, line0)
            break
        _, row_lines, fast = _layout(what, line0, n_cols)
        if not fast:
            return None
        rows += row_lines.size
        lines.append(row_lines)
    return rows, np.concatenate(lines) if lines else np.zeros(0, dtype=np.int64), torn


def _read_at_once(
    fh: io.BufferedReader,
    plan: tuple[int, np.ndarray, tuple[str, int] | None],
    path: Path,
    n_cols: int,
    scale: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`_read_rows` of a file whose blocks passed the checks: pandas parses the rows
    in one go from the file (the torn last line left out), and its array is the result
    (the values a view of it); None where pandas refuses a cell (the block-by-block
    reading then names it)."""
    rows, row_lines, torn = plan
    if rows:
        try:
            arr = _read_csv(fh, n_cols, nrows=rows if torn else None)
        except (ValueError, pd.errors.ParserError):
            return None
        if arr.shape[0] != rows:
            return None
        _check_frames(arr[:, 0], row_lines, -np.inf, path)
    else:
        arr = np.zeros((0, n_cols))
    values = arr[:, 2:]
    absurd = _Absurd(path)
    for i in range(0, rows, 1 << 16):  # in pieces: small temporaries
        piece = values[i : i + (1 << 16)]
        if np.any(scale != 1.0):
            piece *= scale
        absurd.check(piece, row_lines[i : i + (1 << 16)])
    if torn:
        _torn_warning(path, *torn)
    absurd.warn()
    return arr[:, 0], arr[:, 1], values


def _joined(blocks: list[np.ndarray], n_cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame, time column and values of the blocks, one array each; each block is let go
    once copied (the memory of the values plus one block)."""
    n = sum(b.shape[0] for b in blocks)
    frames, times = np.empty(n), np.empty(n)
    values = np.empty((n, n_cols - 2))
    i = 0
    blocks.reverse()
    while blocks:
        b = blocks.pop()
        k = b.shape[0]
        frames[i : i + k], times[i : i + k], values[i : i + k] = b[:, 0], b[:, 1], b[:, 2:]
        i += k
        del b
    return frames, times, values


def _too_long(path: Path, line: int, max_row: int, n_cols: int) -> MocapFormatError:
    return MocapFormatError(
        f"{path}: line {line}: longer than {max_row} bytes without a line end; expected rows "
        f"of {n_cols} cells"
    )


def _torn(line: bytes, prev: bytes, n_cols: int) -> str:
    """Why the last line of a file, which has no line end, looks cut short ("" if it looks
    whole). ``prev`` ends with the rows before it. Cut short: fewer cells than the
    header's, or a last cell that is a prefix of a number where the rows before it have
    one: blank where the row before has a value, ending in ``.``, ``-``, ``+`` or an
    exponent's ``e``, or with fewer decimals than that column has in each of the (up to
    50) rows before it, when they all have the same number (an export that writes a fixed
    number of decimals, as Motive does). A cut that leaves a whole-looking number in a
    column without a fixed number of decimals cannot be seen; such a line is kept."""
    if line.endswith(b"\r"):
        return ""  # its line end (CRLF) was cut after the CR: the row is whole
    cells = line.split(b",")
    if len(cells) < n_cols:
        return f"has {len(cells)} of the {n_cols} cells"
    if len(cells) > n_cols:
        return ""  # not a cut: refused as a row with too many cells
    last = cells[-1].strip()
    rows = [r.rstrip(b"\r") for r in prev.split(b"\n")[-51:-1] if r.strip()]
    before = [r.rsplit(b",", 1)[-1].strip() for r in rows]
    shown = _excerpt(last.decode("ascii", "replace"), 20)
    if not last:
        return "a blank last cell, where the row before has a value" if any(before[-1:]) else ""
    if last[-1:] in (b".", b"-", b"+", b"e", b"E"):
        return f"its last cell {shown} is not a whole number"
    before = [c for c in before if c]
    if not before or any(b"e" in c.lower() for c in [*before, last]):
        return ""
    places = {len(c) - c.index(b".") - 1 if b"." in c else 0 for c in before}
    got = len(last) - last.index(b".") - 1 if b"." in last else 0
    if len(places) == 1 and got < min(places):
        return f"its last cell {shown} has {got} decimals, where the rows before have {min(places)}"
    return ""


class _Absurd:
    """Values beyond :data:`MAX_ABS_VALUE` (or infinite), block by block: set to NaN,
    counted, the first remembered for the warning."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.n = 0
        self.first: tuple[int, int, float] | None = None

    def check(self, values: np.ndarray, row_lines: np.ndarray) -> None:
        bad = np.abs(values) > MAX_ABS_VALUE  # NaN is not
        if not bad.any():
            return
        if self.first is None:
            r, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
            self.first = (int(row_lines[r]), int(c) + 3, float(values[r, c]))
        self.n += int(np.count_nonzero(bad))
        values[bad] = np.nan

    def warn(self) -> None:
        if self.first is None:
            return
        line, col, value = self.first
        warnings.warn(
            f"{self.path}: line {line}, column {col}: {value!r} (in SI units: metres, degrees) "
            f"is beyond {MAX_ABS_VALUE:g}, not a measurement; read as occluded (NaN), "
            f"{self.n} such cell(s) in all",
            HallnbWarning,
            stacklevel=5,
        )


def _layout(buf: bytes, line0: int, n_cols: int) -> tuple[int, np.ndarray, bool]:
    """The number of lines of ``buf`` (whole lines, ending with LF), the 1-based line
    number of each non-blank one (a row), and whether the block passes the checks done
    on it at once: no carriage return but before a line feed (the number of CR equals
    the number of CR before an LF), no quote, the first row of the header's number of
    cells and as many commas in all as the rows need. pandas' C parser then refuses a row
    with more cells than the first and gives one row per non-blank line, so each row has
    exactly the header's number of cells."""
    raw = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(raw == 10)
    cr_end = raw[nl - 1] == 13  # nl[0] == 0 reads raw[-1], the last LF: not a CR
    starts = np.concatenate([[0], nl[:-1] + 1])
    blank = nl - starts - cr_end <= 0
    row_lines = line0 + np.flatnonzero(~blank)
    fast = int(np.count_nonzero(raw == 13)) == int(np.count_nonzero(cr_end))
    if fast and row_lines.size:
        k = int(row_lines[0] - line0)
        fast = (
            int(np.count_nonzero(raw == 44)) == row_lines.size * (n_cols - 1)
            and buf.find(b'"') < 0
            and buf.count(b",", int(starts[k]), int(nl[k])) == n_cols - 1
        )
    return nl.size, row_lines, fast


def _parse_block(
    buf: bytes, path: Path, line0: int, n_cols: int
) -> tuple[np.ndarray | None, int, np.ndarray]:
    """Parse whole lines (``buf`` ends with LF); returns the values, the number of lines
    and the 1-based line number of each row: the checks of :func:`_layout`, then pandas;
    a block that fails either goes to :func:`_parse_block_checked`, which finds the first
    bad line (the errors of both are the same)."""
    n_lines, row_lines, fast = _layout(buf, line0, n_cols)
    if not fast:
        return _parse_block_checked(buf, path, line0, n_cols)
    if row_lines.size == 0:
        return None, n_lines, row_lines
    try:
        arr = _read_csv(io.BytesIO(buf), n_cols)
    except (ValueError, pd.errors.ParserError):
        return _parse_block_checked(buf, path, line0, n_cols)
    if arr.shape[0] != row_lines.size:
        return _parse_block_checked(buf, path, line0, n_cols)
    return arr, n_lines, row_lines


def _read_csv(src: io.IOBase, n_cols: int, nrows: int | None = None) -> np.ndarray:
    """The rows of ``src`` by pandas' C parser: floats, a blank cell NaN (nothing else)."""
    df = pd.read_csv(
        src,
        header=None,
        names=range(n_cols),
        dtype=np.float64,
        engine="c",
        skip_blank_lines=True,
        na_values=[""],
        keep_default_na=False,
        nrows=nrows,
    )
    return df.to_numpy(dtype=np.float64)


def _parse_block_checked(
    buf: bytes, path: Path, line0: int, n_cols: int
) -> tuple[np.ndarray | None, int, np.ndarray]:
    """:func:`_parse_block` line by line (vectorised): the first carriage return inside a
    line, then the first line with another number of cells, then the first cell that is
    not a number, each an error naming the line."""
    raw = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(raw == 10)
    n_lines = nl.size
    cr = np.flatnonzero(raw == 13)
    stray = cr[raw[cr + 1] != 10]
    if stray.size:
        raise _stray_cr(path, line0 + int(np.searchsorted(nl, stray[0])))
    commas = np.flatnonzero(raw == 44)
    per_line = np.diff(np.searchsorted(commas, nl), prepend=0)
    starts = np.concatenate([[0], nl[:-1] + 1])
    length = nl - starts - (raw[np.maximum(nl - 1, 0)] == 13)
    blank = length <= 0
    wrong = (~blank) & (per_line != n_cols - 1)
    if np.any(wrong):
        k = int(np.flatnonzero(wrong)[0])
        raise MocapFormatError(
            f"{path}: line {line0 + k}: expected {n_cols} cells (as in the header), got "
            f"{per_line[k] + 1}"
        )
    if np.all(blank):
        return None, n_lines, np.zeros(0, dtype=np.int64)
    try:
        arr = _read_csv(io.BytesIO(buf), n_cols)
    except (ValueError, pd.errors.ParserError) as exc:
        raise _locate_bad_cell(buf, path, line0, n_cols) from exc
    return arr, n_lines, line0 + np.flatnonzero(~blank)


def _locate_bad_cell(buf: bytes, path: Path, line0: int, n_cols: int) -> MocapFormatError:
    """Find the first cell that is not a number (only on the error path)."""
    for k, line in enumerate(buf.decode("utf-8", errors="replace").split("\n")):
        for c, cell in enumerate(line.rstrip("\r").split(",")):
            cell = cell.strip()
            if cell and not _is_number(cell):
                return MocapFormatError(
                    f"{path}: line {line0 + k}, column {c + 1}: expected a number or a blank "
                    f"cell, got {_excerpt(cell, 40)}"
                )
    return MocapFormatError(f"{path}: lines {line0}..: could not parse the data rows")


def _is_number(cell: str) -> bool:
    """Whether pandas' C parser reads ``cell`` as a float (``float()`` also takes ``nan``,
    ``1_000`` and non-ASCII digits, which it refuses)."""
    if not cell.isascii() or "_" in cell or "nan" in cell.lower():
        return False
    try:
        float(cell)
    except ValueError:
        return False
    return True
