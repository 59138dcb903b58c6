"""Live estimator speed: per-frame latency and batch replay against real time (90 Hz).

Per frame (a parsed protocol v1 frame -> strains, backbone, tip, markers):
    fast path   LiveEstimator.update(DataLine) (numpy MLP from weights, FrameKinematics)
    baseline    the generic batch code called per frame: counts_to_tesla,
                NumpyMLPSet.predict(B[None]) and hallnb.shape.reconstruct.reconstruct (Rod)
Batch replay (serial.log bytes -> all frames):
    fast path   LiveEstimator.replay(log)
    baseline    parse_data_line per line, then the same batch network and Rod reconstruction

Earth's field along the chain (hallnb.learn.earth.EarthChainNetSet, per frame):
    chain path  LiveEstimator.update(DataLine) with the compensated model (segments in
                order, three own-rotation passes), against the fast path above on the same
                networks, in the same process (``--earth-frames``)

Three 80 mm segments, 5 markers, 50 backbone points, the paper's 3-10-8-6-3 tanh network
per sensor with seeded random weights (the timing does not depend on the values).

    PYTHONPATH=. /work/venv/bin/python benchmarks/bench_live.py [--frames 20000]
"""

from __future__ import annotations

import argparse
import os
import time
from itertools import pairwise

import numpy as np

from hallnb.kernels.manipulator import Manipulator
from hallnb.learn import EarthChainNetSet, sensor_arcs
from hallnb.learn.numpy_net import NumpyMLP, NumpyMLPSet
from hallnb.learn.strainnet import StrainNetSet
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.lines import format_data_line, parse_data_line
from hallnb.shape.live import LiveEstimator
from hallnb.shape.reconstruct import reconstruct

RATE_HZ = 90.0
SIZES = (3, 10, 8, 6, 3)


def make_model(rng: np.random.Generator, n_sensors: int) -> NumpyMLPSet:
    nets = []
    for _ in range(n_sensors):
        layers = [
            (rng.normal(size=(o, i)) / np.sqrt(i), rng.normal(size=o) * 0.3)
            for i, o in pairwise(SIZES)
        ]
        nets.append(NumpyMLP(layers, [-0.04] * 3, [0.04] * 3, [-10.0] * 3, [10.0] * 3))
    return NumpyMLPSet(nets)


def percentiles(ns: np.ndarray) -> str:
    us = np.asarray(ns) / 1e3
    p50, p99 = np.percentile(us, [50, 99])
    return f"p50 {p50:7.1f} us  p99 {p99:7.1f} us  max {us.max():8.1f} us"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000, help="frames for the fast paths")
    ap.add_argument("--baseline-frames", type=int, default=2000, help="frames for the baseline")
    ap.add_argument("--earth-frames", type=int, default=20000, help="frames for the chain path")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    man = Manipulator.three_segment()
    banner = Banner()
    model = make_model(rng, 3)
    est = LiveEstimator(model, man, banner, n_points=50)
    B = rng.uniform(-0.03, 0.03, size=(args.frames, 3, 3))
    counts = banner.settings.tesla_to_counts(B)
    lines = [
        format_data_line(i, int(i * 1e6 / RATE_HZ), [0, 0, 0], c) for i, c in enumerate(counts)
    ]
    parsed = [parse_data_line(ln, 3) for ln in lines]
    sens = banner.settings.sensitivity
    clock = time.perf_counter_ns

    # ---------------------------------------------------------------- per frame
    for d in parsed[:200]:  # warm-up
        est.update(d)
    fast = np.empty(len(parsed), dtype=np.int64)
    fast_cpu = np.empty(len(parsed), dtype=np.int64)
    cpu = time.thread_time_ns
    for k, d in enumerate(parsed):
        c0 = cpu()
        t0 = clock()
        est.update(d)
        fast[k] = clock() - t0
        fast_cpu[k] = cpu() - c0
    with_parse = np.empty(len(lines), dtype=np.int64)
    for k, ln in enumerate(lines):
        t0 = clock()
        est.update(ln)
        with_parse[k] = clock() - t0

    nb = min(args.baseline_frames, len(parsed))
    base = np.empty(nb, dtype=np.int64)
    for k, d in enumerate(parsed[:nb]):
        t0 = clock()
        Bk = banner.settings.counts_to_tesla(d.counts)
        q = model.predict(Bk[None])
        reconstruct(man, q, n_points=50)
        base[k] = clock() - t0

    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load average {load:.1f} (1 min) at the start")
    print(f"per frame, {len(parsed)} frames (parsed DataLine -> backbone, tip, markers)")
    print(f"  fast path       {percentiles(fast)}  (wall clock)")
    print(f"  fast path CPU   {percentiles(fast_cpu)}  (thread CPU time: without preemption)")
    print(f"  frames over 1 ms (wall): {100 * np.mean(fast > 1e6):.2f} %")
    print(f"  fast + parse    {percentiles(with_parse)}  (bytes in)")
    print(f"  baseline ({nb})  {percentiles(base)}  (generic batch code per frame)")
    p99 = np.percentile(fast, 99) / 1e3
    p99c = np.percentile(fast_cpu, 99) / 1e3
    print(
        f"  target p99 < 1000 us: wall {'met' if p99 < 1000 else 'NOT met'} ({p99:.1f} us), "
        f"CPU {'met' if p99c < 1000 else 'NOT met'} ({p99c:.1f} us)"
    )
    print(f"per-frame p50 speed-up {np.median(base) / np.median(fast):.1f}x")
    print(f"per-frame p99 speed-up {np.percentile(base, 99) / np.percentile(fast, 99):.1f}x")

    # ---------------------------------------------------------------- batch replay
    log = banner.format().encode() + b"\r\n" + b"".join(lines)
    real_s = len(lines) / RATE_HZ
    est_b = LiveEstimator(model, man, banner, n_points=50)
    best = best_cpu = np.inf
    for _ in range(3):
        c0 = time.process_time()
        t0 = time.perf_counter()
        out = est_b.replay(log)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    assert out.q.shape[0] == len(lines) and out.n_bad == 0

    t0 = time.perf_counter()
    rows = [parse_data_line(ln, 3) for ln in log.split(b"\n")[1:] if ln]
    Bb = np.stack([r.counts for r in rows]) * sens
    rec = reconstruct(man, model.predict(Bb), n_points=50)
    base_s = time.perf_counter() - t0
    assert np.allclose(rec.backbone, out.backbone, atol=1e-12)

    print(f"batch replay, {len(lines)} frames = {real_s:.0f} s of data at {RATE_HZ:g} Hz")
    print(f"  replay          {best:.3f} s  = {real_s / best:,.0f}x real time (wall)")
    print(f"  replay CPU      {best_cpu:.3f} s  = {real_s / best_cpu:,.0f}x real time (CPU time)")
    print(f"  baseline        {base_s:.3f} s  = {real_s / base_s:,.0f}x real time")
    print(f"  target >= 1000x real time: {'met' if real_s / best >= 1000 else 'NOT met'}")
    print(f"batch replay speed-up {base_s / best:.1f}x")

    # ---------------------------------------------------------------- Earth compensation
    earth_section(man, banner, rng, args.earth_frames)


