"""The board's real rate, measured on the emulated board (cycle-accurate CPU and UART).

Builds the sketch in several configurations (firmware/Makefile, DEFS), runs each for a few
emulated seconds against the simulator's fields and prints the table of firmware/README.md:

    python firmware/emulator/measure_rate.py [--seconds 3]

Columns: the measured frame rate (from the lines' micros()); the latency from the start of
the first sensor's conversion (its SM) to the end of the line's last byte (the line end
written to the UART plus one 10-bit character); the UART's bound ``baud / (10 * line
length)``; I2C bytes per frame; and the rate expected on hardware for a free-running loop,
where I2C runs at 400 kHz instead of simavr's 1 bit per microsecond (each byte, 9 bits,
takes 13.5 us longer).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from hallnb.rig.board.protocol_hallemu import read_log, simulated_fields, write_fields  # noqa: E402

FW = ROOT / "firmware"
#: (label, sensors, RATE_HZ, BAUD, OVERLAP)
CONFIGS = [
    ("SPEC", "0x0C", 90, 115200, 0),
    ("SPEC", "0x0C, 0x0D, 0x0E", 90, 115200, 0),
    ("free", "0x0C", 2000, 115200, 0),
    ("free", "0x0C, 0x0D, 0x0E", 2000, 115200, 0),
    ("free", "0x0C", 2000, 500000, 0),
    ("free", "0x0C, 0x0D, 0x0E", 2000, 500000, 0),
    ("free", "0x0C", 2000, 500000, 1),
    ("free", "0x0C, 0x0D, 0x0E", 2000, 500000, 1),
    ("free", "0x0C, 0x0D, 0x0E", 2000, 1000000, 1),
    ("fast", "0x0C, 0x0D, 0x0E", 300, 1000000, 1),
]
EXTRA_S_PER_I2C_BYTE = 9 * (1 / 400e3 - 1 / 1e6)


def build(tag: str, addrs: str, rate: int, baud: int, overlap: int) -> Path:
    defs = (
        f"-DHALLNB_ADDRS='{addrs.replace(' ', '')}' -DHALLNB_RATE_HZ={rate} "
        f"-DHALLNB_BAUD={baud} -DHALLNB_OVERLAP={overlap}"
    )
    out = FW / "build" / f"rate-{tag}"
    subprocess.run(
        ["make", "-s", "-C", str(FW), f"BUILD=build/rate-{tag}", f"DEFS={defs}"],
        check=True,
        capture_output=True,
    )
    return out / "hallnb_fw.elf"


def measure(elf: Path, fields: Path, n: int, seconds: float, baud: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "emu.log"
        addrs = ["0x0C", "0x0D", "0x0E"][:n]
        run = subprocess.run(
            [
                str(FW / "build" / "hallemu"),
                "--fields",
                str(fields),
                "--sensors",
                ",".join(addrs),
                "--seconds",
                str(seconds),
                "--log",
                str(log_path),
                str(elf),
            ],
            check=True,
            capture_output=True,
        )
        log = read_log(log_path)
    lines = run.stdout.split(b"\r\n")[:-1]
    data = [i for i, ln in enumerate(lines) if ln.startswith(b"$")]
    t_us = np.array([int(lines[i].split(b",")[1]) for i in data])
    t_line = log.lines[data, 0] + 10 / baud  # the last byte's stop bit
    sm0 = log.sm[0x0C][: len(data)]
    lat = t_line - sm0
    length = np.median([len(lines[i]) + 2 for i in data])
    rate = 1e6 * (len(t_us) - 1) / (t_us[-1] - t_us[0])
    i2c = sum(log.end[int(a, 16)]["i2c_bytes"] for a in addrs) / log.end[0x0C]["rm"]
    return {
        "rate": rate,
        "lat_us": np.median(lat) * 1e6,
        "length": length,
        "uart_hz": baud / (10 * length),
        "i2c": i2c,
        "hw_rate": 1 / (1 / rate + i2c * EXTRA_S_PER_I2C_BYTE),
        "violations": log.end["violations"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    subprocess.run(["make", "-s", "-C", str(FW), "emulator"], check=True)
    with tempfile.TemporaryDirectory() as tmp:
        t, B = simulated_fields(args.seconds + 1, segments=3, seed=0)
        fields = {n: write_fields(Path(tmp) / f"fields{n}.txt", t, B[:, :n]) for n in (1, 3)}
        print(
            "| setting | sensors | RATE_HZ | baud | overlap | frame rate (Hz) | latency (ms) "
            "| line (bytes) | UART bound (Hz) | I2C bytes/frame | hardware estimate (Hz) |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for k, (label, addrs, rate, baud, overlap) in enumerate(CONFIGS):
            n = addrs.count("0x")
            elf = build(str(k), addrs, rate, baud, overlap)
            m = measure(elf, fields[n], n, args.seconds, baud)
            assert m["violations"] == 0, (label, addrs, m)
            hw = f"{m['hw_rate']:.0f}" if label == "free" else "-"
            print(
                f"| {label} | {n} | {rate} | {baud} | {overlap} | {m['rate']:.1f} | "
                f"{m['lat_us'] / 1e3:.2f} | {m['length']:.0f} | {m['uart_hz']:.0f} | "
                f"{m['i2c']:.0f} | {hw} |"
            )


if __name__ == "__main__":
    main()
