"""The firmware's line building (firmware/hallnb_fw/protocol_v1.h and protocol_v2.h),
compiled on the host with the machine's C++ compiler against a small Arduino shim, parsed
by hallnb's reader."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hallnb import InputError
from hallnb.physics.mlx90393 import MLX90393Settings
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.checksums import crc16
from hallnb.rig.board.lines import UINT32, format_data_line, parse_data_line
from hallnb.rig.board.reader import Diagnostic, Frame, StreamReader

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware"
CXX = shutil.which("g++") or shutil.which("clang++") or shutil.which("c++")

pytestmark = pytest.mark.skipif(CXX is None, reason="no C++ compiler (g++/clang++/c++) found")


@pytest.fixture(scope="module")
def host_bin(tmp_path_factory):
    exe = tmp_path_factory.mktemp("fw") / "host_main"
    cmd = [CXX, "-std=c++11", "-O1", "-Wall", "-Wextra", "-Werror", "-pedantic"]
    cmd += ["-o", str(exe), str(FW / "host_test" / "host_main.cpp")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return exe


def run(exe, commands: list[str]) -> tuple[bytes, str]:
    out = subprocess.run(
        [str(exe)], input="\n".join(commands).encode() + b"\n", capture_output=True, timeout=30
    )
    assert out.returncode == 0, out.stderr
    return out.stdout, out.stderr.decode()


def banner_cmd(b: Banner) -> str:
    s = b.settings
    addr = " ".join(f"{a:X}" for a in b.addresses)
    return (
        f"B {b.n_sensors} {s.gain} {s.res[0]} {s.res[1]} {s.res[2]} {s.osr} {s.filt} "
        f"{s.hallconf:X} {int(b.rate)} {addr}"
    )


def data_cmd(seq, t, status, counts) -> str:
    body = " ".join(f"{st:X} {x} {y} {z}" for st, (x, y, z) in zip(status, counts))
    return f"D {len(status)} {seq} {t} {body}"


BANNERS = [
    Banner(),
    Banner(addresses=(0x0C,), settings=MLX90393Settings(gain=7, res=0, osr=3, filt=7), rate=10),
    Banner(
        addresses=(0x0C, 0x0D, 0x0E, 0x0F, 0x10),
        settings=MLX90393Settings(gain=2, res=(2, 3, 0), osr=2, filt=1),
        rate=200,
    ),
]


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("banner", BANNERS, ids=["default", "one", "five-mixed-res"])
def test_firmware_lines_equal_python_and_parse_exactly(host_bin, rng, banner, version):
    b = banner
    banner = Banner(addresses=b.addresses, settings=b.settings, rate=b.rate, version=version)
    n, k = 400, banner.n_sensors
    lo, hi = banner.settings.count_limits
    counts = rng.integers(lo, hi + 1, size=(n, k, 3))
    counts[0] = lo  # the extremes, negative ones included
    counts[1] = hi
    status = rng.integers(0, 256, size=(n, k))
    seq = (UINT32 - 150 + np.arange(n)) % UINT32  # seq wraps
    t_us = (UINT32 - 2_000_000 + 11_111 * np.arange(n)) % UINT32  # micros() wraps
    cmds = [f"V {version}", banner_cmd(banner), "E D RM 2"]
    cmds += [data_cmd(seq[i], t_us[i], status[i], counts[i]) for i in range(n)]
    out, err = run(host_bin, cmds)
    assert err == ""
    want = (banner.format() + "\r\n").encode() + b"! i2c addr=0x0D op=RM err=2\r\n"
    want += b"".join(
        format_data_line(seq[i], t_us[i], status[i], counts[i], version) for i in range(n)
    )
    assert out == want  # byte for byte what hallnb's formatter writes
    assert out.startswith(f"# hallnb-fw {version} ".encode())
    data = out.split(b"\r\n")[2:-1]
    assert len(data) == n
    assert all(parse_data_line(ln, k, version).seq == seq[i] for i, ln in enumerate(data))
    assert {len(ln) - ln.rindex(b"*") - 1 for ln in data} == {2 * version}
    r = StreamReader()
    ev = r.feed(out) + r.flush()
    assert r.banner == banner
    fr = [e for e in ev if isinstance(e, Frame)]
    assert [e.text for e in ev if isinstance(e, Diagnostic)] == ["i2c addr=0x0D op=RM err=2"]
    assert np.array_equal(np.stack([f.counts for f in fr]), counts)
    assert np.array_equal(np.stack([f.B for f in fr]), banner.settings.counts_to_tesla(counts))
    assert np.array_equal([f.status for f in fr], status)
    assert np.array_equal(np.diff([f.seq for f in fr]), np.ones(n - 1))
    assert np.array_equal(np.diff([f.t_us for f in fr]), np.full(n - 1, 11_111))
    c = r.counters
    assert c.seq_wraps == 1 and c.t_wraps == 1 and c.dropped_lines == 0 and c.diagnostics == 1
    assert c.error_bits == list(((status & 0x10) != 0).sum(axis=0))


def test_firmware_crc16_is_crc16_ccitt_false(host_bin, rng):
    data = [b"123456789", b"$", b"\x00", b"\xff" * 3]
    data += [rng.integers(0, 256, int(rng.integers(1, 120))).astype(np.uint8).tobytes()]
    data += [ln[1 : ln.index(b"*")] for ln in [format_data_line(7, 8, [0x10], [[-1, 2, -3]])]]
    data += [rng.integers(0, 256, 60).astype(np.uint8).tobytes() for _ in range(200)]
    _, err = run(host_bin, [f"C {d.hex()}" for d in data])
    got = [int(line.split()[1]) for line in err.splitlines()]
    assert got[0] == 0x29B1  # the catalogued check value
    assert got == [crc16(d) for d in data]


def test_sketch_writes_protocol_v2():
    """The sketch that a lab flashes uses protocol_v2.h's banner and data line."""
    ino = (FW / "hallnb_fw" / "hallnb_fw.ino").read_text()
    assert '#include "protocol_v2.h"' in ino
    assert "hallnb::v2::format_banner(" in ino and "hallnb::v2::format_data_line(" in ino
    assert "hallnb::format_banner(" not in ino and "hallnb::format_data_line(" not in ino


