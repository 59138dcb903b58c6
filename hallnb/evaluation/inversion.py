"""Notebook 06 against the simulator's truth: calibration, coverage and the learning curve.

Evaluation code (ARCHITECTURE.md): the only readers of ``truth.npz``. On the rigs of
:func:`hallnb.face.steps_06.load` whose takes have a truth file:

- :func:`with_truth`: the true strains of the rows notebook 06 used, the noise-free field
  of the test takes and the device's true fabrication (``fab_*`` of ``truth.npz``);
- :func:`ground_truth_errors`: the labels themselves against the truth;
- :func:`calibration_vs_truth`: the calibration beside the true fabrication, and the same
  fit on the true strains of the same rows (what perfect labels would give);
- :func:`coverage_vs_truth`: the stated 1-sigma against the noise alone (the inversion of
  the noise-free field), the truth and the labels, for both calibrations;
- :func:`learning_curves_with_truth`: the learning curve with its diagnostics
  ``inversion (truth)`` and ``network (truth)`` (learnt from the true strains), and
  :func:`references` to score every estimator against the labels and the truth;
- :func:`truth_results`: what notebook 06 records under ``vs_truth``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from hallnb import learn
from hallnb.errors import InputError
from hallnb.evaluation.truth import NO_TRUTH, stacked, truth_at, truth_of
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.learn.metrics import error_rows
from hallnb.rig.sim import Truth

#: Estimator of the learning curve -> its key in the recorded results.
ESTIMATOR_KEYS = {
    "network": "network",
    "inversion": "inversion",
    "hybrid": "hybrid",
    "inversion (truth)": "inversion_on_true_strains",
    "network (truth)": "network_on_true_strains",
}
#: The suffix of the estimators learnt from the true strains.
TRUTH = " (truth)"


@dataclass(frozen=True, eq=False)
class RigTruth:
    """The simulator's truth at the rows notebook 06 used, for one rig.

    ``q_train``: the true strains (eq. (6) on each segment's true end-to-end pose, what
    the labels estimate) of the training rows; ``q``, ``B_true``: each test take's true
    strains and noise-free field (magnet and Earth, T); ``layouts``: each pair's true
    fabrication.
    """

    q_train: np.ndarray
    q: dict[str, np.ndarray]
    B_true: dict[str, np.ndarray]
    layouts: tuple[Any, ...]


def _rows(truth: Truth, t: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """True strains and noise-free field at the rows of board time ``t``."""
    q = truth_at(truth, "sensor_pcas", t)
    if not np.all(np.isfinite(q)):
        raise InputError(f"{where}: some rows match no sample of its truth.npz")
    return q, truth_at(truth, "sensor_B_true", t)


def _true_layouts(truth: Truth, nominal: list[Any]) -> tuple[Any, ...]:
    """Each pair's true fabrication: its design with the ``fab_*`` arrays of the truth."""
    f = {k: np.asarray(truth[f"fab_{k}"], float) for k in ("h", "d", "theta", "polarization")}
    return tuple(
        lay.with_(
            **{k: float(v[i]) for k, v in f.items()},
            sensor_rotvec=tuple(map(float, truth.fab_sensor_rotvec[i])),
            magnet_rotvec=tuple(map(float, truth.fab_magnet_rotvec[i])),
        )
        for i, lay in enumerate(nominal)
    )


def with_truth(data: Mapping[str, Any]) -> dict[str, RigTruth]:
    """The truth of every rig whose used takes all have a truth file; one line says so
    where none has.

    Parameters
    ----------
    data : mapping
        :func:`hallnb.face.steps_06.load`.

    Returns
    -------
    dict
        Rig name -> :class:`RigTruth`.
    """
    out = {}
    for name, d in data.items():
        takes = {t.name: t for t in d.rig.takes}
        used = [k for k, _ in d.takes] + list(d.tests)
        truths = {k: tr for k in used if (tr := truth_of(takes[k])) is not None}
        if len(truths) < len(used):
            continue
        ends = np.cumsum([0] + [n for _, n in d.takes])
        q_train = np.concatenate([
            _rows(truths[k], d.t_board[a:b], f"{name}/{k}")[0]
            for (k, _), a, b in zip(d.takes, ends[:-1], ends[1:])
        ])  # fmt: skip
        tests = {k: _rows(truths[k], a.t, f"{name}/{k}") for k, a in d.tests.items()}
        layouts = _true_layouts(truths[used[0]], learn.nominal_layouts(d.rig.manipulator))
        out[name] = RigTruth(
            q_train,
            {k: v[0] for k, v in tests.items()},
            {k: v[1] for k, v in tests.items()},
            layouts,
        )
    if not out:
        print(NO_TRUTH)
    return out


