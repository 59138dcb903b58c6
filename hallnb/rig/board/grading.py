"""The rows of a rig check (:func:`evaluate`): what a board sent at rest
(:class:`~hallnb.rig.board.check.BoardReading`) graded against its banner, the datasheet and
``manipulator.json``, one :class:`~hallnb.rig.board.check.CheckRow` per check, in the order
:mod:`hallnb.rig.board.check` lists. The thresholds are the module constants; each row's
``expected`` column states the one it used.
"""

from __future__ import annotations

import importlib
import re
from functools import partial

import numpy as np

from hallnb.kernels.manipulator import Manipulator
from hallnb.paper import TABLE1_RANGES
from hallnb.physics.mlx90393 import STATUS_ERROR, STATUS_RS, STATUS_SED
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.check import (
    _MAGNETICS,
    FAIL,
    PASS,
    WARN,
    BoardReading,
    CheckRow,
    RigCheck,
)

#: The board's rate against its banner's: PASS within 2 %, WARN within 10 %.
RATE_TOL = (0.02, 0.10)
#: Damaged lines and missing frames, as a fraction of the lines: WARN above 0, FAIL from 1 %.
LOSS_FAIL = 0.01
#: ``! i2c`` lines of a sensor, or frames with its ERROR bit, per frame: WARN above 0, FAIL
#: from 1 % (``! i2c`` from 10 %: a sensor that misses one read in ten no longer reads).
ERROR_FAIL, I2C_FAIL = 0.01, 0.10
#: Noise against the datasheet's: PASS up to 1.5 times, WARN up to 3 times.
NOISE_TOL = (1.5, 3.0)
#: Change of the field (the spread of its 0.25 s means) that says the rod moved (T).
STILL_T = 30e-6
#: The field at rest against the design: |B| ratio (PASS, WARN) and angle (deg).
FIELD_RATIO = ((0.7, 1.4), (0.5, 2.0))
FIELD_ANGLE = (20.0, 45.0)
#: The angle beyond which a measured field points against the design: a reversed magnet.
FLIPPED_ANGLE = 135.0
#: Below this |B| at rest no magnet stands out of the Earth's field (about 50 uT) (T).
EARTH_LEVEL_T = 100e-6
#: Allowance for the Earth's field in the headroom (T).
EARTH_MAX_T = 65e-6
#: Headroom: the largest field component over the strain range, as a fraction of the
#: range: PASS up to 0.8, WARN up to 1.
HEADROOM = (0.8, 1.0)
#: Strain samples per axis of the headroom grid over [-bound, bound]^3.
HEADROOM_GRID = 11
#: Frames that a per-sensor statistic needs.
MIN_FRAMES = 20

_ADDR_RE = re.compile(r"addr=0x([0-9A-Fa-f]{1,2})")


def evaluate(reading: BoardReading, manipulator: Manipulator | None = None) -> RigCheck:
    """The rows of a check of what a board sent (:func:`read_board`).

    Parameters
    ----------
    reading : BoardReading
        What the board sent.
    manipulator : Manipulator, optional
        The rig; without it the rows against the rig file are a WARN each.

    Returns
    -------
    RigCheck
    """
    b = reading.banner
    if b is None:
        none = CheckRow(
            "banner",
            None,
            FAIL,
            f"none in {reading.elapsed_s:.1f} s ({reading.counters.bytes} bytes, "
            f"{reading.counters.lines} lines)",
            "# hallnb-fw 2 sensors=...",
            f"{reading.error or 'no banner'}; check the port, the baud rate, that the "
            "hallnb-fw sketch is flashed (firmware/README.md)",
        )
        return RigCheck((none,), reading, manipulator)
    rows = _banner_rows(b, manipulator)
    rows += _stream_rows(reading, b)
    n = b.n_sensors
    good = _good_frames(reading)
    noise = np.full((n, 3), np.nan)
    B_rest = np.full((n, 3), np.nan)
    rows.append(_still_row(reading, b, good))
    for i in range(n):
        rows += _sensor_stream_rows(reading, b, i)
    for i in range(n):
        g = good[:, i]
        if g.sum() >= MIN_FRAMES:
            noise[i] = _noise(reading.B[g, i])
            B_rest[i] = np.median(reading.B[g, i], axis=0)
        rows.append(_noise_row(b, i, noise[i], int(g.sum())))
    placements = _placements(manipulator, n)
    rows += [_field_row(reading, b, i, good[:, i], B_rest[i], placements[i]) for i in range(n)]
    rows += [_headroom_row(b, i, manipulator, placements[i], B_rest[i]) for i in range(n)]
    return RigCheck(tuple(rows), reading, manipulator, B_rest, noise)


