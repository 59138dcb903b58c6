"""Simulate one take: the serial stream, the mocap frames and the truth."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.rod import strain_from_relative_pose
from hallnb.rig.board.checksums import PROTOCOL_VERSION, check_version
from hallnb.rig.sim.device import DeviceParams, SimDevice, check_seed
from hallnb.rig.sim.kinematics import Grid, make_grid, node_poses, segment_poses, strain_field
from hallnb.rig.sim.programs import Motion, make_motion
from hallnb.rig.sim.serialstream import (
    CHUNK,
    BoardClock,
    SensorChunk,
    SerialFaults,
    preamble,
    sensor_chunk,
    world_base_pose,
)

#: Mocap frames per computation block.
MOCAP_BLOCK = 10_000
#: Shortest take :func:`simulate_take` writes (s): 100 mocap frames, 90 sensor lines.
MIN_TAKE_S = 1.0
#: Longest take :func:`simulate_take` writes (s): an hour, 2.4 times the paper's longest
#: (1500 s); the whole take is held in memory (about 0.6 MB per second of a three-segment
#: take, 2 GB for an hour; docs/simulator.md).
MAX_TAKE_S = 3600.0
#: Strain-field samples per segment kept in the truth (at x = 1/8, 3/8, 5/8, 7/8).
FIELD_SAMPLES = 4
TAKE_FORMAT = "hallnb-sim-take 1"


@dataclass
class SimTake:
    """One simulated take. Write it with :func:`hallnb.rig.sim.write_take`.

    Attributes
    ----------
    serial : bytes
        The port's bytes from opening it: garbage, banner, protocol v1 lines.
    motive_header : str
        Rows 1-7 of the Motive CSV, CRLF included.
    motive_data : (F, C) float array
        The CSV's frames (NaN where Motive leaves a cell blank); units as written (mm).
    motive_columns : list of (type, name, id, quantity, axis)
        One entry per column after Frame and Time.
    truth : dict of arrays
        See docs/simulator.md (and :func:`hallnb.rig.sim.read_truth`).
    meta : dict
        What ``take.json`` holds.
    """

    device: SimDevice
    program: str
    seconds: float
    seed: int
    faults: SerialFaults
    motion: Motion
    clock: BoardClock
    serial: bytes
    motive_header: str
    motive_data: np.ndarray
    motive_columns: list
    truth: dict = field(repr=False)
    meta: dict = field(default_factory=dict)

    @property
    def counts(self) -> np.ndarray:
        """Reported counts of every sample taken ``(S, N, 3)`` (whether or not its line
        reached the port intact)."""
        return self.truth["sensor_counts"]

    @property
    def tesla(self) -> np.ndarray:
        """The reported counts in tesla ``(S, N, 3)`` (the banner's gain and res), what a
        driver should give back for every intact line."""
        return self.device.settings.counts_to_tesla(self.counts)

    @property
    def intact(self) -> np.ndarray:
        """``(S,)`` True where the sample's line reached the port unharmed."""
        return self.truth["sensor_line_state"] == 0

    @property
    def seq(self) -> np.ndarray:
        return self.truth["sensor_seq"]

    @property
    def t_us(self) -> np.ndarray:
        """micros() stamps as printed (uint32, wrapped)."""
        return self.truth["sensor_t_us"] % (1 << 32)


def board_clock(device: SimDevice, seed: int) -> BoardClock:
    """The board session of a take: when the port opens (mocap clock) and the board's clock.

    The take's first mocap frame is ``first_frame(device, seed)``, at mocap time
    ``t_start = first_frame / mocap_rate_hz``; the port opens ``open_before_s`` earlier."""
    rng = np.random.default_rng([int(seed), 4])
    p = device.params
    before = float(rng.uniform(*p.open_before_s))
    t_start = first_frame(device, seed) / p.mocap_rate_hz
    return BoardClock(
        t_open=t_start - before,
        drift_ppm=device.clock_drift_ppm,
        micros_at_start=int(p.micros_at_start),
        boot_delay_s=p.boot_delay_s,
        setup_s=p.setup_s,
        rate_hz=p.rate_hz,
        t_start=t_start,
    )


def first_frame(device: SimDevice, seed: int) -> int:
    """Frame number of a take's first exported mocap frame (uniform in
    ``DeviceParams.mocap_first_frame``, from the take seed): a Motive export starts
    wherever the exported range of the take starts."""
    lo, hi = device.params.mocap_first_frame
    return int(np.random.default_rng([int(seed), 5]).integers(int(lo), int(hi)))


def _field_s(device: SimDevice) -> np.ndarray:
    starts = device.manipulator.rod.segment_starts
    x = (np.arange(FIELD_SAMPLES) + 0.5) / FIELD_SAMPLES
    return (starts[:, None] + np.outer(device.manipulator.lengths, x)).ravel()


def _pcas(seg_rel: np.ndarray, lengths: tuple[float, ...]) -> np.ndarray:
    """eq. (6) on the true end-to-end pose of every segment: ``(T, N, 3)``."""
    return np.stack(
        [strain_from_relative_pose(seg_rel[:, i], L) for i, L in enumerate(lengths)], axis=1
    )


def _guid(*parts: object) -> str:
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest().upper()


def _gaps(rng: np.random.Generator, n_frames: int, rate_hz: float, fps: float, p) -> np.ndarray:
    """Boolean mask (F,) of occluded frames: Poisson gaps with log-normal lengths."""
    mask = np.zeros(n_frames, bool)
    n = rng.poisson(rate_hz * n_frames / fps)
    starts = rng.integers(0, max(n_frames, 1), size=n)
    lengths = np.minimum(
        rng.lognormal(np.log(p.occlusion_median_s), 0.8, size=n), p.occlusion_max_s
    )
    for a, L in zip(starts, np.maximum(1, np.rint(lengths * fps)).astype(int)):
        mask[a : a + L] = True
    return mask


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()  # x, y, z, w
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    return q.reshape(*R.shape[:-2], 4)


def _mocap(
    device: SimDevice,
    motion: Motion,
    grid: Grid,
    seed: int,
    progress,
    frame0: int,
):
    """The Motive export of a take and its truth.

    Parameters
    ----------
    device : SimDevice
        The rig.
    motion : Motion
        The take's motion.
    grid : Grid
        The rod's integration grid (:func:`make_grid`).
    seed : int
        Take seed (the mocap noise and occlusions).
    progress : callable
        ``progress(iterable, desc)``: wraps the loop over blocks of frames.
    frame0 : int
        Frame number of the first frame.

    Returns
    -------
    data : (F, C) float array
        Frame, Time (s), then per rigid body quaternion (x, y, z, w), position (mm) and
        mean marker error (mm), then per marker position (mm); NaN where occluded.
    columns : list of (type, name, id, quantity, axis)
        One entry per column after Frame and Time.
    truth : dict of arrays
        The ``mocap_*`` entries of the truth file.
    """
    p = device.params
    markers = device.manipulator.markers
    fps = p.mocap_rate_hz
    F = round(motion.duration * fps)  # the take's frames
    rng = np.random.default_rng([int(seed), 2])
    M = 0 if markers is None else len(markers)
    marker_sigma = rng.uniform(*p.marker_noise_range, size=M)
    bodies = _rigid_bodies(device)
    body_gaps = [_gaps(rng, F, p.body_occlusion_rate_hz, fps, p) for _ in bodies]
    marker_gaps = [_gaps(rng, F, p.marker_occlusion_rate_hz, fps, p) for _ in range(M)]
    field_s = _field_s(device)
    t_all = np.arange(F) / fps  # the motion's time
    n = device.n_segments
    tr: dict[str, np.ndarray] = {  # the mocap truth, filled block by block
        "mocap_t": (frame0 + np.arange(F)) / fps,  # Motive's clock
        "mocap_u": np.empty((F, n, 3)),
        "mocap_pcas": np.empty((F, n, 3)),
        "mocap_field": np.empty((F, field_s.size, 3), np.float32),
        "mocap_base_pose": np.empty((F, 4, 4)),
        "mocap_tip_pose": np.empty((F, 4, 4)),
        "mocap_markers": np.empty((F, M, 3)),
    }
    data = np.empty((F, 2 + 8 * len(bodies) + 3 * M))
    data[:, 0] = frame0 + np.arange(F)
    data[:, 1] = tr["mocap_t"]
    for a in progress(range(0, F, MOCAP_BLOCK), "mocap"):
        t = t_all[a : a + MOCAP_BLOCK]
        sl = slice(a, a + t.size)
        base, tip, G = _mocap_block_truth(device, motion, grid, t, field_s, tr, sl)
        body_true = [base @ device.base_body_offset, tip @ device.tip_body_offset]
        col = _write_bodies(p, rng, bodies, body_true, data, sl)
        if M:
            _write_markers(device, grid, rng, base, G, marker_sigma, tr, data, sl, col)
    _blank_occlusions(data, body_gaps, marker_gaps)
    tr["mocap_marker_noise"] = marker_sigma
    tr["mocap_field_s"] = field_s
    return data, _motive_columns(device, bodies), tr


def _rigid_bodies(device: SimDevice) -> list[tuple[str, float]]:
    """The Motive rigid bodies of the rig: (name, radius (m)), Base first, then the Tip."""
    p = device.params
    bodies = [("Base", p.base_body_radius)]
    if device.manipulator.tip_body is not None:
        bodies.append((device.manipulator.tip_body, p.tip_body_radius))
    return bodies


def _mocap_block_truth(
    device: SimDevice,
    motion: Motion,
    grid: Grid,
    t: np.ndarray,
    field_s: np.ndarray,
    tr: dict[str, np.ndarray],
    sl: slice,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The true rod at frames ``sl`` (times ``t``) into ``tr``; base, tip and node poses."""
    u = motion.strains(t)
    G, _ = node_poses(grid, u)
    base = world_base_pose(device, motion, t)
    tip = base @ G[:, grid.seg_end[-1]]
    tr["mocap_u"][sl] = u
    tr["mocap_pcas"][sl] = _pcas(segment_poses(grid, G), device.manipulator.lengths)
    tr["mocap_field"][sl] = strain_field(device, u, field_s)
    tr["mocap_base_pose"][sl] = base
    tr["mocap_tip_pose"][sl] = tip
    return base, tip, G


def _write_bodies(
    p: DeviceParams,
    rng: np.random.Generator,
    bodies: list[tuple[str, float]],
    body_true: list[np.ndarray],
    data: np.ndarray,
    sl: slice,
) -> int:
    """The bodies' noisy poses and marker errors into ``data[sl]``; the next free column."""
    sig_pos = p.body_marker_noise / np.sqrt(p.body_n_markers)
    T = body_true[0].shape[0]
    col = 2
    for b, (_, radius) in enumerate(bodies):
        g = body_true[b]
        R = exp_so3(rng.normal(size=(T, 3)) * sig_pos / radius) @ g[:, :3, :3]
        pos = g[:, :3, 3] + rng.normal(size=(T, 3)) * sig_pos
        mme = np.abs(p.body_marker_noise * (1.6 + 0.3 * rng.normal(size=T)))
        data[sl, col : col + 4] = _quat_xyzw(R)
        data[sl, col + 4 : col + 7] = pos * 1e3
        data[sl, col + 7] = mme * 1e3
        col += 8
    return col


def _write_markers(
    device: SimDevice,
    grid: Grid,
    rng: np.random.Generator,
    base: np.ndarray,
    G: np.ndarray,
    marker_sigma: np.ndarray,
    tr: dict[str, np.ndarray],
    data: np.ndarray,
    sl: slice,
    col: int,
) -> None:
    """The markers' true positions into ``tr`` and noisy ones (mm) into ``data[sl, col:]``."""
    T = base.shape[0]
    M = marker_sigma.size
    gm = base[:, None] @ G[:, grid.markers]
    markers = device.manipulator.markers
    if markers is None:
        raise InputError("simulate_take: the device's manipulator has no markers")
    p_local = markers.p_array
    pw = np.einsum("tmij,mj->tmi", gm[..., :3, :3], p_local) + gm[..., :3, 3]
    tr["mocap_markers"][sl] = pw
    noisy = pw + rng.normal(size=pw.shape) * marker_sigma[:, None]
    data[sl, col:] = noisy.reshape(T, 3 * M) * 1e3


def _blank_occlusions(
    data: np.ndarray, body_gaps: list[np.ndarray], marker_gaps: list[np.ndarray]
) -> None:
    """Blank (NaN) the cells of occluded bodies and markers, as Motive leaves them."""
    col = 2
    for gaps in body_gaps:
        data[gaps, col : col + 8] = np.nan
        col += 8
    for m, gaps in enumerate(marker_gaps):
        data[gaps, col + 3 * m : col + 3 * m + 3] = np.nan


def _motive_columns(device: SimDevice, bodies: list[tuple[str, float]]) -> list[tuple]:
    """The (type, name, id, quantity, axis) of every column after Frame and Time."""
    markers = device.manipulator.markers
    columns = []
    for name, _ in bodies:
        gid = _guid(device.device_seed, "rigid body", name)
        for axis in "XYZW":
            columns.append(("Rigid Body", name, gid, "Rotation", axis))
        for axis in "XYZ":
            columns.append(("Rigid Body", name, gid, "Position", axis))
        columns.append(("Rigid Body", name, gid, "Mean Marker Error", ""))
    for mname in [] if markers is None else markers.names:
        mid = _guid(device.device_seed, "marker", mname)
        for axis in "XYZ":
            columns.append(("Marker", mname, mid, "Position", axis))
    return columns


def motive_header(
    columns: list, n_frames: int, fps: float, take_name: str, seed: int, first_frame: int = 0
) -> str:
    """Rows 1-7 of a Motive 1.23 CSV export (CRLF line endings) of frames
    ``first_frame .. first_frame + n_frames - 1`` of the take."""
    minute = int(seed) % 600
    start = f"2025-05-12 {(minute // 60) % 12 + 1:02d}.{minute % 60:02d}.00.000 AM"
    row1 = [
        "Format Version", "1.23", "Take Name", take_name, "Take Notes", "",
        "Capture Frame Rate", f"{fps:.6f}", "Export Frame Rate", f"{fps:.6f}",
        "Capture Start Time", start, "Total Frames in Take", str(first_frame + n_frames),
        "Total Exported Frames", str(n_frames), "Rotation Type", "Quaternion",
        "Length Units", "Millimeters", "Coordinate Space", "Global",
    ]  # fmt: skip
    rows = [
        ",".join(row1),
        "",
        ",Type," + ",".join(c[0] for c in columns),
        ",Name," + ",".join(c[1] for c in columns),
        ",ID," + ",".join(f'"{c[2]}"' for c in columns),
        ",," + ",".join(c[3] for c in columns),
        "Frame,Time (Seconds)," + ",".join(c[4] for c in columns),
    ]
    return "\r\n".join(rows) + "\r\n"


def _concat(chunks: list[SensorChunk], n_keep: int) -> dict[str, np.ndarray]:
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(c, name) for c in chunks])[:n_keep]

    names = ("k", "seq", "t_us", "t_stamp", "t_meas", "status", "counts", "B_true", "B_earth")
    return {f"sensor_{k}": cat(k) for k in (*names, "u", "base_pose", "seg_rel", "line_state")}


