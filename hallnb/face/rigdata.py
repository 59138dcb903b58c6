"""A user's data folder of rigs and takes, and the notebooks' steps on it (docs/data.md).

This is part of the face: it wires the stages (ground truth, strain networks, shape)
together for recorded takes, as :mod:`hallnb.face.pipeline` does for simulated ones. The data
folder is only read; everything made from it goes under the results root ``OUT``::

    DIR/<rig>/manipulator.json            the rig (segments, sensors, markers, rigid bodies)
    DIR/<rig>/train/<take>/serial.log     + motive.csv (+ take.json, manipulator.json)
    DIR/<rig>/test/<take>/serial.log      + motive.csv; <take> names the deformation mode

    OUT/tables/groundtruth/<rig>/<take>.csv   ground truth per intact sensor line
    OUT/tables/predictions/<rig>/<take>.csv   the networks' strains and tip (test takes)
    OUT/tables/clock/<rig>/<take>.json        the clock map (hallnb-clock 1)
    OUT/data/processed/<rig>/<take>.parquet   training tables (docs/groundtruth.md)
    OUT/data/models/<rig>/strainnet.npz       one network per sensor (docs/strainnet.md)

A take folder's own ``manipulator.json`` overrides the rig's. ``DIR`` may also be one rig
folder (it holds ``train/`` or ``test/``) or one take folder of the older layout (its own
``manipulator.json``, ``serial.log``, ``motive.csv``): a rig with that one training take.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError

__all__ = [
    "Rig",
    "RigOutputs",
    "Take",
    "check_out_dir",
    "check_rigs",
    "find_rigs",
    "groundtruth_frame",
    "predict_rig",
    "process_rig",
    "rig_outputs",
    "rig_segments",
    "rig_tables",
    "shape_rows",
    "strain_errors_from_files",
    "train_rig",
]

#: Files every take folder holds; ``manipulator.json`` may be the rig's instead.
TAKE_FILES = ("serial.log", "motive.csv")
ROLES = ("train", "test")
#: Values of the ``status`` column of a ground-truth CSV.
STATUS = ("ok", "sensor_error", "fit_failed", "no_mocap")


@dataclass(frozen=True)
class Take:
    """One take folder of a rig.

    Attributes
    ----------
    name : the folder's name (a test take's names its deformation mode).
    path : the folder.
    manipulator_path : its own ``manipulator.json`` if it has one, else the rig's, else
        ``None`` (a problem :func:`check_rigs` reports).
    """

    name: str
    path: Path
    manipulator_path: Path | None


@dataclass(frozen=True)
class Rig:
    """A rig's folder: its ``manipulator.json`` and its training and test takes.

    Attributes
    ----------
    name : the folder's name, used in every output path.
    path : the folder.
    manipulator_path : ``<path>/manipulator.json`` if present, else ``None``.
    train, test : the take folders under ``train/`` and ``test/``, by name.
    """

    name: str
    path: Path
    manipulator_path: Path | None
    train: tuple[Take, ...]
    test: tuple[Take, ...]

    @property
    def takes(self) -> tuple[Take, ...]:
        """The training takes, then the test takes."""
        return self.train + self.test


def _is_take(folder: Path) -> bool:
    return (folder / "serial.log").exists() or (folder / "motive.csv").exists()


def _subfolders(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def _rig(folder: Path) -> Rig:
    man = folder / "manipulator.json"
    rig_man = man if man.is_file() else None
    groups = {}
    for role in ROLES:
        d = folder / role
        takes = []
        for t in _subfolders(d) if d.is_dir() else []:
            own = t / "manipulator.json"
            takes.append(Take(t.name, t, own if own.is_file() else rig_man))
        groups[role] = tuple(takes)
    return Rig(folder.name, folder, rig_man, groups["train"], groups["test"])


def _layout_hint() -> str:
    return (
        "expected DIR/<rig>/manipulator.json with the takes in DIR/<rig>/train/<take>/ and "
        "DIR/<rig>/test/<take>/ (each with serial.log and motive.csv; docs/data.md)"
    )


def find_rigs(data_dir: str | Path) -> list[Rig]:
    """The rigs of a data folder (docs/data.md), by name.

    ``data_dir`` holds rig folders (each with ``train/`` and/or ``test/``), or is one rig
    folder, or is one take folder of the older layout (then a rig of that one training
    take). A folder of take folders without ``train/`` and ``test/`` is refused with an
    :class:`InputError` that says how to arrange it; nothing is guessed.
    """
    root = Path(data_dir)
    if not root.is_dir():
        raise InputError(f"--data {data_dir}: expected a data folder, it is not a directory")
    if any((root / r).is_dir() for r in ROLES):
        return [_rig(root)]
    if _is_take(root):
        own = root / "manipulator.json"
        take = Take(root.name, root, own if own.is_file() else None)
        return [Rig(root.name, root, take.manipulator_path, (take,), ())]
    rigs, loose = [], []
    for d in _subfolders(root):
        if any((d / r).is_dir() for r in ROLES):
            rigs.append(_rig(d))
        elif _is_take(d) or any(_is_take(s) for s in _subfolders(d)):
            loose.append(d)
    if loose:
        names = ", ".join(str(d) for d in loose[:5]) + (" ..." if len(loose) > 5 else "")
        raise InputError(
            f"--data {data_dir}: {names}: take folders without train/ or test/ around them; "
            f"{_layout_hint()}. Move each training take into <rig>/train/ and each test take "
            "into <rig>/test/"
        )
    if not rigs:
        raise InputError(f"--data {data_dir}: no rig folder in it; {_layout_hint()}")
    return rigs


def check_rigs(rigs: list[Rig], *, read_headers: bool = True) -> list[str]:
    """The problems of a data folder's rigs that would stop the notebooks, one line each.

    Each names the folder and the file: a rig without training takes, a take without
    ``serial.log`` or ``motive.csv``, a take without a ``manipulator.json`` (its own or
    the rig's), a ``manipulator.json`` that does not load, a take name used twice, takes of
    one rig with different segments or sensors, and (``read_headers``) a ``motive.csv``
    whose header does not read or that lacks a marker or rigid body the rig names.
    """
    from hallnb.data.mocap import read_motive_assets
    from hallnb.kernels.manipulator import Manipulator

    problems: list[str] = []
    for rig in rigs:
        if not rig.train:
            problems.append(
                f"{rig.path / 'train'}: no training take (expected train/<take>/ with "
                "serial.log and motive.csv)"
            )
        names = [t.name for t in rig.takes]
        for dup in sorted({n for n in names if names.count(n) > 1}):
            problems.append(
                f"{rig.path}: take name {dup!r} is in train/ and test/; each take needs a "
                "name of its own (it names the output files)"
            )
        shapes: dict[tuple[int, int], str] = {}
        for take in rig.takes:
            for f in TAKE_FILES:
                if not (take.path / f).is_file():
                    problems.append(
                        f"{take.path}: no {f} (a take folder holds {', '.join(TAKE_FILES)})"
                    )
            if take.manipulator_path is None:
                problems.append(
                    f"{take.path}: no manipulator.json, neither in it nor in {rig.path}"
                )
                continue
            try:
                man = Manipulator.load(take.manipulator_path)
            except InputError as exc:
                problems.append(str(exc))
                continue
            shapes.setdefault((man.n_segments, len(man.sensor_s)), take.name)
            csv = take.path / "motive.csv"
            if not read_headers or not csv.is_file():
                continue
            try:
                assets = read_motive_assets(csv)
            except InputError as exc:
                problems.append(str(exc))
                continue
            bodies = assets.get("Rigid Body", [])
            wanted = [man.base_body] + ([man.tip_body] if man.tip_body else [])
            for body in wanted:
                if body not in bodies:
                    problems.append(
                        f"{csv}: expected the rigid body {body!r} that {take.manipulator_path} "
                        f"names, got rigid bodies {bodies}"
                    )
            if man.markers is not None:
                have = set(assets.get("Marker", []))
                lack = [m for m in man.markers.names if m not in have]
                if lack:
                    problems.append(
                        f"{csv}: expected the markers {lack} that {take.manipulator_path} "
                        f"names, got markers {sorted(have)}"
                    )
        if len(shapes) > 1:
            problems.append(
                f"{rig.path}: takes of different rigs in one folder (segments, sensors: "
                f"{ {k: v for k, v in shapes.items()} }); one rig folder per manipulator"
            )
    return problems


def check_out_dir(data_dir: str | Path, out: str | Path) -> Path:
    """``out``, resolved, refused where it lies inside ``data_dir`` or holds it."""
    data = Path(data_dir).resolve()
    o = Path(out).resolve()
    if o == data or data in o.parents:
        raise InputError(
            f"--out {out}: expected a folder outside the data folder {data} (it is never "
            "written to), got one inside it"
        )
    if o in data.parents:
        raise InputError(
            f"--out {out}: expected a folder that does not hold the data folder {data}, "
            "got one of its parents; pick a results folder of its own"
        )
    return o


# --------------------------------------------------------------------- outputs


@dataclass(frozen=True)
class RigOutputs:
    """Where one rig's results go under a results root (module docstring)."""

    groundtruth: Path
    predictions: Path
    clock: Path
    processed: Path
    models: Path

    @property
    def model(self) -> Path:
        return self.models / "strainnet.npz"


def rig_outputs(out_root: str | Path, rig: Rig) -> RigOutputs:
    """The output folders of ``rig`` under the results root ``out_root``."""
    root = Path(out_root)
    return RigOutputs(
        groundtruth=root / "tables" / "groundtruth" / rig.name,
        predictions=root / "tables" / "predictions" / rig.name,
        clock=root / "tables" / "clock" / rig.name,
        processed=root / "data" / "processed" / rig.name,
        models=root / "data" / "models" / rig.name,
    )


def _strain_columns(n_segments: int) -> list[str]:
    return [f"q{i}_k{k}" for i in range(1, n_segments + 1) for k in (1, 2, 3)]


def _t_us_printed(t_board_s: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t_board_s, dtype=float) * 1e6).astype(np.int64) % (1 << 32)


