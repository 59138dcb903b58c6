"""Notebook 06's steps (calibrated inversion): run the evaluation per rig, save outputs.

This is part of the face (ARCHITECTURE.md): it runs
:mod:`hallnb.evaluation.inversion` on each simulated rig of
:func:`hallnb.face.pipeline.prepare_inversion_data` and writes the tables and figures
that come one per rig.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hallnb.evaluation import inversion as ec

__all__ = ["calibrate", "learning_curve_options", "learning_curves"]


def calibrate(
    data: Mapping[int, Mapping[str, Any]],
    calib_seconds: float,
    out_dir: str | Path | None = None,
) -> dict[int, ec.RigCalibration]:
    """Step 1: calibrate every rig's pairs and save ``tables/06_calibration_<N>seg``.

    Parameters
    ----------
    data : mapping
        Segments -> :func:`hallnb.evaluation.inversion.load_rig_takes`.
    calib_seconds : float
        The calibration window at the start of the training take (s).
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    dict
        Segments -> :class:`hallnb.evaluation.inversion.RigCalibration`.
    """
    from hallnb.face.outputs import save_table

    cals = ec.calibrate_rigs(data, calib_seconds, max_frames=3000)
    for n, c in cals.items():
        save_table(c.table, f"06_calibration_{n}seg", out_dir)
    return cals


def learning_curve_options(quick: bool, net_epochs: int) -> dict[str, Any]:
    """The sizes of the learning curve (the notebook's markdown says them).

    Parameters
    ----------
    quick : bool
        The quick sizes: at most 400 calibration frames per fraction (1500 in a full run),
        every third test frame, at most 15 Levenberg-Marquardt iterations per frame, and
        ``inversion (truth)`` at 1 % and 100 % only (1 %, 10 %, 100 % in a full run).
    net_epochs : int
        Most Levenberg-Marquardt epochs per network (the time limit is
        :data:`hallnb.face.pipeline.TRAIN_TIME_LIMIT_S`, a safety net only).

    Returns
    -------
    dict
        Keywords of :func:`hallnb.evaluation.inversion.learning_curves`.
    """
    from hallnb.face.pipeline import TRAIN_TIME_LIMIT_S

    return dict(
        network={"epochs": net_epochs, "time_limit": TRAIN_TIME_LIMIT_S},
        max_frames=400 if quick else 1500,
        extra_fractions=(0.01, 1.0) if quick else (0.01, 0.1, 1.0),
        test_stride=3 if quick else 1,
        invert_kwargs={"max_iter": 15} if quick else None,
    )


def learning_curves(
    data: Mapping[int, Mapping[str, Any]],
    calibrations: Mapping[int, ec.RigCalibration],
    inversions: Mapping[int, ec.RigInversion],
    *,
    quick: bool = True,
    seed: int = 0,
    net_epochs: int = 20,
    out_dir: str | Path | None = None,
) -> ec.LearningCurves:
    """Step 3: the learning curve of every rig, its tables and figures.

    Runs :func:`hallnb.evaluation.inversion.learning_curves` at
    :func:`learning_curve_options` and saves ``tables/06_learning_curve``,
    ``tables/06_shape_errors`` and ``figures/06_learning_curve_<N>seg_<reference>``
    (reference ``mocap`` or ``truth``). The figures stay open, so a notebook shows them.

    Parameters
    ----------
    data : mapping
        Segments -> :func:`hallnb.evaluation.inversion.load_rig_takes`.
    calibrations, inversions : mapping
        Segments -> :class:`hallnb.evaluation.inversion.RigCalibration`,
        :class:`hallnb.evaluation.inversion.RigInversion`.
    quick : bool
        The quick sizes (:func:`learning_curve_options`).
    seed : int
        Seed of the networks' initial weights.
    net_epochs : int
        Most epochs per network.
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    hallnb.evaluation.inversion.LearningCurves
    """
    from hallnb.evaluation._plot import plot_rig_learning_curve
    from hallnb.face.outputs import save_figure, save_table

    lc = ec.learning_curves(
        data, calibrations, inversions, seed=seed, **learning_curve_options(quick, net_epochs)
    )
    save_table(lc.curve, "06_learning_curve", out_dir)
    save_table(lc.shape, "06_shape_errors", out_dir)
    for n in data:
        for ref in ("mocap", "truth"):
            fig = plot_rig_learning_curve(lc.curve, n, ref)
            save_figure(fig, f"06_learning_curve_{n}seg_{ref}", out_dir)
    return lc
