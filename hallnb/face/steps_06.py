"""Notebook 06's steps: the calibrated inversion of every rig that gives its magnet layout.

Wiring only (ARCHITECTURE.md): notebook 03's labels (:func:`hallnb.face.pipeline.rig_tables`)
feed :mod:`hallnb.learn.calibration` (each pair calibrated from the rig's designed
``magnet_layout``, the test takes inverted frame by frame, the learning curve against the
paper's network); :func:`hallnb.shape.reconstruct.reconstruct` turns the strains into tip
and marker errors. Every function runs on the rigs of any data folder; the scores against
the simulator's truth are :mod:`hallnb.evaluation.inversion`'s.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb import learn, paper
from hallnb.data.folder import Rig
from hallnb.data.tables import TableArrays, table_arrays, tagged
from hallnb.errors import InputError
from hallnb.face import pipeline
from hallnb.face.steps_04 import CASES
from hallnb.learn.estimators import ALL_TAKES, DEFAULT_FRACTIONS

#: What a rig without ``magnet_layout`` is told.
NO_LAYOUT = (
    "{rig}: skipped: its manipulator.json gives no magnet_layout, the designed magnet of "
    "each sensor that the calibration starts from; add one object per sensor (d_m, h_m, "
    "theta_deg, azimuth_deg; docs/data.md, manipulator.json)"
)


@dataclass(frozen=True)
class Sizes:
    """How much of a rig notebook 06 uses (:func:`sizes`).

    ``fractions``: the learning curve's shares of the training takes; ``max_frames``:
    calibration frames per fraction; ``test_stride``: the learning curve scores every
    ``test_stride``-th test frame; ``max_iter``: its Levenberg-Marquardt iterations per
    frame (30: :func:`hallnb.learn.inversion.invert`'s); ``residual_frames``: the
    training frames at most that fit the hybrid's residual model; ``calib_frames``: the
    frames of step 1's calibration; ``invert_stride``: step 2 inverts every
    ``invert_stride``-th test frame; ``chain``: frames per warm-started chain of the
    inversions (:func:`hallnb.learn.inversion.invert`; fewer for strided frames, far
    apart in time); ``truth_fractions`` and ``truth_net_fractions``:
    where the diagnostics learnt from the true strains run (simulated takes only),
    ``inversion (truth)`` and ``network (truth)``.
    """

    fractions: tuple[float, ...] = DEFAULT_FRACTIONS
    max_frames: int = 1500
    test_stride: int = 1
    max_iter: int = 30
    residual_frames: int = 20000
    calib_frames: int = 3000
    invert_stride: int = 1
    chain: int = 32
    truth_fractions: tuple[float, ...] = (0.01, 0.1, 1.0)
    truth_net_fractions: tuple[float, ...] = DEFAULT_FRACTIONS


def sizes(
    n_segments: int,
    quick: bool,
    *,
    fractions: Any = None,
    max_frames: int | None = None,
    test_stride: int | None = None,
) -> Sizes:
    """Notebook 06's sizes for a rig; ``None`` leaves one to ``quick``.

    Full: the five fractions, 1500 calibration frames per fraction, every test frame,
    ``inversion (truth)`` at 1 %, 10 % and 100 %, ``network (truth)`` at every fraction.
    Quick, one segment: 400 frames, every third test frame, at most 15 iterations per
    frame, ``inversion (truth)`` at 1 % and 100 %. Quick, several segments (three pairs,
    five test takes): the fractions 10 %, 30 %, 100 %, 200 frames, every ninth test frame,
    1000 frames for the hybrid's residual model, 600 calibration frames in step 1, every
    third test frame inverted in step 2, chains of 4 frames and both diagnostics at 100 %
    only.

    Parameters
    ----------
    n_segments : int
    quick : bool
    fractions, max_frames, test_stride : optional
        Given values win (the diagnostics run at those of their fractions that remain,
        else at the last).

    Returns
    -------
    Sizes
    """
    if not quick:
        s = Sizes()
    elif n_segments == 1:
        s = Sizes(max_frames=400, test_stride=3, max_iter=15, truth_fractions=(0.01, 1.0))
    else:
        s = Sizes((0.1, 0.3, 1.0), 200, 9, 15, 1000, 600, 3, 4, (1.0,), (1.0,))
    fr = s.fractions if fractions is None else tuple(float(f) for f in fractions)
    return replace(
        s,
        fractions=fr,
        max_frames=s.max_frames if max_frames is None else int(max_frames),
        test_stride=s.test_stride if test_stride is None else int(test_stride),
        truth_fractions=tuple(f for f in s.truth_fractions if f in fr) or fr[-1:],
        truth_net_fractions=tuple(f for f in s.truth_net_fractions if f in fr) or fr[-1:],
    )


@dataclass(frozen=True, eq=False)
class RigData:
    """What notebook 06 learns from and scores on, for one rig with a ``magnet_layout``.

    ``B``, ``q``: the training takes' valid rows whose label is ok (``valid &
    label_ok``, docs/strainnet.md), the takes in the order of their names; ``t``: their
    time since the first of them (s), the takes one after another, so that the first
    ``calib_seconds`` are the start of the recording; ``t_board``: each row's board time;
    ``takes``: each training take's name and rows; ``tests``: each test take with ground
    truth, every valid row (:class:`hallnb.data.tables.TableArrays`).
    """

    rig: Rig
    sizes: Sizes
    t: np.ndarray
    t_board: np.ndarray
    B: np.ndarray
    q: np.ndarray
    takes: tuple[tuple[str, int], ...]
    tests: dict[str, TableArrays]


def load(
    rigs: list[Rig], out_dir: str | Path | None = None, *, quick: bool = True, **given: Any
) -> dict[str, RigData]:
    """Notebook 03's labels of every rig with a ``magnet_layout``; one line for each other.

    Parameters
    ----------
    rigs : list of Rig
    out_dir : str or Path, optional
        The results root (notebook 03's tables are made there where missing).
    quick : bool
        The quick sizes (:func:`sizes`).
    **given
        ``fractions``, ``max_frames``, ``test_stride`` of :func:`sizes`.

    Returns
    -------
    dict
        Rig name -> :class:`RigData`.
    """
    out = {}
    for rig in rigs:
        man = rig.manipulator
        if man.magnet_layout is None:
            print(NO_LAYOUT.format(rig=rig.name))
            continue
        tables = pipeline.rig_tables(rig, out_dir)
        parts, takes, t, offset = [], [], [], 0.0
        for take in (k for k in rig.train if k.name in tables):
            a = table_arrays(tables[take.name])
            print(f"{rig.name}/{take.name}: {int((~a.label_ok).sum())} of {len(a.t)} valid rows "
                  "left out (flagged labels)")  # fmt: skip
            keep = a.label_ok
            parts.append((a.t[keep], a.B[keep], a.q[keep]))
            takes.append((take.name, int(keep.sum())))
            t.append(a.t[keep] - a.t[keep][0] + offset)
            offset = t[-1][-1]
        if not parts:
            raise InputError(f"{rig.path / 'train'}: no training take with ground truth")
        tests = {k.name: table_arrays(tables[k.name]) for k in rig.test if k.name in tables}
        out[rig.name] = RigData(
            rig,
            sizes(man.n_segments, quick, **given),
            np.concatenate(t),
            *(np.concatenate([p[j] for p in parts]) for j in range(3)),
            tuple(takes),
            tests,
        )
    if not out:
        print("no rig gives magnet_layout: nothing to calibrate (every table below is empty)")
    return out


@dataclass(frozen=True, eq=False)
class RigCalibration:
    """A rig's pairs calibrated on the start of its training takes (:func:`calibrate`).

    ``calibrations``: one :class:`hallnb.learn.field_model.Calibration` per pair;
    ``table``: :func:`hallnb.learn.calibration.calibration_tables` beside the design;
    ``options``: the keywords of :func:`hallnb.learn.calibration.calibrate_rig` beside
    the arrays (a twin calibrated on other strains of the same rows uses the same);
    ``seconds``: its wall time.
    """

    calibrations: list[Any]
    table: pd.DataFrame
    options: dict[str, Any]
    seconds: float


def calibrate(data: Mapping[str, RigData], calib_seconds: float) -> dict[str, RigCalibration]:
    """Step 1: every pair's fabrication from the first ``calib_seconds`` of the labels.

    Prints per rig the time, the frames and each pair's residual RMS beside the noise.

    Parameters
    ----------
    data : mapping
        :func:`load`.
    calib_seconds : float
        The calibration window (s).

    Returns
    -------
    dict
        Rig name -> :class:`RigCalibration`.
    """
    out = {}
    for name, d in data.items():
        man = d.rig.manipulator
        options = dict(t=d.t, duration=calib_seconds, max_frames=d.sizes.calib_frames)
        t0 = time.perf_counter()
        cals = learn.calibrate_rig(man, d.B, d.q, **options)
        seconds = time.perf_counter() - t0
        table = learn.calibration_tables(cals, nominal=learn.nominal_layouts(man))
        out[name] = RigCalibration(cals, table, options, seconds)
        rms = [np.round(c.residual_rms * 1e6, 2).tolist() for c in cals]
        sig = np.round(learn.measurement_sigma(cals[0].settings) * 1e6, 2).tolist()
        print(f"{name}: calibrated in {seconds:.1f} s on {cals[0].n_frames} frames per pair; "
              f"residual RMS (uT) {rms} | noise {sig}")  # fmt: skip
    return out


@dataclass(frozen=True, eq=False)
class TakeInversion:
    """A test take inverted with its rig's calibration (:func:`invert`): the rows' board
    time ``t``, fields ``B``, labels ``q``, the :class:`hallnb.learn.inversion.Inversion`
    ``inv`` and its wall time ``seconds``."""

    t: np.ndarray
    B: np.ndarray
    q: np.ndarray
    inv: Any
    seconds: float


def invert(
    data: Mapping[str, RigData], calibrations: Mapping[str, RigCalibration]
) -> dict[tuple[str, str], TakeInversion]:
    """Step 2: every test take inverted frame by frame, with each frame's covariance
    (every ``invert_stride``-th frame, :class:`Sizes`).

    Parameters
    ----------
    data : mapping
        :func:`load`.
    calibrations : mapping
        :func:`calibrate`.

    Returns
    -------
    dict
        ``(rig, take)`` -> :class:`TakeInversion`.
    """
    out = {}
    for name, d in data.items():
        k = d.sizes.invert_stride
        for take, a in d.tests.items():
            t, B, q = a.t[::k], a.B[::k], a.q[::k]
            t0 = time.perf_counter()
            inv = learn.invert_pairs(
                calibrations[name].calibrations, B, lengths=d.rig.manipulator.lengths,
                chain=d.sizes.chain,
            )  # fmt: skip
            out[name, take] = r = TakeInversion(t, B, q, inv, time.perf_counter() - t0)
            flags = (inv.ill_conditioned.mean(), inv.at_bound.mean(), inv.converged.mean())
            print(f"{name}/{take}: inverted {len(B)} frames x {B.shape[1]} pair(s) in "
                  f"{r.seconds:.1f} s; ill-conditioned {flags[0]:.2%}, at bound "
                  f"{flags[1]:.2%}, converged {flags[2]:.2%}")  # fmt: skip
    return out


def coverage(inversions: Mapping[tuple[str, str], TakeInversion]) -> pd.DataFrame:
    """How often each take's stated 1-sigma covers its error against the labels.

    Parameters
    ----------
    inversions : mapping
        :func:`invert`.

    Returns
    -------
    pandas.DataFrame
        Index ``(rig, take, reference, segment, axis)`` (reference ``mocap``);
        :func:`hallnb.learn.inversion.coverage_table`'s columns.
    """
    parts = {
        k: learn.coverage_table(r.inv, {"mocap": r.inv.q - r.q}) for k, r in inversions.items()
    }
    return pd.concat(parts, names=["rig", "take"]) if parts else pd.DataFrame()


def learning_curves(
    data: Mapping[str, RigData], *, seed: int = 0, net_epochs: int = 20
) -> dict[str, Any]:
    """Step 3: each rig's network, inversion and hybrid at growing shares of its labels.

    :func:`hallnb.learn.estimators.learning_curve` at the rig's :class:`Sizes`; the
    networks train for at most ``net_epochs`` epochs (validation early stopping; the time
    limit :data:`hallnb.face.pipeline.TRAIN_TIME_LIMIT_S` is a safety net only).

    Parameters
    ----------
    data : mapping
        :func:`load`.
    seed : int
        The networks' initial weights.
    net_epochs : int
        Most Levenberg-Marquardt epochs per network.

    Returns
    -------
    dict
        Rig name -> :class:`hallnb.learn.estimators.LearningCurve`.
    """
    out = {}
    for name, d in data.items():
        man, s = d.rig.manipulator, d.sizes
        out[name] = learn.learning_curve(
            d.B,
            d.q,
            {take: a.B for take, a in d.tests.items()},
            layouts0=learn.nominal_layouts(man),
            fractions=s.fractions,
            network={"epochs": net_epochs, "time_limit": pipeline.TRAIN_TIME_LIMIT_S},
            seed=seed,
            sensor_arcs=learn.sensor_arcs(man),
            lengths=man.lengths,
            max_frames=s.max_frames,
            residual_frames=s.residual_frames,
            test_stride=s.test_stride,
            invert_kwargs={"chain": s.chain, "max_iter": s.max_iter},
        )
        print(f"{name}: learning curve in {out[name].seconds:.0f} s")
    return out


def _labels(data: Mapping[str, RigData], curves: Mapping[str, Any]) -> dict[str, dict]:
    """Rig -> ``{"mocap": take -> labels}`` on each curve's test frames."""
    return {
        name: {"mocap": {k: a.q[:: c.options["test_stride"]] for k, a in data[name].tests.items()}}
        for name, c in curves.items()
    }


def curve_table(
    data: Mapping[str, RigData],
    curves: Mapping[str, Any],
    references: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]] | None = None,
) -> pd.DataFrame:
    """:func:`hallnb.learn.estimators.curve_errors` of every rig, with a column ``rig``.

    Parameters
    ----------
    data : mapping
        :func:`load`.
    curves : mapping
        Rig name -> :class:`hallnb.learn.estimators.LearningCurve`.
    references : mapping, optional
        Rig name -> reference -> take -> strains on the curve's test frames; default the
        labels (``mocap``).

    Returns
    -------
    pandas.DataFrame
    """
    refs = _labels(data, curves) if references is None else references
    parts = [tagged(learn.curve_errors(c, refs[name]), rig=name) for name, c in curves.items()]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=["rig"])


