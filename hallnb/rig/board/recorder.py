"""Record a take: the raw bytes of the port to ``<out>/serial.log`` as they come.

The log is the bytes exactly as read (garbage, broken lines and all), appended with
unbuffered writes, so a killed process loses nothing it had read, and ``fsync``'d at least
every ``sync_interval`` seconds (0.5 s by default), so a crash of the machine loses at most
the last second. The file is always readable by :func:`hallnb.rig.board.capture.read_capture`
(a cut last line is counted, not fatal). At the end, when it can, the recorder writes a
sidecar ``<out>/serial.summary.json`` (port, banner, end reason, counters).

When the log cannot be written (a full disk, a file size limit), the recorder cuts it back
to the last whole line, stops, writes the summary of what the log holds, and raises a
:class:`~hallnb.errors.HallnbError` saying how many bytes were kept and lost.
:func:`interrupt_on_signals` makes SIGTERM and SIGHUP end a take as Ctrl-C does.

:func:`record_take` records and reads the log back (a :class:`Recording`: the summary and
the :class:`~hallnb.rig.board.capture.Capture`); :func:`counters_table` puts the reader
counters of several takes side by side (docs/acquisition.md).
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hallnb.errors import HallnbError, InputError, ProtocolError
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.capture import Capture, read_capture
from hallnb.rig.board.driver import DEFAULT_BAUD, Disconnected, Driver
from hallnb.rig.board.reader import Frame, ReaderCounters, StreamReader

LOG_NAME = "serial.log"
SUMMARY_NAME = "serial.summary.json"


def check_take_folder(out: object, name: str = "out") -> Path:
    """The take folder ``out`` as a Path, refused before anything is opened.

    Parameters
    ----------
    out : str or os.PathLike
        The folder (it may not exist yet).
    name : str
        How the messages call it (``"--out"`` for the command line).

    Raises
    ------
    InputError
        ``out`` is empty, names an existing file, or lies under one.
    """
    if not isinstance(out, (str, os.PathLike)):
        raise InputError(f"{name}: expected a take folder (a path), got {type(out).__name__}")
    if not str(out).strip():
        raise InputError(f"{name}: expected a take folder, got {str(out)!r}")
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise InputError(f"{name} {path}: expected a take folder, got an existing file")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(
                    f"{name} {path}: cannot create the take folder, {parent} is a file"
                )
            break
    return path


def _previous_runs(path: Path) -> list:
    """The summaries in an existing ``serial.summary.json``: its ``previous_runs`` and
    itself (oldest first); one that cannot be read is kept as its text."""
    if not path.is_file():
        return []
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):
        try:
            return [{"unreadable_summary": path.read_text(errors="replace")}]
        except OSError:
            return []
    if not isinstance(old, dict):
        return [{"unreadable_summary": old}]
    runs = old.pop("previous_runs", [])
    return [*(runs if isinstance(runs, list) else [runs]), old]


class Recorder:
    """Append-only, regularly synced writer of ``<out>/serial.log``.

    Parameters
    ----------
    out : str or Path
        The take folder (created if missing).
    sync_interval : float
        Longest time (s) between ``fsync`` calls while data comes in.

    Raises
    ------
    InputError
        The take folder or the log cannot be created (the message says why).
    """

    def __init__(self, out: str | Path, *, sync_interval: float = 0.5) -> None:
        if not sync_interval > 0:
            raise InputError(f"sync_interval: expected seconds > 0, got {sync_interval!r}")
        self.out = check_take_folder(out)
        self.path = self.out / LOG_NAME
        self.sync_interval = float(sync_interval)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "ab", buffering=0)  # closed in close()
        except OSError as exc:
            raise InputError(
                f"take folder {self.out}: cannot write {LOG_NAME} there ({exc.strerror or exc})"
            ) from exc
        #: Size of the log when this session opened it (a second session appends).
        self.start = os.fstat(self._f.fileno()).st_size
        self._size = self.start  # what the file holds
        self._line_end = self.start  # just after the last line end written
        self._dirty = False
        self._last_sync = time.monotonic()
        #: Bytes handed to :meth:`write` (kept or not).
        self.bytes_received = 0
        #: Why the log could not be written (None while it can).
        self.error: str | None = None

    @property
    def bytes_written(self) -> int:
        """Bytes this session put in the log (after a failed write: whole lines only)."""
        return self._size - self.start

    @property
    def bytes_lost(self) -> int:
        """Bytes handed to :meth:`write` that the log does not hold."""
        return self.bytes_received - self.bytes_written

    @property
    def synced(self) -> bool:
        """True when everything written has been ``fsync``'d."""
        return not self._dirty

    def write(self, data: bytes) -> None:
        """Append ``data`` (unbuffered); sync if the interval has passed.

        Raises
        ------
        HallnbError
            The log cannot take the bytes (a full disk, a file size limit): the log is cut
            back to its last whole line, and nothing more is written.
        """
        if data:
            self.bytes_received += len(data)
            if self.error is not None:
                return
            view = memoryview(data)
            done = 0
            try:
                while done < len(data):
                    done += self._f.write(view[done:])
            except OSError as exc:
                self._fail(exc, data[:done])
            end = max(data.rfind(b"\n"), data.rfind(b"\r"))
            if end >= 0:
                self._line_end = self._size + end + 1
            self._size += len(data)
            self._dirty = True
        self.tick()

    def _fail(self, exc: OSError, written: bytes) -> None:
        end = max(written.rfind(b"\n"), written.rfind(b"\r"))
        keep = self._size + end + 1 if end >= 0 else self._line_end
        try:
            os.ftruncate(self._f.fileno(), keep)
        except OSError:
            keep = self._size + len(written)  # could not cut: it holds what fitted
        self._size = keep
        self.error = f"cannot write {self.path} ({exc.strerror or exc})"
        raise HallnbError(self.error) from exc

    def tick(self) -> None:
        """Sync if there is unsynced data and ``sync_interval`` has passed; call often."""
        if self._dirty and time.monotonic() - self._last_sync >= self.sync_interval:
            self.sync()

    def sync(self) -> None:
        """``fsync`` the log now; raises :class:`~hallnb.errors.HallnbError` if it fails."""
        try:
            os.fsync(self._f.fileno())
        except OSError as exc:
            self.error = f"cannot write {self.path} ({exc.strerror or exc})"
            raise HallnbError(self.error) from exc
        self._dirty = False
        self._last_sync = time.monotonic()

    def write_summary(self, summary: dict[str, object]) -> Path:
        """Write ``serial.summary.json`` (atomically: a temporary file, then rename).

        The summary of an earlier recording into the same log (appended) is kept in the
        new one, under ``previous_runs`` (oldest first)."""
        path = self.out / SUMMARY_NAME
        tmp = path.with_suffix(".json.tmp")
        previous = _previous_runs(path)
        if previous:
            summary = {**summary, "previous_runs": previous}
        try:
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return path

    def close(self) -> None:
        """Sync (a failure is kept in :attr:`error`) and close the log."""
        if self._f.closed:
            return
        try:
            if self.error is None:
                self.sync()
        except HallnbError:
            pass
        finally:
            if self.error is None:
                self._size = os.fstat(self._f.fileno()).st_size
            self._f.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Interrupted(KeyboardInterrupt):
    """A termination signal (SIGTERM, SIGHUP) raised as an interrupt.

    :func:`record` ends on it as on Ctrl-C (the log closed, the summary written, then the
    exception re-raised); ``signum`` and ``name`` say which signal came.
    """

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        super().__init__(self.name)


