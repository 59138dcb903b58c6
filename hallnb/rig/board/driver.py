"""The acquisition driver: a protocol v1 or v2 board on any pyserial URL.

:class:`Driver` opens ``/dev/ttyACM0``, ``COM3``, ``socket://host:port``, ``loop://`` or the
simulated board ``hallsim://...`` (through :func:`hallnb.rig.board.register_url_handlers`)
and turns what it reads into the events of :class:`~hallnb.rig.board.reader.StreamReader`,
plus two of its own:

- :class:`Stall` -- nothing arrived for ``stall_timeout`` seconds (once per silence; the
  driver keeps listening, and the data already read is kept);
- :class:`Disconnected` -- the port failed (a USB cable pulled: ``SerialException`` or
  ``OSError``); the last partial line is parsed, the port closed, and the iteration ends.

The reset on open: opening a USB serial port asserts DTR, which resets an Arduino with
auto-reset. If no banner comes within half of ``banner_timeout``, the driver toggles DTR
(low for 0.1 s, then high) and waits for the rest. Bytes before the banner are garbage
(counted, and handed to ``on_bytes`` like every byte, so the recorder keeps them).

Reads are non-blocking (``timeout=0``) with a short sleep when idle: pyserial's socket
transport discards the bytes of a blocking read that ends in a disconnect, a non-blocking
read returns them first.

``KeyboardInterrupt`` is not caught here: use the driver as a context manager (or call
:meth:`Driver.close` in ``finally``); the recorder does.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import serial

from hallnb.errors import InputError, ProtocolError
from hallnb.rig.board import register_url_handlers
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.reader import BannerEvent, Event, ReaderCounters, StreamReader

DEFAULT_BAUD = 115200


@dataclass(frozen=True, slots=True)
class Stall:
    """The board has been silent for ``seconds`` (>= ``stall_timeout``)."""

    seconds: float


@dataclass(frozen=True, slots=True)
class Disconnected:
    """The port failed; ``reason`` is the exception's text. No more events follow."""

    reason: str


DriverEvent = Event | Stall | Disconnected