def shape_errors(
    data: Mapping[str, RigData],
    curves: Mapping[str, Any],
    references: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]] | None = None,
) -> pd.DataFrame:
    """Tip and marker errors (mm) of every estimator's strains, through the PCAS shape.

    The predicted and the reference strains each go through
    :func:`hallnb.shape.reconstruct.reconstruct` (eq. (2), (4)) with the rig's markers;
    the distance between the two shapes' tips and markers measures the strain error in
    millimetres (the mocap's noise in the markers themselves is not in it).

    Parameters
    ----------
    data, curves, references
        As :func:`curve_table`.

    Returns
    -------
    pandas.DataFrame
        One row per rig, reference, estimator, fraction and take (each, then
        :data:`hallnb.learn.estimators.ALL_TAKES`): ``tip_mean``, ``tip_max`` and, with
        markers, ``marker_mean``, ``marker_max`` (over every marker and frame, mm).
    """
    from hallnb.shape.reconstruct import marker_distances, reconstruct, tip_errors

    refs, rows = _labels(data, curves) if references is None else references, []
    for name, c in curves.items():
        man = data[name].rig.manipulator
        for ref, qs in refs[name].items():
            shape0 = {take: reconstruct(man, q, n_points=2) for take, q in qs.items()}
            for (est, f), preds in c.predictions.items():
                err: dict[str, dict[str, np.ndarray]] = {"tip": {}, "marker": {}}
                for take, q in preds.items():
                    rec, r0 = reconstruct(man, q, n_points=2), shape0[take]
                    err["tip"][take] = 1e3 * tip_errors(rec.tip, r0.tip)
                    if rec.markers is not None:
                        err["marker"][take] = 1e3 * marker_distances(rec.markers, r0.markers)
                for take in [*preds, ALL_TAKES]:
                    row = dict(rig=name, reference=ref, estimator=est, fraction=f, take=take)
                    for what, e in err.items():
                        if e:
                            v = e[take] if take in e else np.concatenate(list(e.values()))
                            row[f"{what}_mean"], row[f"{what}_max"] = np.nanmean(v), np.nanmax(v)
                    rows.append(row)
    return pd.DataFrame(rows)