def groundtruth_frame(processed: Any) -> pd.DataFrame:
    """The ground-truth CSV of a processed take (:class:`hallnb.data.takes.ProcessedTake`).

    One row per intact sensor line: ``seq``, ``t_us`` (as the board printed it, modulo
    2**32), ``t_mocap_s`` (the clock map's Motive time, s, in the CSV's own time base
    Frame / rate), ``q{i}_k1..k3`` per segment (rad/m: torsion, bending y, bending z; NaN
    where there is no ground truth), ``q{i}_k1_sd..k3_sd`` (the label's standard deviation,
    rad/m; NaN where unknown), ``label`` (``ok``, ``uncertain`` (flagged: left out of
    training), ``bridged`` (over an occlusion gap by the motion prior) or ``none``) and
    ``status`` (:data:`STATUS`: ``ok``, ``sensor_error``, ``fit_failed`` (the marker fit did
    not converge) or ``no_mocap`` (occluded, or outside the mocap recording)).
    """
    from hallnb.data.tables import strain_columns, strain_sd_columns, table_sizes

    tab = processed.table
    t = tab["t"].to_numpy(float)
    n_seg = table_sizes(tab)[1]
    out = pd.DataFrame(
        {
            "seq": tab["seq"].to_numpy(np.int64) if "seq" in tab else np.arange(t.size),
            "t_us": _t_us_printed(t),
            "t_mocap_s": processed.clock.to_mocap(t),
        }
    )
    for i in range(1, n_seg + 1):
        for k, col in enumerate(strain_columns(i), 1):
            out[f"q{i}_k{k}"] = tab[col].to_numpy(float)
    for i in range(1, n_seg + 1):
        for k, col in enumerate(strain_sd_columns(i), 1):
            out[f"q{i}_k{k}_sd"] = tab[col].to_numpy(float) if col in tab else np.nan
    names = np.array(["ok", "uncertain", "bridged", "none"])
    if "label_status" in tab:
        ls = np.clip(tab["label_status"].to_numpy(np.int64), 0, 3)
    else:
        ls = np.where(tab["truth_ok"].to_numpy(bool), 0, 3)
    out["label"] = names[ls]
    fit_bad = tab["fit_status"].to_numpy() != 0 if "fit_status" in tab else np.zeros(t.size, bool)
    status = np.where(
        tab["valid"].to_numpy(bool),
        "ok",
        np.where(
            ~tab["sensor_ok"].to_numpy(bool),
            "sensor_error",
            np.where(fit_bad, "fit_failed", "no_mocap"),
        ),
    )
    out["status"] = status
    return out