def _no_progress(it, desc):
    return it


def _tqdm_progress(it, desc):
    from hallnb.progress import progress as tqdm

    return tqdm(it, desc=desc, unit="block", leave=False)


def _sensor_stream(
    device: SimDevice,
    motion: Motion,
    grid: Grid,
    clock: BoardClock,
    seed: int,
    faults: SerialFaults,
    protocol: int,
    prog,
) -> tuple[bytes, dict, int]:
    """The board's side of a take: the ``serial.log`` bytes, the sensor truth and the
    number of samples, through the end of the motion plus the serial tail."""
    T = motion.duration
    n_samples = clock.n_samples_until(clock.t_start + T + device.params.serial_tail_s)
    chunks = [
        sensor_chunk(device, motion, grid, clock, seed, faults, c, protocol)
        for c in prog(range(-(-n_samples // CHUNK)), "sensor")
    ]
    lines = [ln for c in chunks for ln, k in zip(c.lines, c.k) if k < n_samples]
    serial = preamble(device, seed, faults, protocol) + b"".join(lines)
    n_keep = sum(int(np.sum(c.k < n_samples)) for c in chunks)
    truth = _concat(chunks, n_keep)
    truth["sensor_pcas"] = _pcas(truth.pop("sensor_seg_rel"), device.manipulator.lengths)
    field_s = _field_s(device)
    truth["sensor_field"] = strain_field(device, truth["sensor_u"], field_s).astype(np.float32)
    truth["sensor_counts"] = truth["sensor_counts"].astype(np.int32)
    truth["sensor_status"] = truth["sensor_status"].astype(np.uint8)
    truth["sensor_line_state"] = truth["sensor_line_state"].astype(np.uint8)
    return serial, truth, n_keep


def _device_truth(device: SimDevice, clock: BoardClock) -> dict:
    """The device's fabrication, clamp and clock, as truth entries."""
    fab = device.fabrication_dict()
    out: dict[str, object] = {f"fab_{k}": v for k, v in fab.items()}
    out.update(
        {
            "clock_offset_us": np.float64(clock.offset_us),
            "clock_drift_ppm": np.float64(clock.drift_ppm),
            "clock_t_open": np.float64(clock.t_open),
            "clock_t_sketch": np.float64(clock.t_sketch),
            "micros_at_start": np.int64(clock.micros_at_start),
            "profile": device.profile,
            "R_clamp": device.R_clamp,
            "p_clamp": device.p_clamp,
            "base_body_offset": device.base_body_offset,
            "tip_body_offset": device.tip_body_offset,
            "segment_lengths": np.asarray(device.manipulator.lengths),
        }
    )
    return out


def simulate_take(
    device: SimDevice,
    program: str,
    seconds: float | None = None,
    seed: int = 0,
    faults: SerialFaults | None = None,
    *,
    protocol: int = PROTOCOL_VERSION,
    progress: bool = False,
) -> SimTake:
    """Simulate one take of ``program`` on ``device``.

    Parameters
    ----------
    device : SimDevice
        From :func:`make_device`.
    program : str
        ``train`` or a test program (:data:`hallnb.rig.sim.PROGRAMS`).
    seconds : float or None
        Mocap take length (s); None: the program's natural length.
    seed : int
        Take seed: motion, noise, occlusions, faults, when the port opens.
    faults : SerialFaults or None
        None: the default (a little garbage before the banner).
    protocol : int
        Serial protocol version of ``serial.log``: 2 (CRC-16, the default) or 1 (XOR-8,
        as old takes).
    progress : bool
        Show tqdm progress bars.

    Returns
    -------
    SimTake
        The take: serial bytes, Motive CSV, truth and what ``take.json`` holds.
    """
    if not isinstance(device, SimDevice):
        raise InputError(f"device: expected a SimDevice (make_device), got {type(device).__name__}")
    seed = check_seed(seed, "seed")
    faults = SerialFaults() if faults is None else faults
    protocol = check_version(protocol, "protocol", InputError)
    prog = _tqdm_progress if progress else _no_progress
    motion = make_motion(program, device.n_segments, seconds, np.random.default_rng([int(seed), 1]))
    if not MIN_TAKE_S <= motion.duration <= MAX_TAKE_S:
        raise InputError(
            f"seconds: expected a take of {MIN_TAKE_S:g} to {MAX_TAKE_S:g} s, "
            f"got {motion.duration:g}"
        )
    grid = make_grid(device)
    clock = board_clock(device, seed)
    serial, truth, n_keep = _sensor_stream(
        device, motion, grid, clock, seed, faults, protocol, prog
    )
    frame0 = first_frame(device, seed)
    data, columns, mtruth = _mocap(device, motion, grid, seed, prog, frame0)
    truth.update(mtruth)
    truth["mocap_csv_values"] = data
    truth["mocap_csv_columns"] = np.array(["|".join(c) for c in columns])
    truth.update(_device_truth(device, clock))
    take_name = f"sim-{program}-seed{seed}-device{device.device_seed}"
    header = motive_header(
        columns, data.shape[0], device.params.mocap_rate_hz, take_name, seed, frame0
    )
    states = np.bincount(truth["sensor_line_state"], minlength=4)
    meta = {
        "format": TAKE_FORMAT,
        "source": "hallnb simulator",
        "name": take_name,
        "program": program,
        "seconds": motion.duration,
        "seed": int(seed),
        "device_seed": device.device_seed,
        "segments": device.n_segments,
        "faults": faults.as_dict(),
        "protocol": protocol,
        "sensor_rate_hz": device.params.rate_hz,
        "mocap_rate_hz": device.params.mocap_rate_hz,
        "sensor_samples": int(n_keep),
        "sensor_lines_intact": int(states[0]),
        "sensor_lines_corrupt": int(states[1]),
        "sensor_lines_dropped_bytes": int(states[2]),
        "sensor_diagnostics": int(states[3]),
        "mocap_frames": int(data.shape[0]),
        "mocap_first_frame": frame0,
        "clock": {
            "offset_us": clock.offset_us,
            "drift_ppm": clock.drift_ppm,
            "t_open_s": clock.t_open,
            "relation": "micros_unwrapped = offset_us + (1 + drift_ppm * 1e-6) * 1e6 * t_mocap",
        },
        "rod_direction": device.params.rod_direction,
    }
    truth["meta_json"] = np.array(json.dumps(meta))
    return SimTake(
        device=device,
        program=program,
        seconds=motion.duration,
        seed=int(seed),
        faults=faults,
        motion=motion,
        clock=clock,
        serial=serial,
        motive_header=header,
        motive_data=data,
        motive_columns=columns,
        truth=truth,
        meta=meta,
    )