def earth_section(man: Manipulator, banner: Banner, rng: np.random.Generator, n: int) -> None:
    """Per-frame latency of the Earth-compensated model against the plain fast path of
    the same networks, interleaved in one process (so machine load hits both alike)."""
    q = rng.uniform(-20, 20, size=(1000, 3, 3))
    Bt = rng.uniform(-0.03, 0.03, size=(1000, 3, 3))
    nets = StrainNetSet.new(3).fit(Bt, q, epochs=1)  # weights only matter for timing
    chain = EarthChainNetSet(nets.nets, [42e-6, 21e-6, 6e-6], man.lengths, sensor_arcs(man))
    plain = LiveEstimator(nets, man, banner, n_points=50)
    comp = LiveEstimator(chain, man, banner, n_points=50)
    B = rng.uniform(-0.03, 0.03, size=(n, 3, 3))
    counts = banner.settings.tesla_to_counts(B)
    lines = [
        format_data_line(i, int(i * 1e6 / RATE_HZ), [0, 0, 0], c) for i, c in enumerate(counts)
    ]
    parsed = [parse_data_line(ln, 3) for ln in lines]
    for d in parsed[:200]:
        plain.update(d)
        comp.update(d)
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    tp, tc, cp, cc = (np.empty(n, dtype=np.int64) for _ in range(4))
    for k, d in enumerate(parsed):  # interleaved: the same load on both
        c0, t0 = cpu(), clock()
        plain.update(d)
        c1, t1 = cpu(), clock()
        comp.update(d)
        tc[k], cc[k] = clock() - t1, cpu() - c1
        tp[k], cp[k] = t1 - t0, c1 - c0
    print(f"Earth's field along the chain, per frame, {n} frames (interleaved with the plain)")
    print(f"  plain fast path     {percentiles(tp)}  (wall)")
    print(f"  compensated         {percentiles(tc)}  (wall)")
    print(f"  plain fast path CPU {percentiles(cp)}  (thread CPU time)")
    print(f"  compensated CPU     {percentiles(cc)}  (thread CPU time)")
    for what, a, b in (("wall", tc, tp), ("CPU", cc, cp)):
        print(
            f"  ratio compensated / plain ({what}): p50 {np.median(a) / np.median(b):.2f}x, "
            f"p99 {np.percentile(a, 99) / np.percentile(b, 99):.2f}x"
        )
    p99, p99c = np.percentile(tc, 99) / 1e3, np.percentile(cc, 99) / 1e3
    print(
        f"  target p99 < 1000 us: wall {'met' if p99 < 1000 else 'NOT met'} ({p99:.1f} us), "
        f"CPU {'met' if p99c < 1000 else 'NOT met'} ({p99c:.1f} us)"
    )


if __name__ == "__main__":
    main()