# --------------------------------------------------------------------- the steps


def process_rig(rig: Rig, out_root: str | Path, **options: Any) -> dict[str, Any]:
    """Notebook 03's step: the ground truth of every take of ``rig``.

    The takes go through :func:`hallnb.data.takes.process_rig_takes` (the longest first,
    its clock drift the prior of the others), each with its manipulator. Writes, per take,
    ``OUT/tables/groundtruth/<rig>/<take>.csv`` (:func:`groundtruth_frame`),
    ``OUT/tables/clock/<rig>/<take>.json`` (:func:`hallnb.data.clock.write_clock_json`) and
    the training table ``OUT/data/processed/<rig>/<take>.parquet``; nothing under the
    rig's folder. ``options`` go to :func:`hallnb.data.takes.process_take`.

    Returns
    -------
    dict
        Take name -> :class:`hallnb.data.takes.ProcessedTake`, training takes first.
    """
    from hallnb.data.clock import write_clock_json
    from hallnb.data.takes import process_rig_takes

    out = rig_outputs(out_root, rig)
    takes = list(rig.takes)
    done = process_rig_takes(
        [t.path for t in takes], manipulators=[t.manipulator_path for t in takes], **options
    )
    for d in (out.groundtruth, out.clock, out.processed):
        d.mkdir(parents=True, exist_ok=True)
    for take in takes:
        res = done[take.name]
        res.table.to_parquet(out.processed / f"{take.name}.parquet", index=False)
        write_clock_json(res, out.clock / f"{take.name}.json", take=take.name)
        groundtruth_frame(res).to_csv(out.groundtruth / f"{take.name}.csv", index=False)
    return done


