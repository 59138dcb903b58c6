"""Calibrated inversion against the strain network: the comparison of notebook 06.

Evaluation code (ARCHITECTURE.md): it may read the simulator's truth, the stages never
do. Everything here works on arrays; :func:`truth_at_table` is the one place that reads
a take's ``truth.npz``.

- :func:`compare_estimators` runs the learning curve of docs/calibration.md section 4:
  the strain network (:func:`hallnb.learn.strainnet.train_strainnet`), the calibrated inversion
  (:class:`hallnb.learn.calibration.InversionEstimator`) and the hybrid (the inversion plus a
  :class:`hallnb.learn.calibration.ResidualModel` per pair), each fitted on the first 1 %, 3 %,
  10 %, 30 % and 100 % of a training take, and scores them on test takes against every
  reference given (the mocap ground truth, and on simulated data the true strains).
  Each fraction's inversion of the test set is computed once and shared by the hybrid.
- :func:`coverage` / :func:`coverage_table`: how often the stated 1-sigma bound of
  :class:`hallnb.learn.calibration.Inversion` holds.
- :func:`shape_errors`: tip and marker position errors of predicted strains through the
  PCAS shape (eq. (2), (4)), via :func:`hallnb.shape.reconstruct.reconstruct`.

Strains ``q = (torsion, bending y, bending z)`` rad/m, fields in tesla, arrays
``(N, n_segments, 3)``; ``(N, 3)`` is taken as one segment.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels.rod import STRAIN_AXES
from hallnb.learn.calibration import (
    DEFAULT_FRACTIONS,
    STRAIN_LIMIT,
    Calibration,
    Inversion,
    InversionEstimator,
    ResidualModel,
    calibration_table,
    invert_pairs,
)

__all__ = [
    "ESTIMATOR_KEYS",
    "Comparison",
    "LearningCurves",
    "RigCalibration",
    "RigInversion",
    "TableTruth",
    "as_pairs",
    "calibrate_rig",
    "calibrate_rigs",
    "calibration_overview",
    "calibration_tables",
    "compare_estimators",
    "coverage",
    "coverage_of_rigs",
    "coverage_summary",
    "coverage_table",
    "ground_truth_errors",
    "inversion_results",
    "invert_rig",
    "invert_rigs",
    "learning_curve_per_axis",
    "learning_curve_summary",
    "learning_curves",
    "load_rig_takes",
    "noise_only_errors",
    "sensor_arcs",
    "shape_error_summary",
    "shape_errors",
    "stack_by_segments",
    "truth_at_table",
    "winner_tables",
    "winners",
]


def as_pairs(x: Any, name: str) -> np.ndarray:
    """``x`` as a float array ``(N, n_segments, 3)``; ``(N, 3)`` becomes one segment."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 2 and a.shape[1] == 3:
        return a[:, None, :]
    if a.ndim == 3 and a.shape[2] == 3:
        return a
    raise InputError(f"{name}: expected shape (N, 3) or (N, n_segments, 3), got {a.shape}")


# ----------------------------------------------------------------------------- truth
@dataclass(frozen=True, eq=False)
class TableTruth:
    """The simulator's truth at the rows of a processed table.

    ``q`` ``(n, N, 3)`` rad/m: eq. (6) on each segment's true end-to-end pose
    (``sensor_pcas``, what the mocap ground truth estimates); ``u`` the segment-mean
    strain; ``B_true`` ``(n, N, 3)`` T the noise-free field (magnet and Earth);
    ``index`` the row of each table row in the truth's sensor arrays.
    """

    q: np.ndarray
    u: np.ndarray
    B_true: np.ndarray
    index: np.ndarray


def truth_at_table(take_dir: str | Path, t: np.ndarray) -> TableTruth:
    """The truth of a simulated take at the sensor times ``t`` (s, board clock) of its
    processed table: rows are matched by the unwrapped ``micros()`` stamp."""
    from hallnb.rig.sim import load_truth

    truth = load_truth(take_dir)
    t = np.asarray(t, dtype=float)
    idx = truth.sample_index(t)
    if np.any(idx < 0):
        k = int(np.argmax(idx < 0))
        raise InputError(
            f"{take_dir}: table time {t[k]:.6f} s has no sensor sample in truth.npz; "
            "is it this take's table?"
        )
    return TableTruth(
        q=np.asarray(truth.sensor_pcas[idx], float),
        u=np.asarray(truth.sensor_u[idx], float),
        B_true=np.asarray(truth.sensor_B_true[idx], float),
        index=idx,
    )


def load_rig_takes(
    takes: Mapping[str, tuple[Path, Path]], segments: int, device_seed: int = 0
) -> dict[str, Any]:
    """The arrays notebook 06 learns from and scores on, with the simulator's truth.

    Parameters
    ----------
    takes : mapping
        ``"train"`` and each test program -> ``(take folder, processed table)``, as
        :func:`hallnb.face.pipeline.ensure_sim_rig` gives them.
    segments : int
        1 or 3: the simulated manipulator.
    device_seed : int
        Which simulated rig (:func:`hallnb.rig.sim.make_device`): its true fabrication.

    Returns
    -------
    dict
        ``train``: the training take's valid rows whose label is ok (``valid & label_ok``,
        docs/strainnet.md); ``tests``: each test program's valid rows; each a dict of
        ``take`` (folder), ``t`` (n,) s, ``B`` (n, S, 3) T, ``q`` (n, N, 3) rad/m and
        ``truth`` (:class:`TableTruth`); ``manipulator``
        (:class:`hallnb.kernels.manipulator.Manipulator`) and ``device``
        (:class:`hallnb.rig.sim.SimDevice`).
    """
    from hallnb.data.tables import read_table
    from hallnb.kernels.manipulator import Manipulator
    from hallnb.rig.sim import make_device

    take, table = takes["train"]
    tab = read_table(table)
    t, B, q = tab.t[tab.label_ok], tab.B[tab.label_ok], tab.q[tab.label_ok]
    print(
        f"{take.name}: {int((~tab.label_ok).sum())} of {len(tab.t)} valid rows left out"
        " (flagged labels)"
    )
    train = dict(
        take=take, t=t, B=as_pairs(B, "B"), q=as_pairs(q, "q"), truth=truth_at_table(take, t)
    )
    tests = {}
    for prog, (tk, table) in takes.items():
        if prog == "train":
            continue
        d = read_table(table)
        tests[prog] = dict(
            take=tk,
            t=d.t,
            B=as_pairs(d.B, "B"),
            q=as_pairs(d.q, "q"),
            truth=truth_at_table(tk, d.t),
        )
    man = Manipulator.load(take / "manipulator.json")
    return dict(
        train=train, tests=tests, manipulator=man, device=make_device(segments, device_seed)
    )