@contextmanager
def interrupt_on_signals(signums: tuple[int, ...] | None = None) -> Iterator[None]:
    """Within the block, the first of ``signums`` to arrive raises :class:`Interrupted`.

    Parameters
    ----------
    signums : tuple of int, optional
        Default SIGTERM and SIGHUP (where the platform has it). Signals after the first are
        ignored until the block ends, so they cannot cut the writing of the summary. The
        previous handlers come back at the end. Main thread only.
    """
    if signums is None:
        signums = tuple(
            s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s
        )
    fired: list[int] = []

    def handler(signum: int, frame: object) -> None:
        if not fired:
            fired.append(signum)
            raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass(frozen=True)
class Progress:
    """What :func:`record` reports to its ``progress`` callback (about 4 times a second)."""

    elapsed_s: float
    frames: int
    rate_hz: float  # frames per second since the first frame
    dropped_lines: int
    missing_frames: int
    stalls: int


@dataclass(frozen=True)
class RecordSummary:
    """The outcome of :func:`record` (also written to ``serial.summary.json``)."""

    log_path: Path
    port: str
    end_reason: str
    elapsed_s: float
    frames: int
    bytes: int  # bytes this session put in the log
    stalls: int
    banner: Banner | None
    counters: ReaderCounters = field(repr=False)
    bytes_read: int = 0  # bytes read from the port
    bytes_lost: int = 0  # read but not in the log (it could not be written)

    def as_dict(self) -> dict[str, object]:
        return {
            "format": "hallnb-serial-summary 1",
            "log": self.log_path.name,
            "port": self.port,
            "end_reason": self.end_reason,
            "elapsed_s": round(self.elapsed_s, 3),
            "frames": self.frames,
            "bytes": self.bytes,
            "bytes_read": self.bytes_read,
            "bytes_lost": self.bytes_lost,
            "stalls": self.stalls,
            "banner": None if self.banner is None else self.banner.format(),
            "counters": self.counters.as_dict(),
        }


