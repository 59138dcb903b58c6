"""hallnb live: live proprioception from a board (or the simulated board).

    hallnb live --port /dev/ttyACM0 --model data/models/strainnet-3seg.npz --manipulator m.json
    hallnb live --port "hallsim://?segments=1&program=twist-circle" --model net.npz --plot

Feeds the protocol frames of the port (:class:`hallnb.rig.board.driver.Driver`, any
pyserial URL) into :class:`hallnb.shape.live.LiveEstimator` and prints, as they arrive, the
estimated tip position (mm, rod base frame) and strains (rad/m) of every ``--every``-th
frame; with ``--plot`` and a display, plots them instead. On a ``hallsim://`` port it
also shows the simulator's true tip for the same sample (:class:`HallsimTruth`), so
the error is visible live.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from typing import TYPE_CHECKING, Any

import numpy as np

from hallnb.errors import HallnbError, InputError
from hallnb.face.cli._args import integer, real
from hallnb.rig.board.driver import DEFAULT_BAUD

if TYPE_CHECKING:
    from hallnb.kernels.manipulator import Manipulator
    from hallnb.rig.board.driver import Driver
    from hallnb.shape.live import LiveEstimator


class HallsimTruth:
    """The true shape behind a ``hallsim://`` stream, looked up by sequence number.

    The simulated board is deterministic given its URL options: this object makes the
    same device, motion and clock as the port (:mod:`hallnb.rig.board.protocol_hallsim`) and
    simulates the chunk of samples that holds a requested ``seq``
    (:func:`hallnb.rig.sim.serialstream.sensor_chunk`), keeping a few chunks cached.

    :meth:`tip` gives the true tip position in the rod's base frame (m), the frame the
    estimator reconstructs in; :meth:`strains` the commanded segment-mean strains.
    """

    def __init__(self, url: str, cache: int = 4) -> None:
        from hallnb.rig.board.protocol_hallsim import hallsim_board

        self._board = hallsim_board(url)
        self._chunk = functools.lru_cache(maxsize=int(cache))(self._simulate_chunk)

    @property
    def manipulator(self):
        """The nominal manipulator of the simulated device (``manipulator.json``)."""
        return self._board["device"].manipulator

    def _simulate_chunk(self, c: int) -> tuple:
        """Chunk ``c`` of the stream: its seq numbers, true tips and commanded strains."""
        from hallnb.rig.sim.serialstream import sensor_chunk

        b = self._board
        ch = sensor_chunk(
            b["device"], b["motion"], b["grid"], b["clock"], b["opts"]["seed"], b["faults"], c
        )
        g = functools.reduce(np.matmul, ch.seg_rel.swapaxes(0, 1))  # base to tip, (n, 4, 4)
        return np.asarray(ch.seq), g[:, :3, 3].copy(), np.asarray(ch.u)

    def _find(self, seq: int) -> tuple[tuple, int]:
        from hallnb.rig.sim.serialstream import CHUNK

        first = max(int(seq) // CHUNK, 0)
        for c in range(first, first + 64):  # a stall shifts seq below k: look further on
            entry = self._chunk(c)
            s = entry[0]
            j = int(np.searchsorted(s, seq))
            if j < s.size and s[j] == seq:
                return entry, j
            if s.size and s[0] > seq:
                break
        raise InputError(f"hallsim truth: no sample with seq {seq}")

    def tip(self, seq: int) -> np.ndarray:
        """True tip position (3,) in the rod base frame (m) of sample ``seq``."""
        entry, j = self._find(seq)
        return entry[1][j]

    def strains(self, seq: int) -> np.ndarray:
        """Commanded segment-mean strains (N, 3) rad/m of sample ``seq``."""
        entry, j = self._find(seq)
        return entry[2][j]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "live",
        help="estimate strains and the tip position live from a board or a pyserial URL",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--port", required=True, help="device (/dev/ttyACM0, COM3) or pyserial URL")
    p.add_argument("--model", required=True, help="strain-network file (.npz, docs/strainnet.md)")
    p.add_argument(
        "--manipulator",
        default=None,
        help="manipulator.json of the rod (default: the simulated device's with hallsim://)",
    )
    p.add_argument(
        "--seconds",
        type=real(0.0, 604800.0, "s", low_open=True),
        default=None,
        help="stop after this long, above 0 to 604800 s (default: when the port closes)",
    )
    p.add_argument(
        "--every",
        type=integer(1, 10**6),
        default=10,
        help="show every N-th frame, 1 to 1000000 (default 10)",
    )
    p.add_argument("--plot", action="store_true", help="plot with matplotlib (needs a display)")
    p.add_argument("--baud", type=int, default=DEFAULT_BAUD, help=f"default {DEFAULT_BAUD}")
    p.add_argument("--banner-timeout", type=float, default=5.0, help="seconds (default 5)")
    p.set_defaults(func=run)


def _load_model(path: str):
    from hallnb.learn.strainnet import read_strainnet

    try:
        return read_strainnet(path)
    except HallnbError as exc:  # a missing, damaged or foreign file, named
        raise InputError(f"--model: {exc}") from exc


def _has_display() -> bool:
    if sys.platform.startswith(("win", "darwin")):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _fmt(v: np.ndarray, scale: float = 1.0, w: int = 6, d: int = 1) -> str:
    return " ".join(f"{x * scale:{w}.{d}f}" for x in np.ravel(v))


def run(args: argparse.Namespace) -> int:
    """Estimate and show the strains and tip of every ``--every``-th frame of ``--port``.

    Parameters
    ----------
    args : argparse.Namespace
        The options of ``hallnb live`` (:func:`register`).

    Returns
    -------
    int
        The exit status: 0 once the port closes or ``--seconds`` have passed.
    """
    from hallnb.rig.board.driver import Driver
    from hallnb.shape.live import LiveEstimator

    model = _load_model(args.model)
    truth = _hallsim_truth(args.port)
    man = _manipulator(args.manipulator, truth)
    est = LiveEstimator(model, man)
    plot = _live_plot(args.plot, man.n_segments, truth)
    errs: list[float] = []
    with Driver(args.port, args.baud, banner_timeout=args.banner_timeout) as drv:
        _open(drv, est, model, truth, args.port)
        print(_column_header(man.n_segments, truth), flush=True)
        n = _stream(drv, est, truth, plot, args, errs)
    print(_summary(n, errs), flush=True)
    return 0


def _hallsim_truth(port: str) -> HallsimTruth | None:
    """The simulator's truth behind a ``hallsim://`` port; None for any other port."""
    if not port.startswith("hallsim://"):
        return None
    from serial import SerialException

    try:
        return HallsimTruth(port)
    except (HallnbError, SerialException) as exc:  # a bad URL, named with its option
        raise InputError(f"--port {port}: {exc}") from exc