def results(
    data: Mapping[str, RigData],
    calibrations: Mapping[str, RigCalibration],
    inversions: Mapping[tuple[str, str], TakeInversion],
    curves: Mapping[str, Any],
    errors: pd.DataFrame,
    cover: pd.DataFrame,
    shape: pd.DataFrame,
) -> dict[str, Any]:
    """Notebook 06's recorded numbers, per rig, against the labels.

    Parameters
    ----------
    data, calibrations, inversions, curves
        :func:`load`, :func:`calibrate`, :func:`invert`, :func:`learning_curves`.
    errors, cover, shape : pandas.DataFrame
        :func:`curve_table`, :func:`coverage`, :func:`shape_errors`.

    Returns
    -------
    dict
        ``rigs`` -> rig -> ``source`` (:meth:`hallnb.data.folder.Rig.source`), per
        estimator ``mocap`` -> take -> fraction -> ``strain_error_mean`` /
        ``strain_error_max`` per axis (rad/m; the network at 100 % beside the paper's
        numbers for one and three segments), ``coverage_1sigma`` -> take (per axis,
        beside 0.683), ``tip_error_mean_mm`` -> take -> estimator at 100 % (mm) and the
        wall times (s).
    """
    out: dict[str, Any] = {}
    for name, d in data.items():
        rig, n = d.rig, d.rig.manipulator.n_segments
        used = tuple(t for t in rig.takes if t.name in {k for k, _ in d.takes} | set(d.tests))
        res: dict[str, Any] = {"source": rig.source(used)}
        res.update(learn.curve_results(errors[errors.rig == name]))
        for by_f in res.get("network", {}).get("mocap", {}).values():
            if n in CASES and "1" in by_f:
                e = paper.STRAIN_ERRORS[CASES[n]]
                by_f["1"]["strain_error_mean"]["paper"] = list(e.mean_abs)
                by_f["1"]["strain_error_max"]["paper"] = list(e.max_abs)
        if len(cover):
            one = cover.loc[name]["within_1sigma"]
            res["coverage_1sigma"] = {
                take: {
                    "ours": g.groupby(level="axis", sort=False).mean().tolist(),
                    "expected": 0.683,
                }
                for take, g in one.groupby(level="take", sort=False)
            }
        s1 = shape[(shape.rig == name) & (shape.fraction == 1.0)] if len(shape) else shape
        for est, take, v in zip(
            s1.get("estimator", []), s1.get("take", []), s1.get("tip_mean", [])
        ):
            res.setdefault("tip_error_mean_mm", {}).setdefault(take, {})[est] = float(v)
        res["calibration_seconds"] = calibrations[name].seconds
        res["inversion_seconds"] = sum(r.seconds for (r_, _), r in inversions.items() if r_ == name)
        res["learning_curve_seconds"] = curves[name].seconds
        out[name] = res
    return {"rigs": out}
