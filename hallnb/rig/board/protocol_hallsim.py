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

Faults of the rig itself, for ``hallnb check`` (sensors numbered from 1, in banner order;
several items separated by commas):

- rest (0): seconds the rod rests straight after each reset before the take goes on (the
  motion starts that much later; the first seconds of a take rest anyway, see
  :mod:`hallnb.rig.sim.programs`);
- magnet (none): ``flipped:2`` (sensor 2's magnet glued in upside down: turned by 180 deg
  about an axis across its magnetisation, so its field is reversed), ``missing:2`` (no
  magnet), ``near:2`` (its gap 4 mm instead of 6: the field saturates the sensor),
  ``far:2`` (its gap 60 mm: below the Earth's field);
- dead (none): ``2`` or ``1,3``: those sensors never answer; as the firmware does, each
  line then carries status ``10`` and counts 0 for them, after a
  ``! i2c addr=0x0D op=SM err=2`` line.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from serial.serialutil import PortNotOpenError, SerialException

from hallnb.rig.board._boardport import BoardPort, url_options
from hallnb.rig.board.checksums import check_version

if TYPE_CHECKING:  # the simulator loads when a port opens
    from hallnb.rig.sim.device import SimDevice
    from hallnb.rig.sim.kinematics import Grid
    from hallnb.rig.sim.programs import Motion
    from hallnb.rig.sim.serialstream import BoardClock, SensorChunk, SerialFaults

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
    "rest": 0.0,
    "magnet": "",
    "dead": "",
}
_CONVERT = {
    **dict.fromkeys(("segments", "seed", "device_seed", "micros_at_start", "protocol"), int),
    **dict.fromkeys(("seconds", "speed", "drift_ppm", "rest"), float),
}

#: The kinds of ``magnet=`` and the gap (m) that ``near`` and ``far`` give.
MAGNET_FAULTS = ("flipped", "missing", "near", "far")
NEAR_GAP_M, FAR_GAP_M = 4e-3, 60e-3


def parse_url(url: str) -> dict:
    """Options of a ``hallsim://`` URL as a dict (with defaults); raises
    :class:`serial.SerialException` naming a bad option."""
    opts = url_options(url, "hallsim", _DEFAULTS, _CONVERT)
    if opts["speed"] < 0:
        raise SerialException(f"hallsim URL {url!r}: speed must be >= 0, got {opts['speed']}")
    check_version(opts["protocol"], f"hallsim URL {url!r}: protocol", SerialException)
    if not (np.isfinite(opts["rest"]) and opts["rest"] >= 0):
        raise SerialException(f"hallsim URL {url!r}: rest must be seconds >= 0, got {opts['rest']}")
    n = opts["segments"]
    opts["magnet"] = _magnet_faults(url, opts["magnet"], n)
    opts["dead"] = tuple(sorted({_sensor(url, "dead", v, n) for v in _items(opts["dead"])}))
    return opts