def rig_tables(rig: Rig, out_root: str | Path) -> dict[str, pd.DataFrame]:
    """The processed table of every take of ``rig``, made where one is missing.

    Reads ``OUT/data/processed/<rig>/<take>.parquet`` (notebook 03's ground truth); where
    some take's table is missing, :func:`process_rig` makes them all (and says so). Nothing
    is simulated and nothing is written under the rig's folder.

    Parameters
    ----------
    rig : Rig
        The rig (:func:`find_rigs`).
    out_root : str or Path
        The results root.

    Returns
    -------
    dict
        Take name -> its processed table (docs/groundtruth.md), training takes first.
    """
    o = rig_outputs(out_root, rig)
    paths = {t.name: o.processed / f"{t.name}.parquet" for t in rig.takes}
    if not all(p.is_file() for p in paths.values()):
        print(f"{rig.name}: no ground truth from notebook 03 under {o.processed}; making it")
        process_rig(rig, out_root)
    return {name: pd.read_parquet(p) for name, p in paths.items()}


def rig_segments(tables: dict[str, pd.DataFrame], rig: Rig) -> int:
    """The number of segments of ``rig``: the ``q{i}_1`` columns of its first training table.

    Parameters
    ----------
    tables : dict
        :func:`rig_tables`.
    rig : Rig
        The rig (it has a training take).

    Returns
    -------
    int
    """
    columns = tables[rig.train[0].name].columns
    return sum(1 for c in columns if c.startswith("q") and c.endswith("_1"))


@dataclass
class RigModel:
    """What :func:`train_rig` made: the networks, where they are, and the data they saw.

    ``B``, ``q``: the valid rows of the training takes, in the order of the split;
    ``label_ok``: those that trained (within the training and validation blocks);
    ``label_flagged``: those whose label is flagged, None where a table does not say;
    ``training_rows``: :func:`hallnb.face.pipeline.training_row_counts`.
    """

    net: Any
    path: Path
    split: Any
    B: np.ndarray
    q: np.ndarray
    label_ok: np.ndarray | None = None
    label_flagged: np.ndarray | None = None
    training_rows: dict[str, int] | None = None