def ground_truth_errors(data: Mapping[int, Mapping[str, Any]]) -> pd.DataFrame:
    """The error of the mocap ground truth itself: processed table against the truth.

    Parameters
    ----------
    data : mapping
        Segments -> :func:`load_rig_takes`.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``(segments, take)``: ``frames``, and per axis (torsion, bending y,
        bending z) ``mean``, ``max`` of the absolute error and ``bias`` (the mean signed
        error), over all segments, rad/m.
    """
    rows = []
    ax3 = ("torsion", "bending y", "bending z")
    for n, d in data.items():
        for name, part in [("train", d["train"]), *d["tests"].items()]:
            err = part["q"] - part["truth"].q
            e = np.abs(err)
            rows.append(
                {
                    "segments": n,
                    "take": name,
                    "frames": len(e),
                    **{f"mean {a}": e[..., i].mean() for i, a in enumerate(ax3)},
                    **{f"max {a}": e[..., i].max() for i, a in enumerate(ax3)},
                    **{f"bias {a}": err[..., i].mean() for i, a in enumerate(ax3)},
                }
            )
    return pd.DataFrame(rows).set_index(["segments", "take"])


# ----------------------------------------------------------------------------- uncertainty
def coverage(err: np.ndarray, std: np.ndarray, k: float = 1.0) -> np.ndarray:
    """Fraction of frames with ``|err| <= k std``, per segment and axis.

    ``err``, ``std`` ``(N, n_segments, 3)`` (or ``(N, 3)``) rad/m; returns
    ``(n_segments, 3)``. For Gaussian errors with standard deviation ``std``: 0.683 at
    ``k = 1``, 0.954 at ``k = 2``. Frames with a non-finite error are left out.
    """
    e = as_pairs(err, "err")
    s = as_pairs(std, "std")
    if e.shape != s.shape:
        raise InputError(f"coverage: expected err and std of one shape, got {e.shape}, {s.shape}")
    ok = np.isfinite(e)
    inside = (np.abs(e) <= k * s) & ok
    return inside.sum(axis=0) / np.maximum(ok.sum(axis=0), 1)


def noise_only_errors(
    calibrations: Sequence[Calibration],
    B_measured: np.ndarray,
    B_noise_free: np.ndarray,
    lengths: Sequence[float] | None = None,
    **invert_kwargs: Any,
) -> tuple[Inversion, np.ndarray]:
    """The inversion of the measured fields and its error against the inversion of the
    noise-free fields with the same calibrations: the part of the error that the stated
    covariance describes (sensor noise and quantisation, docs/calibration.md section 3).

    Returns ``(inversion of B_measured, q_measured - q_noise_free)``.
    """
    Bm = as_pairs(B_measured, "B_measured (field, T)")
    B0 = as_pairs(B_noise_free, "B_noise_free (field, T)")
    if Bm.shape != B0.shape:
        raise InputError(f"noise_only_errors: expected one shape, got {Bm.shape} and {B0.shape}")
    inv = invert_pairs(list(calibrations), Bm, lengths=lengths, **invert_kwargs)
    inv0 = invert_pairs(list(calibrations), B0, lengths=lengths, **invert_kwargs)
    return inv, inv.q - inv0.q


