"""Notebook 05's steps (shape reconstruction): finding or making the takes, saving figures.

This is part of the face (ARCHITECTURE.md): it runs the stages in order and writes the
outputs; the scoring is in :mod:`hallnb.evaluation.shape`.

- :func:`reconstruct_rigs`: a data folder of rigs (docs/data.md): ground truth and
  networks where notebooks 03 and 04 left none, then every test take reconstructed
  (:func:`hallnb.face.rigdata.predict_rig`) and scored against its tracked shape and its
  ground-truth file;
- :func:`evaluate_test_takes`: the simulated test programs of each rod with notebook
  04's networks (:func:`hallnb.face.pipeline.ensure_models`), each take evaluated by
  :func:`hallnb.evaluation.shape.evaluate_take`;
- :func:`save_take_figures`: the snapshots (Fig. 9 and 10 style) and the error over time
  of every evaluated take.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from hallnb.evaluation import shape as E

__all__ = [
    "RigReconstruction",
    "evaluate_test_takes",
    "reconstruct_rigs",
    "save_take_figures",
]


@dataclass(frozen=True, eq=False)
class RigReconstruction:
    """What :func:`reconstruct_rigs` found on a data folder of rigs.

    Attributes
    ----------
    shapes : pandas.DataFrame
        One row per test take (:func:`hallnb.face.rigdata.shape_rows`: ``rig``, ``take``,
        ``segments``, ``samples``, ``tracked`` and the tip or marker errors, mm); empty
        without test takes.
    strains : pandas.DataFrame
        The strain errors of the prediction files against the ground-truth files, one row
        per rig, take and axis (:func:`hallnb.face.rigdata.strain_errors_from_files`,
        rad/m); empty without test takes.
    results : dict
        :func:`hallnb.evaluation.shape.rig_results`, for ``record_results``.
    evals : dict
        Rig name -> test take -> :class:`hallnb.evaluation.shape.ShapeEvaluation`.
    """

    shapes: pd.DataFrame
    strains: pd.DataFrame
    results: dict
    evals: dict[str, dict[str, E.ShapeEvaluation]] = field(default_factory=dict)


def _ensure_rig_inputs(rig: Any, root_out: Path, seed: int) -> Path:
    """The rig's ground truth (notebook 03) and networks (notebook 04), made where
    missing; returns the networks' file."""
    from hallnb.face import rigdata

    o = rigdata.rig_outputs(root_out, rig)
    if not all((o.clock / f"{t.name}.json").is_file() for t in rig.takes):
        print(f"{rig.name}: no ground truth from notebook 03 under {o.clock}; making it")
        rigdata.process_rig(rig, root_out)
    if not o.model.is_file():
        print(f"{rig.name}: no networks from notebook 04 at {o.model}; training them")
        tabs = {t.name: pd.read_parquet(o.processed / f"{t.name}.parquet") for t in rig.takes}
        rigdata.train_rig(rig, tabs, root_out, seed=seed, epochs=15)
    return o.model


def reconstruct_rigs(
    data_dir: str | Path, out_dir: str | Path | None = None, *, seed: int = 0
) -> RigReconstruction:
    """Notebook 05 on a data folder: reconstruct every test take of every rig.

    The folder is checked (:func:`hallnb.face.rigdata.check_rigs`) and only read. Each
    rig's ground truth (``tables/clock/<rig>/``) and networks
    (``data/models/<rig>/strainnet.npz``) are those of notebooks 03 and 04, made here
    (15 epochs) where missing; each test take is reconstructed with its ground truth's
    clock map and ``tables/predictions/<rig>/<take>.csv`` written
    (:func:`hallnb.face.rigdata.predict_rig`). Prints one line per test take.

    Parameters
    ----------
    data_dir : str or Path
        The data folder (docs/data.md).
    out_dir : str or Path, optional
        The results root (:func:`hallnb.face.outputs.output_root`).
    seed : int
        Seed of the networks' initial weights, where they are trained here.

    Returns
    -------
    RigReconstruction
    """
    from hallnb.errors import InputError
    from hallnb.face import rigdata
    from hallnb.face.outputs import output_root
    from hallnb.learn.strainnet import load_strainnet

    rigs = rigdata.find_rigs(data_dir)
    problems = rigdata.check_rigs(rigs)
    if problems:
        raise InputError(f"{data_dir}: " + "\n".join(problems))
    root_out = output_root(out_dir)
    shape_tables, strain_tables, rig_out, all_evals = [], [], {}, {}
    for rig in rigs:
        model = _ensure_rig_inputs(rig, root_out, seed)
        if not rig.test:
            print(f"{rig.name}: no test takes in {rig.path / 'test'}; nothing to reconstruct")
            continue
        evals = rigdata.predict_rig(rig, load_strainnet(model), root_out)
        rows = rigdata.shape_rows(rig, evals)
        errs = rigdata.strain_errors_from_files(rig, root_out)
        errs.insert(0, "rig", rig.name)
        shape_tables.append(rows)
        strain_tables.append(errs)
        rig_out[rig.name] = E.rig_take_results(rows, errs)
        all_evals[rig.name] = evals
        for name, ev in evals.items():
            print(f"{rig.name}/{name}: {ev.t.size} samples, {E.clock_error_text(ev)}")
    shapes = pd.concat(shape_tables, ignore_index=True) if shape_tables else pd.DataFrame()
    strains = pd.concat(strain_tables, ignore_index=True) if strain_tables else pd.DataFrame()
    results = E.rig_results(shapes, rig_out, f"your takes in {data_dir}")
    return RigReconstruction(shapes, strains, results, all_evals)