def record(
    port: str,
    seconds: float,
    out: str | Path,
    *,
    baudrate: int = DEFAULT_BAUD,
    reset: bool = True,
    banner_timeout: float = 5.0,
    stall_timeout: float = 2.0,
    sync_interval: float = 0.5,
    progress: Callable[[Progress], None] | None = None,
    on_event: Callable[[object], None] | None = None,
) -> RecordSummary:
    """Record ``seconds`` of a board on ``port`` into the take folder ``out``.

    Stops early, keeping everything, when the port fails (``end_reason`` starts
    ``"disconnected"``) or on ``KeyboardInterrupt`` (``"interrupted"``; an
    :class:`Interrupted` from :func:`interrupt_on_signals` gives ``"interrupted: SIGTERM"``
    and so on), which is re-raised after the log is closed and the summary written. A stall
    is reported and recording goes on. ``on_event`` receives every driver event (frames for
    a live plot).

    Raises
    ------
    InputError
        ``out`` is not a usable take folder (checked before the port is opened).
    ProtocolError
        The port cannot be opened (nothing is written), or it sends no banner (the bytes
        read are in the log, the summary says why).
    HallnbError
        The log could not be written (a full disk): it keeps the whole lines that fitted,
        the summary counts exactly those, and the message says how many bytes were lost.
    """
    if not seconds > 0:
        raise InputError(f"seconds: expected a duration > 0, got {seconds!r}")
    out = check_take_folder(out)
    drv = Driver(
        port, baudrate, reset=reset, banner_timeout=banner_timeout, stall_timeout=stall_timeout
    )
    drv.connect()  # a port that does not open leaves no files behind
    try:
        rec = Recorder(out, sync_interval=sync_interval)
    except BaseException:
        drv.close()
        raise
    drv.on_bytes = rec.write
    take = _Session(drv, rec, port, progress, on_event)
    interrupted: KeyboardInterrupt | None = None
    write_failed = False
    try:
        drv.wait_banner()
        take.poll(time.monotonic() + float(seconds))
    except KeyboardInterrupt as exc:
        interrupted = exc
        take.reason = f"interrupted: {exc.name}" if isinstance(exc, Interrupted) else "interrupted"
    except ProtocolError as exc:
        take.reason = f"error: {exc}"
        raise
    except HallnbError:
        if rec.error is None:
            raise
        write_failed = True
        take.reason = f"error: {rec.error}"
    finally:
        summary, saved = take.finish(interrupted is not None)
    if interrupted is not None:
        raise interrupted
    if write_failed or rec.error is not None:
        raise HallnbError(
            f"{rec.error}: kept {summary.bytes:,} bytes of whole lines ({summary.frames} "
            f"frames), lost {summary.bytes_lost:,} bytes read after them; the take stopped "
            f"after {summary.elapsed_s:.1f} s; {saved}"
        )
    return summary