def _ut(v: float) -> str:
    return f"{v * 1e6:.1f} uT"


def _mt(v: float) -> str:
    return f"{v * 1e3:.2f} mT"


def _vec_mt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x * 1e3:.1f}" for x in v) + ") mT"


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %"


def _row(
    check: str, sensor: int | None, status: str, measured: str, expected: str, action: str
) -> CheckRow:
    """A row whose ``action`` is shown only when it does not pass."""
    return CheckRow(check, sensor, status, measured, expected, "" if status == PASS else action)


def _grade(x: float, tol: tuple[float, float]) -> str:
    return PASS if x <= tol[0] else WARN if x <= tol[1] else FAIL


# ------------------------------------------------------------------ the banner
def _banner_rows(b: Banner, man: Manipulator | None) -> list[CheckRow]:
    s = b.settings
    rows = [
        _row(
            "protocol",
            None,
            PASS if b.version == 2 else WARN,
            f"v{b.version}",
            "v2 (CRC-16 lines)",
            "flash the current sketch (firmware/README.md): v1's "
            "XOR-8 check misses reordered bytes",
        ),
        CheckRow(
            "settings",
            None,
            PASS,
            f"gain={s.gain} res={':'.join(map(str, s.res_xyz))} osr={s.osr} filt={s.filt} "
            f"hallconf=0x{s.hallconf:X} rate={b.rate:g} Hz",
            "legal at HALLCONF 0xC",
        ),
    ]
    if man is None:
        sensors = (
            WARN,
            f"{b.n_sensors}",
            "manipulator.json's",
            "no manipulator.json given: pass --manipulator to check the count, the field "
            "at rest and the headroom",
        )
    else:
        sensors = (
            PASS if man.n_segments == b.n_sensors else FAIL,
            f"{b.n_sensors} in the banner",
            f"{man.n_segments} (manipulator.json: one per segment)",
            "the board and the rig file disagree: fix ADDRS in the sketch, or "
            "lengths_m / sensor_s_m in manipulator.json",
        )
    addr = b.addresses
    valid = all(0x0C <= a <= 0x1B for a in addr)
    dup = sorted({f"0x{a:02X}" for a in addr if addr.count(a) > 1})
    rows += [
        _row("sensors", None, *sensors),
        _row(
            "addresses",
            None,
            FAIL if dup else PASS if valid else WARN,
            ",".join(f"0x{a:02X}" for a in addr),
            "distinct, 0x0C | A1<<1 | A0 (0x0C-0x1B)",
            f"{', '.join(dup)} twice: give each sensor its own A0/A1 levels"
            if dup
            else "not an MLX90393 address (0x0C-0x1B): check ADDRS in the sketch",
        ),
    ]
    return rows


