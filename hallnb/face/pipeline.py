"""The chain of stages that the notebooks share: takes -> processed tables -> networks.

This is part of the face (ARCHITECTURE.md): it wires stages together and no stage imports
it. Each notebook runs on its own (SPEC section 9): when the previous stage's output is
missing, these helpers make it with the simulator at the notebook's sizes, and say so.

Folder layout under the data root (``data_dir``, default ``<output root>/data``)::

    takes/<name>/               take folders (docs/data.md); simulated ones are named
                                sim-<N>seg-<program>-dev<device_seed>-seed<seed>
    processed/<name>.parquet    training tables (docs/groundtruth.md)
    processed/<name>.clock.json their clock maps (docs/data.md)
    models/<name>.npz           trained strain networks (docs/strainnet.md)

A real rig's takes go in ``takes/`` under any name; notebooks take their names as
parameters.

A take too short to measure the board's clock drift gets the drift of a longer take of the
same board (docs/groundtruth.md): :func:`ensure_processed` gives a simulated test take its
device's training take's drift (:func:`drift_take`); a real rig's takes go through
:func:`hallnb.data.takes.process_rig_takes`.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hallnb.errors import InputError
from hallnb.face.outputs import output_root
from hallnb.paper import DATA

__all__ = [
    "TEST_PROGRAMS",
    "TRAIN_TIME_LIMIT_S",
    "Sizes",
    "clock_path",
    "data_root",
    "drift_take",
    "ensure_models",
    "ensure_processed",
    "ensure_sim_rig",
    "ensure_sim_take",
    "model_path",
    "prepare_inversion_data",
    "prepare_rig_model",
    "processed_path",
    "sim_take_name",
    "sizes",
    "take_seed",
    "training_budget",
    "training_row_counts",
    "training_rows_text",
]

#: The test programs of the paper, per number of segments (Sec. III-B, IV-B, Table III).
TEST_PROGRAMS: dict[int, tuple[str, ...]] = {
    1: ("twist-circle",),
    3: ("cs-y", "cs-yz", "c-torsion", "s-torsion", "combined"),
}


@dataclass(frozen=True)
class Sizes:
    """Take durations (s) for one run; ``None`` means the program's natural length."""

    train_seconds: float
    test_seconds: float | None


def sizes(segments: int, quick: bool) -> Sizes:
    """The training-take length: the paper's 5 min (one segment) and 25 min (three;
    :data:`hallnb.paper.DATA`), or a quick 60 s / 150 s; test programs at their natural
    length, or cut to 40 s when quick."""
    if segments not in (1, 3):
        raise ValueError(f"segments: expected 1 or 3, got {segments!r}")
    if quick:
        return Sizes(60.0 if segments == 1 else 150.0, 40.0)
    return Sizes(60.0 * DATA[segments].minutes, None)


#: Safety net on the training seconds of one network. Epochs and validation early stopping
#: (:func:`training_budget`) end the training, so a seed gives the same networks on any
#: machine; a network that this limit stopped has ``history.stop_reason == "time"``.
TRAIN_TIME_LIMIT_S = 900.0


def training_budget(segments: int, quick: bool) -> dict[str, float]:
    """Most Levenberg-Marquardt epochs per strain network, and the safety time limit.

    Quick: 15 epochs. The paper's sizes: 150 epochs for the one-segment rig (about 19k
    training rows) and 25 for the three-segment one (about 95k rows per network, an
    epoch several times dearer); validation early stopping (6 epochs without a new best)
    may end either sooner. Returns ``{"epochs", "time_limit"}`` for
    :class:`hallnb.learn.strainnet.TrainOptions`.
    """
    if segments not in (1, 3):
        raise ValueError(f"segments: expected 1 or 3, got {segments!r}")
    epochs = 15 if quick else (150 if segments == 1 else 25)
    return {"epochs": epochs, "time_limit": TRAIN_TIME_LIMIT_S}