def test_raw_to_counts_res_offsets(host_bin, rng):
    raw = np.concatenate(
        [[0, 1, 0x3FFF, 0x4000, 0x7FFF, 0x8000, 0xFFFF], rng.integers(0, 1 << 16, 50)]
    )
    cmds = [f"R {v} {res}" for res in range(4) for v in raw]
    _, err = run(host_bin, cmds)
    got = np.array([int(line.split()[1]) for line in err.splitlines()]).reshape(4, -1)
    u16 = raw.astype(np.uint16)
    want = [u16.view(np.int16), u16.view(np.int16), raw - 0x8000, raw - 0x4000]
    assert np.array_equal(got, np.array(want, dtype=np.int64))
    for res in range(4):  # and inside the model's count limits
        lo, hi = MLX90393Settings(res=res).count_limits
        assert got[res].min() >= lo[0] and got[res].max() <= hi[0]


def test_register_words_legality_and_conversion_time(host_bin, rng):
    cases = [
        (
            int(rng.integers(0, 1 << 16)),
            int(rng.integers(0, 1 << 16)),
            *map(int, rng.integers(0, 8, 1)),
            *map(int, rng.integers(0, 4, 3)),
            *map(int, rng.integers(0, 4, 1)),
            *map(int, rng.integers(0, 8, 1)),
        )
        for _ in range(200)
    ]
    cmds = [
        f"W {o0:X} {o2:X} {g} {rx} {ry} {rz} {osr} {filt} C"
        for o0, o2, g, rx, ry, rz, osr, filt in cases
    ]
    _, err = run(host_bin, cmds)
    lines = err.splitlines()
    assert len(lines) == len(cases)
    for (o0, o2, g, rx, ry, rz, osr, filt), line in zip(cases, lines):
        reg0, reg2, legal, conv_us = map(int, line.split()[1:])
        # SPEC section 4 bit positions, assembled independently
        assert reg0 == (o0 & 0xFF80) | (g << 4) | 0xC
        assert reg2 == (o2 & 0xF800) | osr | filt << 2 | rx << 5 | ry << 7 | rz << 9
        try:
            s = MLX90393Settings(gain=g, res=(rx, ry, rz), osr=osr, filt=filt)
        except InputError:
            assert legal == 0
            continue
        assert legal == 1
        assert conv_us == pytest.approx(s.conversion_time * 1e6, abs=1e-6)


def test_sketch_compiles_against_the_arduino_api_declarations():
    """hallnb_fw.ino is valid C++ against the declared Arduino/Wire subset (syntax only:
    the I2C part runs on a board, not here)."""
    shim = FW / "host_test" / "arduino"
    cmd = [CXX, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-fsyntax-only", "-x", "c++"]
    cmd += ["-include", str(shim / "Arduino.h"), "-I", str(shim), "-I", str(FW / "hallnb_fw")]
    cmd += [str(FW / "hallnb_fw" / "hallnb_fw.ino")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