# ------------------------------------------------------------------ the stream
def _stream_rows(rd: BoardReading, b: Banner) -> list[CheckRow]:
    c = rd.counters
    rows = []
    n = rd.n_frames
    if n == 0:
        rows.append(
            CheckRow(
                "frames",
                None,
                FAIL,
                f"0 in {rd.elapsed_s:.1f} s",
                f"about {b.rate * rd.seconds:.0f}",
                (rd.error or "the banner came but no data line")
                + ": the sketch stops after setup, or every line is damaged (baud rate?)",
            )
        )
    rows.append(_rate_row(rd, b))
    damaged = c.bad_checksum + c.malformed + c.wrong_sensor_count + c.bad_banner
    lines = max(c.lines, 1)
    frac = damaged / lines
    rows.append(
        _row(
            "damaged lines",
            None,
            PASS if damaged == 0 else FAIL if frac >= LOSS_FAIL else WARN,
            f"{damaged} of {c.lines} ({_pct(frac)}; {c.bad_checksum} bad check, "
            f"{c.malformed} malformed, {c.wrong_sensor_count} wrong count)",
            f"0 (FAIL from {_pct(LOSS_FAIL)})",
            "electrical noise, a loose cable or the wrong baud rate: check the USB cable "
            "and --baud",
        )
    )
    missing = c.seq_missing
    frac = missing / max(n + missing, 1)
    rows.append(
        _row(
            "missing frames",
            None,
            PASS if missing == 0 else FAIL if frac >= LOSS_FAIL else WARN,
            f"{missing} ({_pct(frac)}; {c.seq_gaps} gaps)",
            f"0 (FAIL from {_pct(LOSS_FAIL)})",
            "lines lost on the way (damaged, replaced by ! lines, or the host read too "
            "slowly): see the damaged-lines and i2c rows",
        )
    )
    rows.append(
        _row(
            "resets",
            None,
            PASS if c.resets == 0 else FAIL,
            f"{c.resets}",
            "0 after the first banner",
            "the board rebooted during the check: check the supply (brown-out) and the cable",
        )
    )
    gap = float(np.max(np.diff(rd.t_host))) if n > 1 else 0.0
    rows.append(
        _row(
            "stalls",
            None,
            PASS if rd.stalls == 0 else FAIL,
            f"{rd.stalls} (longest silence {gap:.2f} s)",
            "0",
            "the board stopped talking: the sketch blocked (an I2C hang? a sensor "
            "holding SDA low); power-cycle and check the bus",
        )
    )
    other = [d for d in rd.diagnostics if not _ADDR_RE.search(d)]
    if other:
        rows.append(
            CheckRow(
                "diagnostics",
                None,
                WARN,
                f"{len(other)}: {other[0][:60]!r}",
                "none",
                "the board reported a problem: read its ! lines (hallnb acquire keeps them)",
            )
        )
    return rows


def _rate_row(rd: BoardReading, b: Banner) -> CheckRow:
    seg = rd.segment == (rd.segment[-1] if rd.n_frames else 0)
    seq, t = rd.seq[seg], rd.t_us[seg]
    if seq.size < 3 or t[-1] <= t[0]:
        return CheckRow(
            "rate",
            None,
            FAIL,
            f"{rd.n_frames} frames",
            f"{b.rate:g} Hz (banner)",
            "too few frames to measure the rate: see the rows above",
        )
    # the median period: a stall (its own row) does not move it
    dseq = np.diff(seq)
    ok = dseq > 0
    rate = 1e6 / float(np.median(np.diff(t)[ok] / dseq[ok]))
    host_s = rd.t_host[-1] - rd.t_host[0]
    host = (rd.n_frames - 1) / host_s if host_s > 0 else float("nan")
    rel = abs(rate / b.rate - 1)
    status = _grade(rel, RATE_TOL)
    return _row(
        "rate",
        None,
        status,
        f"{rate:.1f} Hz on the board's clock ({host:.1f} Hz arriving)",
        f"{b.rate:g} Hz (banner), within {_pct(RATE_TOL[0])}",
        "the board cannot keep its rate: the conversion time (OSR, DIG_FILT), the line "
        "at this baud rate or a slow sensor take longer than a period (firmware/README.md, "
        "'The board's rate')",
    )


