"""Speed of the strain network: prediction and Levenberg-Marquardt training.

Targets (issue 6): prediction of 150,000 frames of three sensors in under 0.5 s; training
of one network on 100,000 samples in under 2 minutes. Baselines run in the same process:

- prediction: a per-frame Python loop over ``StrainNet.predict`` (timed on a sample and
  scaled), and torch's default float32 module on the whole batch;
- training: one LM epoch with the Jacobian from ``torch.func`` (vmap of jacrev) against
  the closed-form back-propagated Jacobian of hallnb.learn.strainnet, both accumulating
  ``J^T J`` in the same chunks.

Data: a smooth random strain trajectory at 90 Hz (sums of sinusoids, about +-20 rad/m),
the field from Magpylib for the simulated rig's layout, MLX90393 noise and quantisation.

Run: ``PYTHONPATH=. python benchmarks/bench_strainnet.py [--train-samples 100000]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from hallnb.learn import StrainNetSet, TrainOptions, train_strainnet
from hallnb.learn._mlp import forward, init_weights, jacobian, layer_shapes, unflatten
from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor
from hallnb.physics.mlx90393 import MLX90393Settings


def smooth_strains(n: int, rng: np.random.Generator, rate: float = 90.0) -> np.ndarray:
    """``(n, 3)`` strains (rad/m): sums of 6 sinusoids per axis of 0.02-0.5 Hz."""
    t = np.arange(n) / rate
    f = rng.uniform(0.02, 0.5, (6, 3))
    ph = rng.uniform(0, 2 * np.pi, (6, 3))
    q = np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None]).sum(axis=1)
    return 20.0 * q / np.abs(q).max(axis=0)


def measured_field(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    s = MLX90393Settings()
    return s.counts_to_tesla(s.measure(field_at_sensor(RIG_LAYOUT, q), rng))


def bench_predict(n_frames: int, rng: np.random.Generator) -> None:
    q = np.stack([smooth_strains(4000, rng) for _ in range(3)], axis=1)
    B = np.stack([measured_field(q[:, i], rng) for i in range(3)], axis=1)
    nets, _ = train_strainnet(B, q, epochs=5)  # speed does not depend on accuracy
    assert isinstance(nets, StrainNetSet)
    B_big = B[rng.integers(0, len(B), n_frames)]

    def best_of(f, repeats: int = 5) -> float:  # the machine is shared: best of a few runs
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            best = min(best, time.perf_counter() - t0)
        return best

    q_hat = nets.predict(B_big)
    t_ours = best_of(lambda: nets.predict(B_big))

    n_loop = 1000
    t0 = time.perf_counter()
    for b in B_big[:n_loop]:
        for i, net in enumerate(nets.nets):
            net.predict(b[i])
    t_loop = (time.perf_counter() - t0) * n_frames / n_loop

    mods = [n.torch_module().float() for n in nets.nets]
    Bt = torch.as_tensor(B_big, dtype=torch.float32)

    def run_f32() -> np.ndarray:
        with torch.no_grad():
            return torch.stack([m(Bt[:, i]) for i, m in enumerate(mods)], dim=1).numpy()

    q32 = run_f32()
    t_f32 = best_of(run_f32)
    dev = float(np.abs(q32 - q_hat).max())
    print(
        f"predict {n_frames} frames x 3 sensors (float64 numpy, best of 5): {t_ours:.3f} s"
        " (target < 0.5 s)"
    )
    print(
        f"  torch float32 module, whole batch, best of 5: {t_f32:.3f} s"
        f" (max deviation {dev:.2e} rad/m)"
    )
    print(f"  per-frame loop (scaled from {n_loop} frames): {t_loop:.1f} s")
    print(f"predict vs torch float32: speed-up {t_f32 / t_ours:.2f}x")
    print(f"predict vs per-frame loop: speed-up {t_loop / t_ours:.0f}x")


def bench_jacobian(n: int) -> tuple[float, float]:
    shapes = layer_shapes(3, (10, 8, 6), 3)
    theta = init_weights(shapes, torch.Generator().manual_seed(0))
    x = torch.rand(n, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 2 - 1
    P = theta.numel()

    def f1(t: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
        return forward(unflatten(t, shapes), xi[None])[0]

    jac_func = torch.func.vmap(torch.func.jacrev(f1), in_dims=(None, 0))
    times = []
    for kind in ("ours", "func"):
        A = torch.zeros(P, P, dtype=torch.float64)
        t0 = time.perf_counter()
        for s in range(0, n, 4096):
            if kind == "ours":
                J = jacobian(unflatten(theta, shapes), x[s : s + 4096])[1]
            else:
                J = jac_func(theta, x[s : s + 4096])
            J = J.reshape(-1, P)
            A.addmm_(J.T, J)
        times.append(time.perf_counter() - t0)
    return times[0], times[1]


def bench_train(n: int, rng: np.random.Generator, opt: TrainOptions) -> None:
    q = smooth_strains(n, rng)
    B = measured_field(q, rng)
    n_train = int(0.7 * n)
    t_ours, t_func = bench_jacobian(n_train)
    print(f"J^T J over {n_train} samples: closed form {t_ours:.2f} s, torch.func {t_func:.2f} s")
    print(f"Jacobian accumulation vs torch.func: speed-up {t_func / t_ours:.1f}x")
    t0 = time.perf_counter()
    net, split = train_strainnet(B, q, options=opt)
    wall = time.perf_counter() - t0
    h = net.history
    err = np.abs(net.predict(B[split.test]) - q[split.test])
    print(
        f"LM training on {n} samples ({h.n_train} train / {h.n_val} validation): {wall:.1f} s,"
        f" {h.epochs} epochs ({wall / max(h.epochs, 1):.2f} s/epoch), stop: {h.stop_reason},"
        f" best epoch {h.best_epoch} (target < 120 s)"
    )
    print(
        "  test mean |error| (rad/m): " + " / ".join(f"{v:.3f}" for v in err.mean(axis=0)),
        "; max: " + " / ".join(f"{v:.3f}" for v in err.max(axis=0)),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150_000)
    ap.add_argument("--train-samples", type=int, default=100_000)
    ap.add_argument("--epochs", type=int, default=1000)
    ap.add_argument("--time-limit", type=float, default=float("inf"))
    ap.add_argument("--jtj-float32", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=("predict", "train"), default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    if args.only != "train":
        bench_predict(args.frames, rng)
    if args.only == "predict":
        return
    opt = TrainOptions(epochs=args.epochs, time_limit=args.time_limit, jtj_float32=args.jtj_float32)
    torch.set_num_threads(opt.threads)  # the Jacobian comparison runs as training does
    bench_train(args.train_samples, rng, opt)


if __name__ == "__main__":
    main()