@dataclass
class _Session:
    """One :func:`record`: the port, the log and what it has seen so far (kept when the
    loop is cut short)."""

    drv: Driver
    rec: Recorder
    port: str
    progress: Callable[[Progress], None] | None
    on_event: Callable[[object], None] | None
    t0: float = field(default_factory=time.monotonic)  # monotonic time of the start
    reason: str = "duration"
    frames: int = 0
    first: float | None = None  # time of the first frame (for the rate)

    def poll(self, end: float) -> None:
        """Read the port until monotonic time ``end`` or until it closes, counting frames
        and reporting progress about 4 times a second."""
        drv = self.drv
        next_report = self.t0
        while drv.is_open:
            evs = drv.poll()
            for ev in evs:
                if isinstance(ev, Frame):
                    self.frames += 1
                    if self.first is None:
                        self.first = time.monotonic()
                elif isinstance(ev, Disconnected):
                    self.reason = f"disconnected: {ev.reason}"
                if self.on_event is not None:
                    self.on_event(ev)
            now = time.monotonic()
            self.rec.tick()  # also while the board is silent
            if self.progress is not None and now >= next_report:
                next_report = now + 0.25
                self.progress(self._progress(now - self.t0, self.frames, now))
            if now >= end:
                break
            if not evs:
                time.sleep(drv.poll_s)

    def finish(self, interrupted: bool) -> tuple[RecordSummary, str]:
        """Close the port and the log, write the summary; returns it and where it went."""
        drv, rec = self.drv, self.rec
        frames = self.frames
        reason = self.reason
        for ev in drv.close():
            frames += isinstance(ev, Frame)
        elapsed = time.monotonic() - self.t0
        rec.close()
        counters, banner = drv.counters.copy(), drv.banner
        if rec.error is not None or interrupted:
            # count what the log holds, not what was read: a write that failed, or a signal
            # between the write of a chunk and the counting of its frames, set them apart
            counters, banner = _read_back(rec)
            frames = counters.frames
            if rec.error is not None:
                reason = f"error: {rec.error}"
        summary = RecordSummary(
            log_path=rec.path,
            port=self.port,
            end_reason=reason,
            elapsed_s=elapsed,
            frames=frames,
            bytes=rec.bytes_written,
            stalls=drv.stalls,
            banner=banner,
            counters=counters,
            bytes_read=drv.bytes_read,
            bytes_lost=drv.bytes_read - rec.bytes_written,
        )
        try:
            rec.write_summary(summary.as_dict())
            saved = f"the summary is in {SUMMARY_NAME}"
        except OSError as exc:
            saved = f"{SUMMARY_NAME} could not be written either ({exc.strerror or exc})"
        if self.progress is not None:
            self.progress(self._progress(elapsed, frames, time.monotonic()))
        return summary, saved

    def _progress(self, elapsed: float, frames: int, now: float) -> Progress:
        c = self.drv.counters
        span = 0.0 if self.first is None else now - self.first
        return Progress(
            elapsed_s=elapsed,
            frames=frames,
            rate_hz=(frames - 1) / span if span > 0 else 0.0,
            dropped_lines=c.dropped_lines,
            missing_frames=c.seq_missing,
            stalls=self.drv.stalls,
        )