class Driver:
    """A protocol v1 or v2 board on a pyserial URL.

    Parameters
    ----------
    port : str
        Device path or pyserial URL.
    baudrate : int
        Ignored by socket/loop URLs.
    reset : bool
        Toggle DTR if the banner does not come by itself (see the module docstring).
    banner_timeout : float
        Seconds :meth:`open` waits for the banner before raising :class:`ProtocolError`.
    stall_timeout : float
        Seconds of silence after which a :class:`Stall` event is emitted.
    on_bytes : callable, optional
        Called with every chunk of bytes exactly as read (the recorder).
    poll_s : float
        Sleep between empty reads.

    Examples
    --------
    >>> with Driver("socket://127.0.0.1:7777") as drv:
    ...     banner = drv.open()
    ...     for ev in drv.events(seconds=10):
    ...         ...
    """

    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULT_BAUD,
        *,
        reset: bool = True,
        banner_timeout: float = 5.0,
        stall_timeout: float = 2.0,
        on_bytes: Callable[[bytes], None] | None = None,
        poll_s: float = 0.005,
        read_size: int = 1 << 16,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise InputError(f"serial port: expected a device path or URL, got {port!r}")
        for name, val in (("banner_timeout", banner_timeout), ("stall_timeout", stall_timeout)):
            if not val > 0:
                raise InputError(f"{name}: expected seconds > 0, got {val!r}")
        self.port = port
        self.baudrate = int(baudrate)
        self.reset = reset
        self.banner_timeout = float(banner_timeout)
        self.stall_timeout = float(stall_timeout)
        self.on_bytes = on_bytes
        self.poll_s = float(poll_s)
        self.read_size = int(read_size)
        self.reader = StreamReader()
        #: Bytes read so far.
        self.bytes_read = 0
        #: Number of stalls (silences longer than ``stall_timeout``).
        self.stalls = 0
        #: Why the port failed (None while it works).
        self.disconnected: str | None = None
        self._ser: serial.SerialBase | None = None
        self._pending: list[DriverEvent] = []
        self._last_data = 0.0
        self._stalled = False

    # ------------------------------------------------------------------ state
    @property
    def banner(self) -> Banner | None:
        """The banner in force."""
        return self.reader.banner

    @property
    def counters(self) -> ReaderCounters:
        """The reader's counters (live)."""
        return self.reader.counters

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    # ------------------------------------------------------------------ open / close
    def open(self) -> Banner:
        """Open the port, reset the board if needed, wait for the banner and return it.

        Raises
        ------
        ProtocolError
            The port cannot be opened, or no banner came within ``banner_timeout``.
        """
        self.connect()
        return self.wait_banner()

    def connect(self) -> None:
        """Open the port only (no waiting); :meth:`open` is ``connect`` + ``wait_banner``."""
        register_url_handlers()
        try:
            ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ProtocolError(f"serial port {self.port}: cannot open it ({exc})") from exc
        self._ser = ser
        self._last_data = time.monotonic()

    def write(self, data: bytes) -> None:
        """Send bytes to the board (the firmware ignores them)."""
        if self._ser is None:
            raise ProtocolError(f"serial port {self.port}: not open")
        self._ser.write(data)

    def wait_banner(self) -> Banner:
        """Read until a banner arrives (toggling DTR once if ``reset``); return it.

        Events read meanwhile are delivered by the next :meth:`poll` / :meth:`events`.
        """
        if self.reader.banner is not None:
            return self.reader.banner
        start = time.monotonic()
        toggled = not self.reset
        while True:
            evs = self._poll()
            self._pending += evs
            for ev in evs:
                if isinstance(ev, BannerEvent):
                    return ev.banner
            time.sleep(self.poll_s)
            if self.disconnected is not None:
                raise ProtocolError(
                    f"serial port {self.port}: lost before the banner ({self.disconnected})"
                )
            now = time.monotonic()
            if not toggled and now - start > self.banner_timeout / 2:
                toggled = True
                self._toggle_dtr()
            if now - start > self.banner_timeout:
                c = self.reader.counters
                self.close()
                raise ProtocolError(
                    f"serial port {self.port}: no protocol banner within "
                    f"{self.banner_timeout:g} s ({self.bytes_read} bytes, {c.lines} lines, "
                    f"{c.data_before_banner} data line(s) read; is it a hallnb-fw board, "
                    "at the right baud rate?)"
                )

    def _toggle_dtr(self) -> None:
        ser = self._ser
        if ser is None:
            return
        try:
            ser.dtr = False
            time.sleep(0.1)
            ser.dtr = True
        except (serial.SerialException, OSError, ValueError):
            pass  # transports without DTR

    def close(self) -> list[DriverEvent]:
        """Parse the last partial line, close the port; returns the events it produced
        (also delivered by the next :meth:`poll` / :meth:`events`)."""
        tail = self._close_port()
        self._pending += tail
        return tail

    def _close_port(self) -> list[DriverEvent]:
        if self._ser is None:
            return []
        tail: list[DriverEvent] = list(self.reader.flush())
        try:
            self._ser.close()
        except (serial.SerialException, OSError):
            pass
        self._ser = None
        return tail

    def __enter__(self) -> Driver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ reading
    def _poll(self) -> list[DriverEvent]:
        """One non-blocking read: events, a Stall, or a Disconnected."""
        if self._ser is None:
            return []
        try:
            data = self._ser.read(self.read_size)
        except (serial.SerialException, OSError) as exc:
            self.disconnected = str(exc) or type(exc).__name__
            return [*self._close_port(), Disconnected(self.disconnected)]
        now = time.monotonic()
        if not data:
            silent = now - self._last_data
            if silent >= self.stall_timeout and not self._stalled:
                self._stalled = True
                self.stalls += 1
                return [Stall(silent)]
            return []
        self._last_data = now
        self._stalled = False
        self.bytes_read += len(data)
        if self.on_bytes is not None:
            self.on_bytes(data)
        return [*self.reader.feed(data)]

    def poll(self) -> list[DriverEvent]:
        """Events pending from :meth:`open`, then those of one non-blocking read."""
        out, self._pending = self._pending, []
        return out + self._poll()

    def events(self, seconds: float | None = None) -> Iterator[DriverEvent]:
        """Yield events until ``seconds`` have passed (None: forever) or the port fails.

        A :class:`Disconnected` event is the last one yielded.
        """
        end = None if seconds is None else time.monotonic() + float(seconds)
        while True:
            evs = self.poll()
            yield from evs
            if self._ser is None:
                yield from self._pending
                self._pending = []
                return
            if end is not None and time.monotonic() >= end:
                return
            if not evs:
                time.sleep(self.poll_s)
