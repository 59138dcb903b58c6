"""The real sketch (firmware/hallnb_fw/hallnb_fw.ino, built with avr-gcc by firmware/Makefile)
run on an emulated ATmega328P (simavr) against register-level MLX90393 models, read through
``hallemu://`` by hallnb's driver and reader.

These tests need Debian's gcc-avr, avr-libc, arduino-core-avr, simavr, libsimavr-dev,
libelf-dev and make (.ci/run installs them); where one is missing they fail, saying which.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import serial

from hallnb import InputError
from hallnb.physics.mlx90393 import STATUS_ERROR, MLX90393Settings
from hallnb.rig.board import register_url_handlers
from hallnb.rig.board.driver import Disconnected, Driver
from hallnb.rig.board.protocol_hallemu import (
    F_CPU,
    parse_url,
    read_log,
    simulated_fields,
    write_fields,
)
from hallnb.rig.board.reader import BannerEvent, Diagnostic, Frame

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware"
ADDRS = (0x0C, 0x0D, 0x0E)
#: The sketch's fast setting (firmware/README.md, "The board's rate").
FAST_DEFS = "-DHALLNB_RATE_HZ=300 -DHALLNB_BAUD=1000000 -DHALLNB_OVERLAP=1"
TOOLS = ("make", "avr-gcc", "avr-g++", "avr-gcc-ar", "avr-objcopy", "cc")
HEADERS = (
    Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h"),
    Path("/usr/share/arduino/hardware/arduino/avr/libraries/Wire/src/Wire.h"),
    Path("/usr/include/simavr/sim_avr.h"),
    Path("/usr/include/libelf.h"),
)


def make(*args: str) -> None:
    out = subprocess.run(
        ["make", "-s", "-C", str(FW), *args], capture_output=True, text=True, timeout=300
    )
    if out.returncode:
        pytest.fail(f"make {' '.join(args)} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}")


@pytest.fixture(scope="module")
def build() -> dict[str, Path]:
    """Build the sketch (default and fast), the checks sketch and the emulator."""
    missing = [t for t in TOOLS if shutil.which(t) is None]
    missing += [str(h) for h in HEADERS if not h.is_file()]
    if missing:
        pytest.fail(
            "the emulated board needs the Debian packages gcc-avr avr-libc arduino-core-avr "
            "simavr libsimavr-dev libelf-dev make (see .ci/run); missing: " + ", ".join(missing)
        )
    make("all", "emulator")
    make("BUILD=build/fast", f"DEFS={FAST_DEFS}")
    make("SKETCH=emulator/checks/checks.ino", "BUILD=build/checks")
    b = FW / "build"
    return {
        "elf": b / "hallnb_fw.elf",
        "fast": b / "fast" / "hallnb_fw.elf",
        "checks": b / "checks" / "checks.elf",
        "emu": b / "hallemu",
    }


@pytest.fixture(scope="module")
def sim_fields(tmp_path_factory) -> tuple[Path, np.ndarray, np.ndarray]:
    """12 s of the simulator's true fields (3 segments, train program), as a field file."""
    t, B = simulated_fields(12.0, segments=3, seed=0, device_seed=0)
    path = write_fields(tmp_path_factory.mktemp("emu") / "fields.txt", t, B)
    return path, t, B


def url(elf: Path, log: Path, **opts: object) -> str:
    q = "&".join(f"{k}={v}" for k, v in opts.items())
    return f"hallemu://?elf={elf}&log={log}&speed=0&{q}"


def acquire(port: str) -> tuple[Driver, list]:
    """Read the board through the driver until the emulator ends (a Disconnected)."""
    drv = Driver(port, banner_timeout=20.0, stall_timeout=20.0, reset=False)
    drv.open()
    events = list(drv.events(120.0))
    drv.close()
    assert isinstance(events[-1], Disconnected), events[-1:]
    return drv, events