def _read_back(rec: Recorder) -> tuple[ReaderCounters, Banner | None]:
    """The reader's counters and first banner of what this session's log holds."""
    reader = StreamReader()
    with open(rec.path, "rb") as f:
        f.seek(rec.start)
        left = rec.bytes_written
        while left > 0 and (chunk := f.read(min(left, 1 << 22))):
            reader.feed(chunk)
            left -= len(chunk)
    reader.flush()
    return reader.counters.copy(), (reader.banners[0] if reader.banners else None)


# ====================================================================== a take in one call
#: What each counter of :class:`~hallnb.rig.board.reader.ReaderCounters` means (the table).
COUNTER_HELP: dict[str, str] = {
    "bytes": "bytes read",
    "lines": "non-empty lines seen",
    "frames": "data lines accepted",
    "banners": "banners",
    "resets": "board resets (banners after the first, unannounced ones too)",
    "resets_unannounced": "resets seen as a backwards seq jump",
    "bad_banner": "banner lines that do not parse (dropped)",
    "diagnostics": "'! ' lines from the board",
    "bad_checksum": "data lines with a wrong check (XOR-8 in v1, CRC-16 in v2) (dropped)",
    "malformed": "lines that break the format, e.g. a cut last line (dropped)",
    "wrong_sensor_count": "data lines with another number of sensors (dropped)",
    "garbage_bytes_before_banner": "bytes before the first banner",
    "garbage_bytes": "bytes thrown away after the first banner",
    "data_before_banner": "intact data lines before any banner (dropped)",
    "seq_gaps": "forward jumps in seq",
    "seq_missing": "frames those jumps skip",
    "seq_wraps": "seq wrapping past 2**32",
    "seq_duplicates": "repeated seq (dropped)",
    "seq_backwards": "backwards seq jumps",
    "t_wraps": "micros() wrapping past 2**32",
    "t_backwards": "micros() going backwards",
    "error_frames": "frames with an ERROR status bit (kept)",
    "dropped_lines": "lines dropped, all reasons",
}


def counters_table(counters: Mapping[str, ReaderCounters | Mapping[str, object]]):
    """The reader counters of one or more takes side by side, as a DataFrame.

    Parameters
    ----------
    counters : mapping of str to ReaderCounters (or its ``as_dict()``)
        One column per entry (take name -> counters).

    Returns
    -------
    pandas.DataFrame
        Index: counter names (``error_bits`` expanded to ``error_bits[i]``, one per
        sensor), one int column per take, and a ``what`` column saying what each counts.
    """
    import pandas as pd

    cols: dict[str, dict[str, int]] = {}
    for name, c in counters.items():
        d: dict[str, Any] = c.as_dict() if isinstance(c, ReaderCounters) else dict(c)
        if "dropped_lines" not in d:
            raise InputError(f"counters of {name!r}: expected ReaderCounters, got keys {list(d)}")
        bits = d.pop("error_bits", [])
        col = {k: int(v) for k, v in d.items()}
        col.update({f"error_bits[{i}]": int(v) for i, v in enumerate(bits)})
        cols[str(name)] = col
    df = pd.DataFrame(cols).fillna(0).astype(int)
    df.index.name = "counter"
    df["what"] = [COUNTER_HELP.get(k) or _error_bits_help(k) for k in df.index]
    return df


def _error_bits_help(key: str) -> str:
    i = key.removeprefix("error_bits[").removesuffix("]")
    return f"frames with sensor {int(i) + 1}'s ERROR bit (kept)" if i.isdigit() else ""


