"""Batched inversion of a full take against a per-frame scipy baseline.

A simulated pair with fabrication errors (h, d, theta, J, sensor mounting, field
offset) is driven through a smooth random take at 90 Hz; the MLX90393 adds noise and
quantisation. The pair is calibrated on the first 30 s, then the whole take is inverted
by :func:`hallnb.learn.inversion.invert`. The baseline solves each frame on its own with
``scipy.optimize.least_squares`` (same model, same bounds, started from the previous
frame's solution) on a seeded sample of consecutive frames; its time per frame is
scaled to the full take.

    PYTHONPATH=. python benchmarks/bench_inversion.py [--frames 150000] [--sample 300]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import least_squares

from hallnb.learn import calibrate, invert
from hallnb.learn.field_model import STRAIN_LIMIT, measurement_sigma, model_field
from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor
from hallnb.physics.mlx90393 import MLX90393Settings

RATE_HZ = 90.0


def smooth_take(n: int, rng: np.random.Generator, amp: float = 28.0) -> np.ndarray:
    """Strains (n, 3) rad/m: a sum of slow sines per axis (0.03-0.4 Hz) filling +-amp."""
    t = np.arange(n) / RATE_HZ
    q = np.empty((n, 3))
    for a in range(3):
        f = rng.uniform(0.03, 0.4, 4)
        ph = rng.uniform(0, 2 * np.pi, 4)
        s = np.sin(2 * np.pi * f[:, None] * t + ph[:, None]).sum(axis=0)
        q[:, a] = amp * s / np.abs(s).max()
    return q


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150_000)
    ap.add_argument("--sample", type=int, default=300, help="baseline frames (consecutive)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    settings = MLX90393Settings()

    true = RIG_LAYOUT.with_(
        h=RIG_LAYOUT.h + 0.15e-3,
        d=RIG_LAYOUT.d - 0.25e-3,
        theta=RIG_LAYOUT.theta + np.deg2rad(2.5),
        polarization=RIG_LAYOUT.polarization * 1.04,
        sensor_rotvec=tuple(np.deg2rad([1.5, -1.8, 1.2])),
    )
    offset = np.array([30e-6, -35e-6, 20e-6])
    q = smooth_take(args.frames, rng)
    B = settings.counts_to_tesla(settings.measure(field_at_sensor(true, q) + offset, rng))

    t0 = time.perf_counter()
    cal = calibrate(B, q, layout0=RIG_LAYOUT, duration=30.0, rate_hz=RATE_HZ, settings=settings)
    t_cal = time.perf_counter() - t0

    t0 = time.perf_counter()
    inv = invert(cal, B)
    t_inv = time.perf_counter() - t0

    start = int(rng.integers(0, args.frames - args.sample))
    sl = slice(start, start + args.sample)
    sigma = measurement_sigma(settings)
    x = np.zeros(3)
    q_ref = np.empty((args.sample, 3))
    t0 = time.perf_counter()
    for i, b in enumerate(B[sl]):
        res = least_squares(
            lambda z, b=b: (model_field(cal.layout, cal.offset, z) - b) / sigma,
            x,
            bounds=(-STRAIN_LIMIT, STRAIN_LIMIT),
        )
        x = res.x
        q_ref[i] = x
    t_ref = (time.perf_counter() - t0) / args.sample * args.frames

    err = np.abs(inv.q - q)
    cover = (err < inv.std).mean(axis=0)
    print(f"calibration on the first 30 s ({cal.n_frames} frames): {t_cal:.2f} s")
    print(
        f"  residual rms {np.round(cal.residual_rms * 1e6, 3)} uT (noise + LSB/sqrt12 "
        f"{np.round(sigma * 1e6, 3)} uT)"
    )
    print(
        f"batched inversion: {args.frames} frames in {t_inv:.2f} s "
        f"({args.frames / t_inv:,.0f} frames/s), mean LM iterations {inv.n_iter.mean():.2f}, "
        f"converged {inv.converged.mean():.4f}"
    )
    print(
        f"  mean |error| {np.round(err.mean(axis=0), 4)} rad/m, max {np.round(err.max(axis=0), 3)}"
    )
    print(
        f"  mean 1-sigma {np.round(inv.std.mean(axis=0), 4)} rad/m, 1-sigma coverage "
        f"{np.round(cover, 3)}, ill-conditioned {inv.ill_conditioned.mean():.4f}, "
        f"at bound {inv.at_bound.mean():.4f}"
    )
    print(
        f"baseline: per-frame scipy least_squares on {args.sample} consecutive frames "
        f"(seed {args.seed}), scaled to {args.frames}: {t_ref:.1f} s; "
        f"max |batched - baseline| {np.abs(inv.q[sl] - q_ref).max():.2e} rad/m"
    )
    print(
        f"full take: {t_inv:.2f} s batched vs {t_ref:.1f} s per frame; "
        f"speed-up {t_ref / t_inv:.1f}x"
    )


if __name__ == "__main__":
    main()