def take_seed(seed: int, program: str) -> int:
    """The take seed of ``program`` in a run with root ``seed``: the training take uses
    the seed itself, each test program its own offset (so their noise never repeats)."""
    offsets = {"train": 0}
    for progs in TEST_PROGRAMS.values():
        for k, p in enumerate(progs):
            offsets.setdefault(p, 101 + k)
    offsets.setdefault("rate", 201)
    offsets.setdefault("rotate", 202)
    return 1000 * int(seed) + offsets.get(program, 300)


def data_root(data_dir: str | Path | None = None, out_dir: str | Path | None = None) -> Path:
    """``data_dir``, or ``<output root>/data`` (see :func:`hallnb.face.outputs.output_root`)."""
    root = Path(data_dir) if data_dir is not None else output_root(out_dir) / "data"
    root.mkdir(parents=True, exist_ok=True)
    return root


def sim_take_name(segments: int, program: str, seed: int, device_seed: int = 0) -> str:
    return f"sim-{segments}seg-{program}-dev{device_seed}-seed{seed}"


def ensure_sim_take(
    segments: int,
    program: str,
    *,
    seconds: float | None = None,
    seed: int = 0,
    device_seed: int = 0,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """The folder of a simulated take, simulating and writing it if it is missing.

    A take already on disk is reused when its ``take.json`` says it has the requested
    length and its ``manipulator.json`` is the simulator's rig as it is now (the marker
    layout, say, after an upgrade); otherwise it is made again. Prints what it did.
    """
    from hallnb.kernels.manipulator import Manipulator
    from hallnb.rig.sim import default_seconds, make_device, simulate

    want = float(seconds) if seconds is not None else default_seconds(program, segments)
    name = sim_take_name(segments, program, seed, device_seed)
    folder = data_root(data_dir, out_dir) / "takes" / name
    meta = folder / "take.json"
    if meta.exists() and (folder / "serial.log").exists() and (folder / "motive.csv").exists():
        try:
            have = float(json.loads(meta.read_text()).get("seconds", -1))
        except (ValueError, json.JSONDecodeError):
            have = -1.0
        try:
            same_rig = Manipulator.load(folder / "manipulator.json") == (
                make_device(segments, device_seed).manipulator
            )
        except InputError:
            same_rig = False
        if abs(have - want) < 1e-6 and same_rig:
            return folder
    print(f"simulating {name} ({want:g} s) into {folder}")
    simulate(segments, program, want, seed, device_seed, folder, progress=progress)
    return folder


def processed_path(take_dir: str | Path, data_dir: str | Path | None = None) -> Path:
    return data_root(data_dir) / "processed" / f"{Path(take_dir).name}.parquet"


def clock_path(take_dir: str | Path, data_dir: str | Path | None = None) -> Path:
    """``processed/<name>.clock.json``: the clock map of a processed take (docs/data.md)."""
    return data_root(data_dir) / "processed" / f"{Path(take_dir).name}.clock.json"


def drift_take(take_dir: str | Path) -> Path | None:
    """The take whose clock drift a simulated test take of the pipeline is processed with.

    The board's drift is measured best on its longest take; in the pipeline that is the
    device's training take of the same run (:func:`sizes`): for
    ``sim-<N>seg-<program>-dev<D>-seed<S>`` it is ``sim-<N>seg-train-dev<D>-seed<T>`` in the
    same folder, ``T = take_seed(S // 1000, "train")``, when that folder is there. ``None``
    for a training take, a take under another name (a real rig's) or when it is missing.
    """
    take_dir = Path(take_dir)
    m = re.fullmatch(r"sim-(\d+)seg-(.+)-dev(\d+)-seed(\d+)", take_dir.name)
    if m is None or m.group(2) == "train":
        return None
    seed = take_seed(int(m.group(4)) // 1000, "train")
    train = take_dir.parent / sim_take_name(int(m.group(1)), "train", seed, int(m.group(3)))
    return train if (train / "serial.log").exists() else None


def _has_label_columns(table: Path) -> bool:
    """Whether a processed table has the label columns (``label_status``; tables made
    before the smoothed ground truth do not, and are made again)."""
    import pyarrow.parquet as pq

    try:
        return "label_status" in pq.read_schema(table).names
    except (OSError, ValueError):
        return False


def ensure_processed(
    take_dir: str | Path,
    *,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    force: bool = False,
    drift_from: str | Path | None = "auto",
) -> Path:
    """The processed training table of a take (Parquet), made by
    :func:`hallnb.data.takes.process_take` when missing, older than the take or without the
    label columns (made before the smoothed ground truth), with its
    clock map beside it (:func:`clock_path`, :func:`hallnb.data.clock.write_clock_json`).

    ``drift_from`` is a longer take of the same board whose clock drift is the prior of
    this take's (``"auto"``: :func:`drift_take`; ``None``: none): it is processed first
    (this function), and its drift, where it was fitted on it, goes to ``process_take``
    (``drift_ppm``, ``drift_from``); the table is made again when that take's clock file is
    newer.
    """
    from hallnb.data.clock import DRIFT_FITTED, read_clock_json, write_clock_json
    from hallnb.data.takes import process_take

    take_dir = Path(take_dir)
    root = data_root(data_dir, out_dir)
    out = root / "processed" / f"{take_dir.name}.parquet"
    clock_out = clock_path(take_dir, root)
    newest = max((p.stat().st_mtime for p in take_dir.iterdir() if p.is_file()), default=0.0)
    auto = isinstance(drift_from, str) and drift_from == "auto"
    src = drift_take(take_dir) if auto else drift_from
    prior: dict[str, object] = {}
    if src is not None and Path(src).resolve() != take_dir.resolve():
        src = Path(src)
        ensure_processed(src, data_dir=root, drift_from=None)
        src_clock = read_clock_json(clock_path(src, root))
        if src_clock.drift_source == DRIFT_FITTED:
            prior = {"drift_ppm": src_clock.drift_ppm, "drift_from": src.name}
            newest = max(newest, clock_path(src, root).stat().st_mtime)
    stale = out.exists() and not _has_label_columns(out)  # made before the label columns
    if force or stale or not out.exists() or not clock_out.exists() or out.stat().st_mtime < newest:
        via = f" (clock drift of {prior['drift_from']})" if prior else ""
        print(f"processing {take_dir.name} into {out}{via}")
        res = process_take(take_dir, out, **prior)  # type: ignore[arg-type]
        write_clock_json(res, clock_out, take=take_dir.name)
    return out


def training_row_counts(train_rows: Any, split: Any) -> dict[str, int]:
    """What the training rule leaves out of a time-ordered split.

    Parameters
    ----------
    train_rows : (n,) bool
        The rows whose label may train (``label_ok``), in the split's order.
    split : hallnb.learn.strainnet.TimeSplit
        The split of all ``n`` rows.

    Returns
    -------
    dict
        ``valid`` (n), ``trained`` (rows of the training and validation blocks that
        train), ``left_out_flagged`` (rows of those blocks left out: flagged labels),
        ``test_block`` and ``test_block_flagged`` (the test block keeps every row; how
        many of them are flagged).
    """
    rows = np.asarray(train_rows, dtype=bool)
    if rows.shape != (split.n,):
        raise InputError(
            f"train_rows: expected shape ({split.n},) like the split, got {rows.shape}"
        )
    fit = np.r_[rows[split.train], rows[split.val]]
    test = rows[split.test]
    return {
        "valid": int(split.n),
        "trained": int(fit.sum()),
        "left_out_flagged": int((~fit).sum()),
        "test_block": int(test.size),
        "test_block_flagged": int((~test).sum()),
    }


def training_rows_text(counts: dict[str, int]) -> str:
    """One line saying how many rows :func:`training_row_counts` left out, and why."""
    fit = counts["trained"] + counts["left_out_flagged"]
    return (
        f"{counts['trained']} of {fit} training/validation rows train; "
        f"{counts['left_out_flagged']} of {counts['valid']} valid rows left out "
        f"(flagged labels); the test block keeps its {counts['test_block']} rows "
        f"({counts['test_block_flagged']} flagged)"
    )


def model_path(segments: int, seed: int, device_seed: int = 0, data_dir=None, tag: str = "mocap"):
    return (
        data_root(data_dir)
        / "models"
        / f"strainnet-{segments}seg-dev{device_seed}-seed{seed}-{tag}.npz"
    )


def ensure_models(
    segments: int,
    *,
    seed: int = 0,
    device_seed: int = 0,
    quick: bool = True,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    force: bool = False,
    **train_options: object,
) -> Path:
    """The strain networks of a device (one per sensor), trained if missing or older than
    the processed training table.

    Trains on the processed training take of the run (made if missing: the simulator at
    :func:`sizes`, then :func:`ensure_processed`), with time-ordered 70/15/15 splits of its
    valid rows, on those whose label is ok (``label_ok``: the flagged ones are left out of
    the training and validation blocks, docs/strainnet.md; printed), and
    Levenberg-Marquardt (:func:`hallnb.learn.strainnet.train_strainnet`); ``train_options`` go
    to :class:`hallnb.learn.strainnet.TrainOptions` (default: :func:`training_budget`).
    """
    from hallnb.data.tables import read_table
    from hallnb.learn.strainnet import (
        StrainNet,
        StrainNetSet,
        train_strainnet,
        training_source,
    )

    root = data_root(data_dir, out_dir)
    path = model_path(segments, seed, device_seed, root)
    sz = sizes(segments, quick)
    take = ensure_sim_take(
        segments,
        "train",
        seconds=sz.train_seconds,
        seed=take_seed(seed, "train"),
        device_seed=device_seed,
        data_dir=root,
    )
    table = ensure_processed(take, data_dir=root)
    if path.exists() and not force and path.stat().st_mtime >= table.stat().st_mtime:
        return path
    d = read_table(table)
    opts: dict[str, object] = dict(training_budget(segments, quick))
    opts.update(train_options)
    print(
        f"training {segments} strain network(s) on {take.name}: {len(d.B)} valid samples,"
        f" {int((~d.label_ok).sum())} of them with a flagged label"
    )
    net, split = train_strainnet(d.B, d.q, seed=seed, train_rows=d.label_ok, **opts)
    print(f"  {training_rows_text(training_row_counts(d.label_ok, split))}")
    if isinstance(net, StrainNet):  # always a set: load_strainnet(path).predict((n, N, 3))
        net = StrainNetSet([net])
    for n in net.nets:  # which device and take, for hallnb live and readers of the file
        n.metadata["trained_on"] = training_source(take, "mocap")
    path.parent.mkdir(parents=True, exist_ok=True)
    net.save(path)
    return path


def ensure_sim_rig(
    segments: int,
    programs: list[str] | tuple[str, ...] = (),
    *,
    seed: int = 0,
    quick: bool = True,
    device_seed: int = 0,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
) -> dict[str, tuple[Path, Path]]:
    """The training take and the test takes of one simulated rig, made where missing.

    The training take is simulated at :func:`sizes`' training length, each test program at
    its test length, with :func:`take_seed`; each is processed by :func:`ensure_processed`.

    Parameters
    ----------
    segments : int
        1 or 3: the simulated manipulator (:func:`hallnb.rig.sim.make_device`).
    programs : sequence of str
        Test programs (e.g. :data:`TEST_PROGRAMS` ``[segments]``).
    seed : int
        Root seed of the run (:func:`take_seed`).
    quick : bool
        The quick take lengths (:func:`sizes`).
    device_seed : int
        Which simulated rig.
    data_dir, out_dir : str or Path, optional
        The data root (:func:`data_root`).

    Returns
    -------
    dict
        ``"train"`` and each program -> ``(take folder, processed table)``.
    """
    root = data_root(data_dir, out_dir)
    sz = sizes(segments, quick)
    takes = {}
    for program in ("train", *programs):
        folder = ensure_sim_take(
            segments,
            program,
            seconds=sz.train_seconds if program == "train" else sz.test_seconds,
            seed=take_seed(seed, program),
            device_seed=device_seed,
            data_dir=root,
            progress=False,
        )
        takes[program] = (folder, ensure_processed(folder, data_dir=root))
    return takes


def prepare_rig_model(
    segments: int,
    *,
    seed: int = 0,
    quick: bool = True,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    test_programs: list[str] | tuple[str, ...] = (),
    target: str = "pcas",
    truth_net: bool = True,
    **train_options: Any,
) -> Any:
    """Train a simulated rig's strain networks and load its takes (made if missing).

    The takes come from :func:`ensure_sim_rig`; the networks are (re)trained by
    :func:`ensure_models` with ``train_options`` (:class:`hallnb.learn.strainnet.TrainOptions`),
    so notebook 05 finds them at :func:`model_path`. With ``truth_net`` and a simulated take,
    a second set is trained with the same options, split and rows on the true strains
    (``target``) and saved under the tag ``truth``. Both train on the rows whose label is ok
    (``label_ok``; flagged labels are left out of the training and validation blocks,
    docs/strainnet.md); ``train`` and the test takes keep every valid row, for scoring.

    Parameters
    ----------
    segments : int
        1 or 3: the simulated manipulator.
    seed : int
        Root seed of the takes (:func:`take_seed`) and of the networks' initial weights.
    quick : bool
        The quick take lengths and training budget (:func:`sizes`, :func:`training_budget`).
    data_dir, out_dir : str or Path, optional
        The data root (:func:`data_root`).
    test_programs : sequence of str
        Test programs to simulate and load.
    target : {"pcas", "u"}
        The true strains (:data:`hallnb.evaluation.strainnet.TRUTH_TARGETS`).
    truth_net : bool
        Train the networks on the true strains as well.
    **train_options
        To :class:`hallnb.learn.strainnet.TrainOptions`.

    Returns
    -------
    hallnb.evaluation.strainnet.DeviceRun
    """
    from hallnb.evaluation.strainnet import DeviceRun, load_take_arrays
    from hallnb.learn.strainnet import (
        StrainNet,
        StrainNetSet,
        load_strainnet,
        time_ordered_split,
        train_strainnet,
        training_source,
    )

    root = data_root(data_dir, out_dir)
    takes = ensure_sim_rig(segments, test_programs, seed=seed, quick=quick, data_dir=root)
    arrays = {p: load_take_arrays(folder, table, target) for p, (folder, table) in takes.items()}
    train = arrays.pop("train")
    path = ensure_models(
        segments, seed=seed, quick=quick, data_dir=root, force=True, **train_options
    )
    net = load_strainnet(path)
    split = time_ordered_split(len(train.t))
    net_t, path_t = None, None
    if truth_net and train.q_truth is not None:
        if not np.all(np.isfinite(train.q_truth)):
            raise InputError(f"{train.name}: some table rows match no simulator sample")
        print(f"training {segments} network(s) on the true strains ({target}) of the same rows")
        net_t, _ = train_strainnet(
            train.B, train.q_truth, seed=seed, train_rows=train.label_ok, **train_options
        )
        if isinstance(net_t, StrainNet):
            net_t = StrainNetSet([net_t])
        for n in net_t.nets:
            n.metadata["trained_on"] = training_source(takes["train"][0], "truth")
        path_t = model_path(segments, seed, 0, root, tag="truth")
        net_t.save(path_t)
    counts = training_row_counts(train.label_ok, split)
    return DeviceRun(segments, train, split, net, path, net_t, path_t, arrays, counts)


def prepare_inversion_data(
    segments: list[int] | tuple[int, ...],
    *,
    seed: int = 0,
    quick: bool = True,
    device_seed: int = 0,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
) -> dict[int, dict[str, Any]]:
    """Notebook 06's data: per simulated rig, its takes (:func:`ensure_sim_rig` with the
    :data:`TEST_PROGRAMS`) as :func:`hallnb.evaluation.inversion.load_rig_takes` arrays.

    Parameters
    ----------
    segments : sequence of int
        The rigs (1 and/or 3 segments).
    seed, quick, device_seed, data_dir, out_dir
        As in :func:`ensure_sim_rig`.

    Returns
    -------
    dict
        Segments -> :func:`hallnb.evaluation.inversion.load_rig_takes`.
    """
    from hallnb.evaluation.inversion import load_rig_takes

    root = data_root(data_dir, out_dir)
    return {
        n: load_rig_takes(
            ensure_sim_rig(
                n,
                TEST_PROGRAMS[n],
                seed=seed,
                quick=quick,
                device_seed=device_seed,
                data_dir=root,
            ),
            n,
            device_seed,
        )
        for n in segments
    }
