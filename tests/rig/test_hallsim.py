"""``hallsim://``: the simulated board behind pyserial's serial_for_url."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from hallnb.errors import ProtocolError
from hallnb.rig.board import register_url_handlers
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.lines import parse_data_line
from hallnb.rig.sim import make_device, parse_faults, simulate_take

register_url_handlers()


def open_url(query: str, timeout: float | None = 1.0) -> serial.SerialBase:
    return serial.serial_for_url(f"hallsim://?{query}", timeout=timeout)


def test_register_is_idempotent():
    register_url_handlers()
    register_url_handlers()
    assert serial.protocol_handler_packages.count("hallnb.rig.board") == 1


def test_port_delivers_the_simulators_bytes():
    take = simulate_take(make_device(3, 0), "cs-y", seconds=12.0, seed=1)
    t0 = time.monotonic()
    port = open_url("segments=3&seed=1&device_seed=0&program=cs-y&seconds=12&speed=0")
    assert time.monotonic() - t0 < 5.0  # lazy: nothing simulated up front
    n = len(take.serial)
    got = port.read(n)
    port.close()
    assert got == take.serial  # garbage, banner and every line, byte for byte
    lines = got.split(b"\r\n")
    banner = Banner.parse(next(ln for ln in lines if ln.startswith(b"# hallnb-fw")))
    counts = np.stack(
        [parse_data_line(ln, banner.n_sensors).counts for ln in lines if ln[:1] == b"$"]
    )
    assert np.array_equal(counts, take.counts)


def test_the_board_keeps_talking_after_the_program():
    port = open_url("segments=1&seed=0&program=rotate&seconds=1&speed=0")
    data = port.read(5 * 40 * 90)  # about 5 s of one-sensor lines
    port.close()
    seqs = [parse_data_line(ln).seq for ln in data.split(b"\r\n")[2:-1]]
    assert seqs == list(range(len(seqs))) and len(seqs) > 200


def test_dtr_reset_prints_the_banner_again():
    port = open_url("segments=1&seed=2&program=twist-circle&speed=0")
    first = port.read(2000)
    port.dtr = False
    port.dtr = True  # the board resets
    again = port.read(2000)
    port.close()
    assert first == again
    assert first.count(b"# hallnb-fw 2 sensors=1") == 1


def test_flushing_right_after_open_keeps_the_banner():
    for speed in ("0", "1"):
        port = open_url(f"segments=1&seed=0&program=rate&speed={speed}&faults=none", timeout=2.0)
        port.reset_input_buffer()  # as drivers do after opening; the board is still booting
        assert port.readline().startswith(b"# hallnb-fw 2 sensors=1")
        port.close()


def test_real_time_pacing_timeouts_and_in_waiting():
    port = open_url("segments=1&seed=0&program=twist-circle&speed=1", timeout=0.3)
    t0 = time.monotonic()
    data = port.read(10**6)
    dt = time.monotonic() - t0
    assert 0.29 <= dt < 1.5  # the read timed out rather than returning everything
    assert b"# hallnb-fw" not in data  # the banner comes after the 0.5 s boot
    time.sleep(1.0)
    waiting = port.in_waiting
    assert 500 < waiting < 90 * 40 * 3  # about a second of lines, not the whole take
    port.timeout = 0
    assert len(port.read(10**6)) >= waiting
    port.close()
    fast = open_url("segments=1&seed=0&program=twist-circle&speed=20", timeout=0.5)
    got = fast.read(10**6)
    fast.close()
    assert got.count(b"\r\n$") > 200  # real time would give 45 lines in 0.5 s


def test_faults_through_the_url():
    spec = "corrupt:0.05,diag:0.02,garbage:64"
    q = f"segments=3&seed=4&program=cs-y&seconds=10&speed=0&faults={spec}"
    faults = parse_faults(spec)
    take = simulate_take(make_device(3, 0), "cs-y", seconds=10.0, seed=4, faults=faults)
    port = open_url(q)
    got = port.read(len(take.serial))
    port.close()
    assert got == take.serial
    n_bad = 0
    for ln in got[got.index(b"# hallnb-fw") :].split(b"\r\n"):
        if ln.startswith(b"$"):
            try:
                parse_data_line(ln, 3)
            except ProtocolError:
                n_bad += 1
    assert n_bad == take.meta["sensor_lines_corrupt"] > 0
    assert got.count(b"! i2c error") == take.meta["sensor_diagnostics"] > 0


def test_stall_through_the_url():
    port = open_url("segments=1&seed=0&program=rate&speed=0&faults=stall:1/2")
    whole = port.read(4 * 40 * 90).split(b"\r\n")[:-1]  # the last line may be cut
    lines = [ln for ln in whole if ln.startswith(b"$")]
    port.close()
    t = np.array([parse_data_line(ln).t_us for ln in lines])
    assert np.diff(t).max() > 1.9e6


def test_protocol_1_through_the_url():
    q = "segments=3&seed=4&program=cs-y&seconds=3&speed=0&faults=corrupt:0.05,drop:0.05"
    faults = parse_faults("corrupt:0.05,drop:0.05")
    for version in (1, 2):
        take = simulate_take(
            make_device(3, 0), "cs-y", seconds=3.0, seed=4, faults=faults, protocol=version
        )
        port = open_url(q + ("&protocol=1" if version == 1 else ""))
        got = port.read(len(take.serial))
        port.close()
        assert got == take.serial
        assert got.count(f"# hallnb-fw {version} sensors=3".encode()) == 1
        data = [ln for ln in got.split(b"\r\n") if ln.startswith(b"$")]
        ok = [_parses(ln, version) for ln in data]
        assert not any(_parses(ln, 3 - version) for ln in data)  # the other version's form
        assert sum(ok) == take.meta["sensor_lines_intact"] and not all(ok)
    with pytest.raises(serial.SerialException, match="protocol: expected protocol version 1 or 2"):
        open_url("protocol=3")


def _parses(line: bytes, version: int) -> bool:
    try:
        parse_data_line(line, 3, version=version)
    except ProtocolError:
        return False
    return True


def test_bad_urls_are_named():
    with pytest.raises(serial.SerialException, match="unknown option 'color'"):
        open_url("color=red")
    with pytest.raises(serial.SerialException, match="program"):
        open_url("segments=1&program=cs-y")
    with pytest.raises(serial.SerialException, match="speed"):
        open_url("speed=-1")