def train_rig(
    rig: Rig,
    processed: dict[str, Any],
    out_root: str | Path,
    *,
    seed: int = 0,
    epochs: int = 15,
    time_limit: float = 900.0,
    **train_options: Any,
) -> RigModel:
    """Notebook 04's step: one strain network per sensor on the rig's training takes.

    The valid rows of the training takes (in the order of their names) are concatenated
    and split in time order 70/15/15 (:func:`hallnb.learn.strainnet.train_strainnet`); those
    whose label is flagged (``label_ok`` false in the processed table) are left out of the
    training and validation blocks (docs/strainnet.md). The set is saved to
    ``OUT/data/models/<rig>/strainnet.npz``. ``processed`` maps each take's name to its
    :class:`hallnb.data.takes.ProcessedTake` or its processed table.
    """
    from hallnb.data.tables import table_arrays
    from hallnb.face.pipeline import training_row_counts
    from hallnb.learn.strainnet import StrainNet, StrainNetSet, train_strainnet

    if not rig.train:
        raise InputError(f"{rig.path / 'train'}: no training take")
    tables = [getattr(processed[t.name], "table", processed[t.name]) for t in rig.train]
    parts = [table_arrays(tab, sort=False) for tab in tables]
    B = np.concatenate([p.B for p in parts])
    q = np.concatenate([p.q for p in parts])
    label_ok = np.concatenate([p.label_ok for p in parts])
    flags = [p.label_flagged for p in parts]
    flagged = None if any(f is None for f in flags) else np.concatenate(flags)
    if len(B) < 20:
        raise InputError(
            f"{rig.path / 'train'}: expected at least 20 sensor samples with ground truth, "
            f"got {len(B)}"
        )
    net, split = train_strainnet(
        B,
        q,
        seed=seed,
        epochs=epochs,
        time_limit=time_limit,
        train_rows=label_ok,
        **train_options,
    )
    if isinstance(net, StrainNet):
        net = StrainNetSet([net])
    for n in net.nets:
        n.metadata["trained_on"] = {
            "rig": rig.name,
            "takes": [t.name for t in rig.train],
            "labels": "mocap",
            "source": "recorded",
        }
    path = rig_outputs(out_root, rig).model
    path.parent.mkdir(parents=True, exist_ok=True)
    net.save(path)
    counts = training_row_counts(label_ok, split)
    return RigModel(net, path, split, B, q, label_ok, flagged, counts)


def predict_rig(rig: Rig, model: Any, out_root: str | Path, **options: Any) -> dict[str, Any]:
    """Notebook 05's step: the shape of every test take of ``rig`` from its networks.

    Each test take is evaluated (:func:`hallnb.evaluation.shape.evaluate_take`) with its
    manipulator and the clock map of its ground truth, read from
    ``OUT/tables/clock/<rig>/<take>.json`` (:func:`process_rig`), so the files agree; and
    ``OUT/tables/predictions/<rig>/<take>.csv`` is written: ``seq``, ``t_us``,
    ``t_mocap_s``, ``q{i}_k1..k3`` (rad/m) from the networks and ``tip_x``, ``tip_y``,
    ``tip_z`` (m, in the rod's base frame: x along the clamped rod).

    Returns
    -------
    dict
        Test take name -> :class:`hallnb.evaluation.shape.ShapeEvaluation`.
    """
    from hallnb.data.clock import read_clock_json
    from hallnb.evaluation.shape import evaluate_take

    out = rig_outputs(out_root, rig)
    out.predictions.mkdir(parents=True, exist_ok=True)
    evals = {}
    for take in rig.test:
        clock = read_clock_json(out.clock / f"{take.name}.json")
        ev = evaluate_take(
            take.path,
            model,
            name=take.name,
            clock=clock,
            manipulator=take.manipulator_path,
            **options,
        )
        n_seg = ev.q_pred.shape[1]
        df = pd.DataFrame(
            {
                "seq": np.asarray(ev.seq, dtype=np.int64),
                "t_us": _t_us_printed(ev.t),
                "t_mocap_s": clock.to_mocap(ev.t),
            }
        )
        for col, v in zip(_strain_columns(n_seg), ev.q_pred.reshape(len(ev.t), -1).T):
            df[col] = v
        for a, ax in enumerate("xyz"):
            df[f"tip_{ax}"] = ev.shape.tip[:, a]
        df.to_csv(out.predictions / f"{take.name}.csv", index=False)
        evals[take.name] = ev
    return evals


def _flags_of_take(out: RigOutputs, name: str) -> pd.DataFrame | None:
    """``seq``, ``t_us`` and ``label_flagged`` of the rows of a take's processed table, or
    None where the table is missing or does not flag its labels."""
    path = out.processed / f"{name}.parquet"
    if not path.is_file():
        return None
    from hallnb.data.tables import table_arrays

    tab = pd.read_parquet(path)
    if "label_status" not in tab or "t" not in tab:
        return None
    t = tab["t"].to_numpy(float)
    flagged = table_arrays(tab, valid_only=False, sort=False).label_flagged
    return pd.DataFrame(
        {
            "seq": tab["seq"].to_numpy(np.int64) if "seq" in tab else np.arange(t.size),
            "t_us": _t_us_printed(t),
            "label_flagged": flagged,
        }
    )


