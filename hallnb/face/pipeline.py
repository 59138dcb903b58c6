"""The one road: a data folder's rigs through ground truth, strain networks and shapes.

Notebooks 02-06 run these steps on any data folder (docs/data.md), a lab's or the
simulator's: :func:`open_data` is the only place that knows the difference, and only to
say where the folder is (``data_dir``, or the paper's two rigs simulated under the results
root by :func:`hallnb.rig.sim.folder.write_data_folder`). The data folder is only read;
everything made from it goes under the results root ``OUT``
(:func:`hallnb.face.outputs.output_root`)::

    OUT/data/simulated/<rig>/...              the paper's rigs (no data_dir given)
    OUT/tables/groundtruth/<rig>/<take>.csv   ground truth per intact sensor line
    OUT/tables/clock/<rig>/<take>.json        the clock map (hallnb-clock 1)
    OUT/data/processed/<rig>/<take>.parquet   training tables (docs/groundtruth.md)
    OUT/data/models/<rig>/strainnet.npz       one network per sensor (docs/strainnet.md)
    OUT/tables/predictions/<rig>/<take>.csv   the networks' strains and tip (test takes)

This is the face (ARCHITECTURE.md): it wires the stages and no stage imports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.folder import Rig, Take, check_rigs, find_rigs
from hallnb.errors import InputError
from hallnb.face.outputs import output_root

#: Safety net on the training seconds of one network. Epochs and validation early stopping
#: end the training, so a seed gives the same networks on any machine; a network this
#: limit stopped has ``history.stop_reason == "time"``.
TRAIN_TIME_LIMIT_S = 900.0


def simulated_folder(out_dir: str | Path | None = None) -> Path:
    """``OUT/data/simulated``: where the paper's rigs are simulated when no data is given.

    Parameters
    ----------
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    Path
    """
    return output_root(out_dir) / "data" / "simulated"


def open_data(
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    *,
    quick: bool = True,
    seed: int = 0,
    device_seed: int = 0,
) -> list[Rig]:
    """The rigs of a data folder, checked: every problem of the folder is named at once.

    ``data_dir`` ``None`` means the paper's two rigs, simulated into
    :func:`simulated_folder` where missing (:func:`hallnb.rig.sim.folder.write_data_folder`,
    as ``hallnb reproduce`` does before the notebooks run); a given folder is only read.

    Parameters
    ----------
    data_dir : str or Path, optional
        The data folder (docs/data.md).
    out_dir : str or Path, optional
        The results root.
    quick, seed, device_seed
        The simulated folder's sizes and seeds (unused with ``data_dir``).

    Returns
    -------
    list of Rig
    """
    if data_dir is None:
        from hallnb.rig.sim.folder import write_data_folder

        data_dir = simulated_folder(out_dir)
        print(f"no data_dir: the paper's two rigs, simulated into {data_dir}")
        write_data_folder(data_dir, quick=quick, seed=seed, device_seed=device_seed, progress=False)
    rigs = find_rigs(data_dir)
    problems = check_rigs(rigs)
    if problems:
        raise InputError(f"{data_dir}: {len(problems)} problem(s):\n  " + "\n  ".join(problems))
    for rig in rigs:
        print(
            f"{rig.name}: {rig.manipulator.n_segments} segment(s); "
            f"train {[t.name for t in rig.train]}, test {[t.name for t in rig.test]}"
        )
    return rigs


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
        """``OUT/data/models/<rig>/strainnet.npz``."""
        return self.models / "strainnet.npz"

    def failed(self, take: str) -> Path:
        """``OUT/data/processed/<rig>/<take>.failed.txt``: why a take has no ground truth."""
        return self.processed / f"{take}.failed.txt"


def rig_outputs(rig: Rig, out_dir: str | Path | None = None) -> RigOutputs:
    """The output folders of ``rig`` under the results root.

    Parameters
    ----------
    rig : Rig
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    RigOutputs
    """
    root = output_root(out_dir)
    return RigOutputs(
        groundtruth=root / "tables" / "groundtruth" / rig.name,
        predictions=root / "tables" / "predictions" / rig.name,
        clock=root / "tables" / "clock" / rig.name,
        processed=root / "data" / "processed" / rig.name,
        models=root / "data" / "models" / rig.name,
    )


def process_rig(rig: Rig, out_dir: str | Path | None = None, **options: Any) -> dict[str, Any]:
    """Notebook 03's step: the ground truth of every take of ``rig``.

    The takes go through :func:`hallnb.data.takes.process_rig_takes` (the longest first,
    its clock drift the prior of the others), each with its manipulator. Writes per take
    the training table, its clock map and the ground-truth CSV (module docstring); a take
    that cannot be processed (its field does not follow its tracked strains, as in a
    ``rotate`` take of an undeformed rod) is left out with its reason printed and written
    to :meth:`RigOutputs.failed`. Nothing is written under the rig's folder.

    Parameters
    ----------
    rig : Rig
    out_dir : str or Path, optional
        The results root.
    **options
        To :func:`hallnb.data.takes.process_take`.

    Returns
    -------
    dict
        Take name -> :class:`hallnb.data.takes.ProcessedTake`, training takes first;
        takes without ground truth are absent.
    """
    from hallnb.data.clock import write_clock_json
    from hallnb.data.takes import ground_truth_frame, process_rig_takes

    out = rig_outputs(rig, out_dir)
    for d in (out.groundtruth, out.clock, out.processed):
        d.mkdir(parents=True, exist_ok=True)
    errors: dict[str, str] = {}
    done = process_rig_takes(
        [t.path for t in rig.takes],
        manipulators=[t.manipulator_path for t in rig.takes],
        errors=errors,
        **options,
    )
    for take in rig.takes:
        out.failed(take.name).unlink(missing_ok=True)
        if take.name in errors:
            print(f"{rig.name}/{take.name}: no ground truth: {errors[take.name]}")
            out.failed(take.name).write_text(errors[take.name] + "\n")
            continue
        res = done[take.name]
        res.table.to_parquet(out.processed / f"{take.name}.parquet", index=False)
        write_clock_json(res, out.clock / f"{take.name}.json", take=take.name)
        ground_truth_frame(res).to_csv(out.groundtruth / f"{take.name}.csv", index=False)
    return done


def _newest_input(take: Take) -> float:
    files = [p for p in take.path.iterdir() if p.is_file()]
    if take.manipulator_path is not None:
        files.append(take.manipulator_path)
    return max((p.stat().st_mtime for p in files), default=0.0)


def rig_tables(rig: Rig, out_dir: str | Path | None = None) -> dict[str, pd.DataFrame]:
    """The processed table of every take of ``rig`` with ground truth, made where missing.

    Reads notebook 03's tables (module docstring); where one is missing or older than
    its take's files, :func:`process_rig` makes them all again (and says so). A take
    whose processing failed (:meth:`RigOutputs.failed`) is left out.

    Parameters
    ----------
    rig : Rig
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    dict
        Take name -> its processed table (docs/groundtruth.md), training takes first.
    """
    o = rig_outputs(rig, out_dir)

    def current(take: Take) -> bool:
        for p in (o.processed / f"{take.name}.parquet", o.failed(take.name)):
            if p.is_file() and p.stat().st_mtime >= _newest_input(take):
                return True
        return False

    if not all(current(t) for t in rig.takes):
        print(f"{rig.name}: no current ground truth under {o.processed}; making it")
        process_rig(rig, out_dir)
    return {
        t.name: pd.read_parquet(o.processed / f"{t.name}.parquet")
        for t in rig.takes
        if not o.failed(t.name).is_file()
    }


def ground_truth(rigs: list[Rig], out_dir: str | Path | None = None) -> dict[str, dict]:
    """:func:`process_rig` of every rig, with one line per take of what it gave.

    Parameters
    ----------
    rigs : list of Rig
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    dict
        Rig name -> :func:`process_rig`.
    """
    done = {}
    for rig in rigs:
        done[rig.name] = process_rig(rig, out_dir)
        for name, res in done[rig.name].items():
            c = res.counts
            print(
                f"{rig.name}/{name}: {c['valid_samples']} of {c['sensor_samples']} samples "
                f"with ground truth, {c['process_s']:.1f} s; {res.clock.summary()}"
            )
    return done


def training_budget(n_segments: int, quick: bool) -> int:
    """Most Levenberg-Marquardt epochs per strain network.

    Quick: 15 epochs. The paper's sizes: 150 epochs for a one-segment rig (about 19k
    training rows) and 25 for more segments (about 95k rows per network, an epoch several
    times dearer); validation early stopping (6 epochs without a new best) may end either
    sooner.

    Parameters
    ----------
    n_segments : int
    quick : bool

    Returns
    -------
    int
    """
    return 15 if quick else (150 if n_segments == 1 else 25)


@dataclass
class RigModel:
    """What :func:`train_rig` made: the networks, where they are, and the data they saw.

    ``t``, ``B``, ``q``: the valid rows of the training takes (board time, field,
    labels), each take in time order, the takes in the order of their names; ``label_ok``:
    those whose label may train; ``label_flagged``: those whose label is flagged;
    ``split``: the time-ordered 70/15/15 split of those rows; ``training_rows``:
    :func:`hallnb.learn.training_row_counts`; ``takes``: each training take's
    name and number of rows, in the order of the rows; ``options``: what the training
    was given (seed, epochs, time limit, other options), for a twin trained the same way.
    """

    rig: Rig
    net: Any
    path: Path
    split: Any
    t: np.ndarray
    B: np.ndarray
    q: np.ndarray
    label_ok: np.ndarray
    label_flagged: np.ndarray
    training_rows: dict[str, int]
    takes: tuple[tuple[str, int], ...] = ()
    options: dict[str, Any] = field(default_factory=dict)

    def text(self) -> str:
        """What the training did: rows, split, each network's epochs and stop."""
        from hallnb.learn import training_rows_text

        earth = getattr(self.net, "earth", None)
        lines = [
            f"{self.rig.name}: {len(self.B)} valid training rows, split "
            f"{self.split.sizes()}, networks at {self.path}",
            *(
                [f"  the Earth's field along the chain removed: E = {1e6 * earth} uT (base frame)"]
                if earth is not None
                else []
            ),
            f"  {training_rows_text(self.training_rows)}",
        ]
        for i, net in enumerate(self.net.nets):
            h = net.history
            lines.append(
                f"  segment {i + 1}: {h.epochs} epochs in {h.seconds:.1f} s, best validation "
                f"MSE {h.best_val_mse:.2e} (epoch {h.best_epoch}), stop: {h.stop_reason}"
                + ("  WARNING: stopped by the safety time limit" if h.stop_reason == "time" else "")
            )
        return "\n".join(lines)


