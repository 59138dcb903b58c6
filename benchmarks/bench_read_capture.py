"""read_capture on a 25-min three-sensor capture (135,000 lines at 90 Hz).

Baseline, in the same process: the same file split into lines and parsed line by line
with ``hallnb.rig.board.protocol.parse_data_line`` (no unwrapping, no counters).

    PYTHONPATH=. python benchmarks/bench_read_capture.py [--lines 135000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hallnb.rig.board.protocol import Banner, format_data_line, parse_data_line
from hallnb.rig.board.reader import read_capture


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lines", type=int, default=135_000)
    n = ap.parse_args().lines
    rng = np.random.default_rng(0)
    banner = Banner()
    counts = rng.integers(-4000, 4000, size=(n, 3, 3))
    body = b"".join(format_data_line(i, 11_111 * i, [0, 0, 0], counts[i]) for i in range(n))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "serial.log"
        path.write_bytes((banner.format() + "\r\n").encode() + body)
        t0 = time.perf_counter()
        lines = path.read_bytes().split(b"\r\n")[1:-1]
        base = np.stack([parse_data_line(ln, 3).counts for ln in lines])
        t_base = time.perf_counter() - t0
        t0 = time.perf_counter()
        cap = read_capture(path)
        t_new = time.perf_counter() - t0
    assert np.array_equal(cap.counts, base) and cap.n_frames == n
    print(
        f"{n} lines: parse_data_line loop {t_base:.2f} s, read_capture {t_new:.2f} s "
        f"({n / t_new:,.0f} lines/s); speed-up {t_base / t_new:.2f}x"
    )


if __name__ == "__main__":
    main()