def ground_truth_errors(data: Mapping[str, Any], truth: Mapping[str, RigTruth]) -> pd.DataFrame:
    """The labels against the truth: the error every estimator learnt from them inherits.

    Parameters
    ----------
    data : mapping
        :func:`hallnb.face.steps_06.load`.
    truth : mapping
        :func:`with_truth`.

    Returns
    -------
    pandas.DataFrame
        ``rig``, ``take`` (the training takes' rows that train, the test takes' valid
        rows), :func:`hallnb.learn.metrics.error_rows`' columns (segments pooled, rad/m)
        and ``bias``, the mean signed error.
    """
    parts = []
    for name, tr in truth.items():
        d = data[name]
        ends = np.cumsum([0] + [n for _, n in d.takes])
        cases = {k: (tr.q_train[a:b], d.q[a:b]) for (k, _), a, b in zip(d.takes, ends, ends[1:])}
        cases.update({k: (tr.q[k], a.q) for k, a in d.tests.items()})
        df = error_rows(cases, unflagged=False).rename(columns={"case": "take"})
        bias = {k: np.nanmean((p - q).reshape(-1, 3), axis=0) for k, (q, p) in cases.items()}
        df["bias"] = [bias[k][STRAIN_AXIS_LABELS.index(a)] for k, a in zip(df["take"], df.axis)]
        parts.append(df.drop(columns="label_flagged").assign(rig=name))
    return stacked(parts).set_index(["rig", "take", "axis"]) if parts else pd.DataFrame()


@dataclass(frozen=True, eq=False)
class CalibrationTruth:
    """:func:`calibration_vs_truth`: ``calibrations`` (rig -> the pairs calibrated on the
    true strains of the same rows) and ``tables`` (rig -> the calibration table beside the
    true fabrication, with the truth-calibrated fit's ``fitted`` and ``error``)."""

    calibrations: dict[str, list[Any]]
    tables: dict[str, pd.DataFrame]


def calibration_vs_truth(
    data: Mapping[str, Any], calibrations: Mapping[str, Any], truth: Mapping[str, RigTruth]
) -> CalibrationTruth:
    """The calibration beside the simulator's true fabrication, and the same fit on the
    true strains of the same rows.

    Parameters
    ----------
    data, calibrations : mapping
        :func:`hallnb.face.steps_06.load`, :func:`hallnb.face.steps_06.calibrate`.
    truth : mapping
        :func:`with_truth`.

    Returns
    -------
    CalibrationTruth
        Its tables have :func:`hallnb.learn.calibration.calibration_table`'s columns
        (``true``, ``error``, ``error_sigmas``; the offset has no true value: the
        simulator's is the Earth's field), then ``fitted (truth-calibrated)`` and
        ``error (truth-calibrated)``.
    """
    cals, tables = {}, {}
    for name, tr in truth.items():
        man, c = data[name].rig.manipulator, calibrations[name]
        cals[name] = learn.calibrate_rig(man, data[name].B, tr.q_train, **c.options)
        tab = learn.calibration_tables(c.calibrations, learn.nominal_layouts(man), tr.layouts)
        twin = learn.calibration_tables(cals[name], true_layouts=tr.layouts)
        tables[name] = tab.assign(
            **{f"{k} (truth-calibrated)": twin[k] for k in ("fitted", "error")}
        )
    return CalibrationTruth(cals, tables)


