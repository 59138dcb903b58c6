"""The notebooks' live sliders: one move on a live figure against a new PNG per move.

Per slider move, as the kernel does it in JupyterLab:
    live        the ``update`` of :func:`hallnb.face.interactive.slider_or_static` on the one
                figure (notebook 01: ``plot.update_strain_state``, one field evaluation;
                notebook 05: ``hallnb.shape.plot.update_scrub_figure``, nothing computed),
                then the Agg redraw that ipympl's canvas sends to the browser
    baseline    what a slider without ``update`` does: ``plot_fn`` draws a new figure and
                the inline backend renders it to PNG

Notebook 05's take: a simulated 40 s three-segment ``combined`` program (its quick test
length) with seeded random strains as the network's output (the timing does not depend on
the values). The browser adds its own share (tests/face/test_lab_browser.py measures a whole
key press to changed canvas).

    PYTHONPATH=. python benchmarks/bench_sliders.py [--moves 20]
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from hallnb.data.folder import find_rigs
from hallnb.data.takes import process_take
from hallnb.face.steps_05 import reconstruct_take
from hallnb.physics import plot
from hallnb.physics.magnetics import RIG_LAYOUT
from hallnb.rig.sim import simulate
from hallnb.shape.plot import scrub_figure, update_scrub_figure


class RandomStrains:
    """A stand-in network: seeded random strains (rad/m) of the right shape."""

    def __init__(self, n_segments: int) -> None:
        self.n = n_segments

    def predict(self, B):
        return np.random.default_rng(0).normal(0.0, 8.0, (len(B), self.n, 3))


def per_move(fn, values) -> float:
    t0 = time.perf_counter()
    for v in values:
        fn(v)
    return (time.perf_counter() - t0) / len(values)


def png(fig) -> None:
    fig.savefig(io.BytesIO(), format="png")  # the inline backend's rendering
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=20, help="slider moves timed per case")
    args = ap.parse_args()

    k1 = np.linspace(-30, 30, args.moves)
    fig = plot.plot_strain_state(RIG_LAYOUT, [15.0, -10.0, 20.0])
    fig.canvas.draw()
    live = per_move(
        lambda v: (plot.update_strain_state(fig, RIG_LAYOUT, [v, -10, 20]), fig.canvas.draw()),
        k1,
    )
    base = per_move(lambda v: png(plot.plot_strain_state(RIG_LAYOUT, [v, -10, 20])), k1)
    print(f"01 strain sliders: live {1e3 * live:.0f} ms, new PNG {1e3 * base:.0f} ms per move, "
          f"ratio {base / live:.1f}")  # fmt: skip

    with tempfile.TemporaryDirectory() as tmp:
        rig_dir = Path(tmp) / "three-segment"
        simulate(3, "combined", 40.0, 0, 0, rig_dir / "test" / "combined", progress=False)
        rig = find_rigs(rig_dir)[0]
        take = rig.test[0]
        clock = process_take(take.path).clock
        ev = reconstruct_take(take, rig, RandomStrains(3), clock)
    frames = np.linspace(0, ev.t.size - 1, args.moves).astype(int)
    fig = scrub_figure(ev, ev.t.size // 2)
    fig.canvas.draw()
    live = per_move(lambda k: (update_scrub_figure(fig, ev, k), fig.canvas.draw()), frames)
    base = per_move(lambda k: png(scrub_figure(ev, k)), frames)
    print(f"05 scrub slider ({ev.t.size} samples): live {1e3 * live:.0f} ms, "
          f"new PNG {1e3 * base:.0f} ms per move, ratio {base / live:.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
