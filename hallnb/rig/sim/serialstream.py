"""The simulated board's serial output: protocol v2 bytes (v1 on request), built in chunks,
with faults.

The board runs at ``rate_hz`` on its own clock. Sample ``k`` is stamped with
``micros() = micros_at_start + setup + round(k * 1e6 / rate) + jitter`` (uint32, wraps at
2**32) and measured a little later (half a conversion plus the trigger spacing). The
stream is cut into fixed chunks of :data:`CHUNK` samples, each with its own generator
``default_rng([seed, 7, chunk])``, so a chunk's bytes do not depend on how far anyone
reads: the take folder's ``serial.log`` and the ``hallsim://`` port deliver the same
bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_so3
from hallnb.physics.magnetics import earth_field_in_sensor, field_from_relative_pose
from hallnb.physics.mlx90393 import STATUS_ERROR
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.checksums import PROTOCOL_VERSION, check_version
from hallnb.rig.board.lines import LINE_OK, data_line_re, format_data_lines, scan_data_line
from hallnb.rig.sim.device import SimDevice
from hallnb.rig.sim.kinematics import Grid, node_poses, relative_pose, segment_poses
from hallnb.rig.sim.programs import Motion

#: Samples per generated chunk (10 s at 90 Hz).
CHUNK = 900
#: Line states recorded in the truth: intact, a byte changed, bytes dropped, replaced by
#: a ``! `` diagnostic.
LINE_INTACT, LINE_CORRUPT, LINE_DROPPED, LINE_DIAGNOSTIC = 0, 1, 2, 3
#: Time the board takes to read and print one sensor after its conversion (s, guess).
READ_TIME_S = 0.3e-3


@dataclass(frozen=True)
class SerialFaults:
    """Faults of the serial stream (per take; drawn from the take seed).

    Parameters
    ----------
    garbage_bytes : int
        Up to this many bytes of garbage arrive before the banner after each reset (at
        least half of it; 0 for none), ending in CRLF. Default 24.
    corrupt_rate : float
        Probability that a data line has one byte changed (bad checksum).
    drop_rate : float
        Probability that 1-8 consecutive bytes of a data line are lost (possibly its CRLF,
        merging it with the next line). Losses that leave a valid line (in v1, dropped
        bytes whose XOR is 0) are redrawn, so every damaged line fails its check.
    diag_rate : float
        Probability per sampling instant of an I2C error: the board prints
        ``! i2c error addr=0x.. nack`` instead of the data line (seq still advances).
    error_rate : float
        Probability per sample and sensor that the ERROR status bit is set.
    stall_at_s : float or None
        Board seconds after the banner when the board stops talking for ``stall_s``
        (its loop blocks: no samples are taken, seq resumes without a gap, t_us jumps).
    stall_s : float
        Length of the stall (s).
    """

    garbage_bytes: int = 24
    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    diag_rate: float = 0.0
    error_rate: float = 0.0
    stall_at_s: float | None = None
    stall_s: float = 5.0

    def __post_init__(self) -> None:
        if int(self.garbage_bytes) < 0:
            raise InputError(f"faults.garbage_bytes: expected >= 0, got {self.garbage_bytes}")
        for name in ("corrupt_rate", "drop_rate", "diag_rate", "error_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise InputError(f"faults.{name}: expected a probability in [0, 1], got {v!r}")
        if self.stall_at_s is not None and (self.stall_at_s < 0 or self.stall_s <= 0):
            raise InputError("faults: expected stall_at_s >= 0 and stall_s > 0")

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: Names accepted by :func:`parse_faults`.
_FAULT_KEYS = {
    "garbage": "garbage_bytes",
    "corrupt": "corrupt_rate",
    "drop": "drop_rate",
    "diag": "diag_rate",
    "error": "error_rate",
}


def parse_faults(text: str | None) -> SerialFaults:
    """Faults from a compact spec: ``"garbage:64,corrupt:0.01,drop:0.01,diag:0.001,
    error:0.001,stall:10/5"`` (stall: start/length in s); ``"none"`` for a clean stream
    (no garbage); empty or None for the defaults."""
    if text is None or not text.strip():
        return SerialFaults()
    if text.strip() == "none":
        return SerialFaults(garbage_bytes=0)
    kw: dict = {}
    for item in text.split(","):
        key, sep, val = item.strip().partition(":")
        try:
            if not sep:
                raise ValueError("no ':'")
            if key == "stall":
                a, _, b = val.partition("/")
                kw["stall_at_s"] = float(a)
                if b:
                    kw["stall_s"] = float(b)
            elif key in _FAULT_KEYS:
                name = _FAULT_KEYS[key]
                kw[name] = int(val) if name == "garbage_bytes" else float(val)
            else:
                raise ValueError(f"unknown fault {key!r}")
        except ValueError as exc:
            raise InputError(
                f"faults: bad item {item!r} ({exc}); expected key:value with keys "
                f"{', '.join([*_FAULT_KEYS, 'stall'])}"
            ) from exc
    return SerialFaults(**kw)


@dataclass(frozen=True)
class BoardClock:
    """Timing of one board session (from the reset on opening the port).

    All ``t`` are on the mocap clock (s): Motive's, frame ``f`` at ``f / rate``; the take's
    first frame, where its motion starts, is at ``t_start``.
    ``micros() = offset_us + (1 + drift) * 1e6 * t`` (before the uint32 wrap), with
    ``drift = ppm * 1e-6``.
    """

    t_open: float
    drift_ppm: float
    micros_at_start: int
    boot_delay_s: float
    setup_s: float
    rate_hz: float
    t_start: float = 0.0

    @property
    def scale(self) -> float:
        return 1.0 + self.drift_ppm * 1e-6

    @property
    def t_sketch(self) -> float:
        """Mocap time when the sketch starts (micros() = micros_at_start)."""
        return self.t_open + self.boot_delay_s

    @property
    def offset_us(self) -> float:
        """Unwrapped micros() at mocap time 0."""
        return self.micros_at_start - self.t_sketch * self.scale * 1e6

    @property
    def first_sample_us(self) -> int:
        return int(self.micros_at_start + round(self.setup_s * 1e6))

    def to_mocap(self, micros_unwrapped: np.ndarray) -> np.ndarray:
        return (np.asarray(micros_unwrapped, dtype=float) - self.offset_us) / (self.scale * 1e6)

    def nominal_us(self, k: np.ndarray) -> np.ndarray:
        """Scheduled micros() (unwrapped) of sample ``k``, without jitter."""
        return self.first_sample_us + np.rint(np.asarray(k) * 1e6 / self.rate_hz).astype(np.int64)

    def n_samples_until(self, t_end: float) -> int:
        """Number of samples stamped before mocap time ``t_end``."""
        us = t_end * self.scale * 1e6 + self.offset_us
        return max(0, int(np.floor((us - self.first_sample_us) * self.rate_hz / 1e6)) + 1)


@dataclass
class SensorChunk:
    """One chunk of the sensor stream and its truth (its lines, then arrays over the
    chunk's samples, in this order: :func:`sensor_chunk` fills them by position)."""

    lines: list  # bytes per sample
    k: np.ndarray  # (S,) sampling-instant index (0 = first after the banner)
    seq: np.ndarray  # (S,)
    t_us: np.ndarray  # (S,) unwrapped micros() stamp
    t_stamp: np.ndarray  # (S,) mocap time of the stamp
    t_meas: np.ndarray  # (S,) mocap time at which the field is sampled
    t_emit: np.ndarray  # (S,) mocap time at which the line leaves the board
    status: np.ndarray  # (S, N)
    counts: np.ndarray  # (S, N, 3)
    B_true: np.ndarray  # (S, N, 3) tesla, noise free (magnet + Earth), sensor frames
    B_earth: np.ndarray  # (S, N, 3)
    u: np.ndarray  # (S, N, 3) commanded segment-mean strains
    base_pose: np.ndarray  # (S, 4, 4) rod base frame in the world
    seg_rel: np.ndarray  # (S, N, 4, 4) each segment's end in its base frame
    line_state: np.ndarray  # (S,)


def world_base_pose(device: SimDevice, motion: Motion, t: np.ndarray) -> np.ndarray:
    """Pose ``(T, 4, 4)`` of the rod's base frame in the mocap world at times ``t``."""
    g = np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
    g[:, :3, :3] = motion.clamp_rotation(t) @ device.R_clamp
    g[:, :3, 3] = device.p_clamp
    return g


def sensor_chunk(
    device: SimDevice,
    motion: Motion,
    grid: Grid,
    clock: BoardClock,
    seed: int,
    faults: SerialFaults,
    chunk: int,
    protocol: int = PROTOCOL_VERSION,
) -> SensorChunk:
    """Simulate sampling instants ``chunk * CHUNK .. (chunk + 1) * CHUNK - 1``.

    Parameters
    ----------
    device : SimDevice
        The simulated rig.
    motion : Motion
        The actuation program.
    grid : Grid
        The rod's integration grid.
    clock : BoardClock
        The board session's timing.
    seed : int
        The take seed; the chunk's generator is ``default_rng([seed, 7, chunk])``.
    faults : SerialFaults
        Faults of the serial stream.
    chunk : int
        The chunk's index.
    protocol : {2, 1}
        Protocol version of the lines.

    Returns
    -------
    SensorChunk
        The chunk's samples (those not lost to a stall), their truth and their lines.
    """
    n = device.n_segments
    rng = np.random.default_rng([int(seed), 7, int(chunk)])
    k = np.arange(chunk * CHUNK, (chunk + 1) * CHUNK)
    jitter = rng.integers(0, device.params.timestamp_jitter_us + 1, size=k.size)
    t_us = clock.nominal_us(k) + jitter
    keep, seq = _stall(clock, faults, k)
    settings = device.settings
    latency = settings.conversion_time / 2 + (n - 1) / 2 * device.params.trigger_spacing_s
    t_stamp = clock.to_mocap(t_us)
    t_meas = t_stamp + latency / clock.scale
    t_emit = t_stamp + (settings.conversion_time + n * READ_TIME_S) / clock.scale

    u = motion.strains(t_meas - clock.t_start)
    G, steps = node_poses(grid, u)
    base = world_base_pose(device, motion, t_meas - clock.t_start)
    B_mag, B_earth = _sensor_fields(device, grid, G, steps, base)
    B_true = B_mag + B_earth
    counts = settings.measure(B_true, rng)
    status = _status_bytes(device, faults, counts, rng)
    seg_rel = segment_poses(grid, G)

    lines = format_data_lines(seq, t_us, status, counts, protocol)
    state = _line_faults(lines, device, faults, rng, protocol)
    arrays = (k, seq, t_us, t_stamp, t_meas, t_emit, status, counts, B_true, B_earth, u, base)
    kept = [ln for ln, s in zip(lines, keep) if s]
    return SensorChunk(kept, *(a[keep] for a in (*arrays, seg_rel, state)))


def _stall(clock: BoardClock, faults: SerialFaults, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which sampling instants ``k`` are taken (a stall skips those inside it) and the
    seq of each (seq resumes after a stall without a gap)."""
    keep = np.ones(k.size, bool)
    n_skipped = np.zeros(k.size, np.int64)
    if faults.stall_at_s is not None:
        a = clock.first_sample_us + faults.stall_at_s * 1e6
        b = a + faults.stall_s * 1e6
        nominal = clock.nominal_us(k)
        keep = ~((nominal >= a) & (nominal < b))
        ka = int(np.ceil((a - clock.first_sample_us) * clock.rate_hz / 1e6))
        kb = int(np.ceil((b - clock.first_sample_us) * clock.rate_hz / 1e6))
        n_skipped = np.clip(k - ka, 0, max(kb - ka, 0))
    return keep, k - n_skipped


def _sensor_fields(
    device: SimDevice, grid: Grid, G: np.ndarray, steps: np.ndarray, base: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The magnet's field and the Earth's at each sensor, ``(S, N, 3)`` T each, in the
    sensors' frames."""
    S, n = base.shape[0], device.n_segments
    B_mag = np.empty((S, n, 3))
    B_earth = np.empty((S, n, 3))
    for i, lay in enumerate(device.layouts):
        g_rel = relative_pose(steps, grid.sensor[i], grid.magnet[i])
        B_mag[:, i] = field_from_relative_pose(lay, g_rel)
        R_ws = (
            base[:, :3, :3] @ G[:, grid.sensor[i], :3, :3] @ exp_so3(np.asarray(lay.sensor_rotvec))
        )
        B_earth[:, i] = earth_field_in_sensor(R_ws, np.asarray(device.earth_field))
    return B_mag, B_earth


def _status_bytes(
    device: SimDevice, faults: SerialFaults, counts: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Status ``(S, N)``: the board's OK value, the ERROR bit on clipping (if the device
    sets it) and at random (``faults.error_rate``)."""
    p = device.params
    status = np.full(counts.shape[:2], p.status_ok, dtype=np.int64)
    if p.error_bit_on_clip:
        status[np.any(device.settings.clipped(counts), axis=-1)] |= STATUS_ERROR
    if faults.error_rate > 0:
        status[rng.uniform(size=counts.shape[:2]) < faults.error_rate] |= STATUS_ERROR
    return status


def _line_faults(
    lines: list[bytes],
    device: SimDevice,
    faults: SerialFaults,
    rng: np.random.Generator,
    protocol: int,
) -> np.ndarray:
    """Damage ``lines`` in place: diagnostics instead of data, a byte changed, bytes
    lost; returns each line's state (``LINE_*``)."""
    state = np.full(len(lines), LINE_INTACT)
    r = rng.uniform(size=(3, len(lines)))
    for j in np.flatnonzero(r[0] < faults.diag_rate):
        addr = device.addresses[int(rng.integers(device.n_segments))]
        lines[j] = f"! i2c error addr=0x{addr:02X} nack\r\n".encode("ascii")
        state[j] = LINE_DIAGNOSTIC
    for j in np.flatnonzero((r[1] < faults.corrupt_rate) & (state == LINE_INTACT)):
        b = bytearray(lines[j])
        pos = int(rng.integers(1, len(b) - 2))
        new = b[pos] ^ int(rng.integers(1, 256))
        b[pos] = new if new not in (10, 13, 36) else 0x3F  # never a new line or '$'
        if b[pos] == lines[j][pos]:
            b[pos] = 0x7E
        lines[j] = bytes(b)
        state[j] = LINE_CORRUPT
    pattern = data_line_re(None, protocol)
    for j in np.flatnonzero((r[2] < faults.drop_rate) & (state == LINE_INTACT)):
        line = lines[j]
        for _ in range(8):  # skip the rare losses that the check cannot see
            m = int(rng.integers(1, 9))
            pos = int(rng.integers(0, len(line) - m + 1))
            cut = line[:pos] + line[pos + m :]
            if scan_data_line(cut.split(b"\r\n")[0], pattern)[0] != LINE_OK:
                break
        lines[j] = cut
        state[j] = LINE_DROPPED
    return state


def preamble(
    device: SimDevice, seed: int, faults: SerialFaults, protocol: int = PROTOCOL_VERSION
) -> bytes:
    """Bytes from the reset to the end of the banner: garbage (ending in CRLF) + banner
    (of protocol version ``protocol``)."""
    rng = np.random.default_rng([int(seed), 3])
    out = b""
    if faults.garbage_bytes > 0:
        n = int(rng.integers(max(1, faults.garbage_bytes // 2), faults.garbage_bytes + 1))
        # the tail of a line the board was printing before the reset, then bootloader noise
        tail = b"3,-1021,88*4F\r\n$5210,1045"[int(rng.integers(0, 20)) :][: n // 2]
        noise = rng.integers(0, 256, size=n - len(tail)).astype(np.uint8)
        noise[(noise == 10) | (noise == 13) | (noise == ord("#")) | (noise == ord("$"))] = 0xFF
        out = tail + bytes(noise) + b"\r\n"
    banner = Banner(
        addresses=device.addresses,
        settings=device.settings,
        rate=device.params.rate_hz,
        version=check_version(protocol, "protocol", InputError),
    )
    return out + banner.format().encode("ascii") + b"\r\n"