def coverage_table(inv: Inversion, errors: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """1- and 2-sigma coverage of an inversion's stated ``std`` for several error sets.

    ``errors`` maps a reference name (e.g. ``"noise only"``, ``"simulator truth"``,
    ``"mocap ground truth"``) to ``q_estimate - q_reference`` ``(N, n_segments, 3)``.
    Rows: reference, segment, axis; columns ``within_1sigma``, ``within_2sigma`` (fraction;
    0.683 and 0.954 for Gaussian errors), ``rms_z`` (RMS of err / std; 1 if the stated
    sigma is right), ``mean_std`` and ``mean_abs_err`` (rad/m).
    """
    std = as_pairs(inv.std, "inv.std")
    rows = []
    for ref, err in errors.items():
        e = as_pairs(err, f"errors[{ref!r}]")
        c1, c2 = coverage(e, std, 1.0), coverage(e, std, 2.0)
        z = e / std
        for s in range(e.shape[1]):
            for a, axis in enumerate(STRAIN_AXES):
                zs = z[:, s, a][np.isfinite(z[:, s, a])]
                rows.append(
                    {
                        "reference": ref,
                        "segment": s + 1,
                        "axis": axis,
                        "within_1sigma": float(c1[s, a]),
                        "within_2sigma": float(c2[s, a]),
                        "rms_z": float(np.sqrt(np.mean(zs**2))) if zs.size else np.nan,
                        "mean_std": float(np.mean(std[:, s, a])),
                        "mean_abs_err": float(np.nanmean(np.abs(e[:, s, a]))),
                    }
                )
    return pd.DataFrame(rows).set_index(["reference", "segment", "axis"])


def calibration_tables(
    calibrations: Sequence[Calibration],
    true_layouts: Sequence[Any] | None = None,
    nominal: Any = None,
) -> pd.DataFrame:
    """:func:`hallnb.learn.calibration.calibration_table` of every pair, stacked with a ``pair``
    level (1-based). The true offset is not a fabrication parameter of the simulator
    (it is the Earth's field, which turns with the sensor), so only the layout is
    compared."""
    parts = []
    for i, cal in enumerate(calibrations):
        true = None if true_layouts is None else true_layouts[i]
        df = calibration_table(cal, true_layout=true, nominal=nominal)
        parts.append(df.assign(pair=i + 1).set_index("pair", append=True))
    return pd.concat(parts).reorder_levels(["pair", "parameter"])


# ----------------------------------------------------------------------------- comparison
@dataclass
class Comparison:
    """Result of :func:`compare_estimators`.

    ``curve``: tidy DataFrame, one row per reference, estimator, fraction, segment
    (1-based) and axis with ``n_train``, ``mean_abs``, ``max_abs``, ``rmse`` (rad/m),
    ``fit_s`` and ``predict_s`` (s). ``predictions``: test predictions ``(N, n_seg, 3)``
    keyed ``(estimator, fraction)``. ``inversions``: the full :class:`Inversion` of the
    test set per fraction. ``calibrations``: the fitted calibrations per fraction.
    """

    curve: pd.DataFrame
    predictions: dict[tuple[str, float], np.ndarray] = field(default_factory=dict)
    inversions: dict[float, Inversion] = field(default_factory=dict)
    calibrations: dict[float, list[Calibration]] = field(default_factory=dict)


def _error_rows(pred: np.ndarray, refs: Mapping[str, np.ndarray], base: dict) -> list[dict]:
    rows = []
    for ref, q in refs.items():
        err = np.abs(pred - q)
        for s in range(err.shape[1]):
            for a, axis in enumerate(STRAIN_AXES):
                e = err[:, s, a]
                e = e[np.isfinite(e)]
                rows.append(
                    {
                        "reference": ref,
                        **base,
                        "segment": s + 1,
                        "axis": axis,
                        "mean_abs": float(e.mean()) if e.size else np.nan,
                        "max_abs": float(e.max()) if e.size else np.nan,
                        "rmse": float(np.sqrt(np.mean(e**2))) if e.size else np.nan,
                    }
                )
    return rows


def _evenly(n: int, k: int | None) -> np.ndarray:
    if k is None or n <= k:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, int(k)).round().astype(int))


