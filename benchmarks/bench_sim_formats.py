"""Writing a simulated take: vectorised serial lines and Motive rows against per-line code.

Baselines in the same process: ``format_data_line`` called once per sample, and one
``%`` format per CSV row with a per-cell blank check. Prints lines ending in
``speed-up <ratio>x``. Run: ``PYTHONPATH=. python benchmarks/bench_sim_formats.py``.
"""

from __future__ import annotations

import time

import numpy as np

from hallnb.rig.board.lines import format_data_line
from hallnb.rig.board.lines import format_data_lines as format_lines
from hallnb.rig.sim.files import format_motive_rows


def timed(f, *args):
    t0 = time.perf_counter()
    out = f(*args)
    return out, time.perf_counter() - t0


def per_line(seq, t_us, status, counts):
    return [format_data_line(a, b, c, d) for a, b, c, d in zip(seq, t_us, status, counts)]


def per_row(data):
    rows = []
    for row in data:
        cells = [str(int(row[0]))] + ["" if np.isnan(v) else f"{v:.6f}" for v in row[1:]]
        rows.append(",".join(cells) + "\r\n")
    return "".join(rows)


def main(n: int = 20_000) -> None:
    rng = np.random.default_rng(0)
    seq = np.arange(n)
    t_us = 30_000 + np.arange(n) * 11_111
    status = np.full((n, 3), 0x22)
    counts = rng.integers(-20_000, 20_000, (n, 3, 3))
    fast, t_fast = timed(format_lines, seq, t_us, status, counts)
    slow, t_slow = timed(per_line, seq, t_us, status, counts)
    assert fast == slow
    print(f"serial lines, {n} samples x 3 sensors: {t_slow:.3f} s -> {t_fast:.3f} s, "
          f"speed-up {t_slow / t_fast:.1f}x")  # fmt: skip
    data = rng.normal(size=(n, 25)) * 100
    data[:, 0] = np.arange(n)
    data[rng.uniform(size=data.shape) < 0.01] = np.nan
    data[:, 0] = np.arange(n)
    fast, t_fast = timed(format_motive_rows, data)
    slow, t_slow = timed(per_row, data)
    assert fast == slow
    print(f"motive rows, {n} frames x 25 columns: {t_slow:.3f} s -> {t_fast:.3f} s, "
          f"speed-up {t_slow / t_fast:.1f}x")  # fmt: skip


if __name__ == "__main__":
    main()
