"""``hallsim://`` - the simulated board behind a pyserial URL.

After :func:`hallnb.rig.board.register_url_handlers`, ``serial.serial_for_url(
"hallsim://?segments=3&seed=0&device_seed=0&program=train&speed=1.0&faults=...")``
opens a port that replays the simulator's serial stream (:mod:`hallnb.rig.sim`): the same
bytes that ``serial.log`` of the same take holds, delivered in real time (``speed=1``),
faster (``speed=10``) or as fast as they are read (``speed=0``). The take is generated
lazily, 10 s at a time, so opening is quick and a port can run indefinitely (after the
program ends the rod rests and the board keeps sending).

Like an Arduino, the board resets when the port opens and whenever DTR is asserted
again: garbage, the banner, and the take from its start.

URL options
-----------
segments (3), seed (0), device_seed (0), program (train), seconds (program default),
speed (1.0; 0 = no pacing), faults (``garbage:24,corrupt:0.01,drop:0.01,diag:0.001,
error:0.001,stall:10/5`` or ``none``; see :func:`hallnb.rig.sim.parse_faults`),
micros_at_start (0), drift_ppm (device default), protocol (2: CRC-16 lines; 1: XOR-8
lines, as the firmware before protocol v2 wrote them).
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from serial.serialutil import PortNotOpenError, SerialException

from hallnb.rig.board._boardport import BoardPort, url_options

__all__ = ["Serial", "parse_url"]

#: The options of a ``hallsim://`` URL and their defaults.
_DEFAULTS: dict = {
    "segments": 3,
    "seed": 0,
    "device_seed": 0,
    "program": "train",
    "seconds": None,
    "speed": 1.0,
    "faults": "",
    "micros_at_start": 0,
    "drift_ppm": None,
    "protocol": 2,
}
_CONVERT = {
    **dict.fromkeys(("segments", "seed", "device_seed", "micros_at_start", "protocol"), int),
    **dict.fromkeys(("seconds", "speed", "drift_ppm"), float),
}


def parse_url(url: str) -> dict:
    """Options of a ``hallsim://`` URL as a dict (with defaults); raises
    :class:`serial.SerialException` naming a bad option."""
    opts = url_options(url, "hallsim", _DEFAULTS, _CONVERT)
    if opts["speed"] < 0:
        raise SerialException(f"hallsim URL {url!r}: speed must be >= 0, got {opts['speed']}")
    if opts["protocol"] not in (1, 2):
        raise SerialException(
            f"hallsim URL {url!r}: protocol must be 1 or 2, got {opts['protocol']}"
        )
    return opts


class Serial(BoardPort):
    """A pyserial port whose other end is the simulated board (see the module doc)."""

    def __init__(self, *args, **kwargs) -> None:
        self._board = None
        self._rx = bytearray()
        self._pending: deque = deque()
        self._t_reset = 0.0
        self._next_chunk = 0
        self._last_dtr = True
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ open / close
    def from_url(self, url: str) -> None:
        from hallnb.errors import HallnbError
        from hallnb.rig.sim import make_device, parse_faults
        from hallnb.rig.sim.kinematics import make_grid
        from hallnb.rig.sim.programs import make_motion
        from hallnb.rig.sim.serialstream import preamble
        from hallnb.rig.sim.take import board_clock

        o = parse_url(url)
        try:
            over = {"micros_at_start": o["micros_at_start"]}
            if o["drift_ppm"] is not None:
                over["clock_drift_ppm"] = o["drift_ppm"]
            device = make_device(o["segments"], o["device_seed"], **over)
            faults = parse_faults(o["faults"])
            motion = make_motion(
                o["program"], device.n_segments, o["seconds"], np.random.default_rng([o["seed"], 1])
            )
        except HallnbError as exc:
            raise SerialException(f"hallsim URL {url!r}: {exc}") from exc
        clock = board_clock(device, o["seed"])
        self._board = {
            "device": device,
            "motion": motion,
            "grid": make_grid(device),
            "clock": clock,
            "faults": faults,
            "seed": o["seed"],
            "speed": o["speed"],
            "protocol": o["protocol"],
            "preamble": preamble(device, o["seed"], faults, o["protocol"]),
        }

    def close(self) -> None:
        self.is_open = False
        self._pending.clear()
        self._rx.clear()
        super().close()

    def _reconfigure_port(self, force_update: bool = False) -> None:
        """Baud rate and framing do not matter to the simulated board."""

    # ------------------------------------------------------------------ the board
    def _reset_board(self) -> None:
        """The board restarts: garbage and banner, then the take from its start."""
        b = self._board
        clock = b["clock"]
        self._t_reset = time.monotonic()
        self._rx.clear()
        self._pending.clear()
        self._next_chunk = 0
        pre = b["preamble"]
        banner_at = pre.rfind(b"# hallnb-fw")
        self._pending.append((0.0, pre[:banner_at]))
        self._pending.append((clock.boot_delay_s + clock.setup_s / 2, pre[banner_at:]))

    def _generate(self) -> None:
        from hallnb.rig.sim.serialstream import sensor_chunk

        b = self._board
        c = sensor_chunk(
            b["device"],
            b["motion"],
            b["grid"],
            b["clock"],
            b["seed"],
            b["faults"],
            self._next_chunk,
            b["protocol"],
        )
        self._next_chunk += 1
        t0 = b["clock"].t_open
        for t, line in zip(c.t_emit, c.lines):
            self._pending.append((float(t - t0), line))

    def _stream_time(self) -> float:
        speed = self._board["speed"]
        if speed == 0:
            return float("inf")
        return (time.monotonic() - self._t_reset) * speed

    def _pump(self, want: int = 1) -> None:
        """Move every line the board has sent by now into the input buffer."""
        now = self._stream_time()
        unpaced = np.isinf(now)
        while True:
            if not self._pending:
                if unpaced and len(self._rx) >= want:
                    return
                self._generate()
                continue
            t, line = self._pending[0]
            if t > now:
                return
            self._rx += line
            self._pending.popleft()
            if unpaced and len(self._rx) >= want:
                return

    def _next_time(self) -> float:
        """Wall seconds until the next line arrives."""
        if not self._pending:
            self._generate()
        return max(0.0, (self._pending[0][0] - self._stream_time()) / self._board["speed"])

    # ------------------------------------------------------------------ pyserial API
    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        self._pump()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        timeout = self._timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._pump(size)
            if len(self._rx) >= size or timeout == 0:
                break
            wait = self._next_time()
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                wait = min(wait, left)
            time.sleep(min(wait, 0.05))
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        if self._board["speed"] > 0:  # with no pacing nothing has arrived before a read
            self._pump()
        self._rx.clear()
