"""The whole-capture reader: a ``serial.log`` (docs/data.md) into a frozen :class:`Capture`
of arrays (:func:`read_capture`).

The result is what a :class:`~hallnb.rig.board.reader.StreamReader` fed the file gives, but
the runs of intact data lines are parsed at once (:func:`~hallnb.rig.board.spans.
parse_data_spans`) and unwrapped as arrays; every other line goes through the stream reader.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from hallnb.errors import InputError, ProtocolError
from hallnb.physics.mlx90393 import STATUS_ERROR
from hallnb.rig.board.banner import BANNER_PREFIX, Banner
from hallnb.rig.board.lines import UINT32
from hallnb.rig.board.reader import (
    _BANNER,
    HALF,
    MAX_LINE,
    Diagnostic,
    ReaderCounters,
    StreamReader,
)
from hallnb.rig.board.spans import parse_data_spans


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
    reader = StreamReader()
    parts = _Batches(reader, _read_bytes(path), int(chunk_size)).read()
    _check_banner(reader, path)
    return _capture_of_parts(path, reader, parts)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError as exc:
        raise ProtocolError(f"serial capture {path}: no such file") from exc
    except OSError as exc:
        raise ProtocolError(f"serial capture {path}: cannot read it ({exc})") from exc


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
            if p - s > MAX_LINE:
                s += self.r._cut_overlong(self.data[s:p])
        return s

    # ------------------------------------------------------------------ runs of lines
    def _run(self, a: int, b: int) -> None:
        """Lines ``a .. b - 1`` (no banner among them): the intact data lines at once."""
        banner = self.r.banner
        if banner is None:  # before the first banner: nothing is a frame
            for j in range(a, b):
                self._line(j)
            return
        n, version = banner.n_sensors, banner.version
        p = parse_data_spans(self.arr, self.starts[a:b], self.ends[a:b], n, version)
        bad = np.flatnonzero(~p.ok)
        k = 0  # index into the parsed lines
        pos = 0
        for q in [*bad.tolist(), b - a]:
            if q - pos >= _MIN_BATCH:
                g = slice(k, k + q - pos)
                self._intact(a + pos, p.seq[g], p.t_us[g], p.status[g], p.counts[g])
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
            seq[i : i + g], t_us[i : i + g] = p.seq, p.t_us
            seg[i : i + g], nk[i : i + g] = p.segment, k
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
    sensors), the field in tesla added (both readers)."""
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
    batch reader with); its events become arrays as the batch reader's do."""
    path = Path(path)
    data = _read_bytes(path)
    reader = StreamReader()
    raw: list[tuple] = []
    for i in range(0, len(data), chunk_size):
        raw += reader._feed_raw(data[i : i + chunk_size], final=False)
    raw += reader._feed_raw(b"", final=True)
    _check_banner(reader, path)
    return _capture_of_parts(path, reader, [raw])
