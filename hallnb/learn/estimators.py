"""The estimators compared on a rig, and their learning curve.

The paper's network (:mod:`hallnb.learn.strainnet`), the calibrated inversion
(:mod:`hallnb.learn.calibration`, :mod:`hallnb.learn.inversion`) and the hybrid (the
inversion refined by a :class:`ResidualModel`): :func:`learning_curve` fits them on
growing leading parts of a training take and predicts test takes, :func:`curve_errors`
scores their predictions (its figure: :func:`hallnb.learn.plot.plot_learning_curve`),
:func:`winners`, :func:`learning_curve_summary` and :func:`curve_results` condense the
scores (docs/calibration.md). Nothing here reads files or a truth.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels.poly import poly_features
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.learn.calibration import calibrate_pairs
from hallnb.learn.field_model import STRAIN_LIMIT, Calibration
from hallnb.learn.inversion import _pairs, invert_pairs
from hallnb.learn.metrics import error_rows
from hallnb.learn.strainnet import train_strainnet
from hallnb.physics.magnetics import Layout

#: Default training fractions of the learning curve.
DEFAULT_FRACTIONS = (0.01, 0.03, 0.1, 0.3, 1.0)


# ----------------------------------------------------------------------------- hybrid
@dataclass
class ResidualModel:
    """Polynomial ridge regression from ``(B, q_inv)`` to ``q_true - q_inv``.

    Inputs are standardised (training mean and std), features are every monomial up to
    ``degree``, the fit is ridge least squares with penalty ``ridge`` (on standardised
    features, the constant unpenalised). Per pair: ``(N, 3)`` arrays.

    Parameters
    ----------
    degree : int
        Largest total degree of the monomials, at least 1.
    ridge : float
        Ridge penalty per frame (on standardised features).
    """

    degree: int = 2
    ridge: float = 1e-3
    _mu: np.ndarray = field(default_factory=lambda: np.zeros(6), init=False, repr=False)
    _sd: np.ndarray = field(default_factory=lambda: np.ones(6), init=False, repr=False)
    _W: np.ndarray | None = field(default=None, init=False, repr=False)

    def _features(self, B: np.ndarray, q_inv: np.ndarray) -> np.ndarray:
        X = (np.concatenate([B, q_inv], axis=1) - self._mu) / self._sd
        return poly_features(X, self.degree)

    def fit(self, B: np.ndarray, q_inv: np.ndarray, q_true: np.ndarray) -> ResidualModel:
        """Fit the correction ``q_true - q_inv``.

        Parameters
        ----------
        B : (N, 3) array
            Measured field (T).
        q_inv : (N, 3) array
            Strains of the inversion (rad/m).
        q_true : (N, 3) array
            Ground-truth strains (rad/m).

        Returns
        -------
        ResidualModel
            ``self``.
        """
        if int(self.degree) < 1:
            raise InputError(f"ResidualModel.degree: expected >= 1, got {self.degree!r}")
        X = np.concatenate([B, q_inv], axis=1)
        self._mu = X.mean(axis=0)
        self._sd = np.where(X.std(axis=0) > 0, X.std(axis=0), 1.0)
        Phi = self._features(B, q_inv)
        P = self.ridge * len(Phi) * np.eye(Phi.shape[1])
        P[0, 0] = 0.0
        self._W = np.linalg.solve(Phi.T @ Phi + P, Phi.T @ (q_true - q_inv))
        return self

    def predict(self, B: np.ndarray, q_inv: np.ndarray) -> np.ndarray:
        """The correction to add to ``q_inv``.

        Parameters
        ----------
        B : (N, 3) array
            Measured field (T).
        q_inv : (N, 3) array
            Strains of the inversion (rad/m).

        Returns
        -------
        (N, 3) array
            The correction (rad/m).
        """
        if self._W is None:
            raise InputError("ResidualModel: call fit before predict")
        return self._features(B, q_inv) @ self._W


# ----------------------------------------------------------------------------- learning curve
#: The estimators of :func:`learning_curve`.
ESTIMATORS = ("inversion", "hybrid", "network")
#: The ``take`` of :func:`curve_errors`' rows over every test take at once.
ALL_TAKES = "all test takes"


@dataclass(frozen=True, eq=False)
class LearningCurve:
    """What :func:`learning_curve` fitted and predicted.

    Attributes
    ----------
    predictions : dict
        ``(estimator, fraction)`` -> test take -> strains ``(M, n_segments, 3)`` rad/m on
        every ``test_stride``-th frame of the take.
    runs : pandas.DataFrame
        One row per estimator and fraction: ``n_train`` (training frames), ``fit_s`` and
        ``predict_s`` (wall time, s).
    calibrations : dict
        Fraction -> the inversion's calibrations (one per pair).
    options : dict
        The keywords it ran with (not the arrays, estimators or fractions): a twin on
        other strains of the same frames runs with the same.
    seconds : float
        Wall time (s).
    """

    predictions: dict[tuple[str, float], dict[str, np.ndarray]]
    runs: pd.DataFrame
    calibrations: dict[float, list[Calibration]]
    options: dict[str, Any]
    seconds: float


def learning_curve(
    B_train: np.ndarray,
    q_train: np.ndarray,
    tests: Mapping[str, np.ndarray],
    *,
    layouts0: Sequence[Layout],
    estimators: Sequence[str] = ESTIMATORS,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    suffix: str = "",
    network: Mapping[str, Any] | None = None,
    seed: int = 0,
    sensor_arcs: Sequence[float] | None = None,
    lengths: Sequence[float] | None = None,
    max_frames: int | None = 3000,
    degree: int = 2,
    ridge: float = 1e-3,
    residual_frames: int | None = 20000,
    test_stride: int = 1,
    invert_kwargs: Mapping[str, Any] | None = None,
) -> LearningCurve:
    """The network, the calibrated inversion and the hybrid fitted on the first 1 %, 3 %,
    10 %, 30 % and 100 % of a training take, and their predictions on test takes.

    Fraction ``f`` uses the first ``ceil(f N)`` training frames (a shorter recording, not
    a random subset). ``inversion``: :func:`calibrate_pairs` on those frames (at most
    ``max_frames``, evenly spaced), then :func:`invert_pairs`; ``hybrid``: the same
    calibration and test inversion plus a :class:`ResidualModel` per pair, fitted on at
    most ``residual_frames`` of the training frames; ``network``: the paper's network
    (:func:`hallnb.learn.strainnet.train_strainnet` with ``network``'s keywords).

    Parameters
    ----------
    B_train, q_train : (N, n_segments, 3) arrays
        Training fields (T) and the strains the estimators learn (rad/m), in time order.
    tests : mapping
        Test take name -> its fields ``(M, n_segments, 3)`` (T), in time order.
    layouts0 : sequence of Layout
        Every pair's designed layout (:func:`nominal_layouts`).
    estimators : sequence of str
        Some of :data:`ESTIMATORS`.
    fractions : sequence of float
        In ``(0, 1]``.
    suffix : str
        Appended to each estimator's name (e.g. ``" (truth)"`` for a twin on other strains).
    network : mapping, optional
        Keywords of ``train_strainnet`` (``epochs``, ``time_limit``...); required with
        ``"network"``.
    seed : int
        The networks' initial weights.
    sensor_arcs, lengths : sequence of float, optional
        The Earth's-field model of :func:`calibrate_pairs` (m).
    max_frames : int, optional
        Calibration frames at most.
    degree, ridge : int, float
        The hybrid's :class:`ResidualModel`.
    residual_frames : int, optional
        Training frames at most that the hybrid inverts to fit its residual model.
    test_stride : int
        Predict every ``test_stride``-th test frame only.
    invert_kwargs : mapping, optional
        To :func:`invert` (``max_iter``, ``bound``...).

    Returns
    -------
    LearningCurve
    """
    t_start = time.perf_counter()
    Btr, qtr = _pairs(B_train, "B_train (field, T)"), _pairs(q_train, "q_train (strains, rad/m)")
    stride = int(test_stride)
    if stride < 1:
        raise InputError(f"test_stride: expected an integer >= 1, got {test_stride!r}")
    Bte = {k: _pairs(v, f"tests[{k!r}] (field, T)")[::stride] for k, v in tests.items()}
    if qtr.shape != Btr.shape or any(v.shape[1:] != Btr.shape[1:] for v in Bte.values()):
        raise InputError(
            f"learning_curve: expected B_train, q_train (N, S, 3) and tests (M, S, 3), got "
            f"{Btr.shape}, {qtr.shape}, {[v.shape for v in Bte.values()]}"
        )
    fr = np.asarray(list(fractions), dtype=float)
    if fr.ndim != 1 or fr.size == 0 or np.any(~np.isfinite(fr)) or np.any((fr <= 0) | (fr > 1)):
        raise InputError(f"fractions: expected values in (0, 1], got {list(fractions)}")
    unknown = set(estimators) - set(ESTIMATORS)
    if unknown or ("network" in estimators and network is None):
        raise InputError(
            f"estimators: expected some of {ESTIMATORS} (the network with its options), got "
            f"{list(estimators)}"
        )
    options = dict(
        layouts0=list(layouts0), network=network, seed=seed, sensor_arcs=sensor_arcs,
        lengths=lengths, max_frames=max_frames, degree=degree, ridge=ridge,
        residual_frames=residual_frames, test_stride=stride, invert_kwargs=invert_kwargs,
    )  # fmt: skip
    ikw = dict(invert_kwargs or {})
    bound = ikw.get("bound", STRAIN_LIMIT) or 3 * STRAIN_LIMIT
    preds: dict[tuple[str, float], dict[str, np.ndarray]] = {}
    runs, cals = [], {}
    n, n_seg = len(Btr), Btr.shape[1]

    def record(name: str, f: float, k: int, fit_s: float, predict_s: float, out: dict) -> None:
        if name in estimators:
            preds[(name + suffix, f)] = out
            runs.append(dict(estimator=name + suffix, fraction=f, n_train=k, fit_s=fit_s,
                             predict_s=predict_s))  # fmt: skip

    for f in map(float, fr):
        k = max(int(np.ceil(f * n)), 1)
        if "inversion" in estimators or "hybrid" in estimators:
            t0 = time.perf_counter()
            cals[f] = calibrate_pairs(
                Btr[:k], qtr[:k], layouts0=list(layouts0), lengths=lengths,
                sensor_arcs=sensor_arcs, duration=None, max_frames=max_frames,
            )  # fmt: skip
            t1 = time.perf_counter()
            q_inv = {
                take: invert_pairs(cals[f], B, lengths=lengths, **ikw).q for take, B in Bte.items()
            }
            t2 = time.perf_counter()
            record("inversion", f, k, t1 - t0, t2 - t1, q_inv)
        if "hybrid" in estimators:
            sel = np.arange(k)
            if residual_frames is not None and k > residual_frames:
                sel = np.unique(np.linspace(0, k - 1, int(residual_frames)).round().astype(int))
            t3 = time.perf_counter()
            q_sel = invert_pairs(cals[f], Btr[sel], lengths=lengths, **ikw).q
            models = [
                ResidualModel(degree, ridge).fit(Btr[sel, i], q_sel[:, i], qtr[sel, i])
                for i in range(n_seg)
            ]
            t4 = time.perf_counter()

            hyb = {take: _corrected(models, B, q_inv[take], bound) for take, B in Bte.items()}
            t5 = time.perf_counter()
            record("hybrid", f, k, (t1 - t0) + (t4 - t3), (t2 - t1) + (t5 - t4), hyb)
        if "network" in estimators:
            t0 = time.perf_counter()
            net, _ = train_strainnet(Btr[:k], qtr[:k], **{"seed": seed, **dict(network or {})})
            t1 = time.perf_counter()
            q_net = {take: net.predict(B) for take, B in Bte.items()}
            record("network", f, k, t1 - t0, time.perf_counter() - t1, q_net)
    runs_df = pd.DataFrame(runs, columns=["estimator", "fraction", "n_train", "fit_s", "predict_s"])
    return LearningCurve(preds, runs_df, cals, options, time.perf_counter() - t_start)


def _corrected(models: Sequence[ResidualModel], B: np.ndarray, q: np.ndarray, bound: float):
    """The hybrid's strains: ``q`` plus each pair's residual model, clipped to ``bound``."""
    dq = np.stack([m.predict(B[:, i], q[:, i]) for i, m in enumerate(models)], axis=1)
    return np.clip(q + dq, -bound, bound)


def curve_errors(
    curve: LearningCurve, references: Mapping[str, Mapping[str, np.ndarray]]
) -> pd.DataFrame:
    """The errors of a :class:`LearningCurve`'s predictions against reference strains.

    Parameters
    ----------
    curve : LearningCurve
    references : mapping
        A reference's name (``"mocap"``, ``"truth"``...) -> test take -> strains
        ``(M, n_segments, 3)`` (rad/m) on the predicted frames (every ``test_stride``-th).

    Returns
    -------
    pandas.DataFrame
        One row per reference, estimator, fraction, take (each take, then
        :data:`ALL_TAKES`: all of them at once), segment (``all`` pooled, then 1, 2...)
        and axis: :func:`hallnb.learn.metrics.error_rows`' columns (rad/m), then
        ``n_train``, ``fit_s`` and ``predict_s``.
    """
    parts = []
    for (est, f), preds in curve.predictions.items():
        for ref, qs in references.items():
            takes = [take for take in preds if take in qs]
            cases = {take: (qs[take], preds[take]) for take in takes}
            if takes:
                both = [np.concatenate([c[j] for c in cases.values()]) for j in (0, 1)]
                cases[ALL_TAKES] = (both[0], both[1])
            df = error_rows(cases, unflagged=False, per_segment=True)
            df = df.rename(columns={"case": "take"}).drop(columns="label_flagged")
            parts.append(df.assign(reference=ref, estimator=est, fraction=f))
    if not parts:
        return pd.DataFrame()
    out = pd.concat(parts, ignore_index=True)
    first = ["reference", "estimator", "fraction", "take"]
    out = out[first + [c for c in out.columns if c not in first]]
    return out.merge(curve.runs, on=["estimator", "fraction"], how="left")


def winners(errors: pd.DataFrame, reference: str, stat: str = "mean_abs") -> pd.DataFrame:
    """The estimator with the lowest error at each fraction and axis, all test takes at once.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`curve_errors` (rows ``take`` :data:`ALL_TAKES`, ``segment`` ``all`` used).
    reference : str
        Scored against this reference.
    stat : str
        ``mean_abs``, ``max_abs``, ``rmse``...

    Returns
    -------
    pandas.DataFrame
        Indexed by ``fraction``; one column per axis naming the winner and its error
        (``"hybrid 0.41"``); empty without rows for ``reference``.
    """
    if errors.empty:
        return pd.DataFrame()
    d = errors[
        (errors.reference == reference) & (errors["take"] == ALL_TAKES) & (errors.segment == "all")
    ]
    if d.empty:
        return pd.DataFrame()
    best = d.loc[d.groupby(["fraction", "axis"])[stat].idxmin()]
    best = best.assign(winner=[f"{e} {v:.3g}" for e, v in zip(best.estimator, best[stat])])
    wide = best.pivot(index="fraction", columns="axis", values="winner")
    return wide[[a for a in STRAIN_AXIS_LABELS if a in wide.columns]]


def learning_curve_summary(errors: pd.DataFrame) -> pd.DataFrame:
    """Mean and largest error of every estimator at every fraction, per take.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`curve_errors` with, optionally, more first columns (``rig``).

    Returns
    -------
    pandas.DataFrame
        Indexed by the columns before ``fraction`` and ``take``; columns ``mean_abs``
        (mean over the axes, segments pooled) and ``max_abs`` (largest) per fraction,
        rad/m.
    """
    if errors.empty:
        return pd.DataFrame()
    cols = list(errors.columns)
    keys = [*cols[: cols.index("fraction")], "take", "fraction"]
    d = errors[errors.segment == "all"]
    return (
        d.groupby(keys, sort=False)
        .agg(mean_abs=("mean_abs", "mean"), max_abs=("max_abs", "max"))
        .unstack("fraction")
    )


def curve_results(errors: pd.DataFrame) -> dict[str, Any]:
    """The per-axis numbers of :func:`curve_errors` as nested dicts (recorded results).

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`curve_errors` (its ``segment`` ``all`` rows are used).

    Returns
    -------
    dict
        Estimator -> reference -> take -> fraction (``"0.01"``..``"1"``) ->
        ``strain_error_mean`` and ``strain_error_max``: ``{"ours": [torsion, bending y,
        bending z], "unit": "rad/m"}``.
    """
    out: dict[str, Any] = {}
    if errors.empty:
        return out
    keys = ["estimator", "reference", "take", "fraction"]
    for (est, ref, take, f), g in errors[errors.segment == "all"].groupby(keys, sort=False):
        g = g.set_index("axis").loc[list(STRAIN_AXIS_LABELS)]
        out.setdefault(est, {}).setdefault(ref, {}).setdefault(take, {})[f"{f:g}"] = {
            f"strain_error_{k}": {"ours": g[f"{k}_abs"].tolist(), "unit": "rad/m"}
            for k in ("mean", "max")
        }
    return out