def _good_frames(rd: BoardReading) -> np.ndarray:
    """``(n, S)``: frames whose status has no ERROR bit, per sensor."""
    if rd.n_frames == 0:
        return np.zeros((0, rd.banner.n_sensors if rd.banner else 0), bool)
    return (rd.status & STATUS_ERROR) == 0


def _i2c_failed(rd: BoardReading, i: int) -> np.ndarray:
    """``(n,)``: frames in which sensor ``i`` did not answer (status exactly ERROR, counts
    0: how the firmware reports a failed transfer)."""
    return (rd.status[:, i] == STATUS_ERROR) & ~np.any(rd.counts[:, i], axis=-1)


def _sensor_stream_rows(rd: BoardReading, b: Banner, i: int) -> list[CheckRow]:
    addr = b.addresses[i]
    n = max(rd.n_frames, 1)
    named = sum(
        1 for d in rd.diagnostics if (m := _ADDR_RE.search(d)) and int(m.group(1), 16) == addr
    )
    n_failed = int(_i2c_failed(rd, i).sum()) if rd.n_frames else 0
    frac = max(named, n_failed) / n
    rows = [
        _row(
            "i2c",
            i + 1,
            PASS if frac == 0 else FAIL if frac >= I2C_FAIL else WARN,
            f"{named} '! i2c' lines for 0x{addr:02X}, {n_failed} frames with its I2C failure "
            f"(status 10, counts 0): {_pct(frac)} of frames",
            f"0 (FAIL from {_pct(I2C_FAIL)})",
            f"sensor {i + 1} (0x{addr:02X}) does not always answer: check its SDA/SCL, "
            "supply, pull-ups and address pins A0/A1",
        )
    ]
    if rd.n_frames == 0:
        return rows
    st = rd.status[:, i]
    failed = _i2c_failed(rd, i)
    dead = bool(np.all(failed))
    # the firmware reports a failed transfer as status 10 with zero counts: the i2c row's
    err = int(np.count_nonzero(((st & STATUS_ERROR) != 0) & ~failed)) if not dead else rd.n_frames
    rs = int(np.count_nonzero(st & STATUS_RS))
    sed = int(np.count_nonzero(st & STATUS_SED))
    frac = err / n
    status = PASS if err == 0 else FAIL if frac >= ERROR_FAIL else WARN
    if status == PASS and (rs or sed):
        status = WARN
    if dead:
        action = (
            f"sensor {i + 1} (0x{addr:02X}) never answers: ERROR and zero counts in every "
            "frame; check its wiring and address"
        )
    elif err:
        action = (
            "ERROR bits: a field out of range (see the field row), a read before the "
            "conversion ended, or a rejected command"
        )
    else:
        action = "RS: the sensor reset itself (supply dips); SED: a corrected memory bit error"
    common = np.bincount(st.astype(np.int64) & 0xFF, minlength=256).argmax()
    rows.append(
        _row(
            "status",
            i + 1,
            status,
            f"ERROR in {err} of {rd.n_frames} frames ({_pct(frac)}; I2C failures apart: "
            f"{int(failed.sum())}); RS {rs}, SED {sed}; mostly 0x{common:02X}",
            f"no ERROR (FAIL from {_pct(ERROR_FAIL)}), RS and SED clear",
            action,
        )
    )
    return rows


# ------------------------------------------------------------------ at rest
def _noise(B: np.ndarray) -> np.ndarray:
    """RMS noise per axis (T) from second differences: unbiased for white noise, blind to
    a slow (linear over three frames) drift of the field. ``B (n, 3)``."""
    d2 = B[2:] - 2 * B[1:-1] + B[:-2]
    return np.sqrt(np.mean(d2**2, axis=0) / 6.0)