def evaluate_test_takes(
    segments: Sequence[int],
    *,
    seed: int = 0,
    quick: bool = True,
    test_seconds: float | None = None,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
) -> dict[tuple[int, str], E.ShapeEvaluation]:
    """The test programs of each rod, reconstructed with notebook 04's networks.

    The networks come from :func:`hallnb.face.pipeline.ensure_models` (trained at the
    notebook's sizes where missing); each program of
    :data:`hallnb.face.pipeline.TEST_PROGRAMS` is a recorded take of ``data_dir``
    (:func:`hallnb.evaluation.shape.find_test_take`) or a simulated one (made where
    missing, seed :func:`hallnb.face.pipeline.take_seed`), evaluated by
    :func:`hallnb.evaluation.shape.evaluate_take`. Prints one line per take.

    Parameters
    ----------
    segments : sequence of int
        The rods (1 and/or 3 segments).
    seed : int
        Root seed of the run (takes and networks).
    quick : bool
        The quick sizes (:func:`hallnb.face.pipeline.sizes`).
    test_seconds : float, optional
        Length of a simulated test take (s); ``None``: the run's test length.
    data_dir, out_dir : str or Path, optional
        The data root and the results root (:func:`hallnb.face.pipeline.data_root`).

    Returns
    -------
    dict
        ``(segments, program)`` -> :class:`hallnb.evaluation.shape.ShapeEvaluation`.
    """
    from hallnb.face import pipeline
    from hallnb.learn.strainnet import load_strainnet

    evals = {}
    for seg in segments:
        model = load_strainnet(
            pipeline.ensure_models(seg, seed=seed, quick=quick, data_dir=data_dir, out_dir=out_dir)
        )
        secs = test_seconds if test_seconds is not None else pipeline.sizes(seg, quick).test_seconds
        for prog in pipeline.TEST_PROGRAMS[seg]:
            take = E.find_test_take(data_dir, seg, prog) or pipeline.ensure_sim_take(
                seg,
                prog,
                seconds=secs,
                seed=pipeline.take_seed(seed, prog),
                data_dir=data_dir,
                out_dir=out_dir,
                progress=False,
            )
            ev = E.evaluate_take(take, model, name=prog)
            evals[(seg, prog)] = ev
            print(f"{seg} segment(s) {prog}: {ev.t.size} samples, {E.clock_error_text(ev)}")
    return evals


def save_take_figures(
    evals: E.Evaluations, out_dir: str | Path | None = None, n_snapshots: int = 4
) -> list[Path]:
    """Two figures per evaluated take, saved under ``figures/``.

    ``05_snapshots_<N>seg_<program>``: the reconstructed rod and the tracked markers (or
    tip) at ``n_snapshots`` instants (Fig. 9 and 10 style,
    :func:`hallnb.shape._plot.plot_snapshots`); ``05_errors_<N>seg_<program>``: the
    position error of each marker (or the tip) over the take
    (:func:`hallnb.evaluation.shape.position_errors`). The figures stay open, so a
    notebook shows them.

    Parameters
    ----------
    evals : mapping
        ``(segments, program)`` -> :class:`hallnb.evaluation.shape.ShapeEvaluation`.
    out_dir : str or Path, optional
        The results root.
    n_snapshots : int
        Instants per snapshot figure (:func:`hallnb.evaluation.shape.snapshot_frames`).

    Returns
    -------
    list of Path
        The PNG files, two per take.
    """
    from hallnb.face.outputs import save_figure
    from hallnb.shape._plot import plot_marker_errors, plot_snapshots

    paths = []
    for (seg, prog), ev in evals.items():
        fig = plot_snapshots(
            ev.shape.backbone,
            E.snapshot_frames(ev, n_snapshots),
            markers_true=E.tracked_points(ev),
            markers_pred=ev.shape.markers,
            times=ev.t - ev.t[0],
            title=f"{seg} segment(s), {E.MODE_LABELS.get(prog, prog)}",
        )
        paths.append(save_figure(fig, f"05_snapshots_{seg}seg_{prog}", out_dir))
        err, names = E.position_errors(ev)
        fig = plot_marker_errors(
            ev.t - ev.t[0],
            err,
            names,
            title=f"{seg} segment(s), {prog}: reconstructed vs tracked",
            ylabel="position error",
        )
        paths.append(save_figure(fig, f"05_errors_{seg}seg_{prog}", out_dir))
    return paths
