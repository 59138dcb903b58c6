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
    "TableArrays",
    "clock_path",
    "data_root",
    "drift_take",
    "ensure_models",
    "ensure_processed",
    "ensure_sim_take",
    "load_table",
    "load_table_arrays",
    "model_path",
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


@dataclass
class TableArrays:
    """Rows of a processed table (docs/groundtruth.md) as arrays, in time order.

    Attributes
    ----------
    t : (n,) board time (s).
    B : (n, S, 3) field (T).
    q : (n, N, 3) strain labels (rad/m).
    label_ok : (n,) bool
        ``label_ok`` of the table: a label to train on. A table without ``label_status``
        (an older one) has every label ok.
    label_status : (n,) int8 or None
        ``label_status`` (:data:`hallnb.data.markerfit.LABEL_OK` ...), None where the table
        has none.
    q_sd : (n, N, 3)
        Standard deviation of each label (rad/m), NaN where the table does not give it.
    """

    t: np.ndarray
    B: np.ndarray
    q: np.ndarray
    label_ok: np.ndarray
    label_status: np.ndarray | None
    q_sd: np.ndarray

    @property
    def flags_known(self) -> bool:
        """Whether the table flags its labels (it has a ``label_status`` column)."""
        return self.label_status is not None

    @property
    def label_flagged(self) -> np.ndarray | None:
        """(n,) bool: a label that is there but not ok (flagged as uncertain); None where
        the table does not flag its labels."""
        if self.label_status is None:
            return None
        return np.all(np.isfinite(self.q.reshape(len(self.q), -1)), axis=1) & ~self.label_ok


def load_table(
    path: str | Path, *, valid_only: bool = True, label_ok_only: bool = False
) -> TableArrays:
    """The rows of a processed table with their label flags and standard deviations.

    Parameters
    ----------
    path : str or Path
        A processed table (Parquet, docs/groundtruth.md).
    valid_only : bool
        Keep the rows with ground truth and no sensor error (``valid``).
    label_ok_only : bool
        Keep the rows whose label is ok as well (``label_ok``: not flagged; a label
        bridged over an occlusion gap is ok): the rows to train on
        (docs/strainnet.md, *Which rows train*). A table without these columns (an older
        one) counts every label as ok.

    Returns
    -------
    TableArrays
    """
    import pandas as pd

    from hallnb.learn.strainnet import arrays_from_table

    df = pd.read_parquet(path)
    if "t" not in df:
        raise InputError(f"{path}: expected a processed table with a 't' column, got {list(df)}")
    df = df.sort_values("t", kind="stable")
    keep = np.ones(len(df), bool)
    if valid_only and "valid" in df:
        keep &= df["valid"].to_numpy(bool)
    n_s = sum(1 for c in df.columns if c.endswith("_x") and c.startswith("B"))
    n_q = sum(1 for c in df.columns if re.fullmatch(r"q\d+_1", str(c)))
    strains = [[f"q{i}_{a}" for a in (1, 2, 3)] for i in range(1, n_q + 1)]
    if "label_ok" in df and "label_status" in df:
        label_ok = df["label_ok"].to_numpy(bool)
    elif "label_status" in df:
        from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_OK

        st = df["label_status"].to_numpy()
        label_ok = (st == LABEL_OK) | (st == LABEL_BRIDGED)
    else:  # an older table: every label is ok
        label_ok = np.ones(len(df), bool)
    if label_ok_only:
        keep &= label_ok
    df = df[keep]
    label_ok = label_ok[keep]
    fields = [[f"B{i}_{a}" for a in "xyz"] for i in range(1, n_s + 1)]
    try:
        t, B, q = arrays_from_table(df, fields, strains, "t")
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc
    status = df["label_status"].to_numpy().astype(np.int8) if "label_status" in df else None
    sd = np.full((len(df), n_q, 3), np.nan)
    for i in range(n_q):
        for a in range(3):
            col = f"q{i + 1}_{a + 1}_sd"
            if col in df:
                sd[:, i, a] = df[col].to_numpy(float)
    # arrays_from_table gives (n, 3) for one group; keep the segment axis: (n, 1, 3)
    return TableArrays(
        t, B.reshape(len(B), n_s, 3), q.reshape(len(q), n_q, 3), label_ok, status, sd
    )


def load_table_arrays(path: str | Path, valid_only: bool = True, *, label_ok_only: bool = False):
    """``(t, B (n, S, 3), q (n, N, 3))`` from a processed table (docs/groundtruth.md).

    With ``valid_only`` the rows without ground truth or with a sensor error are dropped;
    with ``label_ok_only`` the rows with a flagged label too (the rows to train on). The
    label flags and standard deviations of the rows: :func:`load_table`.
    """
    d = load_table(path, valid_only=valid_only, label_ok_only=label_ok_only)
    return d.t, d.B, d.q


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
    d = load_table(table)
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