def _noise_row(b: Banner, i: int, noise: np.ndarray, n_good: int) -> CheckRow:
    s = b.settings
    want = s.datasheet_noise_rms
    exp = (
        f"datasheet {', '.join(f'{x * 1e6:.1f}' for x in want)} uT "
        f"(gain {s.gain}, res {':'.join(map(str, s.res_xyz))}, osr {s.osr}, filt {s.filt}); "
        f"PASS to {NOISE_TOL[0]:g}x"
    )
    if n_good < MIN_FRAMES:
        return CheckRow(
            "noise",
            i + 1,
            WARN,
            f"{n_good} frames without ERROR",
            exp,
            f"too few good frames to measure (need {MIN_FRAMES}): see the status row",
        )
    ratio = float(np.max(noise / want))
    status = _grade(ratio, NOISE_TOL)
    action = (
        "noisier than the datasheet: the rod moving or vibrating, a magnet loose in its "
        "seat, a noisy supply or a motor/coil nearby; or raise OSR/DIG_FILT"
    )
    if status == PASS and not np.any(noise > 0):
        status = WARN
        action = (
            "no noise at all: the counts never change, which a real sensor does not do "
            "(a stuck sensor, or an emulated board fed noise-free fields)"
        )
    return _row(
        "noise",
        i + 1,
        status,
        "x, y, z " + ", ".join(f"{x * 1e6:.2f}" for x in noise) + f" uT ({ratio:.2f}x)",
        exp,
        action,
    )


def _still_row(rd: BoardReading, b: Banner, good: np.ndarray) -> CheckRow:
    """Whether the rod rested: the spread of the field's 0.25 s means over the check."""
    block = max(round(0.25 * b.rate), 1)
    moved = 0.0
    for i in range(b.n_sensors):
        B = rd.B[good[:, i], i]
        k = B.shape[0] // block
        if k < 2:
            continue
        means = B[: k * block].reshape(k, block, 3).mean(axis=1)
        moved = max(moved, float(np.max(np.ptp(means, axis=0))))
    status = PASS if moved <= STILL_T else WARN
    return _row(
        "at rest",
        None,
        status,
        f"field changed by up to {_ut(moved)} (0.25 s means)",
        f"at most {_ut(STILL_T)}: the rod still and straight",
        "the rod moved during the check: hold it straight and still, and run it again "
        "(the noise and field rows assume it rests)",
    )


def _placements(man: Manipulator | None, n: int) -> list:
    if man is None or man.magnet_layout is None or len(man.magnet_layout) != n:
        return [None] * n
    return list(man.magnet_layout)