def field_at(t_s: np.ndarray, B: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The field file's zero-order hold: the last row at or before ``t``."""
    i = np.clip(np.searchsorted(t_s, t, side="right") - 1, 0, len(t_s) - 1)
    return B[i]


def test_round_trip_counts_equal_the_models(build, sim_fields, tmp_path):
    """Simulator fields -> sensor models -> the sketch over I2C -> UART -> driver: a 10 s
    three-sensor take (emulated time; about 5 s here) arrives whole, and each count is the
    one the model produced, which is hallnb's quantisation of the field at the SM."""
    path, t_s, B = sim_fields
    log_path = tmp_path / "emu.log"
    drv, events = acquire(url(build["elf"], log_path, fields=path, seconds=10))
    log = read_log(log_path)
    frames = [e for e in events if isinstance(e, Frame)]
    banner = next(e for e in events if isinstance(e, BannerEvent)).banner

    assert log.end["violations"] == 0, log.violations
    assert banner.addresses == ADDRS and banner.rate == 90
    assert banner.settings == MLX90393Settings()
    c = drv.counters
    assert c.dropped_lines == 0 and c.garbage_bytes == 0 and c.malformed == 0
    assert c.seq_gaps == 0 and c.diagnostics == 0
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert len(frames) >= 895  # 90 Hz for 10 s, less the start-up
    for i, a in enumerate(ADDRS):
        n_rm = len(log.rm_t[a])
        # the last RM's line may be cut at the 10 s limit: never more than that one
        assert n_rm - len(frames) in (0, 1), (a, n_rm, len(frames))
        got = np.array([f.counts[i] for f in frames])
        np.testing.assert_array_equal(got, log.rm_counts[a][: len(frames)])
        status = [f.status[i] for f in frames]
        np.testing.assert_array_equal(status, log.rm_status[a][: len(frames)])
        want = banner.settings.tesla_to_counts(field_at(t_s, B[:, i], log.rm_sm_t[a]))
        np.testing.assert_array_equal(got, want[: len(frames)])
        # the frame's field really changes during the take: not a constant
        assert np.ptp(got, axis=0).min() > 10
    n_err = [int(np.sum(log.rm_status[a][: len(frames)] & STATUS_ERROR > 0)) for a in ADDRS]
    assert c.error_bits == n_err
    # micros() of the frames: 90 Hz on the emulated crystal
    t_us = np.array([f.t_us for f in frames])
    assert np.median(np.diff(t_us)) == pytest.approx(1e6 / 90, abs=8)


def test_faults_come_out_as_diagnostics_and_status_bits(build, sim_fields, tmp_path):
    """A NACK (three in a row), a device that stops answering, and ERROR status bits from
    the sensor: the sketch's ``! i2c`` lines and ERROR statuses, counted by the driver."""
    path, _, _ = sim_fields
    log_path = tmp_path / "emu.log"
    faults = "0x0D:nack:1000:3,0x0E:dead:4000,0x0C:error:2000:5"
    drv, events = acquire(url(build["elf"], log_path, fields=path, seconds=5, faults=faults))
    log = read_log(log_path)
    frames = [e for e in events if isinstance(e, Frame)]
    diags = [e.text for e in events if isinstance(e, Diagnostic)]

    n_d, n_e = len(log.nack[0x0D]), len(log.nack[0x0E])
    assert n_d == 3
    assert n_e == pytest.approx(90, abs=2)  # one per frame from 4 s on
    # simavr's TWI reports a NACKed address as Wire error 3 (hardware: 2), docs in README
    assert diags.count("i2c addr=0x0D op=SM err=3") == n_d
    assert diags.count("i2c addr=0x0E op=SM err=3") == n_e
    c = drv.counters
    assert c.diagnostics == len(diags) == n_d + n_e
    # every frame from the first unanswered SM on has 0x0E's ERROR; the last NACK's line
    # may be cut at the 5 s limit
    t_frame = np.array([f.t_us for f in frames]) / 1e6
    dead = np.arange(len(frames)) >= np.searchsorted(t_frame, log.nack[0x0E][0]) - 1
    assert np.all(np.array([f.status[2] for f in frames])[dead] == STATUS_ERROR)
    assert c.error_bits == [5, n_d, int(dead.sum())]
    assert int(dead.sum()) in (n_e - 1, n_e)
    assert c.seq_gaps == 0 and c.dropped_lines == 0  # the line is still sent
    st = np.array([f.status for f in frames])
    counts = np.array([f.counts for f in frames])
    assert np.all(counts[st[:, 1] == STATUS_ERROR, 1] == 0)
    assert np.all(counts[st[:, 2] == STATUS_ERROR, 2] == 0)
    assert int(np.sum(log.rm_status[0x0C] & STATUS_ERROR > 0)) == 5
    assert log.end["violations"] == 0


CHECK_ERRORS = {
    "rt": False,
    "sm_unconfigured": True,
    "wr_osr0_filt1": True,
    "wr_hallconf0": True,
    "wr_legal": False,
    "rm_without_sm": True,
    "sm": False,
    "rm_too_early": True,
    "sm_again_in_sm_mode": True,
    "rm_after_wait": False,
    "sm2": False,
    "rm_ok": False,
    "sb": False,
    "rm_burst_too_early": True,
    "sm_in_burst": True,
    "rm_burst": False,
    "ex": False,
    "nop": False,
}


def test_model_refuses_wrong_sequences_and_forbidden_registers(build, tmp_path):
    """A sketch that does it wrong (firmware/emulator/checks/checks.ino): each forbidden
    register value and each wrong sequence gets the ERROR status bit and a violation."""
    log_path = tmp_path / "emu.log"
    out = subprocess.run(
        [
            str(build["emu"]),
            "--seconds",
            "0.1",
            "--log",
            str(log_path),
            "--strict",
            str(build["checks"]),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 3, out.stderr  # --strict: violations seen
    steps = {}
    for line in out.stdout.splitlines():
        if line.startswith("check "):
            _, name, st, err = line.split()
            steps[name] = (int(st[3:], 16), int(err[4:]))
    assert "checks done" in out.stdout
    for name, error in CHECK_ERRORS.items():
        assert bool(steps[name][0] & STATUS_ERROR) == error, (name, steps[name])
        assert steps[name][1] == 0, name
    assert steps["rt"][0] & 0x04  # RS after a reset
    assert steps["sm"][0] & 0x20  # SM mode
    assert steps["sb"][0] == 0x80 and steps["rm_burst"][0] == 0x82  # BURST, D = 2: x, y, z
    assert steps["ex"][0] == 0 and steps["nop"][0] == 0
    assert steps["no_device"][1] == 3  # simavr; 2 (address NACK) on hardware
    # the UART's character time: 10 bits (8N1) at Serial's 115200 setting, UBRR 16 with U2X
    # (117647 baud, 136 cycles a bit), as on hardware (simavr alone counts 11 bits)
    log = read_log(log_path)
    per_char = np.diff(log.lines[:, 0])[-8:] / log.lines[1:, 1][-8:] * F_CPU
    np.testing.assert_allclose(per_char, 1360, atol=15)
    texts = [v[2] for v in log.violations]
    assert len(texts) == sum(CHECK_ERRORS.values())
    expect = [
        "measurement refused: DIG_FILT 0 with OSR 0",
        "WR reg 0x02 = 0x0004 refused: DIG_FILT 1 with OSR 0",
        "WR reg 0x00 = 0x0000 refused: HALLCONF 0x0",
        "RM without a measurement",
        "before the conversion finished",
        "while a mode is active",
        "RM before the first burst measurement finished",
        "while a mode is active",
    ]
    for text, want in zip(texts, expect):
        assert want in text, (text, want)


def test_sketch_with_illegal_settings_sends_nothing_to_the_sensors(build, tmp_path):
    """Built with OSR 0 / DIG_FILT 1 the sketch says so and never configures a sensor."""
    make("BUILD=build/illegal", "DEFS=-DHALLNB_OSR=0 -DHALLNB_FILT=1")
    log_path = tmp_path / "emu.log"
    out = subprocess.run(
        [
            str(build["emu"]),
            "--seconds",
            "0.2",
            "--log",
            str(log_path),
            "--strict",
            str(FW / "build" / "illegal" / "hallnb_fw.elf"),
        ],
        capture_output=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == b"! settings not legal (DIG_FILT 0-1 with OSR 0-1, or out of range)\r\n"
    text = log_path.read_text()
    assert "\nwr " not in text and "\nsm " not in text


def test_fast_setting_three_sensors_at_300_hz(build, sim_fields, tmp_path):
    """HALLNB_RATE_HZ=300, 1000000 baud, lines sent during the next conversion: 300 Hz with
    three sensors, every RM after its conversion time, no line lost."""
    path, _, _ = sim_fields
    log_path = tmp_path / "emu.log"
    drv, events = acquire(url(build["fast"], log_path, fields=path, seconds=2))
    log = read_log(log_path)
    frames = [e for e in events if isinstance(e, Frame)]
    assert log.end["violations"] == 0, log.violations[:3]
    assert drv.counters.seq_gaps == 0 and drv.counters.dropped_lines == 0
    assert not [e for e in events if isinstance(e, Diagnostic)]
    t_us = np.array([f.t_us for f in frames])
    rate = 1e6 * (len(t_us) - 1) / (t_us[-1] - t_us[0])
    assert rate == pytest.approx(300, abs=1)
    conv = MLX90393Settings().conversion_time
    for a in ADDRS:
        assert np.all(log.rm_t[a] - log.rm_sm_t[a] >= conv)
        np.testing.assert_array_equal(
            np.array([f.counts[ADDRS.index(a)] for f in frames]), log.rm_counts[a][: len(frames)]
        )
    # at the 2 s limit the next instant's SM may be out, its line not yet
    assert log.end[0x0C]["sm"] - log.end[0x0C]["rm"] in (0, 1)
    assert log.end[0x0C]["rm"] - len(frames) in (0, 1)


def test_hallemu_url_is_checked(build):
    register_url_handlers()
    with pytest.raises(serial.SerialException, match="unknown option 'baud'"):
        parse_url("hallemu://?baud=9600")
    with pytest.raises(serial.SerialException, match=r"elf /nonexistent\.elf not found"):
        serial.serial_for_url("hallemu://?elf=/nonexistent.elf")
    with pytest.raises(serial.SerialException, match="speed must be >= 0"):
        parse_url(f"hallemu://?elf={build['elf']}&speed=-1")


def test_bad_field_file_and_fault_are_named(build, tmp_path):
    """A malformed field file and a bad fault spec stop the emulated board with the file and
    line, or the option, and what was expected; the port reports the reason."""
    bad = tmp_path / "fields.txt"
    bad.write_text("# units=tesla\n0 0 0 0 0 0 0 0 0 0\n0.5 1e-3 2e-3\n")
    register_url_handlers()
    port = serial.serial_for_url(f"hallemu://?elf={build['elf']}&fields={bad}&speed=0", timeout=5)
    with pytest.raises(serial.SerialException) as exc:
        while True:
            port.read(4096)
    port.close()
    msg = str(exc.value)
    assert f"{bad} line 3: expected 10 numbers (t_s, then x y z per sensor), got 3" in msg
    out = subprocess.run(
        [str(build["emu"]), "--fault", "0x0D:late:5", str(build["elf"])],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "--fault 0x0D:late:5: expected ADDR:nack|dead|error:FROM_MS[:N]" in out.stderr
    with pytest.raises(InputError, match="line 2: expected a hallemu log line"):
        (tmp_path / "bad.log").write_text("# hallemu\nsm x\n")
        read_log(tmp_path / "bad.log")
