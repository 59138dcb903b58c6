"""Benchmark of Omega (eq. 5): the exact fast search against chunked all-pairs numpy.

Both run in this process on the same strain samples (a regular grid over Table I's
cube, 31**3 = 29,791 samples by default) and on two layouts: the paper's chosen design
(well conditioned, the hard case for pruning) and theta = 10 deg (near-degenerate).
Prints one line per case ending in ``speed-up <ratio>x``, with the peak memory of each
(tracemalloc), and the field-evaluation throughput.

    PYTHONPATH=. python benchmarks/bench_omega.py [--n-per-axis 31] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from hallnb.physics.design import strain_grid
from hallnb.physics.magnetics import PAPER_LAYOUT, field_at_sensor
from hallnb.physics.omega import omega, omega_bruteforce


def _run(fn, *args, repeat=1, traced_timing=False):
    """Best wall time over ``repeat`` runs, the result and the traced peak memory (MB).

    With ``traced_timing`` the one run is both timed and traced (for the slow baseline,
    whose few large allocations make tracemalloc's overhead negligible); otherwise the
    memory is taken in an extra, untimed run.
    """
    if traced_timing:
        tracemalloc.start()
        t0 = time.perf_counter()
        out = fn(*args)
        best = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        return out, best, peak
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn(*args)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return out, best, peak


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-per-axis", type=int, default=31)
    ap.add_argument("--repeat", type=int, default=3, help="runs of the fast search (best)")
    ap.add_argument("--chunk", type=int, default=512, help="rows per block of the baseline")
    args = ap.parse_args(argv)

    q = strain_grid(args.n_per_axis)
    n = len(q)
    cases = {
        "paper design (h=1.8 mm, d=4.8 mm, theta=65 deg)": PAPER_LAYOUT,
        "near-degenerate (theta=10 deg)": PAPER_LAYOUT.with_(theta=float(np.deg2rad(10.0))),
    }
    ok = True
    for name, lay in cases.items():
        B, t_field, _ = _run(field_at_sensor, lay, q, repeat=3)
        print(f"field evaluation, {name}: {n / t_field:,.0f} samples/s ({n} samples)")
        want, t_base, m_base = _run(
            lambda B, q: omega_bruteforce(B, q, chunk=args.chunk), B, q, traced_timing=True
        )
        got, t_fast, m_fast = _run(omega, B, q, repeat=args.repeat)
        rel = abs(got - want) / want
        ok &= rel <= 1e-9
        print(
            f"omega, {name}, n={n}: {got * 1e6:.6g} uT/(rad/m) (all-pairs {want * 1e6:.6g}, "
            f"rel. diff {rel:.1e}); all-pairs {t_base:.2f} s, peak {m_base:.0f} MB; "
            f"ours {t_fast:.3f} s, peak {m_fast:.0f} MB; speed-up {t_base / t_fast:.1f}x"
        )
    if not ok:
        print("MISMATCH between the fast search and all pairs")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