def strain_errors_from_files(rig: Rig, out_root: str | Path) -> pd.DataFrame:
    """Per-axis strain errors (rad/m) of each test take, from its output files.

    The predictions CSV against the ground-truth CSV, matched on ``(seq, t_us)``, rows
    with status ``ok`` only; one row per (take, axis) with :func:`hallnb.evaluation.strainnet.
    error_rows`' columns (``max_abs``, ``mean_abs``, ``median_abs``, ``p95_abs``,
    ``p99_abs``, ``rmse``, ``n``, ``label_flagged``), plus ``all`` pooling the test takes.
    The label flags come from the take's processed table
    (``OUT/data/processed/<rig>/<take>.parquet``, matched on ``(seq, t_us)``); where some
    scored label is flagged, the take comes again over its unflagged labels only
    (``<take> (unflagged labels)``). Without flags (no table, or an older one)
    ``label_flagged`` is NaN.
    """
    from hallnb.evaluation.strainnet import error_rows

    out = rig_outputs(out_root, rig)
    cases, pooled = {}, []
    for take in rig.test:
        gt_path = out.groundtruth / f"{take.name}.csv"
        pr_path = out.predictions / f"{take.name}.csv"
        for p in (gt_path, pr_path):
            if not p.is_file():
                raise InputError(f"{p}: no such file (run notebooks 03 and 05 first)")
        gt = pd.read_csv(gt_path)
        pr = pd.read_csv(pr_path)
        gt = gt[gt["status"] == "ok"]
        cols = [c for c in gt.columns if re.fullmatch(r"q\d+_k\d", c)]
        m = gt.merge(pr, on=["seq", "t_us"], suffixes=("_gt", "_pred"))
        n_seg = len(cols) // 3
        qt = m[[f"{c}_gt" for c in cols]].to_numpy(float).reshape(-1, n_seg, 3)
        qp = m[[f"{c}_pred" for c in cols]].to_numpy(float).reshape(-1, n_seg, 3)
        fl = _flags_of_take(out, take.name)
        flagged = None
        if "label" in m:  # the ground-truth CSV says which labels are flagged
            flagged = m["label"].eq("uncertain").to_numpy(bool)
        elif fl is not None:
            mf = m[["seq", "t_us"]].merge(fl, on=["seq", "t_us"], how="left")
            flagged = mf["label_flagged"].eq(True).to_numpy(bool)  # unmatched: not flagged
        cases[take.name] = (qt, qp, flagged)
        pooled.append((qt, qp, flagged))
    if len(pooled) > 1:
        fs = [f for _, _, f in pooled]
        cases["all"] = (
            np.concatenate([a for a, _, _ in pooled]),
            np.concatenate([b for _, b, _ in pooled]),
            None if any(f is None for f in fs) else np.concatenate(fs),
        )
    df = error_rows(cases)
    return df.rename(columns={"case": "take"})


def shape_rows(rig: Rig, evals: dict[str, Any]) -> pd.DataFrame:
    """One row per test take (named after its folder): the reconstruction against the
    tracked shape on the sensor samples, mm. A tip rigid body gives ``tip_mean_mm`` and
    ``tip_max_mm``; markers give ``m{j}_mean_mm`` per marker and ``marker_max_mm``; with
    ``samples`` (sensor samples) and ``tracked`` (those with a tracked reference).
    """
    from hallnb.shape.reconstruct import marker_distances, tip_errors

    rows = []
    for name, ev in evals.items():
        row: dict[str, Any] = {
            "rig": rig.name,
            "take": name,
            "segments": ev.manipulator.n_segments,
            "samples": int(ev.t.size),
        }
        if ev.tracked_tip is not None:
            e = 1e3 * tip_errors(ev.shape.tip, ev.tracked_tip)
            ok = np.isfinite(e)
            row.update(tracked=int(ok.sum()), tip_mean_mm=float(np.mean(e[ok])))
            row["tip_max_mm"] = float(np.max(e[ok]))
        elif ev.tracked_markers is not None and ev.shape.markers is not None:
            e = 1e3 * marker_distances(ev.shape.markers, ev.tracked_markers)
            row["tracked"] = int(np.all(np.isfinite(e), axis=1).sum())
            for j in range(e.shape[1]):
                row[f"m{j + 1}_mean_mm"] = float(np.nanmean(e[:, j]))
            row["marker_max_mm"] = float(np.nanmax(e))
        rows.append(row)
    return pd.DataFrame(rows)
