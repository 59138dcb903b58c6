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

import numpy as np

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

#: Longest line kept while waiting for its end; longer runs without CR/LF are garbage.
MAX_LINE = 4096
HALF = 1 << 31
_LINE_END = re.compile(rb"[\r\n]+")
_BANNER = BANNER_PREFIX.encode("ascii")
_BANNER_START = _BANNER[:1]


_ANY_DATA = data_line_re(None)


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
                out.append(Frame(seq, t, rseq, rt, st, counts, counts * self._seg_sens[seg], seg))
            else:
                out.append(item[1])
        return out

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
            cut = self._cut_overlong(rest)
            rest = rest[cut:]
            base += cut
        self._buf = rest
        self._offset = base
        return out

    def _cut_overlong(self, rest: bytes) -> int:
        """Where pending text with no line end for too long (over :data:`MAX_LINE`) is cut,
        to keep only from its last plausible line start; what goes is counted garbage."""
        cut = max(rest.rfind(b"$"), rest.rfind(_BANNER_START))
        if cut <= 0 or len(rest) - cut > MAX_LINE:
            cut = len(rest) - MAX_LINE
        self._garbage(cut)
        return cut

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
        banner = self.banner
        if banner is None:  # settings unknown: dropped either way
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
        if not self._unwrap(rseq, rt, banner):
            return
        c.frames += 1
        if max(status) & 0xF0 and any(s & STATUS_ERROR for s in status):
            self._count_errors(status)
        out.append((0, self._seq64, self._t64, rseq, rt, status, counts, self.segment))

    def _unwrap(self, rseq: int, rt: int, banner: Banner) -> bool:
        """Advance the unwrapped ``seq`` and ``t_us`` by the modular steps to the raw
        ``rseq`` and ``rt`` (a backwards seq jump starts a segment under ``banner``, the
        one in force); False for a duplicate (dropped)."""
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
                self._start_segment(banner)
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
