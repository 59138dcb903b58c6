"""The steps of notebook 03 (ground truth): which takes, processed in which order, and the
figures saved from them.

Wiring only (ARCHITECTURE.md): the takes come from :func:`hallnb.face.pipeline.ensure_sim_take`
(or your rigs, :mod:`hallnb.face.rigdata`), go through :func:`hallnb.data.takes.process_rig_takes`,
and are scored by :mod:`hallnb.evaluation.groundtruth`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pandas as pd

from hallnb.evaluation.groundtruth import (
    GroundTruthTake,
    alignment_figure,
    plot_smoothing,
    strain_figures,
)
from hallnb.face import pipeline
from hallnb.face.outputs import save_figure
from hallnb.kernels.manipulator import Manipulator

__all__ = [
    "check_marker_layouts",
    "list_takes",
    "process_takes",
    "process_your_rigs",
    "save_alignment_figures",
    "save_smoothing_figures",
    "save_strain_figures",
]


def list_takes(
    root: Path,
    segments: list[int],
    *,
    quick: bool = True,
    seed: int = 0,
    test_programs: bool = True,
    train_seconds: float | None = None,
    test_seconds: float | None = None,
    takes: list[str] | None = None,
    data_dir: str | None = None,
) -> list[tuple[int, str, Path]]:
    """The takes notebook 03 processes: named ones, or the simulated training and test takes
    (:func:`hallnb.face.pipeline.ensure_sim_take`, made where missing).

    Parameters
    ----------
    root : Path
        The data root (:func:`hallnb.face.pipeline.data_root`).
    segments : list of int
        The simulated manipulators (1 and/or 3).
    quick : bool
        The quick take lengths (:func:`hallnb.face.pipeline.sizes`).
    seed : int
        Root of the take seeds (:func:`hallnb.face.pipeline.take_seed`).
    test_programs : bool
        Also the test programs (:data:`hallnb.face.pipeline.TEST_PROGRAMS`).
    train_seconds, test_seconds : float, optional
        Take lengths (s); ``None``: :func:`hallnb.face.pipeline.sizes`.
    takes : list of str, optional
        Take folder names under ``root / "takes"`` (else under ``data_dir``); then nothing
        is simulated.
    data_dir : str, optional
        Where named takes are looked for when not under ``root / "takes"``.

    Returns
    -------
    list of (int, str, Path)
        ``(segments, program, folder)`` per take; the program is ``"take"`` for named ones.
    """
    out = []
    if takes is not None:
        for name in takes:
            folder = root / "takes" / name
            if not folder.exists():
                folder = Path(data_dir) / name
            out.append((Manipulator.load(folder / "manipulator.json").n_segments, "take", folder))
        return out
    for n in segments:
        sz = pipeline.sizes(n, quick)
        programs = {"train": train_seconds if train_seconds is not None else sz.train_seconds}
        if test_programs:
            tt = test_seconds if test_seconds is not None else sz.test_seconds
            programs.update({prog: tt for prog in pipeline.TEST_PROGRAMS[n]})
        for prog, seconds in programs.items():
            folder = pipeline.ensure_sim_take(
                n,
                prog,
                seconds=seconds,
                seed=pipeline.take_seed(seed, prog),
                data_dir=root,
                progress=False,
            )
            out.append((n, prog, folder))
    return out


def process_takes(listed: list[tuple[int, str, Path]], root: Path) -> dict[str, GroundTruthTake]:
    """Process the takes of each manipulator together (:func:`hallnb.data.takes.process_rig_takes`:
    the drift of the longest take's clock is the others' prior, docs/groundtruth.md) into
    ``root / "processed"``; prints what each gave.

    Parameters
    ----------
    listed : list of (int, str, Path)
        :func:`list_takes`.
    root : Path
        The data root.

    Returns
    -------
    dict
        Take folder name -> :class:`~hallnb.evaluation.groundtruth.GroundTruthTake`, in the
        order of ``listed`` grouped by manipulator.
    """
    from hallnb.data.takes import process_rig_takes

    done: dict[str, GroundTruthTake] = {}
    for n_rig in dict.fromkeys(n for n, _, _ in listed):
        rig = [(n, prog, folder) for n, prog, folder in listed if n == n_rig]
        t0 = time.perf_counter()
        results = process_rig_takes([folder for _, _, folder in rig], root / "processed")
        wall_rig = time.perf_counter() - t0
        print(f"{len(rig)} take(s) of the {n_rig}-segment manipulator in {wall_rig:.1f} s")
        for n, prog, folder in rig:
            res = results[folder.name]
            done[folder.name] = GroundTruthTake(folder.name, n, prog, folder, res)
            out = root / "processed" / f"{folder.name}.parquet"
            print(
                f"{folder.name}: {res.counts['sensor_samples']} samples, "
                f"{res.counts['valid_samples']} valid, "
                f"{res.counts['process_s']:.1f} s -> {out}; {res.clock.summary()}"
            )
            if res.base_frame.method == "bodies":  # one segment: the rigid bodies' offsets
                print(res.base_frame.offsets_table().round(3).to_string(index=False))
    return done


def check_marker_layouts(
    takes: dict[str, GroundTruthTake], *, quick: bool = True, seed: int = 0
) -> dict[str, Any]:
    """The conditioning of eq. (7) for each three-segment manipulator's own markers, once
    per manipulator (:func:`hallnb.data.markerfit.check_marker_layout`); prints its warnings.

    Parameters
    ----------
    takes : dict
        :func:`process_takes`.
    quick : bool
        50 random strain samples instead of 200.
    seed : int
        The samples' seed.

    Returns
    -------
    dict
        Name of the first marker take of each manipulator -> its ``LayoutCheck``.
    """
    from hallnb.data.markerfit import check_marker_layout

    checks: dict[str, Any] = {}
    seen: list[Manipulator] = []
    for name, take in takes.items():
        if take.result.fit is None:
            continue
        man = Manipulator.load(take.folder / "manipulator.json")
        if man.n_segments == 3 and not any(m == man for m in seen):
            check = check_marker_layout(man, n_samples=50 if quick else 200, seed=seed)
            seen.append(man)
            checks[name] = check
            print(f"marker layout of {name}:", "no warning" if check.ok else "WARNING")
            for msg in check.messages:
                print("  " + msg)
    return checks


def save_alignment_figures(takes: dict[str, GroundTruthTake], out_dir: str | None = None) -> Any:
    """The clock map of each training (or named) take, saved as
    ``figures/03_alignment_<n>seg.png`` (:func:`hallnb.evaluation.groundtruth.alignment_figure`).

    Parameters
    ----------
    takes : dict
        :func:`process_takes`.
    out_dir : str, optional
        The results root.

    Returns
    -------
    matplotlib.figure.Figure or None
        The last figure saved.
    """
    fig = None
    for take in takes.values():
        if take.program in ("train", "take"):
            fig = alignment_figure(take)
            save_figure(fig, f"03_alignment_{take.segments}seg", out_dir)
    return fig


def save_smoothing_figures(smooth_takes: dict[str, tuple], out_dir: str | None = None) -> list:
    """The smoothed ground truth beside the per-frame fit, one figure per marker layout,
    saved as ``figures/03_smoothing_<layout>.png``
    (:func:`hallnb.evaluation.groundtruth.plot_smoothing`, the first 20 s).

    Parameters
    ----------
    smooth_takes : dict
        Layout -> ``(ProcessedTake, truth, folder)``, from
        :func:`hallnb.evaluation.groundtruth.smoothing_study`.
    out_dir : str, optional
        The results root.

    Returns
    -------
    list of matplotlib.figure.Figure
    """
    figs = []
    for lay, (res_s, truth_s, _) in smooth_takes.items():
        fig = plot_smoothing(res_s, truth_s, seconds=20.0, title=lay)
        save_figure(fig, f"03_smoothing_{lay}", out_dir)
        figs.append(fig)
    return figs


def save_strain_figures(takes: dict[str, GroundTruthTake], out_dir: str | None = None) -> Any:
    """The ground truth of each simulated training take against the true strains, saved as
    ``figures/03_strain_vs_truth_<n>seg_first20s.png`` (the first 20 s) and
    ``figures/03_strain_vs_truth_<n>seg.png`` (the error over the whole take;
    :func:`hallnb.evaluation.groundtruth.strain_figures`).

    Parameters
    ----------
    takes : dict
        :func:`process_takes`.
    out_dir : str, optional
        The results root.

    Returns
    -------
    matplotlib.figure.Figure or None
        The last figure saved.
    """
    fig = None
    for take in takes.values():
        figs = strain_figures(take, seconds=20.0) if take.program == "train" else None
        if figs is not None:
            first, fig = figs
            save_figure(first, f"03_strain_vs_truth_{take.segments}seg_first20s", out_dir)
            save_figure(fig, f"03_strain_vs_truth_{take.segments}seg", out_dir)
    return fig


def process_your_rigs(
    data_dir: str, out_dir: str | None = None, *, quick: bool = True, seed: int = 0
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Process every take of every rig under ``data_dir`` (docs/data.md), the takes of one
    rig together (:func:`hallnb.face.rigdata.process_rig`), and check each multi-segment
    rig's marker layout; nothing is simulated and nothing written under ``data_dir``.
    Prints each take's clock map and each layout's warnings.

    Parameters
    ----------
    data_dir : str
        The folder of rigs.
    out_dir : str, optional
        The results root: the ground truth, clock maps and training tables go under it.
    quick : bool
        50 random strain samples for the layout check instead of 200.
    seed : int
        Their seed.

    Returns
    -------
    rig_table : pandas.DataFrame
        One row per take (the table ``03_rig_takes``): ``rig``, ``take``, ``role`` (train or
        test), ``segments``, ``samples``, ``valid_samples``, ``first_line_motive_s`` (s),
        ``drift_ppm``, ``drift_source``, ``window_lag_rms_ms``, ``process_s``.
    layout_checks : dict
        Rig name -> ``LayoutCheck`` (:func:`hallnb.data.markerfit.check_marker_layout`).

    Raises
    ------
    InputError
        Where :func:`hallnb.face.rigdata.check_rigs` finds problems.
    """
    from hallnb.data.markerfit import check_marker_layout
    from hallnb.errors import InputError
    from hallnb.face import rigdata
    from hallnb.face.outputs import output_root

    rigs = rigdata.find_rigs(data_dir)
    problems = rigdata.check_rigs(rigs)
    if problems:
        raise InputError(f"{data_dir}: " + "\n".join(problems))
    rows = []
    for rig in rigs:
        done = rigdata.process_rig(rig, output_root(out_dir))
        for take in rig.takes:
            res = done[take.name]
            rows.append(
                {
                    "rig": rig.name,
                    "take": take.name,
                    "role": "train" if take in rig.train else "test",
                    "segments": Manipulator.load(take.manipulator_path).n_segments,
                    "samples": int(res.counts["sensor_samples"]),
                    "valid_samples": int(res.counts["valid_samples"]),
                    "first_line_motive_s": res.clock.first_line_mocap_s,
                    "drift_ppm": 1e6 * res.clock.drift,
                    "drift_source": res.clock.drift_source,
                    "window_lag_rms_ms": 1e3 * res.clock.residual_s,
                    "process_s": res.counts["process_s"],
                }
            )
            print(f"{rig.name}/{take.name}: {res.clock.summary()}")
    checks = {}  # the conditioning and Cramer-Rao bound of eq. (7) for each rig's markers
    for rig in rigs:
        man = Manipulator.load(rig.manipulator_path or rig.takes[0].manipulator_path)
        if man.n_segments > 1:
            check = check_marker_layout(man, n_samples=50 if quick else 200, seed=seed)
            checks[rig.name] = check
            print(f"marker layout of {rig.name}:", "no warning" if check.ok else "WARNING")
            for msg in check.messages:
                print("  " + msg)
    return pd.DataFrame(rows), checks
