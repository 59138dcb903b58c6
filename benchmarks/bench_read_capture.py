"""read_capture on a 25-min three-sensor capture (135,000 lines at 90 Hz).

Baseline, in the same process: the same file split into lines and parsed line by line
with ``hallnb.rig.board.lines.parse_data_line`` (no unwrapping, no counters). Also
timed: the per-line reader that ``read_capture`` replaced (every line through the
``StreamReader`` state machine, ``hallnb.rig.board.capture._read_capture_by_line``), which
gives the same ``Capture``. The three run in turn ``--repeat`` times; the script prints
the median and range of each, wall-clock and CPU time, and the speed-ups (medians of the
per-round ratios).

    PYTHONPATH=. python benchmarks/bench_read_capture.py [--lines 135000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hallnb.rig.board.banner import Banner
from hallnb.rig.board.capture import _read_capture_by_line, read_capture
from hallnb.rig.board.lines import format_data_lines, parse_data_line


def _timed(fn) -> tuple[object, float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def _loop(path: Path) -> np.ndarray:
    lines = path.read_bytes().split(b"\r\n")[1:-1]
    return np.stack([parse_data_line(ln, 3).counts for ln in lines])


def _stats(xs: list[float]) -> str:
    return f"{np.median(xs):.3f} s ({min(xs):.3f}-{max(xs):.3f})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lines", type=int, default=135_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n = args.lines
    rng = np.random.default_rng(0)
    banner = Banner()
    counts = rng.integers(-4000, 4000, size=(n, 3, 3))
    k = np.arange(n)
    body = b"".join(format_data_lines(k, 11_111 * k, np.zeros((n, 3), int), counts))
    names = ("parse_data_line loop", "per-line reader (before)", "read_capture")
    wall: dict[str, list[float]] = {m: [] for m in names}
    cpu: dict[str, list[float]] = {m: [] for m in names}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "serial.log"
        path.write_bytes((banner.format() + "\r\n").encode() + body)
        cap, ref = read_capture(path), _read_capture_by_line(path)  # (tables built once)
        assert np.array_equal(cap.counts, _loop(path)) and cap.n_frames == n
        assert np.array_equal(cap.B, ref.B) and cap.counters == ref.counters
        del cap, ref
        runs = (
            lambda: _loop(path),
            lambda: _read_capture_by_line(path),
            lambda: read_capture(path),
        )
        for _ in range(args.repeat):
            for name, fn in zip(names, runs):
                _, w, c = _timed(fn)
                wall[name].append(w)
                cpu[name].append(c)
    print(f"{n} lines, {args.repeat} rounds; median (min-max):")
    for name in names:
        print(f"  {name:26s} wall {_stats(wall[name])}, cpu {_stats(cpu[name])}")
    for name in names[1:]:
        for clock, t in (("wall", wall), ("cpu", cpu)):
            ratio = np.array(t[names[0]]) / np.array(t[name])
            print(
                f"{name} vs parse_data_line loop ({clock}): speed-up {np.median(ratio):.2f}x "
                f"({ratio.min():.2f}-{ratio.max():.2f})"
            )
    r = np.array(wall[names[1]]) / np.array(wall[names[2]])
    print(f"read_capture vs the per-line reader (wall): speed-up {np.median(r):.2f}x")


if __name__ == "__main__":
    main()