def _manipulator(path: str | None, truth: HallsimTruth | None) -> Manipulator:
    """The rod: ``--manipulator``, else the simulated device's."""
    from hallnb.kernels.manipulator import Manipulator

    if path is not None:
        return Manipulator.load(path)
    if truth is not None:
        return truth.manipulator
    raise InputError("--manipulator: needed for a real board (the rod's manipulator.json)")


def _live_plot(wanted: bool, n_segments: int, truth: HallsimTruth | None) -> Any:
    """A live plot if ``--plot`` and there is a display, else None (said on stderr)."""
    if not wanted:
        return None
    if not _has_display():
        print("hallnb live: no display; printing instead of plotting", file=sys.stderr)
        return None
    from hallnb.face.plot import LivePlot

    return LivePlot(n_segments, truth is not None)


def _open(
    drv: Driver, est: LiveEstimator, model: Any, truth: HallsimTruth | None, port: str
) -> None:
    """Open the port, hand its banner to the estimator and print it (and, on hallsim://,
    whether the model was trained on this device)."""
    banner = drv.open()
    est.set_banner(banner)
    print(banner.format())
    if truth is not None:
        from hallnb.learn import same_device
        from hallnb.rig.board.protocol_hallsim import parse_url

        o = parse_url(port)
        trained_on = getattr(model, "nets", [model])[0].metadata.get("trained_on")
        print(f"# {same_device(trained_on, o['segments'], o['device_seed'])}")


def _column_header(n_segments: int, truth: HallsimTruth | None) -> str:
    """The header line of the printed columns."""
    qcols = " ".join(f"q{i + 1}(tor,by,bz)" for i in range(n_segments))
    head = f"{'seq':>7} {'t (s)':>8}  {'tip x y z (mm)':>20}"
    if truth is not None:
        head += f"  {'true x y z (mm)':>20} {'err mm':>7}"
    return f"{head}  {qcols} (rad/m)"


def _stream(
    drv: Driver,
    est: LiveEstimator,
    truth: HallsimTruth | None,
    plot: Any,
    args: argparse.Namespace,
    errs: list[float],
) -> int:
    """Estimate and show the port's frames until it closes or time is up; the frame count."""
    from hallnb.rig.board.reader import Frame

    n = 0
    for ev in drv.events(seconds=args.seconds):
        if not isinstance(ev, Frame):
            if _note_event(ev, est):
                break
            continue
        if ev.error:
            continue
        q, pts = est.estimate_frame(np.asarray(ev.B, dtype=float))
        tip = pts[est.s.size - 1]
        true = truth.tip(ev.seq) if truth is not None else None
        if true is not None:
            errs.append(float(np.linalg.norm(tip - true)))
        n += 1
        if plot is not None:  # every frame plotted, drawn every --every-th
            plot.add(ev.t_board_s, tip, q, true)
            if n % args.every == 0:
                plot.draw()
        elif n % args.every == 0:
            line = f"{ev.seq:7d} {ev.t_board_s:8.3f}  {_fmt(tip, 1e3, 7, 2)}"
            if true is not None:
                line += f"  {_fmt(true, 1e3, 7, 2)} {errs[-1] * 1e3:7.2f}"
            print(f"{line}  {_fmt(q, 1.0, 5, 1)}", flush=True)
    return n


def _note_event(ev: object, est: LiveEstimator) -> bool:
    """Act on an event that is not a frame; True when the port closed."""
    from hallnb.rig.board.driver import Disconnected, Stall
    from hallnb.rig.board.reader import BannerEvent, Diagnostic

    if isinstance(ev, BannerEvent):
        est.set_banner(ev.banner)
        print("# board reset", flush=True)
    elif isinstance(ev, (Diagnostic, Stall)):
        print(f"# {ev}", file=sys.stderr)
    elif isinstance(ev, Disconnected):
        print(f"hallnb live: port closed: {ev}", file=sys.stderr)
        return True
    return False


def _summary(n: int, errs: list[float]) -> str:
    """The closing line: frames seen and, against the truth, the tip error (mm)."""
    msg = f"# {n} frames"
    if errs:
        e = 1e3 * np.asarray(errs)
        msg = (
            "# (beyond the device: the network's own error; fitted to the whole training take, "
            "it may be off by about 1 rad/m even at rest, a few mm at a 240 mm tip)\n" + msg
        )
        msg += f"; tip error vs the simulator's truth: mean {e.mean():.2f} mm, max {e.max():.2f} mm"
    return msg