def coverage_vs_truth(
    data: Mapping[str, Any],
    inversions: Mapping[tuple[str, str], Any],
    calibrations: Mapping[str, Any],
    cal_truth: CalibrationTruth,
    truth: Mapping[str, RigTruth],
) -> tuple[pd.DataFrame, dict[tuple[str, str], Any]]:
    """How often the stated 1-sigma holds against the noise alone, the truth and the labels.

    ``noise only`` is the inversion of the measured field against that of the
    noise-free field with the same calibration: the part of the error that the stated
    covariance claims to describe (sensor noise and quantisation).

    Parameters
    ----------
    data, inversions, calibrations : mapping
        :func:`hallnb.face.steps_06.load`, ``.invert``, ``.calibrate``.
    cal_truth : CalibrationTruth
    truth : mapping
        :func:`with_truth`.

    Returns
    -------
    table : pandas.DataFrame
        Index ``(rig, take, calibration, reference, segment, axis)`` (calibration
        ``mocap-calibrated``, ``truth-calibrated``; reference ``noise only``, ``simulator
        truth``, ``mocap``); :func:`hallnb.learn.inversion.coverage_table`'s columns.
    truth_calibrated : dict
        ``(rig, take)`` -> the inversion with the truth-calibrated pairs and the true
        strains of its rows.
    """
    parts, twins = {}, {}
    for (name, take), r in inversions.items():
        if name not in truth:
            continue
        d, k = data[name], data[name].sizes.invert_stride  # the rows step 2 inverted
        q_t, B0 = truth[name].q[take][::k], truth[name].B_true[take][::k]
        opts = dict(lengths=d.rig.manipulator.lengths, chain=d.sizes.chain)
        inv_t = learn.invert_pairs(cal_truth.calibrations[name], r.B, **opts)
        twins[name, take] = (inv_t, q_t)
        for label, cals, inv in (
            ("mocap-calibrated", calibrations[name].calibrations, r.inv),
            ("truth-calibrated", cal_truth.calibrations[name], inv_t),
        ):
            q0 = learn.invert_pairs(cals, B0, **opts).q
            errors = {"noise only": inv.q - q0, "simulator truth": inv.q - q_t}
            parts[name, take, label] = learn.coverage_table(inv, {**errors, "mocap": inv.q - r.q})
    table = pd.concat(parts, names=["rig", "take", "calibration"]) if parts else pd.DataFrame()
    return table, twins


def learning_curves_with_truth(
    data: Mapping[str, Any], curves: Mapping[str, Any], truth: Mapping[str, RigTruth]
) -> dict[str, Any]:
    """Each rig's learning curve with its two diagnostics learnt from the true strains of
    the same rows, ``inversion (truth)`` and ``network (truth)`` (at the rig's
    ``truth_fractions`` and ``truth_net_fractions``), with the curve's own options.

    Parameters
    ----------
    data : mapping
        :func:`hallnb.face.steps_06.load`.
    curves : mapping
        :func:`hallnb.face.steps_06.learning_curves`.
    truth : mapping
        :func:`with_truth`.

    Returns
    -------
    dict
        Rig name -> :class:`hallnb.learn.estimators.LearningCurve` with every estimator.
    """
    out = {}
    for name, tr in truth.items():
        d, c = data[name], curves[name]
        tests = {k: a.B for k, a in d.tests.items()}
        twins = []
        sizes = (("inversion", d.sizes.truth_fractions), ("network", d.sizes.truth_net_fractions))
        for est, fr in sizes:
            opts = dict(estimators=(est,), fractions=fr, suffix=TRUTH)
            twins.append(learn.learning_curve(d.B, tr.q_train, tests, **c.options, **opts))
        out[name] = dataclasses.replace(
            c,
            predictions={**c.predictions, **twins[0].predictions, **twins[1].predictions},
            runs=pd.concat([c.runs, *(t.runs for t in twins)], ignore_index=True),
            seconds=c.seconds + sum(t.seconds for t in twins),
        )
        print(f"{name}: diagnostics learnt from the true strains in "
              f"{out[name].seconds - c.seconds:.0f} s")  # fmt: skip
    return out