def _items(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _sensor(url: str, key: str, text: str, n: int) -> int:
    """A sensor number 1..n of an option, as its 0-based index."""
    try:
        i = int(text)
    except ValueError:
        i = 0
    if not 1 <= i <= n:
        raise SerialException(
            f"hallsim URL {url!r}: {key}: expected a sensor number 1..{n}, got {text!r}"
        )
    return i - 1


def _magnet_faults(url: str, text: str, n: int) -> tuple[tuple[str, int], ...]:
    """``flipped:2,missing:3`` as ``(("flipped", 1), ("missing", 2))`` (0-based sensors)."""
    out = []
    for item in _items(text):
        kind, _, num = item.partition(":")
        if kind not in MAGNET_FAULTS:
            raise SerialException(
                f"hallsim URL {url!r}: magnet: expected KIND:SENSOR with KIND one of "
                f"{', '.join(MAGNET_FAULTS)}, got {item!r}"
            )
        out.append((kind, _sensor(url, "magnet", num, n)))
    return tuple(out)


def faulty_device(device: SimDevice, magnet: tuple[tuple[str, int], ...]) -> SimDevice:
    """The simulated device with the magnet faults of a ``magnet=`` option built in.

    Parameters
    ----------
    device : hallnb.rig.sim.SimDevice
        The device as :func:`hallnb.rig.sim.make_device` built it.
    magnet : tuple of (str, int)
        ``(kind, sensor index)`` pairs, kinds of :data:`MAGNET_FAULTS`.

    Returns
    -------
    hallnb.rig.sim.SimDevice
        The same device, those magnets flipped, removed or moved.
    """
    from hallnb.kernels.lie import exp_so3, log_so3
    from hallnb.physics.magnetics import magnet_rotation

    layouts = list(device.layouts)
    for kind, i in magnet:
        lay = layouts[i]
        if kind == "flipped":
            # half a turn about an axis across the magnetisation, about the magnet's centre
            across = magnet_rotation(lay)[:, 0]
            turned = exp_so3(np.pi * across) @ exp_so3(np.asarray(lay.magnet_rotvec))
            layouts[i] = replace(lay, magnet_rotvec=tuple(log_so3(turned)))
        elif kind == "missing":
            layouts[i] = replace(lay, polarization=1e-12)
        else:
            layouts[i] = replace(lay, d=NEAR_GAP_M if kind == "near" else FAR_GAP_M)
    return replace(device, layouts=tuple(layouts))


def hallsim_board(url: str) -> dict[str, Any]:
    """What a ``hallsim://`` URL stands for: its options and the board they make.

    Parameters
    ----------
    url : str
        The URL (module doc).

    Returns
    -------
    dict
        ``opts`` (:func:`parse_url`), ``device`` (with ``magnet=`` built in), ``motion``,
        ``grid``, ``clock`` (its motion starting ``rest`` s later), ``faults``.

    Raises
    ------
    serial.SerialException
        A bad option, naming it.
    """
    from hallnb.errors import HallnbError
    from hallnb.rig.sim import make_device, parse_faults
    from hallnb.rig.sim.kinematics import make_grid
    from hallnb.rig.sim.programs import make_motion
    from hallnb.rig.sim.take import board_clock

    o = parse_url(url)
    try:
        over = {"micros_at_start": o["micros_at_start"]}
        if o["drift_ppm"] is not None:
            over["clock_drift_ppm"] = o["drift_ppm"]
        device = faulty_device(make_device(o["segments"], o["device_seed"], **over), o["magnet"])
        faults = parse_faults(o["faults"])
        motion = make_motion(
            o["program"], device.n_segments, o["seconds"], np.random.default_rng([o["seed"], 1])
        )
    except HallnbError as exc:
        raise SerialException(f"hallsim URL {url!r}: {exc}") from exc
    clock = board_clock(device, o["seed"])
    if o["rest"] > 0:
        clock = replace(clock, t_start=clock.t_start + o["rest"])
    return {
        "opts": o,
        "device": device,
        "motion": motion,
        "grid": make_grid(device),
        "clock": clock,
        "faults": faults,
    }


def _dead_lines(
    chunk: SensorChunk, device: SimDevice, dead: tuple[int, ...], protocol: int
) -> None:
    """Rewrite a chunk's intact lines as the firmware sends them when sensors ``dead`` never
    answer: a ``! i2c`` line for each, then the data line with status 10 and counts 0."""
    from hallnb.physics.mlx90393 import STATUS_ERROR
    from hallnb.rig.board.lines import format_data_lines
    from hallnb.rig.sim.serialstream import LINE_INTACT

    rows = np.flatnonzero(chunk.line_state == LINE_INTACT)
    if not rows.size:
        return
    for i in dead:
        chunk.status[rows, i] = STATUS_ERROR
        chunk.counts[rows, i] = 0
    diag = b"".join(
        f"! i2c addr=0x{device.addresses[i]:02X} op=SM err=2\r\n".encode("ascii") for i in dead
    )
    lines = format_data_lines(
        chunk.seq[rows], chunk.t_us[rows], chunk.status[rows], chunk.counts[rows], protocol
    )
    for j, line in zip(rows, lines):
        chunk.lines[j] = diag + line


@dataclass(frozen=True)
class _Board:
    """The board behind an open port: :func:`hallsim_board` and the URL's pacing options."""

    device: SimDevice
    motion: Motion
    grid: Grid
    clock: BoardClock
    faults: SerialFaults
    seed: int
    speed: float
    protocol: int
    dead: tuple[int, ...]
    preamble: bytes


class Serial(BoardPort):
    """A pyserial port whose other end is the simulated board (see the module doc)."""

    def __init__(self, *args, **kwargs) -> None:
        self._board: _Board | None = None
        self._pending: deque = deque()
        self._t_reset = 0.0
        self._next_chunk = 0
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ open / close
    def from_url(self, url: str) -> None:
        from hallnb.rig.sim.serialstream import preamble

        b = hallsim_board(url)
        o = b.pop("opts")
        self._board = _Board(
            **b,
            seed=o["seed"],
            speed=o["speed"],
            protocol=o["protocol"],
            dead=o["dead"],
            preamble=preamble(b["device"], o["seed"], b["faults"], o["protocol"]),
        )

    @property
    def _b(self) -> _Board:
        """The board; a port opens it from its URL first (``open``)."""
        if self._board is None:
            raise SerialException("hallsim: the port has no URL to start the board from")
        return self._board

    def close(self) -> None:
        self._pending.clear()
        super().close()

    # ------------------------------------------------------------------ the board
    def _reset_board(self) -> None:
        """The board restarts: garbage and banner, then the take from its start."""
        b = self._b
        clock = b.clock
        self._t_reset = time.monotonic()
        self._rx.clear()
        self._pending.clear()
        self._next_chunk = 0
        pre = b.preamble
        banner_at = pre.rfind(b"# hallnb-fw")
        self._pending.append((0.0, pre[:banner_at]))
        self._pending.append((clock.boot_delay_s + clock.setup_s / 2, pre[banner_at:]))

    def _generate(self) -> None:
        from hallnb.rig.sim.serialstream import sensor_chunk

        b = self._b
        c = sensor_chunk(
            b.device, b.motion, b.grid, b.clock, b.seed, b.faults, self._next_chunk, b.protocol
        )
        self._next_chunk += 1
        if b.dead:
            _dead_lines(c, b.device, b.dead, b.protocol)
        t0 = b.clock.t_open
        for t, line in zip(c.t_emit, c.lines):
            self._pending.append((float(t - t0), line))

    def _stream_time(self) -> float:
        speed = self._b.speed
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
        return max(0.0, (self._pending[0][0] - self._stream_time()) / self._b.speed)

    # ------------------------------------------------------------------ pyserial API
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
        return self._take(size)

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        if self._b.speed > 0:  # with no pacing nothing has arrived before a read
            self._pump()
        self._rx.clear()