def _field_row(
    rd: BoardReading,
    b: Banner,
    i: int,
    good: np.ndarray,
    B_rest: np.ndarray,
    placement: object,
) -> CheckRow:
    settings = b.settings
    row = partial(CheckRow, "field at rest", i + 1)
    if good.sum() < MIN_FRAMES:
        return row(
            WARN,
            f"{int(good.sum())} frames without ERROR",
            "the design's field",
            "too few good frames: see the status row",
        )
    sat = settings.clipped(rd.counts[good, i]).any(axis=-1).mean()
    mag = float(np.linalg.norm(B_rest))
    measured = f"|B| {_mt(mag)} {_vec_mt(B_rest)}"
    pred = None if placement is None else _field_model(placement, np.zeros(3))
    if pred is None:
        expected = "no magnet_layout in manipulator.json"
    else:
        expected = f"|B| {_mt(float(np.linalg.norm(pred)))} {_vec_mt(pred)} (design, q = 0)"
    if sat > 0:
        return row(
            FAIL,
            measured + f"; saturated in {_pct(sat)} of frames",
            expected,
            "saturated at rest: the magnet is too close (check its gap) or the gain too high "
            "(lower GAIN_SEL in the sketch)",
        )
    if mag < EARTH_LEVEL_T:
        return row(
            FAIL,
            measured,
            expected if pred is not None else f"above {_ut(EARTH_LEVEL_T)}",
            "no magnet field above the Earth's: the magnet is missing, or much too far from "
            "its sensor",
        )
    if pred is None:
        return row(
            WARN,
            measured,
            expected,
            "add magnet_layout to manipulator.json (docs/data.md) to check the field "
            "against the design",
        )
    pm = float(np.linalg.norm(pred))
    ratio = mag / pm
    angle = float(np.degrees(np.arccos(np.clip(B_rest @ pred / (mag * pm), -1.0, 1.0))))
    measured += f"; {ratio:.2f}x the design's, {angle:.0f} deg from it"
    expected += (
        f"; PASS within {FIELD_RATIO[0][0]:g}-{FIELD_RATIO[0][1]:g}x and {FIELD_ANGLE[0]:g} deg"
    )
    if angle >= FLIPPED_ANGLE:
        return row(
            FAIL,
            measured,
            expected,
            f"the field points against the design: sensor {i + 1}'s magnet is flipped (glued "
            "in upside down), or the sensor is mounted the wrong way round",
        )
    lo, hi = FIELD_RATIO
    if lo[0] <= ratio <= lo[1] and angle <= FIELD_ANGLE[0]:
        return row(PASS, measured, expected)
    bad = not (hi[0] <= ratio <= hi[1]) or angle > FIELD_ANGLE[1]
    if ratio < 1:
        why = "weaker than designed: the magnet further from the sensor, weaker, or offset"
    else:
        why = "stronger than designed: the magnet closer to the sensor, or stronger"
    if angle > FIELD_ANGLE[0]:
        why += "; turned away from the design: check its tilt and the sensor's mounting"
    return row(FAIL if bad else WARN, measured, expected, why)


def _strain_bound(man: Manipulator | None) -> tuple[float, str]:
    if man is not None and man.max_strain is not None:
        return float(man.max_strain), "max_strain_rad_per_m"
    return float(TABLE1_RANGES["strain"][1]), "Table I"


def _headroom_row(
    b: Banner, i: int, man: Manipulator | None, placement: object, B_rest: np.ndarray
) -> CheckRow:
    full = b.settings.full_scale
    rng = f"range {', '.join(f'{x * 1e3:.0f}' for x in full)} mT (gain {b.settings.gain})"
    if placement is None:
        return CheckRow(
            "headroom",
            i + 1,
            WARN,
            "unknown",
            rng,
            "add magnet_layout to manipulator.json (docs/data.md) to check the field over "
            "the strain range against the sensor's range",
        )
    bound, source = _strain_bound(man)
    g = np.linspace(-bound, bound, HEADROOM_GRID)
    q = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    Bq = _field_model(placement, q)
    scale, note = 1.0, ""
    pred0 = _field_model(placement, np.zeros(3))
    if np.all(np.isfinite(B_rest)):
        r = float(np.linalg.norm(B_rest) / np.linalg.norm(pred0))
        if 1.0 < r <= FIELD_RATIO[1][1]:
            scale, note = r, f", scaled by the {r:.2f}x measured at rest"
    peak = scale * np.max(np.abs(Bq), axis=0) + EARTH_MAX_T
    frac = float(np.max(peak / full))
    status = _grade(frac, HEADROOM)
    return _row(
        "headroom",
        i + 1,
        status,
        f"peak {', '.join(f'{x * 1e3:.1f}' for x in peak)} mT over +-{bound:g} rad/m "
        f"({source}){note}; {_pct(frac)} of the range",
        rng + f"; PASS to {_pct(HEADROOM[0])}",
        "the field will clip when the rod bends: lower GAIN_SEL, widen the gap, or "
        "bound the strains (max_strain_rad_per_m)",
    )


def _field_model(placement: object, q: np.ndarray) -> np.ndarray:
    """The design's magnet field at the sensor (T) for strains ``q (..., 3)``."""
    m = importlib.import_module(_MAGNETICS)
    return m.field_at_sensor(m.layout_from_placement(placement), q)