def compare_estimators(
    B_train: np.ndarray,
    q_train: np.ndarray,
    B_test: np.ndarray,
    references: Mapping[str, np.ndarray],
    *,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    network: Mapping[str, Any] | None = None,
    seed: int = 0,
    sensor_arcs: float | Sequence[float] | None = None,
    lengths: Sequence[float] | None = None,
    max_frames: int | None = 3000,
    degree: int = 2,
    ridge: float = 1e-3,
    residual_frames: int | None = 20000,
    extra_calibration_strains: Mapping[str, np.ndarray] | None = None,
    extra_fractions: Sequence[float] | None = None,
    test_stride: int = 1,
    invert_kwargs: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> Comparison:
    """Learning curve of the network, the calibrated inversion and the hybrid.

    Parameters
    ----------
    B_train, q_train : (N, n_seg, 3) arrays
        Training take in time order: fields (T) and the ground-truth strains (rad/m) the
        estimators learn from. Fraction ``f`` uses the first ``ceil(f N)`` frames (a
        shorter recording).
    B_test : (M, n_seg, 3) array
        Test fields (T).
    references : mapping name -> (M, n_seg, 3)
        Strains to score against, e.g. ``{"mocap": q_gt, "truth": q_sim}``.
    fractions : sequence of float in (0, 1]
    network : mapping or None
        Keyword arguments for :func:`hallnb.learn.strainnet.train_strainnet` (``epochs``,
        ``time_limit``, ``hidden`` ...); None leaves the network out.
    seed : int
        Seed of the network's initial weights.
    sensor_arcs, lengths
        The Earth's-field option of :func:`hallnb.learn.calibration.calibrate_pairs` (sensor arc
        lengths from each segment's base, segment lengths; m).
    max_frames : int or None
        Calibration frames at most (evenly spaced over the fraction).
    degree, ridge : residual model of the hybrid (:class:`hallnb.learn.calibration.ResidualModel`).
    residual_frames : int or None
        Training frames at most (evenly spaced) that the hybrid inverts to fit its
        residual model.
    extra_calibration_strains : mapping name -> (N, n_seg, 3), optional
        More inversions calibrated on other strains of the same training frames (e.g.
        the simulator's truth: how good the inversion is with perfect ground truth).
        Each adds an estimator named ``"inversion (<name>)"`` and, with ``network``,
        ``"network (<name>)"`` (the network trained on those strains).
    extra_fractions : sequence of float, optional
        The fractions at which the extra inversions run (default: all of
        ``fractions``); the extra networks, which are cheap, run at every fraction.
    test_stride : int
        Score every ``test_stride``-th test frame only (a faster, shorter test set);
        ``references`` and the returned predictions are on those frames.
    invert_kwargs : mapping, optional
        Passed to :func:`hallnb.learn.calibration.invert`.

    Returns
    -------
    Comparison
    """
    Btr = as_pairs(B_train, "B_train (field, T)")
    qtr = as_pairs(q_train, "q_train (strains, rad/m)")
    Bte = as_pairs(B_test, "B_test (field, T)")
    if Btr.shape != qtr.shape or Btr.shape[1:] != Bte.shape[1:]:
        raise InputError(
            f"compare_estimators: expected B_train, q_train (N, S, 3) and B_test (M, S, 3), "
            f"got {Btr.shape}, {qtr.shape}, {Bte.shape}"
        )
    stride = int(test_stride)
    if stride < 1:
        raise InputError(f"test_stride: expected an integer >= 1, got {test_stride!r}")
    Bte = Bte[::stride]
    refs = {k: as_pairs(v, f"references[{k!r}]")[::stride] for k, v in references.items()}
    for k, v in refs.items():
        if v.shape != Bte.shape:
            raise InputError(f"references[{k!r}]: expected shape {Bte.shape}, got {v.shape}")
    extra = {
        k: as_pairs(v, f"extra_calibration_strains[{k!r}]")
        for k, v in (extra_calibration_strains or {}).items()
    }
    for k, v in extra.items():
        if v.shape != Btr.shape:
            raise InputError(
                f"extra_calibration_strains[{k!r}]: expected shape {Btr.shape}, got {v.shape}"
            )
    fr = np.asarray(list(fractions), dtype=float)
    if fr.ndim != 1 or fr.size == 0 or np.any(~np.isfinite(fr)) or np.any((fr <= 0) | (fr > 1)):
        raise InputError(f"fractions: expected values in (0, 1], got {list(fractions)}")
    n_seg = Btr.shape[1]
    ikw = dict(invert_kwargs or {})
    bound = ikw.get("bound", STRAIN_LIMIT) or 3 * STRAIN_LIMIT

    def inv_est() -> InversionEstimator:
        return InversionEstimator(
            max_frames=max_frames, sensor_arcs=sensor_arcs, lengths=lengths, invert_kwargs=ikw
        )

    out = Comparison(curve=pd.DataFrame())
    rows: list[dict] = []
    n = len(Btr)
    for f in fr:
        k = max(int(np.ceil(f * n)), 1)
        f = float(f)
        if progress:
            print(f"fraction {f:g}: {k} training frames")
        # calibrated inversion
        t0 = time.perf_counter()
        est = inv_est().fit(Btr[:k], qtr[:k])
        t1 = time.perf_counter()
        inv = est.invert(Bte)
        t2 = time.perf_counter()
        out.inversions[f] = inv
        out.calibrations[f] = list(est.calibrations)
        out.predictions[("inversion", f)] = inv.q
        base = {"fraction": f, "n_train": k}
        rows += [
            {**r, "fit_s": t1 - t0, "predict_s": t2 - t1}
            for r in _error_rows(inv.q, refs, {"estimator": "inversion", **base})
        ]
        # hybrid: the same calibration, a residual model per pair on the training frames
        t3 = time.perf_counter()
        sel = _evenly(k, residual_frames)
        q_inv_tr = est.predict(Btr[:k][sel])
        models = [
            ResidualModel(degree, ridge).fit(Btr[sel, i], q_inv_tr[:, i], qtr[sel, i])
            for i in range(n_seg)
        ]
        t4 = time.perf_counter()
        hyb = np.stack(
            [inv.q[:, i] + m.predict(Bte[:, i], inv.q[:, i]) for i, m in enumerate(models)], axis=1
        )
        hyb = np.clip(hyb, -bound, bound)
        t5 = time.perf_counter()
        out.predictions[("hybrid", f)] = hyb
        rows += [
            {**r, "fit_s": (t1 - t0) + (t4 - t3), "predict_s": (t2 - t1) + (t5 - t4)}
            for r in _error_rows(hyb, refs, {"estimator": "hybrid", **base})
        ]
        # inversions calibrated on other strains (diagnostics)
        run_extra = extra_fractions is None or any(
            abs(f - float(x)) < 1e-12 for x in extra_fractions
        )
        for name, q_alt in extra.items() if run_extra else ():
            t0 = time.perf_counter()
            est2 = inv_est().fit(Btr[:k], q_alt[:k])
            t1 = time.perf_counter()
            q2 = est2.predict(Bte)
            t2 = time.perf_counter()
            label = f"inversion ({name})"
            out.predictions[(label, f)] = q2
            rows += [
                {**r, "fit_s": t1 - t0, "predict_s": t2 - t1}
                for r in _error_rows(q2, refs, {"estimator": label, **base})
            ]
        # the paper's network (and, cheaply, the same network on the extra strains)
        if network is not None:
            from hallnb.learn.strainnet import train_strainnet

            for label, q_use in [("network", qtr)] + [
                (f"network ({name})", q_alt) for name, q_alt in extra.items()
            ]:
                t0 = time.perf_counter()
                Bn = Btr[:k] if n_seg > 1 else Btr[:k, 0]
                qn = q_use[:k] if n_seg > 1 else q_use[:k, 0]
                net, _ = train_strainnet(Bn, qn, **{"seed": seed, **dict(network)})
                t1 = time.perf_counter()
                qp = as_pairs(net.predict(Bte if n_seg > 1 else Bte[:, 0]), "network prediction")
                t2 = time.perf_counter()
                out.predictions[(label, f)] = qp
                rows += [
                    {**r, "fit_s": t1 - t0, "predict_s": t2 - t1}
                    for r in _error_rows(qp, refs, {"estimator": label, **base})
                ]
    out.curve = pd.DataFrame(rows)
    return out


def winners(curve: pd.DataFrame, reference: str, stat: str = "mean_abs") -> pd.DataFrame:
    """Which estimator has the lowest error at each fraction and axis (averaged over
    segments for ``mean_abs`` / ``rmse``, the largest segment for ``max_abs``).

    Returns a table indexed by fraction with one column per axis naming the winner and
    its error, e.g. ``"hybrid 0.41"``.
    """
    d = curve[curve["reference"] == reference]
    if d.empty:
        raise InputError(f"winners: no rows with reference {reference!r}")
    how = "max" if stat == "max_abs" else "mean"
    agg = d.groupby(["fraction", "axis", "estimator"])[stat].agg(how).reset_index()
    best = agg.loc[agg.groupby(["fraction", "axis"])[stat].idxmin()]
    best = best.assign(winner=[f"{e} {v:.3g}" for e, v in zip(best["estimator"], best[stat])])
    wide = best.pivot(index="fraction", columns="axis", values="winner")
    return wide[[a for a in STRAIN_AXES if a in wide.columns]]


# ----------------------------------------------------------------------------- shape
def shape_errors(
    manipulator: Any,
    predictions: Mapping[tuple[str, float], np.ndarray],
    references: Mapping[str, np.ndarray],
) -> pd.DataFrame:
    """Tip and marker position errors of predicted strains (mm), PCAS shape of both.

    Each prediction and reference ``(M, n_seg, 3)`` rad/m goes through
    :func:`hallnb.shape.reconstruct.reconstruct` (eq. (2), (4)) with the manipulator's marker
    layout; the error is the distance between the two shapes' points, so it measures
    the strain error in millimetres at the tip and the markers (both in the rod's base
    frame; mocap noise in the markers themselves is not in it).

    Returns one row per reference, estimator and fraction: ``tip_mean``, ``tip_max``,
    and with markers ``marker_mean``, ``marker_max`` (over all markers and frames,
    mm).
    """
    from hallnb.shape.reconstruct import reconstruct

    shapes = {k: reconstruct(manipulator, as_pairs(v, k)) for k, v in references.items()}
    rows = []
    for (name, f), q in predictions.items():
        rec = reconstruct(manipulator, as_pairs(q, name))
        for ref, r0 in shapes.items():
            d_tip = np.linalg.norm(rec.tip - r0.tip, axis=-1) * 1e3
            ok = np.isfinite(d_tip)
            row = {
                "reference": ref,
                "estimator": name,
                "fraction": float(f),
                "tip_mean": float(d_tip[ok].mean()),
                "tip_max": float(d_tip[ok].max()),
            }
            if rec.markers is not None and r0.markers is not None:
                d_m = np.linalg.norm(rec.markers - r0.markers, axis=-1) * 1e3
                d_m = d_m[np.isfinite(d_m)]
                row["marker_mean"] = float(d_m.mean())
                row["marker_max"] = float(d_m.max())
            rows.append(row)
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------- notebook 06
@dataclass(frozen=True, eq=False)
class RigCalibration:
    """One rig's pairs calibrated on the start of its training take (notebook 06, step 1).

    Attributes
    ----------
    segments : int
        Number of segments of the rig.
    cals : list of Calibration
        One per pair, fitted with the mocap ground-truth strains.
    cals_true : list of Calibration
        The same fit with the simulator's true strains (what perfect ground truth gives).
    arcs : list of float
        Arc length of each sensor from its segment's base (m): the Earth's field turns
        with the sensor (:func:`hallnb.learn.calibration.calibrate_pairs`).
    table : pandas.DataFrame
        :func:`calibration_tables` of ``cals`` against the simulator's fabrication, with
        the columns ``fitted (truth-calibrated)`` and ``error (truth-calibrated)`` of
        ``cals_true``.
    seconds : float
        Wall time of the mocap calibration (s).
    """

    segments: int
    cals: list[Calibration]
    cals_true: list[Calibration]
    arcs: list[float]
    table: pd.DataFrame
    seconds: float

    def summary(self) -> str:
        """One line: time, frames, residual RMS per pair against the sensor noise (uT)."""
        from hallnb.learn.calibration import measurement_sigma

        sig = measurement_sigma(self.cals[0].settings) * 1e6
        return " ".join(
            [
                f"{self.segments} segment(s): calibrated in {self.seconds:.1f} s on "
                f"{self.cals[0].n_frames} frames per pair;",
                "residual RMS (uT):",
                str([np.round(c.residual_rms * 1e6, 2).tolist() for c in self.cals]),
                "| noise",
                str(np.round(sig, 2).tolist()),
                "| with truth strains:",
                str([np.round(c.residual_rms * 1e6, 2).tolist() for c in self.cals_true]),
            ]
        )


def sensor_arcs(manipulator: Any) -> list[float]:
    """Arc length of each sensor from the base of its segment.

    Parameters
    ----------
    manipulator : hallnb.kernels.manipulator.Manipulator
        The rig (``sensor_s``: arc length of each sensor from the rod's base, m).

    Returns
    -------
    list of float
        One per sensor (m).
    """
    return [float(a) for a in manipulator.rod.segment_of(np.asarray(manipulator.sensor_s))[1]]


def calibrate_rig(
    rig: Mapping[str, Any], calib_seconds: float, max_frames: int = 3000
) -> RigCalibration:
    """Calibrate each pair of a rig on the first ``calib_seconds`` of its training take.

    The layout of each pair (``h``, ``d``, ``theta``, magnet strength, sensor rotation,
    offset, the Earth's field turning with the sensor) is fitted to the field by least
    squares (:func:`hallnb.learn.calibration.calibrate_pairs`, docs/calibration.md),
    once with the mocap strains and once with the simulator's true strains.

    Parameters
    ----------
    rig : mapping
        :func:`load_rig_takes` of the rig.
    calib_seconds : float
        The calibration window at the start of the training take (s).
    max_frames : int
        Frames at most (evenly spaced over the window).

    Returns
    -------
    RigCalibration
    """
    from hallnb.learn.calibration import calibrate_pairs

    man = rig["manipulator"]
    arcs = sensor_arcs(man)
    tr = rig["train"]
    options = dict(
        t=tr["t"],
        duration=calib_seconds,
        sensor_arcs=arcs,
        lengths=man.lengths,
        max_frames=max_frames,
    )
    t0 = time.perf_counter()
    cals = calibrate_pairs(tr["B"], tr["q"], **options)
    seconds = time.perf_counter() - t0
    cals_true = calibrate_pairs(tr["B"], tr["truth"].q, **options)
    tab = calibration_tables(cals, rig["device"].layouts)
    tab_true = calibration_tables(cals_true, rig["device"].layouts)
    tab["fitted (truth-calibrated)"] = tab_true["fitted"]
    tab["error (truth-calibrated)"] = tab_true["error"]
    return RigCalibration(man.n_segments, cals, cals_true, arcs, tab, seconds)


def stack_by_segments(tables: Mapping[int, pd.DataFrame]) -> pd.DataFrame:
    """Tables of several rigs as one, under a first index level ``segments``.

    Parameters
    ----------
    tables : mapping
        Segments -> a table of that rig.

    Returns
    -------
    pandas.DataFrame
    """
    return pd.concat(dict(tables), names=["segments"])


def calibration_overview(calibrations: Mapping[int, RigCalibration]) -> pd.DataFrame:
    """The calibration tables of every rig as one.

    Parameters
    ----------
    calibrations : mapping
        Segments -> :class:`RigCalibration`.

    Returns
    -------
    pandas.DataFrame
        :attr:`RigCalibration.table` of each rig under a first index level ``segments``
        (fitted and true values, standard errors, errors; SI units).
    """
    return stack_by_segments({n: c.table for n, c in calibrations.items()})


@dataclass(frozen=True, eq=False)
class RigInversion:
    """The test programs of one rig inverted frame by frame (notebook 06, step 2).

    Attributes
    ----------
    segments : int
        Number of segments of the rig.
    inv, inv_true : Inversion
        The inversion of the measured test fields with the mocap calibration and with
        the truth calibration (:class:`RigCalibration`); ``q``, ``std`` ``(M, N, 3)``
        rad/m.
    B : (M, N, 3) numpy.ndarray
        The test fields of every program, one after the other (T).
    q_gt, q_true : (M, N, 3) numpy.ndarray
        Their mocap ground-truth and true strains (rad/m).
    coverage : pandas.DataFrame
        :func:`coverage_table` of both inversions (index level ``calibration``:
        ``mocap-calibrated``, ``truth-calibrated``) against ``noise only``,
        ``simulator truth`` and ``mocap ground truth``.
    seconds : float
        Wall time of one inversion of the test fields (s).
    """

    segments: int
    inv: Inversion
    inv_true: Inversion
    B: np.ndarray
    q_gt: np.ndarray
    q_true: np.ndarray
    coverage: pd.DataFrame
    seconds: float

    def summary(self) -> str:
        """One line: frames, pairs, time and the shares of ill-conditioned, clipped and
        converged frames of the mocap-calibrated inversion."""
        inv = self.inv
        return (
            f"{self.segments} segment(s): inverted {len(self.B)} frames x {self.B.shape[1]} "
            f"pair(s) in {self.seconds:.1f} s; "
            f"ill-conditioned {inv.ill_conditioned.mean():.2%}, at bound "
            f"{inv.at_bound.mean():.2%}, converged {inv.converged.mean():.2%}"
        )


def invert_rig(rig: Mapping[str, Any], calibration: RigCalibration) -> RigInversion:
    """Invert the calibrated model on every test program of a rig, with its uncertainty.

    Each calibration (mocap and truth) inverts the measured fields and the simulator's
    noise-free fields (:func:`noise_only_errors`); the coverage of the stated 1-sigma is
    checked against the noise-only error, the simulator's true strains and the mocap
    ground truth (:func:`coverage_table`, docs/calibration.md section 3).

    Parameters
    ----------
    rig : mapping
        :func:`load_rig_takes` of the rig.
    calibration : RigCalibration
        :func:`calibrate_rig` of the rig.

    Returns
    -------
    RigInversion
    """
    tests = rig["tests"].values()
    lengths = rig["manipulator"].lengths
    B_te = np.concatenate([p["B"] for p in tests])
    q_gt = np.concatenate([p["q"] for p in tests])
    q_tr = np.concatenate([p["truth"].q for p in tests])
    B0 = np.concatenate([p["truth"].B_true for p in tests])
    t0 = time.perf_counter()
    inv, e_noise = noise_only_errors(calibration.cals, B_te, B0, lengths=lengths)
    seconds = (time.perf_counter() - t0) / 2
    inv_t, e_noise_t = noise_only_errors(calibration.cals_true, B_te, B0, lengths=lengths)
    cov = {
        label: coverage_table(
            i,
            {
                "noise only": e,
                "simulator truth": i.q - q_tr,
                "mocap ground truth": i.q - q_gt,
            },
        )
        for label, i, e in (
            ("mocap-calibrated", inv, e_noise),
            ("truth-calibrated", inv_t, e_noise_t),
        )
    }
    coverage = pd.concat(cov, names=["calibration"])
    return RigInversion(calibration.segments, inv, inv_t, B_te, q_gt, q_tr, coverage, seconds)


def calibrate_rigs(
    data: Mapping[int, Mapping[str, Any]], calib_seconds: float, max_frames: int = 3000
) -> dict[int, RigCalibration]:
    """:func:`calibrate_rig` for every rig, printing :meth:`RigCalibration.summary`.

    Parameters
    ----------
    data : mapping
        Segments -> :func:`load_rig_takes`.
    calib_seconds : float
        The calibration window (s).
    max_frames : int
        Calibration frames at most.

    Returns
    -------
    dict
        Segments -> :class:`RigCalibration`.
    """
    out = {}
    for n, d in data.items():
        out[n] = calibrate_rig(d, calib_seconds, max_frames)
        print(out[n].summary())
    return out


def invert_rigs(
    data: Mapping[int, Mapping[str, Any]], calibrations: Mapping[int, RigCalibration]
) -> dict[int, RigInversion]:
    """:func:`invert_rig` for every rig, printing :meth:`RigInversion.summary`.

    Parameters
    ----------
    data : mapping
        Segments -> :func:`load_rig_takes`.
    calibrations : mapping
        Segments -> :class:`RigCalibration`.

    Returns
    -------
    dict
        Segments -> :class:`RigInversion`.
    """
    out = {}
    for n, d in data.items():
        out[n] = invert_rig(d, calibrations[n])
        print(out[n].summary())
    return out


def coverage_of_rigs(inversions: Mapping[int, RigInversion]) -> pd.DataFrame:
    """The coverage tables of every rig as one (``06_coverage``).

    Parameters
    ----------
    inversions : mapping
        Segments -> :class:`RigInversion`.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``segments``, ``calibration``, ``reference``, ``segment``, ``axis``
        (sorted); the columns of :func:`coverage_table`.
    """
    return stack_by_segments({n: r.coverage for n, r in inversions.items()}).sort_index()


def coverage_summary(coverage: pd.DataFrame) -> pd.DataFrame:
    """The coverage averaged over the segments and axes of each rig.

    Parameters
    ----------
    coverage : pandas.DataFrame
        :func:`coverage_of_rigs`.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``segments``, ``calibration``, ``reference``: the mean of
        ``within_1sigma``, ``within_2sigma``, ``rms_z``, ``mean_std`` and
        ``mean_abs_err``.
    """
    return coverage.groupby(["segments", "calibration", "reference"])[
        ["within_1sigma", "within_2sigma", "rms_z", "mean_std", "mean_abs_err"]
    ].mean()


@dataclass(frozen=True, eq=False)
class LearningCurves:
    """The learning curves of every rig (notebook 06, step 3).

    Attributes
    ----------
    curve : pandas.DataFrame
        :attr:`Comparison.curve` of every rig with a column ``segments``.
    shape : pandas.DataFrame
        :func:`shape_errors` of every rig's predictions with a column ``segments`` (mm).
    seconds : dict
        Segments -> wall time of the rig's learning curve (s).
    """

    curve: pd.DataFrame
    shape: pd.DataFrame
    seconds: dict[int, float]


def learning_curves(
    data: Mapping[int, Mapping[str, Any]],
    calibrations: Mapping[int, RigCalibration],
    inversions: Mapping[int, RigInversion],
    *,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    seed: int = 0,
    test_stride: int = 1,
    **options: Any,
) -> LearningCurves:
    """:func:`compare_estimators` and :func:`shape_errors` for every rig.

    Each rig's estimators learn from its training take's mocap strains (and, as
    diagnostics, from its true strains: ``inversion (truth)``, ``network (truth)``) and
    are scored on its test programs against the mocap ground truth and the truth.
    Prints the time of each rig.

    Parameters
    ----------
    data : mapping
        Segments -> :func:`load_rig_takes`.
    calibrations : mapping
        Segments -> :class:`RigCalibration` (its sensor arcs).
    inversions : mapping
        Segments -> :class:`RigInversion` (its test fields and strains).
    fractions : sequence of float
        Shares of the training take (:func:`compare_estimators`).
    seed : int
        Seed of the networks' initial weights.
    test_stride : int
        Score every ``test_stride``-th test frame.
    **options
        More keywords of :func:`compare_estimators` (``network``, ``max_frames``,
        ``extra_fractions``, ``invert_kwargs``).

    Returns
    -------
    LearningCurves
    """
    curves, shapes, seconds = [], [], {}
    for n, d in data.items():
        tr, man, r = d["train"], d["manipulator"], inversions[n]
        t0 = time.perf_counter()
        comp = compare_estimators(
            tr["B"],
            tr["q"],
            r.B,
            {"mocap": r.q_gt, "truth": r.q_true},
            fractions=fractions,
            seed=seed,
            sensor_arcs=calibrations[n].arcs,
            lengths=man.lengths,
            extra_calibration_strains={"truth": tr["truth"].q},
            test_stride=test_stride,
            **options,
        )
        seconds[n] = time.perf_counter() - t0
        print(f"{n} segment(s): learning curve in {seconds[n]:.0f} s")
        curves.append(comp.curve.assign(segments=n))
        refs = {"mocap": r.q_gt[::test_stride], "truth": r.q_true[::test_stride]}
        shapes.append(shape_errors(man, comp.predictions, refs).assign(segments=n))
    curve = pd.concat(curves, ignore_index=True)
    return LearningCurves(curve, pd.concat(shapes, ignore_index=True), seconds)


_CURVE_INDEX = ["segments", "reference", "estimator", "fraction"]


def learning_curve_summary(curve: pd.DataFrame) -> pd.DataFrame:
    """Mean and maximum strain error of every estimator at every fraction.

    Parameters
    ----------
    curve : pandas.DataFrame
        :attr:`LearningCurves.curve`.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``segments``, ``reference``, ``estimator``; columns ``mean_abs`` (mean
        over segments and axes) and ``max_abs`` (largest) per fraction, rad/m.
    """
    return (
        curve.groupby(_CURVE_INDEX)
        .agg(mean_abs=("mean_abs", "mean"), max_abs=("max_abs", "max"))
        .unstack("fraction")
    )


def learning_curve_per_axis(curve: pd.DataFrame) -> pd.DataFrame:
    """:func:`learning_curve_summary` per strain axis.

    Parameters
    ----------
    curve : pandas.DataFrame
        :attr:`LearningCurves.curve`.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``segments``, ``reference``, ``estimator``, ``fraction``; columns
        ``(mean_abs | max_abs, axis)``, rad/m (mean over segments, or the largest).
    """
    return pd.concat(
        {
            "mean_abs": curve.pivot_table(
                index=_CURVE_INDEX, columns="axis", values="mean_abs", aggfunc="mean"
            ),
            "max_abs": curve.pivot_table(
                index=_CURVE_INDEX, columns="axis", values="max_abs", aggfunc="max"
            ),
        },
        axis=1,
    )


def shape_error_summary(shape: pd.DataFrame) -> pd.DataFrame:
    """:attr:`LearningCurves.shape` indexed by segments, reference, estimator, fraction.

    Parameters
    ----------
    shape : pandas.DataFrame
        :attr:`LearningCurves.shape`.

    Returns
    -------
    pandas.DataFrame
        Sorted; ``tip_mean``, ``tip_max`` (and ``marker_mean``, ``marker_max``), mm.
    """
    return shape.set_index(_CURVE_INDEX).sort_index()


def winner_tables(curve: pd.DataFrame, stat: str = "mean_abs") -> pd.DataFrame:
    """:func:`winners` of every rig, for the estimators learnt from the mocap ground truth
    (scored against it and against the truth) and for those learnt from the truth.

    Parameters
    ----------
    curve : pandas.DataFrame
        :attr:`LearningCurves.curve`.
    stat : str
        ``mean_abs``, ``rmse`` or ``max_abs``.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``segments``, ``learnt from`` (``mocap ground truth``, ``simulator
        truth``), ``scored against`` (``mocap``, ``truth``) and ``fraction``; one column
        per axis naming the winner and its error (rad/m).
    """
    parts = {}
    learnt_from_truth = curve.estimator.str.endswith("(truth)")
    for n in pd.unique(curve.segments):
        rig = curve.segments == n
        for ref in ("mocap", "truth"):
            w = winners(curve[rig & ~learnt_from_truth], ref, stat)
            parts[(n, "mocap ground truth", ref)] = w
        parts[(n, "simulator truth", "truth")] = winners(
            curve[rig & learnt_from_truth], "truth", stat
        )
    return pd.concat(parts, names=["segments", "learnt from", "scored against"])


#: Estimator of the learning curve -> its key in the recorded results.
ESTIMATOR_KEYS: dict[str, str] = {
    "network": "network",
    "inversion": "inversion",
    "hybrid": "hybrid",
    "inversion (truth)": "inversion_on_true_strains",
    "network (truth)": "network_on_true_strains",
}


def _axis_errors(curve: pd.DataFrame, n: int, ref: str, est: str, f: float, stat: str) -> list:
    """Per-axis error of one estimator at one fraction: mean over segments, or largest."""
    d = curve[
        (curve.segments == n)
        & (curve.reference == ref)
        & (curve.estimator == est)
        & (curve.fraction == f)
    ]
    g = d.groupby("axis")[stat].agg("max" if stat == "max_abs" else "mean")
    return [float(g[a]) for a in ("torsion", "bending_y", "bending_z")]


def inversion_results(
    curves: LearningCurves,
    coverage: pd.DataFrame,
    calibrations: Mapping[int, RigCalibration],
    inversions: Mapping[int, RigInversion],
) -> dict:
    """Notebook 06's recorded results (``results_06_calibration.json``).

    Parameters
    ----------
    curves : LearningCurves
        :func:`learning_curves`.
    coverage : pandas.DataFrame
        :func:`coverage_of_rigs`.
    calibrations, inversions : mapping
        Segments -> :class:`RigCalibration`, :class:`RigInversion` (their timings).

    Returns
    -------
    dict
        ``one_segment`` and/or ``three_segments``: per estimator
        (:data:`ESTIMATOR_KEYS`), reference and fraction the per-axis
        ``strain_error_mean`` and ``strain_error_max`` (rad/m; the network at 100 %
        beside the paper's, :data:`hallnb.paper.STRAIN_ERRORS`), ``coverage_1sigma`` of
        the mocap-calibrated inversion per reference (beside 0.683), the timings (s) and
        ``tip_error_mean_mm`` at 100 % (``"<estimator> vs <reference>"``, mm).
    """
    from hallnb.paper import STRAIN_ERRORS

    curve, shape = curves.curve, curves.shape
    paper_errors = {
        n: {"mean": list(e.mean_abs), "max": list(e.max_abs)}
        for n, e in (
            (1, STRAIN_ERRORS["one segment"]),
            (3, STRAIN_ERRORS["three segments"]),
        )
    }
    results = {}
    for n in calibrations:
        res: dict = {}
        for est, est_key in ESTIMATOR_KEYS.items():
            for ref in ("mocap", "truth"):
                rows = curve[(curve.segments == n) & (curve.estimator == est)]
                for f in sorted(set(rows.fraction)):
                    for stat, lab in (("mean_abs", "mean"), ("max_abs", "max")):
                        entry = {"ours": _axis_errors(curve, n, ref, est, f, stat), "unit": "rad/m"}
                        if est == "network" and f == 1.0:
                            entry["paper"] = paper_errors[n][lab]
                        res.setdefault(est_key, {}).setdefault(ref, {}).setdefault(f"{f:g}", {})[
                            f"strain_error_{lab}"
                        ] = entry
        cv = coverage.loc[n]
        res["coverage_1sigma"] = {
            ref: {
                "ours": cv.loc[("mocap-calibrated", ref)]["within_1sigma"]
                .groupby("axis")
                .mean()[["torsion", "bending_y", "bending_z"]]
                .tolist(),
                "expected": 0.683,
            }
            for ref in ("noise only", "simulator truth", "mocap ground truth")
        }
        res["calibration_seconds"] = calibrations[n].seconds
        res["inversion_seconds"] = inversions[n].seconds
        res["learning_curve_seconds"] = curves.seconds[n]
        s1 = shape[(shape.segments == n) & (shape.fraction == 1.0)]
        res["tip_error_mean_mm"] = {
            f"{e} vs {r_}": float(v) for e, r_, v in zip(s1.estimator, s1.reference, s1.tip_mean)
        }
        results["one_segment" if n == 1 else "three_segments"] = res
    return results
