"""The steps of notebook 02 (acquisition): what to record and simulate, and where.

Wiring only (ARCHITECTURE.md): the recording goes through
:func:`hallnb.rig.board.recorder.record_take`, the simulated takes through
:func:`hallnb.face.pipeline.ensure_sim_take`; what they hold is read by
:mod:`hallnb.evaluation.acquisition`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from hallnb.face import pipeline
from hallnb.face.outputs import save_figure
from hallnb.rig.board.recorder import Recording

__all__ = [
    "AcquisitionRun",
    "chain_takes",
    "earth_field_takes",
    "plan",
    "record",
    "save_train_fields",
    "train_take_name",
]


@dataclass(frozen=True)
class AcquisitionRun:
    """What one run of notebook 02 does.

    Attributes
    ----------
    root : Path
        The data root: simulated takes and the recording go under ``root / "takes"``.
    port : str
        The port or pyserial URL to record from.
    record_seconds : float
        Wall seconds to record (s).
    segments : tuple of int
        The segment counts to simulate.
    own_takes : bool
        A ``data_dir`` of takes was given: they are checked, nothing is simulated.
    record : bool
        Record from ``port`` (not when it is the simulated board and ``own_takes``).
    simulate : bool
        Simulate the takes of the data chain (``generate`` and not ``own_takes``).
    quick : bool
        The quick take lengths (:func:`hallnb.face.pipeline.sizes`).
    t_start : float
        ``time.monotonic()`` at the start of the run (s).
    """

    root: Path
    port: str
    record_seconds: float
    segments: tuple[int, ...]
    own_takes: bool
    record: bool
    simulate: bool
    quick: bool
    t_start: float


def plan(
    port: str,
    *,
    out_dir: str | None = None,
    data_dir: str | None = None,
    quick: bool = True,
    record_seconds: float | None = None,
    segments: int | list[int] = (1, 3),
    generate: bool = True,
) -> AcquisitionRun:
    """The run of notebook 02 for its parameters; prints where the takes go.

    Parameters
    ----------
    port : str
        The port or pyserial URL to record from (``hallsim://...``, ``/dev/ttyACM0``).
    out_dir : str, optional
        The results root (:func:`hallnb.face.outputs.output_root`).
    data_dir : str, optional
        A folder of your takes: checked, nothing simulated and nothing written there.
    quick : bool
        The small sizes: 3 s of recording instead of 30 s when ``record_seconds`` is None,
        and the quick take lengths.
    record_seconds : float, optional
        Wall seconds to record (s).
    segments : int or list of int
        The segment counts to simulate (1 and/or 3).
    generate : bool
        Simulate the takes of the data chain too.

    Returns
    -------
    AcquisitionRun
    """
    t_start = time.monotonic()
    seconds = record_seconds or (3.0 if quick else 30.0)
    seg = (segments,) if isinstance(segments, int) else tuple(int(s) for s in segments)
    own_takes = data_dir is not None
    root = pipeline.data_root(None, out_dir)
    print(f"data root: {root}; record {seconds:g} s from {port}")
    if own_takes:
        print(f"data_dir given: your takes in {data_dir} are checked; nothing is simulated")
    return AcquisitionRun(
        root=root,
        port=port,
        record_seconds=seconds,
        segments=seg,
        own_takes=own_takes,
        record=not (own_takes and port.startswith("hallsim://")),
        simulate=generate and not own_takes,
        quick=quick,
        t_start=t_start,
    )


def record(run: AcquisitionRun, take_name: str = "recorded") -> Recording | None:
    """Record ``run.record_seconds`` from ``run.port`` into ``<root>/takes/<take_name>``.

    The folder is replaced if it exists; in JupyterLab the field is drawn while it records
    (:class:`hallnb.rig._plot.LiveFieldPlot`). From the simulated board, its manipulator is
    saved beside the log (``manipulator.json``), for a complete take folder. Prints what
    was recorded.

    Parameters
    ----------
    run : AcquisitionRun
        From :func:`plan`.
    take_name : str
        The take folder's name.

    Returns
    -------
    Recording or None
        :func:`hallnb.rig.board.recorder.record_take`'s; ``None`` when ``run.record`` is
        false (the simulated board with your takes).
    """
    from hallnb.face.interactive import is_interactive
    from hallnb.rig._plot import LiveFieldPlot
    from hallnb.rig.board.protocol_hallsim import parse_url
    from hallnb.rig.board.recorder import record_take
    from hallnb.rig.sim import make_device

    if not run.record:
        print(
            "no recording: port is the simulated board and data_dir is given"
            " (set port to your board)"
        )
        return None
    port = run.port
    rec_dir = run.root / "takes" / take_name
    live = LiveFieldPlot(window_s=10.0) if is_interactive() else None
    hooks = {"on_event": live.on_event, "progress": live.on_progress} if live else {}
    rec = record_take(port, run.record_seconds, rec_dir, if_exists="replace", **hooks)
    if port.startswith("hallsim://"):  # the simulated board's manipulator, for a complete folder
        u = parse_url(port)
        make_device(u["segments"], u["device_seed"]).manipulator.save(rec_dir / "manipulator.json")
    cap, s = rec.capture, rec.summary
    print(
        f"{rec_dir}: {cap.n_frames} frames of {cap.n_sensors} sensor(s) in {s.elapsed_s:.1f} s "
        f"({s.end_reason}); delivered {rec.delivered_hz:.0f} frames/s, board rate "
        f"{rec.frame_rate_hz:.2f} Hz\n{cap.banner.format()}"
    )
    return rec


def train_take_name(segments: int) -> str:
    """The name of a simulated rig's training take in :func:`chain_takes`."""
    return f"{segments}seg train"


def chain_takes(
    run: AcquisitionRun,
    data_dir: str | Path | None = None,
    *,
    seed: int = 0,
    device_seed: int = 0,
) -> dict[str, Path]:
    """The takes of the data chain: your takes, or the simulated ones, made where missing.

    With your takes (``run.own_takes``): every folder under ``data_dir`` with a
    ``serial.log``, named by its path relative to ``data_dir``. Otherwise, when
    ``run.simulate``, for each segment count the training take and the paper's test programs
    (:data:`hallnb.face.pipeline.TEST_PROGRAMS`) at :func:`hallnb.face.pipeline.sizes`, from one
    simulated device (:func:`hallnb.face.pipeline.ensure_sim_take`; a take on disk at the
    right length is reused).

    Parameters
    ----------
    run : AcquisitionRun
        From :func:`plan`.
    data_dir : str or Path, optional
        The folder of your takes (with ``run.own_takes``).
    seed : int
        Root of the take seeds (:func:`hallnb.face.pipeline.take_seed`).
    device_seed : int
        The simulated device, shared by all its takes.

    Returns
    -------
    dict
        Take name (``"<n>seg <program>"`` for simulated takes) -> take folder.
    """
    takes: dict[str, Path] = {}
    if run.own_takes:
        for p in sorted(pipeline.data_root(data_dir).glob("**/serial.log")):
            takes[str(p.parent.relative_to(data_dir))] = p.parent
    elif run.simulate:
        for n in run.segments:
            sz = pipeline.sizes(n, run.quick)
            for program in ("train", *pipeline.TEST_PROGRAMS[n]):
                sec = sz.train_seconds if program == "train" else sz.test_seconds
                name = train_take_name(n) if program == "train" else f"{n}seg {program}"
                takes[name] = pipeline.ensure_sim_take(
                    n,
                    program,
                    seconds=sec,
                    seed=pipeline.take_seed(seed, program),
                    device_seed=device_seed,
                    data_dir=run.root,
                )
    return takes


def save_train_fields(
    run: AcquisitionRun, takes: dict[str, Path], out_dir: str | None = None
) -> list[Path]:
    """The field of each simulated training take over its first minute, saved as
    ``figures/02_fields_train_<n>seg.png``
    (:func:`hallnb.evaluation.acquisition.plot_train_fields`).

    Parameters
    ----------
    run : AcquisitionRun
        From :func:`plan`; nothing is drawn unless ``run.simulate``.
    takes : dict
        :func:`chain_takes`.
    out_dir : str, optional
        The results root.

    Returns
    -------
    list of Path
        The figures written.
    """
    from hallnb.evaluation.acquisition import plot_train_fields
    from hallnb.rig.board.reader import read_capture

    paths = []
    for n in run.segments if run.simulate else ():
        c = read_capture(takes[train_take_name(n)] / "serial.log")
        fig = plot_train_fields(c, n)
        paths.append(save_figure(fig, f"02_fields_train_{n}seg", out_dir))
    return paths


def earth_field_takes(
    run: AcquisitionRun, takes: dict[str, Path], *, seed: int = 0, device_seed: int = 0
) -> tuple[dict[int, Path], dict[int, Path]]:
    """The takes of the Earth-field check: per simulated rig, its training take and a
    ``rotate`` take of the same device (the undeformed rod turned by +-150 deg about the
    vertical, then tilted by 30 deg all around), simulated where missing.

    Parameters
    ----------
    run : AcquisitionRun
        From :func:`plan`; no takes unless ``run.simulate``.
    takes : dict
        :func:`chain_takes`.
    seed : int
        Root of the take seeds.
    device_seed : int
        The simulated device.

    Returns
    -------
    train, rotate : dict of int to Path
        Segments -> take folder, in the order of ``run.segments``.
    """
    train, rotate = {}, {}
    for n in run.segments if run.simulate else ():
        train[n] = takes[train_take_name(n)]
        rotate[n] = pipeline.ensure_sim_take(
            n,
            "rotate",
            seed=pipeline.take_seed(seed, "rotate"),
            device_seed=device_seed,
            data_dir=run.root,
        )
    return train, rotate
