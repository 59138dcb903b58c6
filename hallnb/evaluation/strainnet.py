"""Evaluation of the strain networks against the simulator's truth (notebook 04).

Evaluation code, not a stage: it may read a simulated take's ``truth.npz``
(:func:`hallnb.rig.sim.load_truth`), which no stage ever does. Three pieces:

- :func:`truth_on_samples` puts the true strains on the rows of a processed table
  (docs/groundtruth.md), matching each row to the board sample it came from by its stamp;
- :func:`earth_field_summary` compares the field change of turning the whole rod with no
  deformation (the ``rotate`` program) with the change that deformation makes (Sec. III-A:
  about 37 against 1500 microtesla);
- :func:`rate_check` splits a take of the same deformation at several speeds (the
  ``rate`` program, Fig. 7) into its blocks and gives the error of each.

Then the scores and reports of notebook 04: :func:`evaluate_device` (every comparison of a
simulated manipulator), :func:`device_results` and :func:`summary_table` (what the notebook
records and shows), :func:`evaluate_rate_take`, :func:`earth_field_table` and, for a user's
rig, :func:`evaluate_rig_model` and :func:`rig_headline`.

Units: SI inside (T, s, rad/m); the summaries say which unit each column has.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError

__all__ = [
    "CASES",
    "COMPARISON_COLUMNS",
    "ERROR_COLUMNS",
    "HEADLINE_PROGRAMS",
    "NETWORK_TAGS",
    "RESULT_KEYS",
    "SUMMARY_ROWS",
    "TRUTH_TARGETS",
    "UNFLAGGED",
    "DeviceRun",
    "TakeArrays",
    "comparison",
    "device_results",
    "earth_field_results",
    "earth_field_summary",
    "earth_field_table",
    "earth_field_text",
    "error_numbers",
    "error_rows",
    "evaluate_device",
    "evaluate_rate_take",
    "evaluate_rig_model",
    "field_change",
    "headline_comparison",
    "load_take_arrays",
    "motion_blocks",
    "out_of_range_fraction",
    "paper_numbers",
    "pooled_take_errors",
    "rate_check",
    "rate_summary",
    "results_by_device",
    "rig_headline",
    "summary_table",
    "truth_on_samples",
]

#: The truth arrays that can stand for "the true strain" of a sensor sample
#: (docs/data.md): ``pcas`` is eq. (6) on each segment's true end-to-end pose, the target
#: of the PCAS model and what a perfect mocap ground truth would give (default); ``u`` is
#: the segment-mean strain (the tendon command).
TRUTH_TARGETS = {"pcas": "sensor_pcas", "u": "sensor_u"}


def truth_on_samples(
    t_board_s: Any, truth: Any, target: str = "pcas", *, tol_us: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """The true strains at the rows of a processed table.

    Each row's board time ``t`` (s, micros() unwrapped, the table's ``t`` column) is the
    stamp of the sample it came from; it is matched to the simulator's ``sensor_t_us``
    (unwrapped micros() of every sample the board took), and the truth of that sample
    (taken at the instant the field was measured, ``sensor_t_meas``) is returned. No
    resampling and no clock map are involved, so the result does not depend on how well
    the ground-truth stage aligned the clocks.

    Parameters
    ----------
    t_board_s : (n,)
        Board time of each row (s).
    truth : hallnb.rig.sim.Truth
        ``load_truth(take_dir)``.
    target : {"pcas", "u"}
        See :data:`TRUTH_TARGETS`.
    tol_us : float
        Largest stamp difference accepted as the same sample (us).

    Returns
    -------
    q : (n, N, 3)
        True strains (rad/m); NaN for a row that matches no sample.
    index : (n,) int
        The truth sample of each row, -1 where none matched.
    """
    if target not in TRUTH_TARGETS:
        raise InputError(f"target: expected one of {sorted(TRUTH_TARGETS)}, got {target!r}")
    t = np.asarray(t_board_s, dtype=float)
    if t.ndim != 1:
        raise InputError(f"t_board_s: expected shape (n,), got {t.shape}")
    q_all = np.asarray(truth[TRUTH_TARGETS[target]], dtype=float)
    index = truth.sample_index(t, tol_us)
    ok = index >= 0
    q = np.full((len(t), *q_all.shape[1:]), np.nan)
    q[ok] = q_all[index[ok]]
    return q, index


def field_change(B: Any, rest: Any | None = None) -> np.ndarray:
    """``|B - B_rest|`` per sample and sensor, ``(n, S)`` (T).

    ``B`` is ``(n, S, 3)`` (T); ``rest`` is ``(S, 3)``, default the first sample.
    """
    B = np.asarray(B, dtype=float)
    if B.ndim != 3 or B.shape[-1] != 3 or len(B) == 0:
        raise InputError(f"B (field, T): expected shape (n, S, 3) with n >= 1, got {B.shape}")
    ref = B[0] if rest is None else np.asarray(rest, dtype=float)
    return np.linalg.norm(B - ref, axis=-1)


def earth_field_summary(
    B_rotate: Any,
    B_deform: Any,
    *,
    B_rotate_measured: Any | None = None,
    rest_samples: int = 45,
) -> pd.DataFrame:
    """Field change from orientation alone against the change from deformation (uT).

    The paper (Sec. III-A) saw about 37 uT from orientation alone and, "on average",
    about 1500 uT from deformation.

    Parameters
    ----------
    B_rotate : (n, S, 3)
        Field while the whole rod turns with no deformation (T), e.g. the simulator's
        ``sensor_B_earth`` of a ``rotate`` take (the Earth's part alone).
    B_deform : (m, S, 3)
        Measured field over a take with deformation (T), e.g. the training take.
    B_rotate_measured : (n', S, 3), optional
        The measured field of the rotation take (with noise), reported beside it.
    rest_samples : int
        The reference of each take is the mean of its first ``rest_samples`` samples
        (the straight rod at rest; 0.5 s at 90 Hz).

    Returns
    -------
    DataFrame, one row per (what, sensor): ``max`` and ``mean`` of ``|B - B_rest|`` and the
    largest per-axis peak-to-peak ``ptp_max`` (all uT). The ``orientation`` row's ``max``
    and the ``deformation`` row's ``mean`` are the paper's two numbers.
    """
    rows = []
    cases = [("orientation", B_rotate), ("deformation", B_deform)]
    if B_rotate_measured is not None:
        cases.insert(1, ("orientation, measured", B_rotate_measured))
    for what, B in cases:
        B = np.asarray(B, dtype=float)
        if B.ndim != 3 or B.shape[-1] != 3 or len(B) < 2:
            raise InputError(f"{what} field: expected shape (n, S, 3) with n >= 2, got {B.shape}")
        ok = np.all(np.isfinite(B), axis=(1, 2))
        B = B[ok]
        rest = B[: max(1, int(rest_samples))].mean(axis=0)
        d = field_change(B, rest) * 1e6
        ptp = np.ptp(B, axis=0) * 1e6
        for s in range(B.shape[1]):
            rows.append(
                {
                    "what": what,
                    "sensor": s + 1,
                    "max_uT": float(d[:, s].max()),
                    "mean_uT": float(d[:, s].mean()),
                    "ptp_max_uT": float(ptp[s].max()),
                }
            )
    return pd.DataFrame(rows)


def motion_blocks(
    t: Any, reference: Any, *, rest_fraction: float = 0.05, min_rest_s: float = 0.3
) -> list[tuple[int, int, float]]:
    """Blocks of motion separated by rests, with the period of each.

    Parameters
    ----------
    t : (n,)
        Time (s), increasing.
    reference : (n,)
        A strain that moves in every block (rad/m), e.g. bending y of the ``rate``
        program.
    rest_fraction : float
        ``|reference|`` below this fraction of its maximum counts as rest.
    min_rest_s : float
        Shorter stretches of rest are zero crossings inside a block, not rests.

    Returns
    -------
    list of ``(start, stop, period_s)``: sample index range of each block and its period,
    ``2 * duration / (zero crossings + 1)``.
    """
    t = np.asarray(t, dtype=float)
    r = np.asarray(reference, dtype=float)
    if t.shape != r.shape or t.ndim != 1:
        raise InputError(f"t and reference: expected the same shape (n,), got {t.shape}, {r.shape}")
    ok = np.isfinite(r)
    peak = np.max(np.abs(r[ok])) if ok.any() else 0.0
    if peak <= 0:
        return []
    active = ok & (np.abs(r) > rest_fraction * peak)
    # fill short inactive gaps (zero crossings)
    idx = np.flatnonzero(active)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(t[idx]) > min_rest_s)
    starts = np.concatenate([[idx[0]], idx[cut + 1]])
    stops = np.concatenate([idx[cut] + 1, [idx[-1] + 1]])
    blocks = list(zip(starts.tolist(), stops.tolist(), strict=True))
    out = []
    for a, b in blocks:
        seg = r[a:b]
        s = np.sign(seg[np.abs(seg) > rest_fraction * peak])
        n_cross = int(np.count_nonzero(s[1:] != s[:-1]))
        dur = float(t[b - 1] - t[a])
        if dur <= 0:
            continue
        out.append((int(a), int(b), 2.0 * dur / (n_cross + 1)))
    return out


def rate_check(
    t: Any,
    q_reference: Any,
    predictions: dict[str, Any],
    *,
    axis: int = 1,
    segment: int = 0,
    blocks: list[tuple[int, int, float]] | None = None,
) -> pd.DataFrame:
    """Error of the predicted strain at each speed of a ``rate`` take (Fig. 7).

    Parameters
    ----------
    t : (n,)
        Time (s).
    q_reference : (n, N, 3)
        The strains the blocks are found in (rad/m), e.g. the simulator's truth.
    predictions : dict name -> (q_pred (n, N, 3), q_true (n, N, 3))
        Each pair is compared per block: e.g. ``{"vs truth": (q_hat, q_truth),
        "vs mocap": (q_hat, q_mocap)}``.
    axis, segment : int
        The strain whose blocks are found (default bending y of segment 1).
    blocks : list, optional
        From :func:`motion_blocks` (default: found on ``q_reference``).

    Returns
    -------
    DataFrame, one row per block and comparison: ``period_s``, ``peak_rate`` (largest
    ``|dq/dt|`` of the reference, rad/m/s), ``mean_abs`` and ``max_abs`` error over all
    axes and segments (rad/m), ``mean_abs_axis`` (the chosen axis), ``peak_ratio``
    (largest ``|q_pred|`` over largest ``|q_true|`` of that axis; 1 = same amplitude).
    """
    t = np.asarray(t, dtype=float)
    qr = np.asarray(q_reference, dtype=float)
    if qr.ndim != 3 or len(qr) != len(t):
        raise InputError(f"q_reference: expected shape ({len(t)}, N, 3), got {qr.shape}")
    ref = qr[:, segment, axis]
    if blocks is None:
        blocks = motion_blocks(t, ref)
    rate = np.gradient(ref, t)
    rows = []
    for k, (a, b, period) in enumerate(blocks):
        for name, (qp, qt) in predictions.items():
            qp = np.asarray(qp, dtype=float)[a:b]
            qt = np.asarray(qt, dtype=float)[a:b]
            ok = np.all(np.isfinite(qp) & np.isfinite(qt), axis=(1, 2))
            if not ok.any():
                continue
            e = np.abs(qp[ok] - qt[ok])
            rows.append(
                {
                    "block": k + 1,
                    "compared": name,
                    "period_s": period,
                    "peak_rate": float(np.nanmax(np.abs(rate[a:b]))),
                    "mean_abs": float(e.mean()),
                    "max_abs": float(e.max()),
                    "mean_abs_axis": float(e[:, segment, axis].mean()),
                    "peak_ratio": float(
                        np.max(np.abs(qp[ok][:, segment, axis]))
                        / max(np.max(np.abs(qt[ok][:, segment, axis])), 1e-12)
                    ),
                    "n": int(ok.sum()),
                }
            )
    return pd.DataFrame(rows)


@dataclass
class TakeArrays:
    """The valid rows of a processed table, with the simulator's truth when there is one.

    ``t`` (n,) board time (s); ``B`` (n, S, 3) field (T); ``q`` (n, N, 3) strains of the
    ground-truth stage (mocap, rad/m); ``q_truth`` (n, N, 3) the true strains of the same
    rows (:func:`truth_on_samples`; NaN where unmatched) or None for a real take;
    ``truth`` the :class:`hallnb.rig.sim.Truth` or None. ``label_ok`` (n,) bool: the rows
    whose label may train (all of them where the table does not flag its labels);
    ``label_flagged`` (n,) bool: the rows whose label is flagged, or None where the table
    does not say (an older table); ``q_sd`` (n, N, 3) the labels' standard deviations
    (rad/m, NaN where unknown). See :class:`hallnb.data.tables.TableArrays`.
    """

    name: str
    t: np.ndarray
    B: np.ndarray
    q: np.ndarray
    q_truth: np.ndarray | None
    truth: Any
    label_ok: np.ndarray | None = None
    label_flagged: np.ndarray | None = None
    q_sd: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.label_ok is None:
            self.label_ok = np.ones(len(self.t), bool)


def load_take_arrays(take_dir: str | Path, table: str | Path, target: str = "pcas") -> TakeArrays:
    """:func:`hallnb.data.tables.read_table` of ``table`` (valid rows, flagged labels
    included: scores need them), plus the true strains of those rows when ``take_dir``
    holds a ``truth.npz`` (simulated takes)."""
    from hallnb.data.tables import read_table
    from hallnb.rig.sim import load_truth

    take_dir = Path(take_dir)
    d = read_table(table)
    truth = q_truth = None
    if (take_dir / "truth.npz").exists():
        truth = load_truth(take_dir)
        q_truth, _ = truth_on_samples(d.t, truth, target)
    return TakeArrays(
        take_dir.name, d.t, d.B, d.q, q_truth, truth, d.label_ok, d.label_flagged, d.q_sd
    )


#: Columns of :func:`error_rows`.
ERROR_COLUMNS = (
    "case",
    "axis",
    "max_abs",
    "mean_abs",
    "median_abs",
    "p95_abs",
    "p99_abs",
    "rmse",
    "n",
    "label_flagged",
)

#: What :func:`error_rows` appends to a case's label for its errors over the frames whose
#: label is not flagged.
UNFLAGGED = " (unflagged labels)"


def error_rows(cases: Mapping[str, tuple[Any, ...]], *, unflagged: bool = True) -> pd.DataFrame:
    """Per-axis errors of several comparisons in one long table.

    Parameters
    ----------
    cases : mapping
        A label to ``(q_reference, q_predicted)`` or ``(q_reference, q_predicted,
        flagged)``: strains ``(n, N, 3)`` (rad/m) and, where the label flags are known,
        ``flagged`` (n,) bool, true where the reference's label is flagged
        (``label_status`` 1 in the processed table, docs/groundtruth.md; ``None``:
        unknown). Rows where either strain has a NaN are left out (and counted in ``n``).
    unflagged : bool
        Where some scored frame of a case is flagged, add the case again over its
        unflagged frames only, labelled ``"<label> (unflagged labels)"``
        (:data:`UNFLAGGED`), so that a label outlier cannot pass for a network error.

    Returns
    -------
    pandas.DataFrame
        One row per (case, axis): ``max_abs``, ``mean_abs``, ``median_abs``, ``p95_abs``,
        ``p99_abs``, ``rmse`` (rad/m, segments pooled as the paper does,
        :func:`hallnb.learn.metrics.strain_errors`), ``n`` frames and ``label_flagged``,
        the fraction of those frames whose label is flagged (NaN where unknown).
    """
    from hallnb.learn.metrics import strain_errors

    out = []
    for label, pair in cases.items():
        if len(pair) not in (2, 3):
            raise InputError(
                f"cases[{label!r}]: expected (q_reference, q_predicted[, flagged]), "
                f"got {len(pair)} items"
            )
        qt = np.asarray(pair[0], dtype=float)
        qp = np.asarray(pair[1], dtype=float)
        flagged = pair[2] if len(pair) == 3 else None
        ok = np.all(np.isfinite(qt) & np.isfinite(qp), axis=tuple(range(1, qt.ndim)))
        if flagged is not None:
            flagged = np.asarray(flagged, dtype=bool)
            if flagged.shape != ok.shape:
                raise InputError(
                    f"flags of {label!r}: expected shape {ok.shape} like the strains, "
                    f"got {flagged.shape}"
                )
        if not ok.any():
            continue
        subsets = [(label, ok)]
        if unflagged and flagged is not None and (ok & flagged).any() and (ok & ~flagged).any():
            subsets.append((f"{label}{UNFLAGGED}", ok & ~flagged))
        for name, rows in subsets:
            df = strain_errors(qt[rows], qp[rows]).reset_index()
            df.insert(0, "case", name)
            df["label_flagged"] = np.nan if flagged is None else float(flagged[rows].mean())
            out.append(df)
    if not out:
        return pd.DataFrame(columns=list(ERROR_COLUMNS))
    return pd.concat(out, ignore_index=True)


@dataclass
class DeviceRun:
    """What notebook 04 trains and evaluates for one manipulator (one or three segments).

    ``train``: the training take's valid rows; ``split``: its time-ordered 70/15/15 split;
    ``net``: the networks trained on the ground truth of the processed table (saved at
    ``model_path``, what notebook 05 loads); ``net_truth``: the same training on the
    simulator's true strains of the same rows (None for a real take), saved at
    ``truth_model_path``; ``tests``: the test-program takes by program name;
    ``training_rows``: what the training rule left out
    (:func:`hallnb.face.pipeline.training_row_counts`). Made by
    :func:`hallnb.face.pipeline.prepare_rig_model`.
    """

    segments: int
    train: TakeArrays
    split: Any
    net: Any
    model_path: Path
    net_truth: Any
    truth_model_path: Path | None
    tests: dict[str, TakeArrays]
    training_rows: dict[str, int] | None = None


def evaluate_device(run: DeviceRun) -> pd.DataFrame:
    """Per-axis errors (rad/m) of a :class:`DeviceRun` on the test split and each test take.

    Rows: ``data`` (``test split`` or ``new experiment: <program>``, and ``new experiment:
    all`` pooling the programs), ``network`` (``mocap-trained`` / ``truth-trained``),
    ``reference`` (``truth``: the simulator's true strains, the reference of a simulated
    take, first; ``mocap``: the processed table's strains, what the paper compares with),
    then :func:`error_rows`' columns (``label_flagged``: the fraction of the scored frames
    whose mocap label is flagged). Where some scored label is flagged, the comparisons
    that involve the labels come again over the unflagged frames only, the reference
    ``mocap (unflagged labels)`` (and ``truth (unflagged labels)`` for the tracking row).
    On simulated takes the rows with network ``none (tracking)`` are the ground truth's
    own error (the processed table's strains against the truth).
    """
    sets = {"test split": _subset(run.train, run.split.test)}
    sets.update({f"new experiment: {p}": d for p, d in run.tests.items()})
    if len(run.tests) > 1:
        sets["new experiment: all"] = _concat_takes(list(run.tests.values()))
    nets = {"mocap-trained": run.net, "truth-trained": run.net_truth}
    out = []

    def rows(data: str, network: str, cases: dict, unflagged: bool = True) -> None:
        df = error_rows(cases, unflagged=unflagged).rename(columns={"case": "reference"})
        df.insert(0, "network", network)
        df.insert(0, "data", data)
        out.append(df)

    for data, d in sets.items():
        f = d.label_flagged
        if d.q_truth is not None:  # the ground truth's own error: tracking against truth
            rows(data, "none (tracking)", {"truth": (d.q_truth, d.q, f)})
        for name, net in nets.items():
            if net is None:
                continue
            q_hat = net.predict(d.B)
            if d.q_truth is not None:
                rows(data, name, {"truth": (d.q_truth, q_hat, f)}, unflagged=False)
            rows(data, name, {"mocap": (d.q, q_hat, f)})
    return pd.concat(out, ignore_index=True)


def _subset(d: TakeArrays, idx: Any) -> TakeArrays:
    def part(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[idx]

    return TakeArrays(
        d.name,
        d.t[idx],
        d.B[idx],
        d.q[idx],
        part(d.q_truth),
        d.truth,
        part(d.label_ok),
        part(d.label_flagged),
        part(d.q_sd),
    )


def _concat_takes(ds: list[TakeArrays]) -> TakeArrays:
    def cat(arrays: list[np.ndarray | None]) -> np.ndarray | None:
        return None if any(a is None for a in arrays) else np.concatenate(arrays)

    return TakeArrays(
        "+".join(d.name for d in ds),
        np.concatenate([d.t for d in ds]),
        np.concatenate([d.B for d in ds]),
        np.concatenate([d.q for d in ds]),
        cat([d.q_truth for d in ds]),
        None,
        cat([d.label_ok for d in ds]),
        cat([d.label_flagged for d in ds]),
        cat([d.q_sd for d in ds]),
    )


# ------------------------------------------------------------------ notebook 04's reports

#: The paper's name of each manipulator (the keys of :data:`hallnb.paper.STRAIN_ERRORS`).
CASES = {1: "one segment", 3: "three segments"}
#: The results key of each manipulator (``tables/results_04_strain_network.json``).
RESULT_KEYS = {1: "one_segment", 3: "three_segments"}
#: The paper's "new experiment" of each manipulator: one segment, twist both ways then
#: circumferential bending (Fig. 6); three segments, C and S bending about y (Fig. 8).
HEADLINE_PROGRAMS = {1: "twist-circle", 3: "cs-y"}
#: The results tag of each ``network`` of :func:`evaluate_device`.
NETWORK_TAGS = {
    "mocap-trained": "mocap_net",
    "truth-trained": "truth_net",
    "none (tracking)": "tracking",
}
#: The columns of :func:`comparison`: :data:`ERROR_COLUMNS` less ``case`` and ``axis``.
COMPARISON_COLUMNS = ERROR_COLUMNS[2:]


def error_numbers(errors: pd.DataFrame) -> dict[str, Any]:
    """The recorded numbers of one comparison of :func:`error_rows`.

    Parameters
    ----------
    errors : pandas.DataFrame
        The three rows (torsion, bending y, bending z) of one case of :func:`error_rows`.

    Returns
    -------
    dict
        ``max``, ``mean``, ``median``, ``p95``, ``p99``, ``rmse``: lists of 3 (rad/m, per
        axis), ``unit`` ``"rad/m"``, and ``label_flagged`` (the fraction of the scored
        frames whose label is flagged) only where the flags are known.
    """
    out = {
        "max": errors.max_abs.tolist(),
        "mean": errors.mean_abs.tolist(),
        "median": errors.median_abs.tolist(),
        "p95": errors.p95_abs.tolist(),
        "p99": errors.p99_abs.tolist(),
        "rmse": errors.rmse.tolist(),
        "unit": "rad/m",
    }
    flagged = float(errors.label_flagged.iloc[0])
    if np.isfinite(flagged):
        out["label_flagged"] = flagged
    return out


def paper_numbers(errors: pd.DataFrame, case: str) -> dict[str, dict[str, Any]]:
    """Our per-axis maximum and mean error beside the paper's (Sec. III-B, Sec. IV-B).

    Parameters
    ----------
    errors : pandas.DataFrame
        The three rows of one comparison (:func:`error_rows` or :func:`comparison`), with
        ``max_abs`` and ``mean_abs`` (rad/m).
    case : {"one segment", "three segments"}
        Which of the paper's results (:data:`hallnb.paper.STRAIN_ERRORS`).

    Returns
    -------
    dict
        ``strain_error_max`` and ``strain_error_mean``, each ``{"ours": [3], "paper": [3],
        "unit": "rad/m"}`` in the order torsion, bending y, bending z.
    """
    from hallnb.paper import STRAIN_ERRORS

    if case not in STRAIN_ERRORS:
        raise InputError(f"case: expected one of {list(STRAIN_ERRORS)}, got {case!r}")
    paper = STRAIN_ERRORS[case]
    return {
        "strain_error_max": {
            "ours": errors["max_abs"].tolist(),
            "paper": list(paper.max_abs),
            "unit": "rad/m",
        },
        "strain_error_mean": {
            "ours": errors["mean_abs"].tolist(),
            "paper": list(paper.mean_abs),
            "unit": "rad/m",
        },
    }


def comparison(
    errors: pd.DataFrame, data: str, network: str = "mocap-trained", reference: str = "mocap"
) -> pd.DataFrame:
    """One comparison of :func:`evaluate_device`'s table, indexed by axis.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`evaluate_device` of one manipulator.
    data, network, reference : str
        The comparison's ``data`` (``test split``, ``new experiment: <program>``),
        ``network`` (``mocap-trained``, ``truth-trained``, ``none (tracking)``) and
        ``reference`` (``mocap``, ``truth``, ``... (unflagged labels)``).

    Returns
    -------
    pandas.DataFrame
        Index ``axis`` (torsion, bending y, bending z; empty where there is no such
        comparison); columns :data:`COMPARISON_COLUMNS` (rad/m, ``n``, ``label_flagged``).
    """
    sel = errors[
        (errors.data == data) & (errors.network == network) & (errors.reference == reference)
    ]
    return sel.set_index("axis")[list(COMPARISON_COLUMNS)]


def headline_comparison(errors: pd.DataFrame, segments: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The paper's number of a manipulator: its new experiment, mocap-trained, vs mocap.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`evaluate_device` of the manipulator.
    segments : {1, 3}
        Which manipulator (:data:`HEADLINE_PROGRAMS`, :data:`CASES`).

    Returns
    -------
    vs_paper : pandas.DataFrame
        :func:`hallnb.learn.metrics.compare_with_paper` of it (rad/m).
    head : pandas.DataFrame
        The comparison itself (:func:`comparison`).
    """
    from hallnb.learn.metrics import compare_with_paper

    head = comparison(errors, f"new experiment: {HEADLINE_PROGRAMS[segments]}")
    return compare_with_paper(head, CASES[segments]), head


def out_of_range_fraction(net: Any, B: Any) -> float:
    """The fraction of the samples where some sensor's field lies outside the training range.

    Parameters
    ----------
    net : hallnb.learn.strainnet.StrainNetSet
        The networks (:meth:`~hallnb.learn.strainnet.StrainNetSet.out_of_range`).
    B : (n, N, 3)
        Fields (T).

    Returns
    -------
    float
        In [0, 1].
    """
    return float(net.out_of_range(B).any(axis=-1).mean())


def device_results(errors: pd.DataFrame, run: DeviceRun) -> dict[str, Any]:
    """The recorded results of one manipulator.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`evaluate_device` of ``run``.
    run : DeviceRun
        The manipulator's networks and takes.

    Returns
    -------
    dict
        :func:`paper_numbers` of the headline (:func:`headline_comparison`); per ``data``
        (``test_split``, ``new_<program>``) the :func:`error_numbers` of every comparison as
        ``<network tag>_vs_<reference>`` (:data:`NETWORK_TAGS`; ``..._unflagged`` over
        the unflagged labels); ``samples_train``, ``training_rows``, ``model_path`` and
        ``new_experiment_out_of_range_fraction`` per test program
        (:func:`out_of_range_fraction`).
    """
    _, head = headline_comparison(errors, run.segments)
    entry: dict[str, Any] = paper_numbers(head, CASES[run.segments])
    for (data, network, reference), g in errors.groupby(["data", "network", "reference"]):
        tag = data.replace("new experiment: ", "new_").replace(" ", "_")
        ref = reference.replace(UNFLAGGED, "_unflagged")
        entry.setdefault(tag, {})[f"{NETWORK_TAGS[network]}_vs_{ref}"] = error_numbers(g)
    entry["samples_train"] = len(run.train.t)
    entry["training_rows"] = run.training_rows
    entry["model_path"] = str(run.model_path)
    entry["new_experiment_out_of_range_fraction"] = {
        p: out_of_range_fraction(run.net, d.B) for p, d in run.tests.items()
    }
    return entry


def results_by_device(
    errors: Mapping[int, pd.DataFrame], runs: Mapping[int, DeviceRun]
) -> dict[str, dict[str, Any]]:
    """:func:`device_results` of every manipulator, under its :data:`RESULT_KEYS` entry.

    Parameters
    ----------
    errors : mapping
        Segments -> :func:`evaluate_device` of that manipulator.
    runs : mapping
        Segments -> its :class:`DeviceRun`.

    Returns
    -------
    dict
        ``one_segment`` and/or ``three_segments`` -> :func:`device_results`.
    """
    return {RESULT_KEYS[n]: device_results(errors[n], run) for n, run in runs.items()}


#: The rows of :func:`summary_table`: what, then the comparison (data, network, reference);
#: ``{headline}`` is the manipulator's :data:`HEADLINE_PROGRAMS` entry.
SUMMARY_ROWS = (
    (
        "paper's number: new experiment, mocap-trained, vs mocap",
        "new experiment: {headline}",
        "mocap-trained",
        "mocap",
    ),
    (
        "same, vs simulator truth (the reference on simulated takes)",
        "new experiment: {headline}",
        "mocap-trained",
        "truth",
    ),
    (
        "truth-trained network vs truth (the network's own cost)",
        "new experiment: {headline}",
        "truth-trained",
        "truth",
    ),
    ("test split, mocap-trained, vs mocap", "test split", "mocap-trained", "mocap"),
)


def summary_table(
    errors: Mapping[int, pd.DataFrame], runs: Mapping[int, DeviceRun]
) -> pd.DataFrame:
    """Notebook 04's summary: the main comparisons of every manipulator in one table.

    Parameters
    ----------
    errors : mapping
        Segments -> :func:`evaluate_device` of that manipulator.
    runs : mapping
        Segments -> its :class:`DeviceRun` (without a truth-trained network, its row is
        left out).

    Returns
    -------
    pandas.DataFrame
        One row per manipulator and :data:`SUMMARY_ROWS` entry: ``case``, ``what``,
        ``mean <axis>``, ``max <axis>``, ``p99 <axis>`` (rad/m, per axis) and
        ``label_flagged``.
    """
    rows = []
    for n, err in errors.items():
        for what, data, network, reference in SUMMARY_ROWS:
            if network == "truth-trained" and runs[n].net_truth is None:
                continue
            p = comparison(err, data.format(headline=HEADLINE_PROGRAMS[n]), network, reference)
            rows.append(
                {
                    "case": CASES[n],
                    "what": what,
                    **{f"mean {a}": v for a, v in p.mean_abs.items()},
                    **{f"max {a}": v for a, v in p.max_abs.items()},
                    **{f"p99 {a}": v for a, v in p.p99_abs.items()},
                    "label_flagged": float(p.label_flagged.iloc[0]),
                }
            )
    return pd.DataFrame(rows)


def evaluate_rate_take(
    run: DeviceRun, take_dir: str | Path, table: str | Path, target: str = "pcas"
) -> pd.DataFrame:
    """The strain-rate check of a manipulator's networks on a ``rate`` take (Fig. 7).

    Parameters
    ----------
    run : DeviceRun
        The networks (``net``, and ``net_truth`` where there is one).
    take_dir : str or Path
        The ``rate`` take (its ``truth.npz``, where it has one, gives the true strains).
    table : str or Path
        Its processed table.
    target : {"pcas", "u"}
        The true strains (:data:`TRUTH_TARGETS`).

    Returns
    -------
    pandas.DataFrame
        :func:`rate_check` of ``network vs tracking`` and, on a simulated take, ``network
        vs truth``, ``tracking vs truth`` and ``truth-trained vs truth``; the blocks are
        found on the truth (the tracking without one).
    """
    rate = load_take_arrays(take_dir, table, target)
    q_hat = run.net.predict(rate.B)
    comparisons = {"network vs tracking": (q_hat, rate.q)}
    if rate.q_truth is not None:
        comparisons["network vs truth"] = (q_hat, rate.q_truth)
        comparisons["tracking vs truth"] = (rate.q, rate.q_truth)
        if run.net_truth is not None:
            comparisons["truth-trained vs truth"] = (run.net_truth.predict(rate.B), rate.q_truth)
    reference = rate.q_truth if rate.q_truth is not None else rate.q
    return rate_check(rate.t, reference, comparisons)


def rate_summary(rate_table: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """The recorded numbers of :func:`rate_check`, per comparison, slowest block first.

    Parameters
    ----------
    rate_table : pandas.DataFrame
        :func:`rate_check` (or :func:`evaluate_rate_take`).

    Returns
    -------
    dict
        Comparison (spaces as ``_``) -> ``period_s`` (s, rounded to ms), ``mean_abs``
        (rad/m), ``peak_ratio``, lists in the order of decreasing period, and ``unit``.
    """
    out = {}
    for name, g in rate_table.groupby("compared"):
        g = g.sort_values("period_s", ascending=False)
        out[name.replace(" ", "_")] = {
            "period_s": g.period_s.round(3).tolist(),
            "mean_abs": g.mean_abs.tolist(),
            "peak_ratio": g.peak_ratio.tolist(),
            "unit": "rad/m",
        }
    return out


def earth_field_table(
    rotate_takes: Mapping[int, str | Path], B_deform: Mapping[int, Any]
) -> pd.DataFrame:
    """:func:`earth_field_summary` of every manipulator in one table (Sec. III-A).

    Parameters
    ----------
    rotate_takes : mapping
        Segments -> a simulated ``rotate`` take: the orientation alone is the simulator's
        ``sensor_B_earth`` of its ``truth.npz``, the measured field its ``serial.log``.
    B_deform : mapping
        Segments -> the measured field of a take with deformation, ``(m, S, 3)`` (T).

    Returns
    -------
    pandas.DataFrame
        ``segments``, then :func:`earth_field_summary`'s columns (uT).
    """
    from hallnb.rig.board.reader import read_capture
    from hallnb.rig.sim import load_truth

    parts = []
    for n, take in rotate_takes.items():
        take = Path(take)
        df = earth_field_summary(
            load_truth(take)["sensor_B_earth"],
            B_deform[n],
            B_rotate_measured=read_capture(take / "serial.log").B,
        )
        df.insert(0, "segments", n)
        parts.append(df)
    return pd.concat(parts, ignore_index=True)


def earth_field_results(earth: pd.DataFrame, segments: int) -> dict[str, Any]:
    """The recorded Earth-field numbers beside the paper's (Sec. III-A: 37 uT, 1500 uT).

    Parameters
    ----------
    earth : pandas.DataFrame
        :func:`earth_field_table`.
    segments : int
        The manipulator whose numbers are the headline.

    Returns
    -------
    dict
        ``orientation`` (the largest ``max_uT`` of its ``orientation`` rows) and
        ``deformation`` (the mean of its ``deformation`` rows' ``mean_uT``), each
        ``{"ours", "paper", "unit": "uT"}``; ``ratio`` (orientation / deformation);
        ``device_segments``; ``per_device``: ``<N>seg.<what>`` -> ``max`` and ``mean`` per
        sensor (uT).
    """
    from hallnb.paper import EARTH_FIELD

    e = earth[earth.segments == segments].set_index(["what", "sensor"])
    orientation = float(e.loc["orientation", "max_uT"].max())
    deformation = float(e.loc["deformation", "mean_uT"].mean())
    return {
        "orientation": {"ours": orientation, "paper": EARTH_FIELD.orientation_uT, "unit": "uT"},
        "deformation": {"ours": deformation, "paper": EARTH_FIELD.deformation_uT, "unit": "uT"},
        "ratio": orientation / deformation,
        "device_segments": segments,
        "per_device": {
            f"{n}seg.{what.replace(', ', '_')}": {
                "max": g.max_uT.tolist(),
                "mean": g.mean_uT.tolist(),
            }
            for (n, what), g in earth.groupby(["segments", "what"])
        },
    }


def earth_field_text(numbers: Mapping[str, Any]) -> str:
    """Two lines: our orientation and deformation numbers and ratio, and the paper's.

    Parameters
    ----------
    numbers : mapping
        :func:`earth_field_results`.

    Returns
    -------
    str
    """
    from hallnb.paper import EARTH_FIELD as P

    o, d = numbers["orientation"]["ours"], numbers["deformation"]["ours"]
    return (
        f"orientation {o:.0f} uT, deformation {d:.0f} uT, ratio {o / d:.3f}\n"
        f"paper: {P.orientation_uT} uT, {P.deformation_uT} uT,"
        f" ratio {P.orientation_uT / P.deformation_uT:.3f}"
    )


def evaluate_rig_model(
    model: Any, test_tables: Mapping[str, pd.DataFrame]
) -> tuple[pd.DataFrame, dict[str, float]]:
    """The errors of a rig's networks on its test split and on each of its test takes.

    Parameters
    ----------
    model : hallnb.face.rigdata.RigModel
        The networks (``net``), the training rows (``B``, ``q``, ``label_flagged``) and
        their ``split``.
    test_tables : mapping
        Test take name -> its processed table (docs/groundtruth.md), every valid row
        scored, in the table's order.

    Returns
    -------
    errors : pandas.DataFrame
        :func:`error_rows` with ``case`` named ``data``: ``test split``, ``test take:
        <name>`` (and their ``(unflagged labels)`` rows).
    out_of_range : dict
        Test take name -> :func:`out_of_range_fraction`.
    """
    from hallnb.data.tables import table_arrays

    te = model.split.test
    fl_te = None if model.label_flagged is None else model.label_flagged[te]
    cases = {"test split": (model.q[te], model.net.predict(model.B[te]), fl_te)}
    out_of_range = {}
    for name, tab in test_tables.items():
        d = table_arrays(tab, sort=False)
        cases[f"test take: {name}"] = (d.q, model.net.predict(d.B), d.label_flagged)
        out_of_range[name] = out_of_range_fraction(model.net, d.B)
    return error_rows(cases).rename(columns={"case": "data"}), out_of_range


def pooled_take_errors(net: Any, tables: list[pd.DataFrame]) -> pd.DataFrame:
    """:func:`error_rows` of a network on several processed tables pooled into one case.

    Parameters
    ----------
    net : hallnb.learn.strainnet.StrainNetSet
        The networks.
    tables : list of pandas.DataFrame
        Processed tables (docs/groundtruth.md), their valid rows concatenated in order.

    Returns
    -------
    pandas.DataFrame
        :func:`error_rows` with the case ``""`` (every valid row) and, where some label is
        flagged, ``" (unflagged labels)"``.
    """
    from hallnb.data.tables import table_arrays

    arrs = [table_arrays(t, sort=False) for t in tables]
    flags = [a.label_flagged for a in arrs]
    flagged = None if any(f is None for f in flags) else np.concatenate(flags)
    q = np.concatenate([a.q for a in arrs])
    q_hat = net.predict(np.concatenate([a.B for a in arrs]))
    return error_rows({"": (q, q_hat, flagged)})


def rig_headline(
    errors: pd.DataFrame, case: str, out_of_range: Mapping[str, float]
) -> dict[str, Any]:
    """The recorded headline of a rig: its test takes pooled, beside the paper's numbers.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`pooled_take_errors` of the rig's test takes.
    case : {"one segment", "three segments"}
        Which of the paper's results (:func:`paper_numbers`).
    out_of_range : mapping
        Test take name -> :func:`out_of_range_fraction`.

    Returns
    -------
    dict
        :func:`paper_numbers` of every label, ``new_experiment_out_of_range_fraction`` and
        ``new_experiment_errors``: ``all labels`` and ``unflagged labels`` (where some label
        is flagged) -> :func:`error_numbers`.
    """
    return {
        **paper_numbers(errors[errors.case == ""], case),
        "new_experiment_out_of_range_fraction": dict(out_of_range),
        "new_experiment_errors": {
            (c.strip(" ()") or "all labels"): error_numbers(g)
            for c, g in errors.groupby("case", sort=False)
        },
    }
