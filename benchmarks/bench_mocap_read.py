"""Benchmark: memory and time to read a large Motive CSV export.

Writes a synthetic export (format 1.23, millimetres, 3 rigid bodies with mean marker error
and 5 labelled markers: 39 value columns, some occluded cells) of ``--frames`` frames to a
temporary folder, then reads it with ``hallnb.data.mocap.read_motive``; the baseline is
``pandas.read_csv`` of the same rows in one go (no checks), in the same process. The two
run in turn ``--repeat`` times (median and range; the ratio is the median of the
per-round ratios), without tracemalloc; then one more call of each under tracemalloc
gives its peak Python-visible memory. The process's peak resident size by resource.

    PYTHONPATH=. python benchmarks/bench_mocap_read.py [--frames 150000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd

from hallnb.data.mocap import read_motive


def write_take(path: Path, n: int, rng: np.random.Generator) -> None:
    types, names, ids, qty, axes = [], [], [], [], []
    for b in ("Base", "Tip", "Other"):
        for q, ax in [("Rotation", "XYZW"), ("Position", "XYZ"), ("Mean Marker Error", " ")]:
            for a in ax:
                types.append("Rigid Body"), names.append(b), ids.append(f'"{b}ID"')
                qty.append(q), axes.append(a.strip())
    for m in range(1, 6):
        for a in "XYZ":
            types.append("Marker"), names.append(f"Rod:M{m}"), ids.append(f'"M{m}"')
            qty.append("Position"), axes.append(a)
    head = (
        "Format Version,1.23,Take Name,bench,Capture Frame Rate,100.000000,"
        "Export Frame Rate,100.000000,Rotation Type,Quaternion,Length Units,Millimeters,"
        "Coordinate Space,Global\r\n\r\n"
    )
    for lab, row in (("Type", types), ("Name", names), ("ID", ids)):
        head += f",{lab}," + ",".join(row) + "\r\n"
    head += ",," + ",".join(qty) + "\r\n" + "Frame,Time (Seconds)," + ",".join(axes) + "\r\n"
    with open(path, "w", newline="") as fh:
        fh.write(head)
        for k0 in range(0, n, 10_000):
            k = np.arange(k0, min(n, k0 + 10_000))
            v = rng.normal(0, 300, (k.size, len(types)))
            df = pd.DataFrame(v).round(6)
            df.insert(0, "t", (k / 100).round(6))
            df.insert(0, "f", k)
            df.iloc[::97, 20:23] = np.nan  # occlusions
            fh.write(
                df.to_csv(header=False, index=False, lineterminator="\r\n", float_format="%.6f")
            )


def _pandas(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, skiprows=7, header=None, dtype=np.float64, engine="c")


def _peak(fn) -> float:
    """Peak Python-visible memory (tracemalloc) of one call, MB."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "big.csv"
        write_take(path, args.frames, np.random.default_rng(0))
        size = path.stat().st_size
        take = read_motive(path)
        assert np.array_equal(
            np.isnan(take.data.to_numpy()), np.isnan(_pandas(path).to_numpy()[:, 2:])
        ), "the same cells occluded"
        print(
            f"file: {args.frames} frames x {take.data.shape[1]} value columns, {size / 1e6:.1f} MB"
        )
        del take
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t_read, t_pd = [], []
        for _ in range(args.repeat):  # in turn, so that the machine's drift hits both
            t0 = time.perf_counter()
            take = read_motive(path)
            t_read.append(time.perf_counter() - t0)
            del take
            t0 = time.perf_counter()
            _pandas(path)
            t_pd.append(time.perf_counter() - t0)
        rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        peak_read = _peak(lambda: read_motive(path))
        peak_pd = _peak(lambda: _pandas(path))
        arr_mb = args.frames * 39 * 8 / 1e6
    ratio = np.array(t_read) / np.array(t_pd)
    print(
        f"read_motive: {np.median(t_read):.2f} s ({min(t_read):.2f}-{max(t_read):.2f}), "
        f"tracemalloc peak {peak_read:.0f} MB (the float array itself: {arr_mb:.0f} MB)"
    )
    print(
        f"baseline pandas.read_csv in one go (no checks): {np.median(t_pd):.2f} s "
        f"({min(t_pd):.2f}-{max(t_pd):.2f}), tracemalloc peak {peak_pd:.0f} MB"
    )
    print(f"peak RSS of the timed rounds grew {(rss1 - rss0) / 1e3:.0f} MB to {rss1 / 1e3:.0f} MB")
    print(
        f"read_motive vs one-shot pandas: {np.median(ratio):.2f}x its time "
        f"({ratio.min():.2f}-{ratio.max():.2f}; speed-up {1 / np.median(ratio):.2f}x)"
    )


if __name__ == "__main__":
    main()