def train_rig(
    rig: Rig,
    tables: dict[str, pd.DataFrame],
    out_dir: str | Path | None = None,
    *,
    seed: int = 0,
    quick: bool = True,
    epochs: int | None = None,
    time_limit: float = TRAIN_TIME_LIMIT_S,
    earth: bool | None = None,
    save: bool = True,
    **train_options: Any,
) -> RigModel:
    """Notebook 04's step: one strain network per sensor on the rig's training takes.

    The valid rows of the training takes (in the order of their names) are concatenated
    and split in time order 70/15/15 (:func:`hallnb.learn.strainnet.train_strainnet`); those
    whose label is flagged (``label_ok`` false) are left out of the training and
    validation blocks (docs/strainnet.md). With several segments the networks remove the
    Earth's field that the segments below turn at each sensor
    (:func:`hallnb.learn.earth.train_earth_chain`, docs/strainnet.md: the best of the
    methods measured there); with one there is nothing below a sensor and they are the
    paper's. The set is saved to :attr:`RigOutputs.model` with the rig and takes it was
    trained on.

    Parameters
    ----------
    rig : Rig
    tables : dict
        :func:`rig_tables`.
    out_dir : str or Path, optional
        The results root.
    seed : int
        The networks' initial weights.
    quick : bool
        The quick training budget (:func:`training_budget`).
    epochs : int, optional
        Most epochs per network; None: :func:`training_budget`.
    time_limit : float
        Safety net per network (s).
    earth : bool, optional
        Compensate the Earth's field along the chain; None: with more than one segment.
        False gives the paper's networks (3-10-8-6-3 on the measured field).
    save : bool
        Save the set to :attr:`RigOutputs.model` (where notebook 05 loads it).
    **train_options
        To :class:`hallnb.learn.TrainOptions`.

    Returns
    -------
    RigModel
    """
    from hallnb.data.tables import table_arrays
    from hallnb.learn import training_row_counts, training_source
    from hallnb.learn.earth import train_earth_chain
    from hallnb.learn.strainnet import StrainNet, StrainNetSet, train_strainnet

    names = [t.name for t in rig.train if t.name in tables]
    parts = [table_arrays(tables[name]) for name in names]
    if not parts or sum(len(p.B) for p in parts) < 20:
        raise InputError(
            f"{rig.path / 'train'}: expected at least 20 sensor samples with ground truth "
            f"in the training takes, got {sum(len(p.B) for p in parts)}"
        )
    t, B, q, label_ok, flagged = (
        np.concatenate([getattr(p, k) for p in parts])
        for k in ("t", "B", "q", "label_ok", "label_flagged")
    )
    n_epochs = epochs or training_budget(rig.manipulator.n_segments, quick)
    print(
        f"training {rig.manipulator.n_segments} network(s) of {rig.name}: at most {n_epochs} epochs"
    )
    options = {"seed": seed, "epochs": n_epochs, "time_limit": time_limit, **train_options}
    if earth if earth is not None else rig.manipulator.n_segments > 1:
        net, split = train_earth_chain(B, q, rig.manipulator, label_ok=label_ok, **options)
    else:
        net, split = train_strainnet(B, q, train_rows=label_ok, **options)
    if isinstance(net, StrainNet):
        net = StrainNetSet([net])
    trained_on = {  # which rig and takes; for a simulated take its device (hallnb live)
        **training_source(rig.train[0].path, "mocap"),
        "rig": rig.name,
        "takes": names,
        "source": rig.source(rig.train),
    }
    for n in net.nets:
        n.metadata["trained_on"] = dict(trained_on)
    path = rig_outputs(rig, out_dir).model
    if save:
        path.parent.mkdir(parents=True, exist_ok=True)
        net.save(path)
    counts = training_row_counts(label_ok, split)
    takes = tuple((name, len(p.t)) for name, p in zip(names, parts))
    return RigModel(rig, net, path, split, t, B, q, label_ok, flagged, counts, takes, options)


def load_model(rig: Rig, out_dir: str | Path | None = None, *, seed: int = 0, quick: bool = True):
    """The rig's networks from notebook 04 (:attr:`RigOutputs.model`), trained here at
    :func:`train_rig`'s defaults where missing or older than the training tables.

    Parameters
    ----------
    rig : Rig
    out_dir : str or Path, optional
        The results root.
    seed : int
        Initial weights, where it trains.
    quick : bool
        The quick training budget, where it trains.

    Returns
    -------
    hallnb.learn.strainnet.StrainNetSet
    """
    from hallnb.learn.strainnet import read_strainnet

    o = rig_outputs(rig, out_dir)
    tables = rig_tables(rig, out_dir)
    newest = max(
        (o.processed / f"{t.name}.parquet").stat().st_mtime for t in rig.train if t.name in tables
    )
    if not o.model.is_file() or o.model.stat().st_mtime < newest:
        print(f"{rig.name}: no current networks from notebook 04 at {o.model}; training them")
        return train_rig(rig, tables, out_dir, seed=seed, quick=quick).net
    return read_strainnet(o.model)
