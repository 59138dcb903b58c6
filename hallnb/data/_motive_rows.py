"""The data rows of a Motive CSV export (:mod:`hallnb.data.mocap`): read block by
block, each block checked at once and parsed by pandas' C parser; a failing block is
checked line by line to name the bad line and cell."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from hallnb.errors import HallnbWarning, MocapFormatError

_BLOCK_BYTES = 8 << 20
_MAX_FRAME = 2.0**53  # frame numbers beyond it are not exact integers in float64
#: Longest data row (bytes, at least; 256 per cell for wide files) read while looking for
#: its line end.
MAX_ROW = 1 << 20
#: Values beyond this magnitude (in SI units: metres, degrees, quaternion components) are
#: not measurements: they are read as occluded (NaN), with a warning.
MAX_ABS_VALUE = 1e6
#: Characters of file content quoted in an error message (escaped with repr).
EXCERPT = 60


def _excerpt(text: str, n: int = EXCERPT) -> str:
    """At most ``n`` characters of file content, escaped (``repr``), ``...`` if cut."""
    return repr(text[:n]) + ("..." if len(text) > n else "")


# ---------------------------------------------------------------------------- parsing


class _Recoded:
    """A text stream read back as UTF-8 bytes, with the two methods the parser uses."""

    def __init__(self, text: io.TextIOWrapper) -> None:
        self._text = text

    def readline(self, size: int = -1) -> bytes:
        return self._text.readline(size).encode("utf-8", "surrogateescape")

    def read(self, n: int) -> bytes:
        return self._text.read(n).encode("utf-8", "surrogateescape")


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
    """The data rows in blocks of whole lines: yields ``("block", buf, line0)`` (``buf``
    ends with LF, ``line0`` the 1-based number of its first line), then possibly
    ``("torn", why, line)`` for a last line without a line end that looks cut short, or
    ``("long", max_row, line)`` for a row longer than the bound without a line end."""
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
                yield "torn", why, line0
            else:
                yield "block", buf + b"\n", line0  # last line without its newline
            return
        cut = buf.rfind(b"\n") + 1
        if cut == 0:
            if len(buf) > max_row:
                yield "long", max_row, line0
                return
            tail = buf
            continue
        buf, tail = buf[:cut], buf[cut:]
        yield "block", buf, line0
        line0 += int(np.count_nonzero(np.frombuffer(buf, dtype=np.uint8) == 10))
        prev = buf[-(64 << 10) :]
        if len(tail) > max_row:
            yield "long", max_row, line0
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
    """:func:`_read_rows` block by block: each block checked and parsed
    (:func:`_parse_block`, which names the first bad line), its frames checked."""
    blocks: list[np.ndarray] = []
    last_frame = -np.inf
    absurd = _Absurd(path, scale)
    for kind, what, line0 in _row_blocks(fh, first_line, n_cols):
        if kind == "long":
            raise _too_long(path, line0, what, n_cols)
        if kind == "torn":
            _torn_warning(path, what, line0)
            break
        arr, row_lines = _parse_block(what, path, line0, n_cols)
        if arr is not None:
            last_frame = _check_frames(arr[:, 0], row_lines, last_frame, path)
            absurd.check(arr[:, 2:], row_lines)
            blocks.append(arr)
    absurd.warn()
    return _joined(blocks, n_cols)


def _plan_rows(
    fh: io.BufferedReader, first_line: int, n_cols: int
) -> tuple[np.ndarray, tuple[str, int] | None] | None:
    """The checks of :func:`_layout` on every block, nothing parsed: the line numbers of
    the rows and the torn last line (why, line), or None where a block fails them (or a
    row is too long): then the file is read block by block."""
    lines: list[np.ndarray] = [np.zeros(0, dtype=np.int64)]
    torn = None
    for kind, what, line0 in _row_blocks(fh, first_line, n_cols):
        if kind == "long":
            return None
        if kind == "torn":
            torn = (what, line0)
            break
        row_lines, fast = _layout(what, line0, n_cols)
        if not fast:
            return None
        lines.append(row_lines)
    return np.concatenate(lines), torn


def _read_at_once(
    fh: io.BufferedReader,
    plan: tuple[np.ndarray, tuple[str, int] | None],
    path: Path,
    n_cols: int,
    scale: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`_read_rows` of a file whose blocks passed the checks: pandas parses the rows
    in one go from the file (the torn last line left out), and its array is the result
    (the values a view of it); None where pandas refuses a cell (the block-by-block
    reading then names it)."""
    row_lines, torn = plan
    rows = row_lines.size
    if not rows:
        return None  # read block by block, which finds no row either
    try:
        arr = _read_csv(fh, n_cols, nrows=rows if torn else None)
    except (ValueError, pd.errors.ParserError):
        return None
    if arr.shape[0] != rows:
        return None
    _check_frames(arr[:, 0], row_lines, -np.inf, path)
    values = arr[:, 2:]
    absurd = _Absurd(path, scale)
    for i in range(0, rows, 1 << 16):  # in pieces: small temporaries
        absurd.check(values[i : i + (1 << 16)], row_lines[i : i + (1 << 16)])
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
    """The values block by block, in place: times ``scale`` (per column), then those
    beyond :data:`MAX_ABS_VALUE` (or infinite) set to NaN, counted, the first remembered
    for the warning."""

    def __init__(self, path: Path, scale: np.ndarray) -> None:
        self.path = path
        self.scale = scale if np.any(scale != 1.0) else None
        self.n = 0
        self.first: tuple[int, int, float] | None = None

    def check(self, values: np.ndarray, row_lines: np.ndarray) -> None:
        if self.scale is not None:
            values *= self.scale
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


def _layout(buf: bytes, line0: int, n_cols: int) -> tuple[np.ndarray, bool]:
    """The 1-based line number of each non-blank line (a row) of ``buf`` (whole lines,
    ending with LF), and whether the block passes the checks done on it at once: no
    carriage return but before a line feed (the number of CR equals the number of CR
    before an LF), no quote, the first row of the header's number of cells and as many
    commas in all as the rows need. pandas' C parser then refuses a row with more cells
    than the first and gives one row per non-blank line, so each row has exactly the
    header's number of cells."""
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
    return row_lines, fast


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


def _parse_block(
    buf: bytes, path: Path, line0: int, n_cols: int
) -> tuple[np.ndarray | None, np.ndarray]:
    """Parse whole lines (``buf`` ends with LF) checked line by line (vectorised): the
    first carriage return inside a line, then the first line with another number of
    cells, then the first cell that is not a number, each an error naming the line.
    Returns the values and the 1-based line number of each row."""
    raw = np.frombuffer(buf, dtype=np.uint8)
    nl = np.flatnonzero(raw == 10)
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
        return None, np.zeros(0, dtype=np.int64)
    try:
        arr = _read_csv(io.BytesIO(buf), n_cols)
    except (ValueError, pd.errors.ParserError) as exc:
        raise _locate_bad_cell(buf, path, line0, n_cols) from exc
    return arr, line0 + np.flatnonzero(~blank)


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