def references(
    data: Mapping[str, Any], curves: Mapping[str, Any], truth: Mapping[str, RigTruth]
) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """The labels and the true strains on each learning curve's test frames.

    Parameters
    ----------
    data, curves : mapping
        :func:`hallnb.face.steps_06.load`, :func:`learning_curves_with_truth`.
    truth : mapping
        :func:`with_truth`.

    Returns
    -------
    dict
        Rig name -> ``{"mocap": take -> labels, "truth": take -> true strains}``, for
        :func:`hallnb.face.steps_06.curve_table` and ``.shape_errors``.
    """
    out = {}
    for name, tr in truth.items():
        k = curves[name].options["test_stride"]
        out[name] = {
            "mocap": {take: a.q[::k] for take, a in data[name].tests.items()},
            "truth": {take: q[::k] for take, q in tr.q.items()},
        }
    return out


def _axes(g: pd.Series) -> list[float]:
    return g.groupby(level="axis", sort=False).mean().tolist()


def truth_results(
    cal_truth: CalibrationTruth,
    cover: pd.DataFrame,
    errors: pd.DataFrame,
    shape: pd.DataFrame,
) -> dict[str, Any]:
    """What notebook 06 records against the truth.

    Parameters
    ----------
    cal_truth : CalibrationTruth
    cover : pandas.DataFrame
        :func:`coverage_vs_truth`'s table.
    errors, shape : pandas.DataFrame
        :func:`hallnb.face.steps_06.curve_table` and ``.shape_errors`` of
        :func:`learning_curves_with_truth` against :func:`references`.

    Returns
    -------
    dict
        ``vs_truth`` -> rig -> ``calibration_error`` (per pair, the layout's fitted minus
        true, mm / deg / T, beside the truth-calibrated fit's), the learning curve's
        numbers that involve the truth (:data:`ESTIMATOR_KEYS` -> reference -> take ->
        fraction, rad/m), ``coverage_1sigma`` -> take -> reference (mocap-calibrated, per
        axis) and ``tip_error_mean_mm`` -> take -> ``"<estimator> vs <reference>"`` at
        100 % (mm). ``{}`` without truth.
    """
    out: dict[str, Any] = {}
    for name, tab in cal_truth.tables.items():
        lay = tab[~tab.index.get_level_values("parameter").str.startswith(("offset", "earth"))]
        out[name] = {
            "calibration_error": {
                f"pair_{p}": {
                    "error": g["error"].tolist(),
                    "error_truth_calibrated": g["error (truth-calibrated)"].tolist(),
                    "parameters": list(g.index.get_level_values("parameter")),
                    "unit": g["unit"].tolist(),
                }
                for p, g in lay.groupby(level="pair")
            }
        }
    if len(errors):
        keep = (errors.reference == "truth") | errors.estimator.str.endswith(TRUTH)
        for name, g in errors[keep].groupby("rig", sort=False):
            curve = learn.curve_results(g)
            out[name].update({ESTIMATOR_KEYS.get(k, k): v for k, v in curve.items()})
    for (name, take), g in (
        cover.xs("mocap-calibrated", level="calibration").groupby(level=["rig", "take"], sort=False)
        if len(cover)
        else ()
    ):
        out[name].setdefault("coverage_1sigma", {})[take] = {
            ref: {"ours": _axes(h["within_1sigma"]), "expected": 0.683}
            for ref, h in g.groupby(level="reference", sort=False)
        }
    if len(shape):
        s1 = shape[
            (shape.fraction == 1.0)
            & ((shape.reference == "truth") | shape.estimator.str.endswith(TRUTH))
        ]
        for row in s1.itertuples():
            tips = out[row.rig].setdefault("tip_error_mean_mm", {}).setdefault(row.take, {})
            tips[f"{row.estimator} vs {row.reference}"] = float(row.tip_mean)
    return {"vs_truth": out} if out else {}
