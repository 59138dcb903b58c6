"""Benchmark: batched eq. (7) fit against scipy.optimize.least_squares once per frame,
and the ground-truth smoother over the whole take after it.

Synthetic take: smooth random strains of three 80 mm segments (``synthetic_strains``),
markers of the default ("tip-weighted") layout (``--layout``) from ``Rod.points``, 0.2 mm
noise per coordinate.
Both fits use the same analytic kinematics and Jacobian (``Rod.points`` /
``Rod.points_jacobian`` for scipy) and the same warm start: the solution of the previous
frame. The baseline runs on a seeded sample of frames and is scaled per frame.

Then ``hallnb.data.smoother.smooth_strains`` (the per-frame fit given, as
``process_take`` does) is timed in the same process: its time, the per-frame fit's, the
total against the target (per-frame fit + smoother < 20 s) and their ratio; the RMS error
of the smoothed strains against the truth per segment and axis beside the per-frame fit's
and the Cramér-Rao bound; and the smoother's counts (frames per label status,
iterations, frames moved more than 5 rad/m from the per-frame fit).

    PYTHONPATH=. python benchmarks/bench_marker_fit.py [--frames 150000] [--sample 200]
        [--layout tip-weighted]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.optimize import least_squares

from hallnb import data as gt
from hallnb.data.smoother import smooth_strains
from hallnb.kernels.manipulator import DEFAULT_MARKER_LAYOUT, MARKER_LAYOUTS
from hallnb.kernels.rod import Rod
from tests.data.strains import synthetic_strains


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150_000)
    ap.add_argument("--sample", type=int, default=200, help="frames fitted by the baseline")
    ap.add_argument("--noise", type=float, default=2e-4, help="marker noise (m)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--layout", default=DEFAULT_MARKER_LAYOUT, choices=sorted(MARKER_LAYOUTS))
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    rod = Rod((0.08, 0.08, 0.08))
    lay = MARKER_LAYOUTS[args.layout]
    q_true = synthetic_strains(args.frames, 3, rng)
    y = rod.points(q_true, lay.s_array, lay.p_array)
    y = y + args.noise * rng.standard_normal(y.shape)

    t0, c0 = time.perf_counter(), time.process_time()
    fit = gt.fit_strains(y, rod, lay)
    t_batch, c_batch = time.perf_counter() - t0, time.process_time() - c0
    per_batch = t_batch / args.frames
    print(
        f"take: {args.frames} frames, 3 x 80 mm, {args.layout!r} markers, "
        f"noise {args.noise * 1e3:g} mm"
    )
    print(
        f"batched fit: {t_batch:.2f} s for the full take ({per_batch * 1e6:.1f} us/frame; "
        f"CPU time {c_batch:.2f} s), {fit.counts['ok']} ok, {fit.counts['max_iter']} at the "
        f"iteration limit, {fit.counts['blocks']} blocks, {fit.counts['blocks_refitted']} "
        f"block starts and {fit.counts['frames_repaired']} frames improved by the repair, "
        f"mean {fit.iterations.mean():.2f} iterations/frame"
    )
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"machine load average {load:.1f} on {os.cpu_count()} cores (timings are wall clock)")

    # baseline: scipy least_squares per frame, warm started from the previous frame
    sample = np.sort(rng.choice(np.arange(1, args.frames), size=args.sample, replace=False))
    s, p = lay.s_array, lay.p_array

    def fun(x, yk):
        return (rod.points(x.reshape(3, 3), s, p) - yk).ravel()

    def jac(x, yk):
        return rod.points_jacobian(x.reshape(3, 3), s, p).reshape(-1, 9)

    costs = np.empty(args.sample)
    t0 = time.perf_counter()
    for i, k in enumerate(sample):  # the baseline: a seeded sample of frames, one call each
        r = least_squares(
            fun,
            fit.q[k - 1].ravel(),
            jac=jac,
            args=(y[k],),
            method="lm",
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        costs[i] = 2.0 * r.cost
    t_scipy = time.perf_counter() - t0
    per_scipy = t_scipy / args.sample
    rel = (fit.cost[sample] - costs) / costs
    same = float(np.mean(rel <= 1e-6))
    print(
        f"baseline (scipy least_squares 'lm', analytic Jacobian, warm start from the previous "
        f"frame): {args.sample} seeded sample frames in {t_scipy:.2f} s, "
        f"{per_scipy * 1e3:.2f} ms/frame, scaled to the full take: "
        f"{per_scipy * args.frames:.0f} s"
    )
    print(
        f"same cost (batched within 1e-6 relative of scipy's optimum): {same * 100:.2f}% of "
        f"the sample frames (worst relative excess {rel.max():.2e})"
    )
    err = np.sqrt(np.nanmean((fit.q - q_true) ** 2, axis=0))
    crb = np.sqrt(np.nanmean(fit.crb_std(args.noise) ** 2, axis=0))
    print("RMS error / Cramér-Rao bound per segment (torsion, bending y, bending z):")
    for i in range(3):
        print(
            f"  segment {i + 1}: "
            + "  ".join(f"{e:.3f}/{c:.3f} rad/m ({e / c:.3f})" for e, c in zip(err[i], crb[i]))
        )
    crb_k = fit.crb_std(args.noise)
    far = np.any(np.abs(fit.q - q_true) > 5 * crb_k, axis=(1, 2))
    err_in = np.sqrt(np.mean((fit.q - q_true)[~far] ** 2, axis=0))
    crb_in = np.sqrt(np.mean(crb_k[~far] ** 2, axis=0))
    print(
        f"frames with a strain error above 5 Cramér-Rao std: {far.sum()} "
        f"({far.mean() * 100:.2f}%); RMS error / bound over the others: "
        + " ".join(f"{v:.3f}" for v in (err_in / crb_in).ravel())
    )
    print(
        f"full take of {args.frames} frames: {t_batch:.2f} s wall, {c_batch:.2f} s CPU "
        f"(target < 10 s)"
    )
    print(
        "batched vs per-frame scipy (per frame; the baseline timed on the seeded sample and "
        f"scaled per frame): speed-up {per_scipy / per_batch:.1f}x"
    )

    # the smoother over the whole take, from the per-frame fit above
    t0, c0 = time.perf_counter(), time.process_time()
    sm = smooth_strains(y, rod, lay, fit)
    t_sm, c_sm = time.perf_counter() - t0, time.process_time() - c0
    print(
        f"smoother (smooth_strains, per-frame fit given): {t_sm:.2f} s wall, {c_sm:.2f} s CPU; "
        f"per-frame fit {t_batch:.2f} s; total {t_batch + t_sm:.2f} s "
        f"(target: per-frame fit + smoother < 20 s); smoother / per-frame fit "
        f"{t_sm / t_batch:.2f}x (same process)"
    )
    err_sm = np.sqrt(np.nanmean((sm.q - q_true) ** 2, axis=0))
    print(
        "RMS error smoothed / per-frame / Cramér-Rao bound per segment "
        "(torsion, bending y, bending z):"
    )
    for i in range(3):
        print(
            f"  segment {i + 1}: "
            + "  ".join(
                f"{s_:.3f}/{e:.3f}/{c:.3f} rad/m" for s_, e, c in zip(err_sm[i], err[i], crb[i])
            )
        )
    c = sm.counts
    print(
        f"smoother counts: {c['ok']} ok, {c['uncertain']} uncertain, {c['bridged']} bridged, "
        f"{c['none']} without a label; {c['iterations']} iterations (largest step per "
        f"iteration {c['steps']} rad/m), {c['rejected']} frames rejected, "
        f"{c['changed_gt_5']} frames moved more than 5 rad/m from the per-frame fit; "
        f"marker noise estimated {sm.noise['marker_sigma_estimated_m'] * 1e3:.3f} mm"
    )


if __name__ == "__main__":
    main()