@dataclass(frozen=True)
class Recording:
    """A recorded take read back: what :func:`record` said and what the file holds.

    Attributes
    ----------
    summary : RecordSummary
        The recorder's outcome (end reason, frames, the live reader's counters).
    capture : Capture
        ``serial.log`` read back by :func:`~hallnb.rig.board.capture.read_capture`: frames
        ``(n,)``, ``counts`` / ``B`` ``(n, n_sensors, 3)`` (B in tesla), board time (s).
    """

    summary: RecordSummary
    capture: Capture

    @property
    def counters(self) -> ReaderCounters:
        """The counters of reading the whole log (equal to the live ones for one session)."""
        return self.capture.counters

    @property
    def frame_rate_hz(self) -> float:
        """The board's sampling rate (Hz): seq steps per second of board time over the
        first segment, lost lines included (whatever the pacing of the port)."""
        cap = self.capture
        first = cap.segment == 0
        seq, t = cap.seq[first], cap.t_board_s[first]
        if seq.size < 2 or not t[-1] > t[0]:
            return 0.0
        return float((seq[-1] - seq[0]) / (t[-1] - t[0]))

    @property
    def delivered_hz(self) -> float:
        """Frames per second of wall time while recording (``speed`` of ``hallsim://``)."""
        s = self.summary
        return s.frames / s.elapsed_s if s.elapsed_s > 0 else 0.0


def record_take(
    port: str,
    seconds: float,
    out: str | Path,
    *,
    if_exists: str = "error",
    **options: Any,
) -> Recording:
    """Record ``seconds`` from ``port`` into the take folder ``out`` and read it back.

    Parameters
    ----------
    port : str
        Device (``/dev/ttyACM0``, ``COM3``) or pyserial URL (``hallsim://?...``,
        ``socket://host:port``).
    seconds : float
        Wall-clock duration (s).
    out : str or Path
        The take folder; ``serial.log`` and ``serial.summary.json`` go there.
    if_exists : {"error", "append", "replace"}
        What to do when ``out`` already holds a ``serial.log``: refuse
        (:class:`~hallnb.errors.InputError`), append a second session (read back as a
        board reset), or delete the log and its summary first.
    **options
        Passed to :func:`record` (``baudrate``, ``reset``, ``banner_timeout``,
        ``stall_timeout``, ``sync_interval``, ``progress``, ``on_event``).

    Returns
    -------
    Recording
        The summary and the capture read back from disk.
    """
    if if_exists not in ("error", "append", "replace"):
        raise InputError(f"if_exists: expected 'error', 'append' or 'replace', got {if_exists!r}")
    out = Path(out)
    log = out / LOG_NAME
    if log.exists():
        if if_exists == "error":
            raise InputError(
                f"{log}: already exists; pass if_exists='append' or 'replace', or another folder"
            )
        if if_exists == "replace":
            log.unlink()
            (out / SUMMARY_NAME).unlink(missing_ok=True)
    summary = record(port, seconds, out, **options)
    return Recording(summary, read_capture(summary.log_path))


def capture_summary(capture: Capture) -> dict[str, object]:
    """What a capture holds and what the reader dropped, in one row.

    Parameters
    ----------
    capture : Capture
        A read ``serial.log`` (:func:`hallnb.rig.board.capture.read_capture`).

    Returns
    -------
    dict
        ``sensors``, ``frames``, ``board_s`` (board time spanned, s), ``rate_hz`` (frames
        per board second) beside ``banner_rate_hz``, ``lost_frames`` (sequence numbers
        missing), ``dropped_lines`` (all reasons), ``bad_checksum``, ``malformed``,
        ``diagnostics`` (``!`` lines), ``error_frames`` (a sensor's ERROR bit set) and
        ``resets``.
    """
    n = capture.n_frames
    span = float(capture.t_board_s[-1] - capture.t_board_s[0]) if n > 1 else 0.0
    k = capture.counters
    return {
        "sensors": capture.n_sensors,
        "frames": n,
        "board_s": span,
        "rate_hz": (n - 1) / span if span > 0 else float("nan"),
        "banner_rate_hz": capture.banner.rate,
        "lost_frames": k.seq_missing,
        "dropped_lines": k.dropped_lines,
        "bad_checksum": k.bad_checksum,
        "malformed": k.malformed,
        "diagnostics": k.diagnostics,
        "error_frames": k.error_frames,
        "resets": k.resets,
    }
