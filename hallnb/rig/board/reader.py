"""Incremental reader of a protocol v1 or v2 byte stream, and the whole-capture reader.

:class:`StreamReader` is fed arbitrary byte chunks (as a serial port delivers them:
partial lines, garbage, noise bytes, CR/LF oddities) and returns events:

- :class:`BannerEvent` -- a banner; every banner after the first is a board reset and
  may change the settings (gain, res, number of sensors);
- :class:`Frame` -- one intact data line, counts converted to tesla with the current
  banner's :class:`~hallnb.physics.mlx90393.MLX90393Settings`, ``seq`` and ``t_us`` unwrapped;
- :class:`Diagnostic` -- a ``! `` line from the board.

It never raises on bad input; every byte or line it drops is counted in
:class:`ReaderCounters`, with the reason. :func:`read_capture` reads a whole
``serial.log`` (docs/data.md) into a frozen :class:`Capture` of arrays.

Line framing: CR and LF both end a line (CRLF, LF, CR and LFCR all work); empty lines are
ignored. Inside a line, the reader looks for the *last* ``$`` (a data line contains only
one), so garbage glued in front of an intact line does not cost the line; the text in front
of a banner (a data line or diagnostic that lost its line end before a reset) is read as a
line of its own. A data line is accepted only if it matches the grammar of
:func:`~hallnb.rig.board.lines.data_line_re` (the one :func:`~hallnb.rig.board.lines.
parse_data_line` uses) and its check agrees: the CRC-16 (``*HHHH``) under a version 2
banner, the XOR-8 (``*HH``) under a version 1 banner; the most recent banner decides, and
a line in the other form is ``malformed``. Before any banner a line is judged by its own
form (the check's length). See docs/protocol.md.

Unwrapping: within one *segment* (the frames between two resets), ``seq`` and ``t_us``
(uint32 on the board) are unwrapped into monotonic Python ints / int64 by adding the
modular forward step ``(new - old) mod 2**32``. A step in seq above 1 is a gap (frames lost
on the way); a zero step is a duplicate (dropped); a step of 2**31 or more is a backwards
jump, taken as a reset whose banner was lost (a new segment starts, the frame is kept).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from hallnb.errors import InputError, ProtocolError
from hallnb.physics.mlx90393 import STATUS_ERROR
from hallnb.rig.board.banner import BANNER_PREFIX, Banner
from hallnb.rig.board.lines import (
    LINE_BAD_CHECK,
    LINE_OK,
    LINE_OUT_OF_RANGE,
    LINE_WRONG_COUNT,
    UINT32,
    data_line_re,
    scan_data_line,
)
from hallnb.rig.board.spans import parse_data_spans

__all__ = [
    "MAX_LINE",
    "BannerEvent",
    "Capture",
    "Diagnostic",
    "Event",
    "Frame",
    "ReaderCounters",
    "StreamReader",
    "read_capture",
]

#: Longest line kept while waiting for its end; longer runs without CR/LF are garbage.
MAX_LINE = 4096
HALF = 1 << 31
_LINE_END = re.compile(rb"[\r\n]+")
_BANNER = BANNER_PREFIX.encode("ascii")
_BANNER_START = _BANNER[:1]


_ANY_DATA = data_line_re(None)


def _has_error(status: tuple[int, ...]) -> bool:
    return any(st & STATUS_ERROR for st in status)


@dataclass
class ReaderCounters:
    """Everything the reader saw, dropped, and why (all ints; ``error_bits`` per sensor).

    Attributes
    ----------
    bytes, lines : int
        Bytes fed and non-empty lines seen.
    frames : int
        Data lines accepted.
    banners, resets, resets_unannounced : int
        Banners parsed; resets (banners after the first, plus backwards seq jumps with no
        banner, counted also in ``resets_unannounced``).
    bad_banner : int
        Lines starting ``# hallnb-fw `` that do not parse (dropped).
    diagnostics : int
        ``! `` lines.
    bad_checksum : int
        Well-formed data lines whose check (XOR-8 in v1, CRC-16 in v2) disagrees (dropped).
    malformed : int
        Lines after the first banner that are none of banner, data or diagnostic, or data
        lines that break the format, a check of the other version's form included (dropped).
    wrong_sensor_count : int
        Data lines with a valid checksum but not the banner's number of sensors (dropped).
    garbage_bytes_before_banner, garbage_bytes : int
        Bytes thrown away before / after the first banner (prefixes glued in front of a
        line, unrecognised and over-long lines), line ends not counted.
    data_before_banner : int
        Intact data lines before any banner (dropped: their settings are unknown).
    seq_gaps, seq_missing : int
        Forward jumps in seq and the number of frames they skip.
    seq_wraps, t_wraps : int
        seq and micros() wrapping past 2**32.
    seq_duplicates : int
        Frames with the seq of the previous frame (dropped).
    seq_backwards : int
        Backwards seq jumps (each starts a new segment; the frame is kept).
    t_backwards : int
        Frames whose micros() went backwards while seq went forward (kept).
    error_frames : int
        Frames with the ERROR status bit set in at least one sensor (kept).
    error_bits : list of int
        Per sensor index, frames with its ERROR bit set.
    """

    bytes: int = 0
    lines: int = 0
    frames: int = 0
    banners: int = 0
    resets: int = 0
    resets_unannounced: int = 0
    bad_banner: int = 0
    diagnostics: int = 0
    bad_checksum: int = 0
    malformed: int = 0
    wrong_sensor_count: int = 0
    garbage_bytes_before_banner: int = 0
    garbage_bytes: int = 0
    data_before_banner: int = 0
    seq_gaps: int = 0
    seq_missing: int = 0
    seq_wraps: int = 0
    seq_duplicates: int = 0
    seq_backwards: int = 0
    t_wraps: int = 0
    t_backwards: int = 0
    error_frames: int = 0
    error_bits: list[int] = field(default_factory=list)

    @property
    def dropped_lines(self) -> int:
        """Lines dropped for any reason (bad checksum, malformed, wrong sensor count,
        bad banner, data before the banner, duplicates)."""
        return (
            self.bad_checksum
            + self.malformed
            + self.wrong_sensor_count
            + self.bad_banner
            + self.data_before_banner
            + self.seq_duplicates
        )

    def as_dict(self) -> dict[str, object]:
        """The counters as a plain dict.

        Returns
        -------
        dict
            Field name -> int (``error_bits``: a list), ``dropped_lines`` included;
            JSON-ready.
        """
        d = dataclasses.asdict(self)
        d["dropped_lines"] = self.dropped_lines
        return d

    def copy(self) -> ReaderCounters:
        """An independent copy (``error_bits`` copied too).

        Returns
        -------
        ReaderCounters
        """
        return dataclasses.replace(self, error_bits=list(self.error_bits))


@dataclass(frozen=True, slots=True)
class BannerEvent:
    """A banner line of the stream.

    Parameters
    ----------
    banner : Banner
        The parsed banner, in force from here on.
    segment : int
        The segment it starts (0 for the first banner).
    reset : bool
        False for the first banner of the stream, True afterwards (a board reset).
    offset : int
        Stream offset of the banner's first byte.
    """

    banner: Banner
    segment: int
    reset: bool
    offset: int


@dataclass(frozen=True, slots=True)
class Diagnostic:
    """A ``! `` line from the board.

    Parameters
    ----------
    text : str
        The line without the ``! `` and the line end.
    segment : int
        The segment it came in (-1 before the first banner).
    offset : int
        Stream offset of the line's first byte.
    """

    text: str
    segment: int
    offset: int


@dataclass(frozen=True, slots=True)
class Frame:
    """One accepted data line.

    Attributes
    ----------
    seq : int
        Sequence number, unwrapped within the segment (monotonic).
    t_us : int
        Board time in microseconds, unwrapped within the segment.
    raw_seq, raw_t_us : int
        The uint32 values as sent.
    status : tuple of int
        Status byte of each sensor.
    counts : (n_sensors, 3) int64
        Signed counts after the RES offset.
    B : (n_sensors, 3) float
        Field in tesla (counts times the banner's sensitivity).
    segment : int
        Index of the segment (0 for the frames after the first banner; +1 per reset).
    """

    seq: int
    t_us: int
    raw_seq: int
    raw_t_us: int
    status: tuple[int, ...]
    counts: np.ndarray
    B: np.ndarray
    segment: int

    @property
    def t_board_s(self) -> float:
        """Board time (s), unwrapped within the segment."""
        return self.t_us * 1e-6

    @property
    def error(self) -> bool:
        """True if any sensor's ERROR status bit is set."""
        return any(s & STATUS_ERROR for s in self.status)


Event = BannerEvent | Frame | Diagnostic


class StreamReader:
    """Incremental protocol v1/v2 parser with counters; see the module docstring.

    Examples
    --------
    >>> r = StreamReader()
    >>> events = r.feed(chunk)          # any bytes, any chunking
    >>> events += r.flush()             # at the end: the last line even without CRLF
    >>> r.counters.bad_checksum
    """

    def __init__(self) -> None:
        self.counters = ReaderCounters()
        #: The banner in force (None before the first).
        self.banner: Banner | None = None
        #: Every banner seen, in order.
        self.banners: list[Banner] = []
        self.segment = -1
        self._buf = b""
        self._offset = 0  # stream offset of _buf[0]
        self._any: re.Pattern[bytes] = _ANY_DATA  # the grammar of the banner's version
        self._n: int | None = None  # the banner's number of sensors
        self._sens: np.ndarray | None = None
        self._last_seq: int | None = None  # raw
        self._last_t: int = 0
        self._seq64 = 0
        self._t64 = 0
        self._seg_sens: list[np.ndarray] = []  # sensitivity (3,) per segment

    # ------------------------------------------------------------------ public
    def feed(self, data: bytes) -> list[Event]:
        """Parse ``data`` (appended to what is pending) and return the complete events.

        Parameters
        ----------
        data : bytes, bytearray or memoryview
            The next chunk of the stream, any length, any content (bad input is counted,
            never raised).

        Returns
        -------
        list of BannerEvent, Frame or Diagnostic
            The events of the lines this chunk completed, in stream order.

        Raises
        ------
        InputError
            ``data`` is not bytes-like.
        """
        if not isinstance(data, bytes):
            if not isinstance(data, (bytearray, memoryview)):
                raise InputError(f"StreamReader.feed: expected bytes, got {type(data).__name__}")
            data = bytes(data)
        return self._events(self._feed_raw(data, final=False))

    def flush(self) -> list[Event]:
        """Parse what is pending as a last line (the end of the stream).

        Returns
        -------
        list of BannerEvent, Frame or Diagnostic
            The events of that line (none if nothing was pending).
        """
        return self._events(self._feed_raw(b"", final=True))

    # ------------------------------------------------------------------ internals
    def _events(self, raw: list[tuple]) -> list[Event]:
        out: list[Event] = []
        for item in raw:
            if item[0] == 0:
                _, seq, t, rseq, rt, st, cnt, seg = item
                counts = np.array(cnt, dtype=np.int64).reshape(-1, 3)
                out.append(Frame(seq, t, rseq, rt, st, counts, counts * self._sens_of(seg), seg))
            else:
                out.append(item[1])
        return out

    def _sens_of(self, segment: int) -> np.ndarray:
        return self._seg_sens[segment]

    def _feed_raw(self, data: bytes, final: bool) -> list[tuple]:
        """Core loop: returns ``(0, seq, t, raw_seq, raw_t, status, counts_flat, segment)``
        tuples for frames and ``(1, event)`` for the other events."""
        c = self.counters
        c.bytes += len(data)
        buf = self._buf + data if self._buf else data
        out: list[tuple] = []
        pos = 0
        for m in _LINE_END.finditer(buf):
            start, end = m.span()
            if start > pos:
                self._line(buf[pos:start], self._offset + pos, out)
            pos = end
        rest = buf[pos:]
        base = self._offset + pos
        if final and rest:
            self._line(rest, base, out)
            base += len(rest)
            rest = b""
        elif len(rest) > MAX_LINE:
            # No line end for too long: keep only from the last plausible line start.
            cut = max(rest.rfind(b"$"), rest.rfind(_BANNER_START))
            if cut <= 0 or len(rest) - cut > MAX_LINE:
                cut = len(rest) - MAX_LINE
            self._garbage(cut)
            rest = rest[cut:]
            base += cut
        self._buf = rest
        self._offset = base
        return out

    def _garbage(self, n: int) -> None:
        if self.banner is None:
            self.counters.garbage_bytes_before_banner += n
        else:
            self.counters.garbage_bytes += n

    def _line(self, line: bytes, offset: int, out: list[tuple]) -> None:
        self.counters.lines += 1
        b = line.find(_BANNER)
        if b < 0:
            self._piece(line, offset, out, alone=True)
            return
        if b:
            # a data line, a diagnostic or garbage that lost its line end before a banner
            self._piece(line[:b], offset, out, alone=False)
        while b >= 0:
            nxt = line.find(_BANNER, b + 1)
            end = len(line) if nxt < 0 else nxt
            d = line.rfind(b"$", b, end)
            if d < 0:
                self._banner_line(line[b:end], offset + b, out)
            else:  # a banner that lost its line end before a data line
                self._banner_line(line[b:d], offset + b, out)
                self._data(line[d:end], out)
            b = nxt

    def _piece(self, line: bytes, offset: int, out: list[tuple], alone: bool) -> None:
        """A line, or the part of one in front of a banner: data from the last ``$`` (a
        diagnostic or garbage before it), a diagnostic, or garbage (``alone``: a line of
        its own, counted ``malformed`` after the first banner)."""
        c = self.counters
        d = line.rfind(b"$")
        if d >= 0:
            if d and line.startswith(b"! "):
                self._diagnostic(line[:d], offset, out)
            elif d:
                self._garbage(d)
            self._data(line[d:], out)
        elif line.startswith(b"! "):
            self._diagnostic(line, offset, out)
        elif self.banner is None:
            c.garbage_bytes_before_banner += len(line)
        else:
            c.malformed += alone
            c.garbage_bytes += len(line)

    def _diagnostic(self, line: bytes, offset: int, out: list[tuple]) -> None:
        self.counters.diagnostics += 1
        text = line[2:].decode("ascii", errors="replace")
        out.append((1, Diagnostic(text, self.segment, offset)))

    def _banner_line(self, line: bytes, offset: int, out: list[tuple]) -> None:
        c = self.counters
        try:
            banner = Banner.parse(line)
        except ProtocolError:
            c.bad_banner += 1
            return
        reset = self.banner is not None
        c.banners += 1
        c.resets += reset
        self._start_segment(banner)
        out.append((1, BannerEvent(banner, self.segment, reset, offset)))

    def _start_segment(self, banner: Banner) -> None:
        self.banner = banner
        self.banners.append(banner)
        self.segment += 1
        self._seg_sens.append(banner.settings.sensitivity)
        self._any = data_line_re(None, banner.version)
        self._n = banner.n_sensors
        self._last_seq = None
        eb = self.counters.error_bits
        if len(eb) < banner.n_sensors:
            eb.extend([0] * (banner.n_sensors - len(eb)))

    def _data(self, line: bytes, out: list[tuple]) -> None:
        """A text from ``$`` to the end of its line: a frame, or counted as dropped."""
        c = self.counters
        code, fields = scan_data_line(line, self._any, self._n)
        if self.banner is None:  # settings unknown: dropped either way
            if code in (LINE_OK, LINE_OUT_OF_RANGE):
                c.data_before_banner += 1
            else:
                c.garbage_bytes_before_banner += len(line)
            return
        if code != LINE_OK:
            if code == LINE_BAD_CHECK:
                c.bad_checksum += 1
            elif code == LINE_WRONG_COUNT:
                c.wrong_sensor_count += 1
            else:
                c.malformed += 1
            return
        rseq, rt, status, counts = fields
        if not self._unwrap(rseq, rt):
            return
        c.frames += 1
        if max(status) & 0xF0 and _has_error(status):
            self._count_errors(status)
        out.append((0, self._seq64, self._t64, rseq, rt, status, counts, self.segment))

    def _unwrap(self, rseq: int, rt: int) -> bool:
        """Advance the unwrapped ``seq`` and ``t_us`` by the modular steps to the raw
        ``rseq`` and ``rt`` (a backwards seq jump starts a segment); False for a
        duplicate (dropped)."""
        c = self.counters
        if self._last_seq is not None:
            ds = (rseq - self._last_seq) % UINT32
            if ds == 0:
                c.seq_duplicates += 1
                return False
            if ds >= HALF:
                c.seq_backwards += 1
                c.resets += 1
                c.resets_unannounced += 1
                self._start_segment(self.banner)
        if self._last_seq is None:
            self._seq64, self._t64 = rseq, rt
        else:
            if ds > 1:
                c.seq_gaps += 1
                c.seq_missing += ds - 1
            if rseq < self._last_seq:
                c.seq_wraps += 1
            self._seq64 += ds
            dt = (rt - self._last_t) % UINT32
            if dt >= HALF:
                c.t_backwards += 1
                dt -= UINT32
            elif rt < self._last_t:
                c.t_wraps += 1
            self._t64 += dt
        self._last_seq, self._last_t = rseq, rt
        return True

    def _count_errors(self, status: tuple[int, ...]) -> None:
        c = self.counters
        c.error_frames += 1
        for i, s in enumerate(status):
            if s & STATUS_ERROR:
                c.error_bits[i] += 1


# ====================================================================== whole capture
@dataclass(frozen=True)
class Capture:
    """A whole serial capture (``serial.log``) as arrays (read-only).

    Frames from every segment are concatenated in stream order. If the board was reset
    mid-capture with a different number of sensors, ``n_sensors`` is the largest and
    missing sensors are filled with zeros counts, NaN field and status 0.

    Attributes
    ----------
    path : Path
        The file read.
    banners : tuple of Banner
        One per segment (a reset starts a segment; an unannounced reset repeats the
        previous banner).
    seq : (n,) int64
        Sequence number, unwrapped within each segment.
    t_board_s : (n,) float
        Board time (micros() unwrapped) in seconds, within each segment.
    t_us : (n,) int64
        The same, integer microseconds.
    counts : (n, n_sensors, 3) int64
        Signed counts after the RES offset.
    B : (n, n_sensors, 3) float
        Field in tesla (each segment's banner settings).
    status : (n, n_sensors) uint8
        Status byte per sensor.
    segment : (n,) int64
        Segment index of each frame (into ``banners``).
    diagnostics : tuple of str
        The ``! `` lines, in order.
    counters : ReaderCounters
        What the reader dropped and why.
    """

    path: Path
    banners: tuple[Banner, ...]
    seq: np.ndarray
    t_board_s: np.ndarray
    t_us: np.ndarray
    counts: np.ndarray
    B: np.ndarray
    status: np.ndarray
    segment: np.ndarray
    diagnostics: tuple[str, ...]
    counters: ReaderCounters

    @property
    def banner(self) -> Banner:
        """The first banner."""
        return self.banners[0]

    @property
    def n_frames(self) -> int:
        """The number of frames ``n``."""
        return int(self.seq.shape[0])

    @property
    def n_sensors(self) -> int:
        """The number of sensors (the largest of all segments)."""
        return int(self.counts.shape[1])

    @property
    def error(self) -> np.ndarray:
        """(n, n_sensors) bool: the ERROR status bit."""
        return (self.status & STATUS_ERROR) != 0

    def to_dataframe(self) -> pd.DataFrame:
        """The capture as a table.

        Returns
        -------
        DataFrame
            One row per frame: ``segment, seq, t_board_s``, then per sensor ``i``
            (1-based) ``st{i}, cx{i}, cy{i}, cz{i}`` (counts) and ``Bx{i}, By{i}, Bz{i}``
            (tesla).
        """
        cols: dict[str, np.ndarray] = {
            "segment": self.segment,
            "seq": self.seq,
            "t_board_s": self.t_board_s,
        }
        for i in range(self.n_sensors):
            k = i + 1
            cols[f"st{k}"] = self.status[:, i]
            for j, ax in enumerate("xyz"):
                cols[f"c{ax}{k}"] = self.counts[:, i, j]
            for j, ax in enumerate("xyz"):
                cols[f"B{ax}{k}"] = self.B[:, i, j]
        return pd.DataFrame(cols)


def read_capture(path: str | Path, *, chunk_size: int = 1 << 22) -> Capture:
    """Read a whole ``serial.log`` into a :class:`Capture`.

    The result is exactly what a :class:`StreamReader` fed the file in chunks of
    ``chunk_size`` bytes gives (every array, counter and diagnostic), but the intact data
    lines are parsed many at a time (:func:`~hallnb.rig.board.spans.parse_data_spans`)
    and unwrapped as arrays; only the other lines (banners, diagnostics, damaged or torn
    lines, duplicates, backwards jumps, lines longer than :data:`MAX_LINE`) go through
    the stream reader one by one. tests/rig/test_reader.py compares the two on damaged,
    fuzzed and simulated captures.

    Parameters
    ----------
    path : str or Path
        The capture file (raw bytes as the port delivered them, docs/data.md).
    chunk_size : int
        The chunks the stream is read in, in bytes: where a line longer than
        :data:`MAX_LINE` without a line end is cut (as a serial port's reads would).

    Returns
    -------
    Capture
        The frames of every segment as arrays, the banners, diagnostics and counters.

    Raises
    ------
    ProtocolError
        The file does not exist, cannot be read, or holds no valid banner.
    InputError
        ``chunk_size`` is not a positive integer.
    """
    path = Path(path)
    if (
        isinstance(chunk_size, bool)
        or not isinstance(chunk_size, (int, np.integer))
        or chunk_size < 1
    ):
        raise InputError(f"read_capture: chunk_size: expected a positive int, got {chunk_size!r}")
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise ProtocolError(f"serial capture {path}: no such file") from exc
    except OSError as exc:
        raise ProtocolError(f"serial capture {path}: cannot read it ({exc})") from exc
    reader = StreamReader()
    parts = _Batches(reader, data, int(chunk_size)).read()
    _check_banner(reader, path)
    return _capture_of_parts(path, reader, parts)


def _check_banner(reader: StreamReader, path: Path) -> None:
    if not reader.banners:
        c = reader.counters
        raise ProtocolError(
            f"serial capture {path}: no protocol banner (a line starting "
            f"{BANNER_PREFIX!r}) in {c.bytes} bytes / {c.lines} lines"
            + (f"; {c.bad_banner} malformed banner line(s)" if c.bad_banner else "")
        )


#: Runs of fewer intact lines than this go through the stream reader line by line.
_MIN_BATCH = 8


@dataclass
class _Block:
    """Frames unwrapped as arrays: ``seq, t_us`` ``(G,)``, ``status`` ``(G, k)``,
    ``counts`` ``(G, k, 3)``, all in one segment."""

    seq: np.ndarray
    t_us: np.ndarray
    status: np.ndarray
    counts: np.ndarray
    segment: int


class _Batches:
    """One pass over a whole capture: the lines split once, each run of lines between two
    banner lines parsed at once under the banner in force, the intact lines unwrapped as
    arrays, every other line handed to the :class:`StreamReader` (``reader``) in stream
    order, so its state (banner, segment, unwrapping, counters) is what feeding the file
    would leave."""

    def __init__(self, reader: StreamReader, data: bytes, chunk_size: int) -> None:
        self.r = reader
        self.data = data
        self.chunk = chunk_size
        self.arr = np.frombuffer(data, dtype=np.uint8)
        self.parts: list[list[tuple] | _Block] = []
        self.out: list[tuple] = []  # raw events of the stream reader since the last block

    def read(self) -> list[list[tuple] | _Block]:
        """Every line in order; returns the parts (raw event lists and blocks)."""
        self.r.counters.bytes += len(self.data)
        starts, ends = self._lines()
        self.starts, self.ends = starts, ends
        special = self._special(starts, ends)
        pos = 0
        for j in [*special.tolist(), starts.size]:
            if pos < j:
                self._run(pos, j)
            if j < starts.size:
                self._line(j)
            pos = j + 1
        self._flush()
        return self.parts

    def _lines(self) -> tuple[np.ndarray, np.ndarray]:
        """Start and end of each line: the runs of bytes between CR and LF bytes."""
        sep = np.flatnonzero(self.arr <= 13)  # one pass; then only CR and LF
        sep = sep[(self.arr[sep] == 10) | (self.arr[sep] == 13)]
        prev = np.concatenate([[-1], sep])
        nxt = np.concatenate([sep, [self.arr.size]])
        g = np.flatnonzero(nxt - prev > 1)
        return prev[g] + 1, nxt[g]

    def _special(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Lines that must go through the stream reader: those holding a banner (they
        may change the settings) and those longer than :data:`MAX_LINE`."""
        hashes = np.flatnonzero(self.arr == _BANNER[0])  # "#": rare outside banners
        at = np.array([i for i in hashes.tolist() if self.data.startswith(_BANNER, i)], np.int64)
        banner_lines = np.searchsorted(starts, at, side="right") - 1
        long_lines = np.flatnonzero(ends - starts > MAX_LINE)
        return np.union1d(banner_lines, long_lines)

    # ------------------------------------------------------------------ one line
    def _line(self, j: int) -> None:
        """Line ``j`` through the stream reader; a line longer than :data:`MAX_LINE` is
        first cut where the reader, fed chunk by chunk, would cut it."""
        s, e = int(self.starts[j]), int(self.ends[j])
        if e - s > MAX_LINE:
            s = self._cut(s, e)
        self.r._line(self.data[s:e], s, self.out)

    def _cut(self, s: int, e: int) -> int:
        """Where the pending text of a line without a line end starts after the reader's
        bounds at every chunk end in ``(s, e]`` (``StreamReader._feed_raw``)."""
        n = len(self.data)
        ends = list(range((s // self.chunk + 1) * self.chunk, min(e, n - 1) + 1, self.chunk))
        if e == n:
            ends.append(n)
        for p in ends:
            rest = self.data[s:p]
            if len(rest) <= MAX_LINE:
                continue
            cut = max(rest.rfind(b"$"), rest.rfind(_BANNER_START))
            if cut <= 0 or len(rest) - cut > MAX_LINE:
                cut = len(rest) - MAX_LINE
            self.r._garbage(cut)
            s += cut
        return s

    # ------------------------------------------------------------------ runs of lines
    def _run(self, a: int, b: int) -> None:
        """Lines ``a .. b - 1`` (no banner among them): the intact data lines at once."""
        r = self.r
        if r.banner is None:  # before the first banner: nothing is a frame
            for j in range(a, b):
                self._line(j)
            return
        p = parse_data_spans(self.arr, self.starts[a:b], self.ends[a:b], r._n, r.banner.version)
        bad = np.flatnonzero(~p.ok)
        k = 0  # index into the parsed lines
        pos = 0
        for q in [*bad.tolist(), b - a]:
            if q - pos >= _MIN_BATCH:
                m = q - pos
                self._intact(
                    a + pos,
                    p.seq[k : k + m],
                    p.t_us[k : k + m],
                    p.status[k : k + m],
                    p.counts[k : k + m],
                )
            else:
                for j in range(a + pos, a + q):
                    self._line(j)
            k += q - pos
            if q < b - a:
                self._line(a + q)
            pos = q + 1

    def _intact(
        self, a: int, seq: np.ndarray, t_us: np.ndarray, status: np.ndarray, counts: np.ndarray
    ) -> None:
        """Intact data lines ``a ..``: unwrapped as arrays between the lines whose step
        in seq is a duplicate (0) or a backwards jump (2**31 or more), which go through
        the stream reader."""
        r = self.r
        G = seq.size
        step = (seq[1:] - seq[:-1]) % UINT32
        odd = (1 + np.flatnonzero((step == 0) | (step >= HALF))).tolist()
        pos = 0
        i = 0
        while pos < G:
            if r._last_seq is not None:
                ds = (int(seq[pos]) - r._last_seq) % UINT32
                if ds == 0 or ds >= HALF:
                    self._line(a + pos)
                    pos += 1
                    continue
            while i < len(odd) and odd[i] <= pos:
                i += 1
            end = odd[i] if i < len(odd) else G
            self._unwrap(seq[pos:end], t_us[pos:end], status[pos:end], counts[pos:end])
            pos = end
            if pos < G:
                self._line(a + pos)
                pos += 1

    def _unwrap(
        self, seq: np.ndarray, t_us: np.ndarray, status: np.ndarray, counts: np.ndarray
    ) -> None:
        """Frames whose every step in seq is forward (1 to 2**31 - 1, from the reader's
        last frame): what ``StreamReader._unwrap`` does to each, as arrays."""
        r, c = self.r, self.r.counters
        if r._last_seq is None:  # the first frame of a segment
            prev_seq, prev_t = seq[:-1], t_us[:-1]
            cur_seq, cur_t = seq[1:], t_us[1:]
            seq0, t0 = int(seq[0]), int(t_us[0])
        else:
            prev_seq = np.concatenate([[r._last_seq], seq[:-1]])
            prev_t = np.concatenate([[r._last_t], t_us[:-1]])
            cur_seq, cur_t = seq, t_us
            seq0, t0 = r._seq64, r._t64
        ds = (cur_seq - prev_seq) % UINT32
        dt = (cur_t - prev_t) % UINT32
        back = dt >= HALF
        gaps = ds > 1
        c.seq_gaps += int(np.count_nonzero(gaps))
        c.seq_missing += int((ds[gaps] - 1).sum())
        c.seq_wraps += int(np.count_nonzero(cur_seq < prev_seq))
        c.t_backwards += int(np.count_nonzero(back))
        c.t_wraps += int(np.count_nonzero(~back & (cur_t < prev_t)))
        dt = np.where(back, dt - UINT32, dt)
        lead = [0] if r._last_seq is None else []
        seq64 = seq0 + np.cumsum(np.concatenate([lead, ds]).astype(np.int64))
        t64 = t0 + np.cumsum(np.concatenate([lead, dt]).astype(np.int64))
        r._seq64, r._t64 = int(seq64[-1]), int(t64[-1])
        r._last_seq, r._last_t = int(seq[-1]), int(t_us[-1])
        c.lines += seq.size
        c.frames += seq.size
        err = (status & STATUS_ERROR) != 0
        if err.any():
            c.error_frames += int(np.count_nonzero(err.any(axis=1)))
            for i, k in enumerate(np.count_nonzero(err, axis=0).tolist()):
                c.error_bits[i] += k
        self._flush()
        self.parts.append(_Block(seq64, t64, status, counts, r.segment))

    def _flush(self) -> None:
        if self.out:
            self.parts.append(self.out)
            self.out = []


def _capture_of_parts(path: Path, reader: StreamReader, parts: list) -> Capture:
    """The :class:`Capture` of the blocks and raw events of :class:`_Batches`, in order."""
    diags: list[str] = []
    n = 0
    for p in parts:
        if isinstance(p, _Block):
            n += p.seq.size
        else:
            n += sum(1 for r in p if r[0] == 0)
            diags += [r[1].text for r in p if r[0] == 1 and isinstance(r[1], Diagnostic)]
    n_s = max(b.n_sensors for b in reader.banners)
    with_frames = [p for p in parts if isinstance(p, _Block) or any(r[0] == 0 for r in p)]
    if len(with_frames) == 1 and isinstance(with_frames[0], _Block):
        block = with_frames[0]
        if block.status.shape[1] == n_s:  # one run of intact lines: its arrays as they are
            return _capture(
                path,
                reader,
                diags,
                block.seq,
                block.t_us,
                np.full(n, block.segment, dtype=np.int64),
                block.counts,
                block.status.astype(np.uint8),
                np.full(n, n_s, dtype=np.int64),
            )
    seq = np.zeros(n, dtype=np.int64)
    t_us = np.zeros(n, dtype=np.int64)
    seg = np.zeros(n, dtype=np.int64)
    nk = np.zeros(n, dtype=np.int64)  # sensors of each frame
    counts = np.zeros((n, n_s, 3), dtype=np.int64)
    status = np.zeros((n, n_s), dtype=np.uint8)
    i = 0
    for p in parts:
        if isinstance(p, _Block):
            g, k = p.seq.size, p.status.shape[1]
            seq[i : i + g], t_us[i : i + g], seg[i : i + g], nk[i : i + g] = (
                p.seq,
                p.t_us,
                p.segment,
                k,
            )
            counts[i : i + g, :k] = p.counts
            status[i : i + g, :k] = p.status
            i += g
            continue
        frames = [r for r in p if r[0] == 0]
        g = len(frames)
        if g == 0:
            continue
        seq[i : i + g] = [r[1] for r in frames]
        t_us[i : i + g] = [r[2] for r in frames]
        seg[i : i + g] = [r[7] for r in frames]
        ks = np.array([len(r[5]) for r in frames], dtype=np.int64)
        nk[i : i + g] = ks
        for k in np.unique(ks).tolist():
            idx = np.flatnonzero(ks == k)
            sub = [frames[j] for j in idx]
            counts[i + idx, :k] = np.array([r[6] for r in sub], dtype=np.int64).reshape(-1, k, 3)
            status[i + idx, :k] = np.array([r[5] for r in sub], dtype=np.uint8)
        i += g
    return _capture(path, reader, diags, seq, t_us, seg, counts, status, nk)


def _capture(
    path: Path,
    reader: StreamReader,
    diags: list[str],
    seq: np.ndarray,
    t_us: np.ndarray,
    seg: np.ndarray,
    counts: np.ndarray,
    status: np.ndarray,
    nk: np.ndarray,
) -> Capture:
    """The read-only :class:`Capture` of the frame arrays (``nk``: each frame's number of
    sensors), the field in tesla added."""
    n, n_s = counts.shape[:2]
    sens = np.array(reader._seg_sens)  # (n_segments, 3)
    if n and np.all(nk == n_s) and np.all(seg == seg[0]):  # one segment, all sensors
        B = counts.astype(np.float64)  # as counts * sens below: exact for int counts
        B *= sens[seg[0]]
    elif n and np.all(nk == n_s):  # every segment has all sensors
        B = counts * sens[seg][:, None, :]
    else:
        B = np.full((n, n_s, 3), np.nan)
        for k in np.unique(nk).tolist():
            idx = np.flatnonzero(nk == k)
            B[idx, :k] = counts[idx, :k] * sens[seg[idx]][:, None, :]
    t_board_s = t_us * 1e-6
    for a in (seq, t_us, t_board_s, seg, counts, status, B):
        a.flags.writeable = False
    return Capture(
        path=path,
        banners=tuple(reader.banners),
        seq=seq,
        t_board_s=t_board_s,
        t_us=t_us,
        counts=counts,
        B=B,
        status=status,
        segment=seg,
        diagnostics=tuple(diags),
        counters=reader.counters.copy(),
    )


# ---------------------------------------------------------------------- the reference
def _read_capture_by_line(path: str | Path, *, chunk_size: int = 1 << 22) -> Capture:
    """:func:`read_capture` the plain way: the file fed to a :class:`StreamReader` chunk by
    chunk, every line through its state machine (the reference the tests compare the
    batch reader with)."""
    path = Path(path)
    reader, raw = _read_raw(path, chunk_size)
    frames = [r for r in raw if r[0] == 0]
    diags = tuple(r[1].text for r in raw if r[0] == 1 and isinstance(r[1], Diagnostic))
    n = len(frames)
    seq = np.fromiter((r[1] for r in frames), dtype=np.int64, count=n)
    t_us = np.fromiter((r[2] for r in frames), dtype=np.int64, count=n)
    seg = np.fromiter((r[7] for r in frames), dtype=np.int64, count=n)
    counts, status, B = _frame_arrays(frames, seg, reader)
    t_board_s = t_us * 1e-6
    for a in (seq, t_us, t_board_s, seg, counts, status, B):
        a.flags.writeable = False
    return Capture(
        path=path,
        banners=tuple(reader.banners),
        seq=seq,
        t_board_s=t_board_s,
        t_us=t_us,
        counts=counts,
        B=B,
        status=status,
        segment=seg,
        diagnostics=diags,
        counters=reader.counters.copy(),
    )


def _read_raw(path: Path, chunk_size: int) -> tuple[StreamReader, list[tuple]]:
    """The whole file through a :class:`StreamReader`: the reader and its raw events."""
    reader = StreamReader()
    raw: list[tuple] = []
    try:
        with path.open("rb") as f:
            while chunk := f.read(chunk_size):
                raw += reader._feed_raw(chunk, final=False)
    except FileNotFoundError as exc:
        raise ProtocolError(f"serial capture {path}: no such file") from exc
    except OSError as exc:
        raise ProtocolError(f"serial capture {path}: cannot read it ({exc})") from exc
    raw += reader._feed_raw(b"", final=True)
    _check_banner(reader, path)
    return reader, raw


def _frame_arrays(
    frames: list[tuple], seg: np.ndarray, reader: StreamReader
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counts ``(n, S, 3)``, status ``(n, S)`` and field ``(n, S, 3)`` T of the raw frames,
    ``S`` the most sensors of any segment; a segment with fewer has zero counts, status 0
    and NaN field in the others."""
    n = len(frames)
    n_s = max(b.n_sensors for b in reader.banners)
    counts = np.zeros((n, n_s, 3), dtype=np.int64)
    status = np.zeros((n, n_s), dtype=np.uint8)
    B = np.full((n, n_s, 3), np.nan)
    sens = np.array(reader._seg_sens)  # (n_segments, 3)
    for k in sorted({b.n_sensors for b in reader.banners}):
        idx = np.flatnonzero(np.array([len(r[5]) == k for r in frames], dtype=bool))
        if idx.size == 0:
            continue
        sub = [frames[i] for i in idx]
        counts[idx, :k] = np.array([r[6] for r in sub], dtype=np.int64).reshape(-1, k, 3)
        status[idx, :k] = np.array([r[5] for r in sub], dtype=np.uint8)
        B[idx, :k] = counts[idx, :k] * sens[seg[idx]][:, None, :]
    return counts, status, B
