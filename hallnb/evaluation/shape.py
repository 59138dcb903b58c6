"""Shape evaluation of whole takes: Section IV's tables from a take folder and a network.

Evaluation code (ARCHITECTURE.md): it may read the simulator's truth, and no stage imports
it. Notebook 05's scoring steps are here (:func:`one_segment_tip_table`,
:func:`table3_tables`, :func:`shape_results`, and :func:`rig_results` for a data folder of
rigs); :mod:`hallnb.face.steps_05` finds or makes the takes and saves the figures.

For one take folder (docs/data.md) and a strain model, :func:`evaluate_take`

1. reads the capture (``serial.log``) and predicts the strains of every intact sensor
   sample (``model.predict(B)``, ``(n, N, 3)`` rad/m);
2. reconstructs the shape (eq. (2), (4); :func:`hallnb.shape.reconstruct.reconstruct`):
   backbone, tip and marker positions in the rod's base frame;
3. brings the tracked markers (or, with one segment, the ``Tip`` body) into the rod's
   base frame with the base calibration of the ground truth
   (:func:`hallnb.data.baseframe.base_frame_from_markers` /
   :func:`~hallnb.data.baseframe.base_frame_from_tip`
   on the first ``ref_s`` seconds) and onto the sensor samples with the take's clock map
   (:func:`hallnb.data.clock.estimate_clock_map`, the same call and inputs as
   :func:`hallnb.data.takes.process_take`), interpolating linearly without bridging
   occlusion gaps (:func:`hallnb.data.takes.resample`);
4. on a simulated take (``truth.npz``; evaluation only) also the true marker and tip
   positions at the instant each sample was measured, in the true rod base frame, and
   the true strains (``sensor_pcas``).

The errors against the tracked positions are the paper's numbers; the errors against the
truth separate the estimation error from the mocap and alignment error (marker noise,
base calibration, clock map), which :func:`tracking_errors` measures on its own.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.evaluation._plot import scrub_figure, update_scrub_figure
from hallnb.kernels.lie import inverse_se3
from hallnb.kernels.manipulator import Manipulator
from hallnb.paper import TABLE3, THREE_SEGMENT, TIP_ERROR
from hallnb.shape.reconstruct import (
    Reconstruction,
    marker_errors,
    reconstruct,
)

__all__ = [
    "MODE_LABELS",
    "TABLE3_KEYS",
    "Evaluations",
    "ShapeEvaluation",
    "Table3Tables",
    "clock_error_text",
    "evaluate_take",
    "find_test_take",
    "headline_results",
    "marker_error_tables",
    "one_segment_tip_table",
    "position_errors",
    "rig_results",
    "rig_take_results",
    "rod_lengths_mm",
    "scrub_figure",
    "shape_results",
    "simulator_clock_map",
    "snapshot_frames",
    "table3_tables",
    "takes_of",
    "tip_error_table",
    "tracked_points",
    "tracking_errors",
    "update_scrub_figure",
    "with_strains",
]

#: Simulator test program -> the paper's Table III row label.
MODE_LABELS: dict[str, str] = dict(
    zip(("cs-y", "cs-yz", "c-torsion", "s-torsion", "combined"), TABLE3)
)

#: Table III row label -> headline key (``table3.<key>``, hallnb.face.report.HEADLINES).
TABLE3_KEYS: dict[str, str] = dict(
    zip(
        TABLE3,
        (
            "c_s_bending_y",
            "c_s_bending_yz",
            "c_bending_yz_torsion",
            "s_bending_yz_torsion",
            "combined_bending_torsion",
        ),
    )
)


@dataclass(frozen=True, eq=False)
class ShapeEvaluation:
    """One take, reconstructed and aligned; all positions in the rod base frame (m).

    Attributes
    ----------
    name : the take's name (its program for simulated takes).
    manipulator : the take's Manipulator.
    t : (n,) board time of each used sensor sample (s); ``seq`` (n,) its sequence number.
    B : (n, S, 3) measured field (T).
    q_pred : (n, N, 3) predicted strains (rad/m).
    shape : the reconstruction of ``q_pred`` (backbone, tip, markers).
    tracked_markers : (n, M, 3) tracked markers on the sensor samples, NaN in gaps;
        ``None`` without a marker layout.
    tracked_tip : (n, 3) tracked tip (one segment, ``Tip`` body), else ``None``.
    true_markers, true_tip : the same from the simulator's truth (noise free, true base
        frame), ``None`` for a real take.
    q_true : (n, N, 3) true strains (eq. (6) on each segment's true end pose), or ``None``.
    clock : the clock map used (:class:`hallnb.data.clock.ClockMap`).
    clock_error_s : mean of (estimated - true) mocap time of the samples (s), simulated
        takes only (NaN otherwise).
    """

    name: str
    manipulator: Manipulator
    t: np.ndarray
    seq: np.ndarray
    B: np.ndarray
    q_pred: np.ndarray
    shape: Reconstruction
    tracked_markers: np.ndarray | None
    tracked_tip: np.ndarray | None
    true_markers: np.ndarray | None
    true_tip: np.ndarray | None
    q_true: np.ndarray | None
    clock: object
    clock_error_s: float

    @property
    def marker_names(self) -> tuple[str, ...]:
        return self.shape.marker_names

    @property
    def n_segments(self) -> int:
        return self.manipulator.n_segments


def _sensor_ok(status: np.ndarray | None, B: np.ndarray) -> np.ndarray:
    ok = np.all(np.isfinite(B.reshape(B.shape[0], -1)), axis=1)
    if status is not None:
        st = np.asarray(status).reshape(B.shape[0], -1).astype(np.int64)
        ok &= np.all((st & 0x10) == 0, axis=1)  # ERROR bit (SPEC section 4)
    return ok


def _in_base(g: np.ndarray, x: np.ndarray) -> np.ndarray:
    """World points ``x`` (n, M, 3) in frames ``g`` (n, 4, 4): ``g^-1 x``; NaN frames stay NaN."""
    ok = np.all(np.isfinite(g), axis=(-2, -1))
    gi = np.full_like(g, np.nan)
    gi[ok] = inverse_se3(g[ok])
    return np.einsum("kab,kmb->kma", gi[:, :3, :3], x) + gi[:, None, :3, 3]


def _truth_at(take_dir: Path, seq: np.ndarray, man: Manipulator):
    """True markers, tip, strains at the samples ``seq`` and their true mocap times."""
    from hallnb.data.takes import resample
    from hallnb.rig.sim import load_truth

    tr = load_truth(take_dir)
    sseq = np.asarray(tr.sensor_seq)
    order = np.argsort(sseq, kind="stable")
    pos = np.clip(np.searchsorted(sseq[order], seq), 0, sseq.size - 1)
    idx = order[pos]
    if not np.array_equal(sseq[idx], seq):
        raise InputError(f"{take_dir}: truth.npz does not hold every sample seq of serial.log")
    t_meas = np.asarray(tr.sensor_t_meas)[idx]
    g_base = np.asarray(tr.sensor_base_pose)[idx]
    mt = np.asarray(tr.mocap_t)
    tip_w, _ = resample(t_meas, mt, np.asarray(tr.mocap_tip_pose)[:, :3, 3], max_gap=1.0)
    true_tip = _in_base(g_base, tip_w[:, None, :])[:, 0]
    true_markers = None
    if man.markers is not None:
        mk_w, _ = resample(t_meas, mt, np.asarray(tr.mocap_markers), max_gap=1.0)
        true_markers = _in_base(g_base, mk_w)
    q_true = np.asarray(tr.sensor_pcas)[idx]
    t_stamp = np.asarray(tr.sensor_t_stamp)[idx]
    return true_markers, true_tip, q_true, t_stamp


def simulator_clock_map(take_dir: str | Path):
    """The simulator's own board-to-mocap clock map of a simulated take (``truth.npz``),
    as a :class:`hallnb.data.clock.ClockMap` for :func:`evaluate_take` (``clock=``):
    evaluation with it shows how much of the error the estimated clock map adds.

    It is built from the simulated board clock's offset and drift (no fit; the
    stamp-to-sample latency is not in it), unlike
    :func:`hallnb.evaluation.groundtruth.sample_time_clock_map`, the line fitted to the
    samples' true measurement times.

    The board time of the capture is the unwrapped ``micros()`` in seconds, and
    ``micros = clock_offset_us + (1 + ppm 1e-6) 1e6 t_mocap`` (docs/data.md).
    """
    from hallnb.data.clock import ClockMap
    from hallnb.rig.sim import load_truth

    tr = load_truth(take_dir)
    scale = 1.0 + float(tr.clock_drift_ppm) * 1e-6
    return ClockMap(offset=-float(tr.clock_offset_us) * 1e-6 / scale, drift=1.0 / scale - 1.0)


def evaluate_take(
    take_dir: str | Path,
    model: object,
    *,
    name: str | None = None,
    ref_s: float | None = None,
    clock: object | None = None,
    n_points: int = 50,
    truth: bool = True,
    clock_options: Mapping | None = None,
    length_units: str | None = None,
    drift_ppm: float | None = None,
    drift_from: str | None = None,
    manipulator: str | Path | Manipulator | None = None,
) -> ShapeEvaluation:
    """Reconstruct a take from its sensor samples and align the tracked shape to them.

    Parameters
    ----------
    take_dir : take folder (``manipulator.json``, ``serial.log``, ``motive.csv``;
        ``truth.npz`` if simulated).
    model : a strain model, ``predict((n, S, 3) T) -> (n, N, 3) rad/m`` (for example
        :func:`hallnb.learn.strainnet.load_strainnet`).
    name : label of the take (default: its folder name).
    ref_s : seconds of straight reference pose at the start, for the base calibration;
        ``None`` detects the held pose (:func:`hallnb.data.baseframe.reference_frames`).
    clock : a :class:`hallnb.data.clock.ClockMap` to use instead of estimating one.

    The base calibration and the clock map are those of the ground-truth stage
    (:func:`hallnb.data.takes.process_take`), so the tracked shape is aligned exactly as
    the training tables are.
    n_points : backbone points.
    truth : read ``truth.npz`` when it exists (simulated takes).
    clock_options : passed to :func:`hallnb.data.clock.estimate_clock_map`.
    length_units : unit of a ``motive.csv`` without a ``Length Units`` key
        (:func:`hallnb.data.mocap.read_motive`).
    drift_ppm, drift_from : the board's clock drift from a longer take of the same rig and
        that take's name (:func:`hallnb.data.takes.process_take`).
    manipulator : the rig (its ``manipulator.json`` or a Manipulator) when the take folder
        has none of its own (docs/data.md, a rig's folder).

    Returns
    -------
    ShapeEvaluation
    """
    from hallnb.data.baseframe import markers_in_rod_frame
    from hallnb.data.mocap import read_motive
    from hallnb.data.takes import process_take, resample
    from hallnb.rig.board.reader import read_capture

    take_dir = Path(take_dir)
    needed = ("serial.log", "motive.csv") + (("manipulator.json",) if manipulator is None else ())
    for f in needed:
        if not (take_dir / f).exists():
            raise InputError(f"{take_dir}: not a take folder (no {f}; see docs/data.md)")
    if isinstance(manipulator, Manipulator):
        man = manipulator
    else:
        man = Manipulator.load(manipulator or take_dir / "manipulator.json")
    cap = read_capture(take_dir / "serial.log")
    mo = read_motive(take_dir / "motive.csv", length_units=length_units)
    t_all = np.asarray(cap.t_board_s, dtype=float)
    B_all = np.asarray(cap.B, dtype=float)
    seq_all = np.asarray(getattr(cap, "seq", np.arange(t_all.size)))
    ok = _sensor_ok(getattr(cap, "status", None), B_all)
    if not np.any(ok):
        raise InputError(f"{take_dir / 'serial.log'}: no intact sensor sample")

    g_base = mo.rigid_body_poses(man.base_body)
    gt = process_take(
        take_dir,
        ref_s=ref_s,
        clock=clock,
        clock_options=clock_options,
        length_units=length_units,
        drift_ppm=drift_ppm,
        drift_from=drift_from,
        manipulator=man,
    )
    calib, clock = gt.base_frame, gt.clock
    tracked_tip_m = tracked_markers_m = None
    if man.markers is not None:
        x = mo.marker_positions(man.markers.names)
        tracked_markers_m = markers_in_rod_frame(g_base, x, calib)
    elif man.tip_body is not None:
        g_tip = mo.rigid_body_poses(man.tip_body)
        D = np.eye(4) if calib.tip_to_rod_tip is None else calib.tip_to_rod_tip
        tip_w = (g_tip @ D)[:, :3, 3]
        tracked_tip_m = _in_base(g_base @ calib.base_to_rod, tip_w[:, None, :])[:, 0]
    else:
        raise InputError(f"{take_dir}: manipulator has neither markers nor a tip body")

    t, B, seq = t_all[ok], B_all[ok], seq_all[ok]
    q_pred = np.asarray(model.predict(B), dtype=float)
    if q_pred.shape != (B.shape[0], man.n_segments, 3):
        raise InputError(
            f"model: expected predictions of shape {(B.shape[0], man.n_segments, 3)} for a "
            f"{man.n_segments}-segment rod, got {q_pred.shape}"
        )
    shape = reconstruct(man, q_pred, n_points=n_points)
    tq = clock.to_mocap(t)
    tracked_markers = tracked_tip = None
    if tracked_markers_m is not None:
        tracked_markers, _ = resample(tq, mo.time, tracked_markers_m)
        # the tip of a marker rod: not tracked as a body, left None
    if tracked_tip_m is not None:
        tracked_tip, _ = resample(tq, mo.time, tracked_tip_m)

    true_markers = true_tip = q_true = None
    clock_err = float("nan")
    if truth and (take_dir / "truth.npz").exists():
        true_markers, true_tip, q_true, t_stamp = _truth_at(take_dir, seq, man)
        clock_err = float(np.mean(tq - t_stamp))
    return ShapeEvaluation(
        name=str(name if name is not None else take_dir.name),
        manipulator=man,
        t=t,
        seq=seq,
        B=B,
        q_pred=q_pred,
        shape=shape,
        tracked_markers=tracked_markers,
        tracked_tip=tracked_tip,
        true_markers=true_markers,
        true_tip=true_tip,
        q_true=q_true,
        clock=clock,
        clock_error_s=clock_err,
    )


def clock_error_text(ev: ShapeEvaluation) -> str:
    """The clock map of an evaluated take for people: the Motive time of its first sensor
    line, its drift and where that came from, and, on a simulated take, its mean error
    against the truth (``"+2 ms"``); a recorded take has no truth to compare with
    (``"n/a (recorded take: no truth)"``)."""
    err = ev.clock_error_s
    vs = f"{1e3 * err:+.1f} ms" if np.isfinite(err) else "n/a (recorded take: no truth)"
    clock = ev.clock
    about = clock.summary() if hasattr(clock, "summary") else repr(clock)
    return f"clock map: {about}; error vs the truth {vs}"


# ----------------------------------------------------------------------------- tables
_AGAINST = ("tracked", "truth")


def _check_against(against: str) -> None:
    if against not in _AGAINST:
        raise InputError(f"against: expected 'tracked' or 'truth', got {against!r}")


def tip_error_table(ev: ShapeEvaluation) -> pd.DataFrame:
    """Tip error of a one-segment take beside the paper's (Sec. IV-A), three ways.

    Columns: ``vs tracked`` (reconstruction against the tracked tip on the sensor
    samples: the paper's number), ``vs truth`` (against the simulator's true tip: the
    estimation error alone), ``tracked vs truth`` (the mocap/alignment error), then
    ``paper``, ``paper is``, ``unit``; rows as :func:`hallnb.shape.reconstruct.tip_error_summary`.
    """
    from hallnb.shape.reconstruct import tip_error_summary

    if ev.tracked_tip is None:
        raise InputError(f"{ev.name}: no tracked tip (a one-segment take with a Tip body)")
    L = float(ev.manipulator.rod.total_length)
    base = tip_error_summary(ev.shape.tip, ev.tracked_tip, L)
    out = pd.DataFrame(index=base.index)
    out["vs tracked"] = base["ours"]
    if ev.true_tip is not None:
        out["vs truth"] = tip_error_summary(ev.shape.tip, ev.true_tip, L)["ours"]
        ok = np.all(np.isfinite(ev.tracked_tip), axis=1)
        tt = np.where(ok[:, None], ev.true_tip, np.nan)
        out["tracked vs truth"] = tip_error_summary(np.nan_to_num(ev.tracked_tip), tt, L)["ours"]
    for c in ("paper", "paper is", "unit"):
        out[c] = base[c]
    return out


def marker_error_tables(evals: Sequence[ShapeEvaluation], against: str = "tracked") -> pd.DataFrame:
    """Per-marker errors of the three-segment takes, one :func:`marker_errors` table for
    all modes (mode = the paper's Table III label where the take's name is a test program).

    ``against="tracked"``: reconstruction vs the tracked markers (Table III's numbers);
    ``"truth"``: vs the simulator's true markers.
    """
    _check_against(against)
    parts = []
    for ev in evals:
        ref = ev.tracked_markers if against == "tracked" else ev.true_markers
        if ev.shape.markers is None or ref is None:
            raise InputError(f"{ev.name}: no {against} markers to compare with")
        mode = MODE_LABELS.get(ev.name, ev.name)
        parts.append(marker_errors(ev.shape.markers, ref, ev.marker_names, mode))
    return pd.concat(parts, ignore_index=True)


def tracking_errors(evals: Sequence[ShapeEvaluation]) -> pd.DataFrame:
    """The mocap/alignment error alone: tracked vs true markers on the sensor samples
    (marker noise, base calibration and clock-map error), per mode and marker."""
    parts = []
    for ev in evals:
        if ev.tracked_markers is None or ev.true_markers is None:
            raise InputError(f"{ev.name}: needs tracked and true markers")
        ok = np.all(np.isfinite(ev.tracked_markers), axis=-1, keepdims=True)
        tm = np.where(ok, ev.true_markers, np.nan)
        mode = MODE_LABELS.get(ev.name, ev.name)
        parts.append(marker_errors(np.nan_to_num(ev.tracked_markers), tm, ev.marker_names, mode))
    return pd.concat(parts, ignore_index=True)


def headline_results(
    tip_table: pd.DataFrame | None = None,
    table3: pd.DataFrame | None = None,
    lengths_mm: dict[int, float] | None = None,
) -> dict:
    """The headline numbers of notebook 05 (hallnb.face.report.HEADLINES), in mm.

    ``tip_table`` from :func:`tip_error_table`; ``table3`` from
    :func:`hallnb.shape.reconstruct.table_iii` (mean Euclidean error cells). ``lengths_mm``
    (rod length per number of segments, ``{1: 50.0, 3: 240.0}``) adds the paper's
    percentages of the length: the one-segment tip error (abstract: "less than 2 %") and
    the three-segment max marker error (Sec. IV-B: "less than 5 %" of 240 mm).
    """
    res: dict = {}
    lengths_mm = lengths_mm or {}
    P = TIP_ERROR
    if tip_table is not None:
        col = tip_table["vs tracked"]
        res["one_segment"] = {
            "tip_error_mean": {"ours": float(col["mean"]), "paper": P.mean_mm, "unit": "mm"},
            "tip_error_max": {"ours": float(col["max"]), "paper": P.max_mm, "unit": "mm"},
        }
        if 1 in lengths_mm:
            L = float(lengths_mm[1])
            res["one_segment"]["tip_error_mean_percent_of_length"] = {
                "ours": 100 * float(col["mean"]) / L,
                "paper": f"< {TIP_ERROR.pct_of_length:g}",
                "unit": f"% of the rod length ({L:g} mm)",
            }
            res["one_segment"]["tip_error_max_percent_of_length"] = {
                "ours": 100 * float(col["max"]) / L,
                "paper": TIP_ERROR.max_pct_of_length,
                "unit": f"% of the rod length ({L:g} mm; paper: {TIP_ERROR.max_mm:g} of "
                f"{TIP_ERROR.length_mm:g} mm)",
            }
    if table3 is not None:
        t3: dict = {}
        for label, key in TABLE3_KEYS.items():
            if label not in table3.index:
                continue
            ours = [float(table3.loc[label, f"m{i} ours"]) for i in range(1, 6)]
            if not np.all(np.isfinite(ours)):
                continue
            t3[key] = {"ours": ours, "paper": list(TABLE3[label]), "unit": "mm"}
        if t3:
            res["table3"] = t3
            cells = [v for d in t3.values() for v in d["ours"]]
            res["three_segments"] = {
                "marker_error_max": {
                    "ours": float(np.max(cells)),
                    "paper": THREE_SEGMENT.max_marker_mm,
                    "unit": "mm",
                }
            }
            if 3 in lengths_mm:
                L = float(lengths_mm[3])
                res["three_segments"]["marker_error_max_percent_of_length"] = {
                    "ours": 100 * float(np.max(cells)) / L,
                    "paper": f"< {THREE_SEGMENT.pct_of_length:g}",
                    "unit": f"% of the rod length ({L:g} mm)",
                }
    return res


# ----------------------------------------------------------------------------- test takes
#: The evaluated test takes of a run, keyed ``(segments, program)`` (notebook 05).
Evaluations = Mapping[tuple[int, str], ShapeEvaluation]


def takes_of(evals: Evaluations, segments: int) -> list[ShapeEvaluation]:
    """The evaluated takes of the ``segments``-segment rod, in the order of ``evals``.

    Parameters
    ----------
    evals : mapping
        ``(segments, program)`` -> :class:`ShapeEvaluation`.
    segments : int
        Number of segments of the rod (1 or 3).

    Returns
    -------
    list of ShapeEvaluation
        Empty when ``evals`` holds no take of that rod.
    """
    return [ev for (s, _), ev in evals.items() if s == segments]


def one_segment_tip_table(evals: Evaluations) -> pd.DataFrame | None:
    """:func:`tip_error_table` of the first one-segment take (Sec. IV-A), or ``None``.

    Parameters
    ----------
    evals : mapping
        ``(segments, program)`` -> :class:`ShapeEvaluation`.

    Returns
    -------
    pandas.DataFrame or None
        The tip error (mm) vs the tracked tip, vs the truth and tracked vs truth, beside
        the paper's; ``None`` without a one-segment take.
    """
    one = takes_of(evals, 1)
    return tip_error_table(one[0]) if one else None


@dataclass(frozen=True, eq=False)
class Table3Tables:
    """Table III of the three-segment takes, cell by cell (Sec. IV-B), several ways.

    Attributes
    ----------
    mean, rmse, max : pandas.DataFrame
        :func:`hallnb.shape.reconstruct.table_iii` of the reconstruction against the
        tracked markers: the mean Euclidean error (Table III's cells), the RMSE and the
        per-frame maximum, mm, beside the paper's.
    summary : pandas.DataFrame
        :func:`hallnb.shape.reconstruct.marker_error_summary` (largest cells and their
        share of the rod length), with a column ``ours vs truth`` on simulated takes.
    errors : pandas.DataFrame
        :func:`marker_error_tables` against the tracked markers (per mode and marker).
    vs_truth, true_strains, tracking : pandas.DataFrame or None
        Simulated takes only (``None`` otherwise), mean error, mm: the reconstruction
        against the simulator's true markers; the shape of the true strains against the
        true markers (the floor of the PCAS model, :func:`with_strains`); the tracked
        against the true markers (:func:`tracking_errors`).
    errors_truth : pandas.DataFrame or None
        :func:`marker_error_tables` against the true markers (simulated takes).
    """

    mean: pd.DataFrame
    rmse: pd.DataFrame
    max: pd.DataFrame
    summary: pd.DataFrame
    errors: pd.DataFrame
    vs_truth: pd.DataFrame | None = None
    true_strains: pd.DataFrame | None = None
    tracking: pd.DataFrame | None = None
    errors_truth: pd.DataFrame | None = None

    @property
    def simulated(self) -> bool:
        """Whether the takes were simulated (their truth is in the tables)."""
        return self.vs_truth is not None


def table3_tables(evals: Evaluations) -> Table3Tables | None:
    """Table III from the three-segment takes of a run (Sec. IV-B), or ``None``.

    The comparisons with the simulator's truth are made when every three-segment take
    has its true markers (``truth.npz``).

    Parameters
    ----------
    evals : mapping
        ``(segments, program)`` -> :class:`ShapeEvaluation`.

    Returns
    -------
    Table3Tables or None
        ``None`` without a three-segment take.
    """
    from hallnb.shape.reconstruct import marker_error_summary, table_iii

    three = takes_of(evals, 3)
    if not three:
        return None
    res = marker_error_tables(three, "tracked")
    L3 = three[0].manipulator.rod.total_length
    summary = marker_error_summary(res, L3)
    if not all(ev.true_markers is not None for ev in three):
        return Table3Tables(
            mean=table_iii(res, "mean_mm"),
            rmse=table_iii(res, "rmse_mm"),
            max=table_iii(res, "max_mm"),
            summary=summary,
            errors=res,
        )
    res_truth = marker_error_tables(three, "truth")
    floor = [with_strains(ev, ev.q_true) for ev in three]
    summary["ours vs truth"] = marker_error_summary(res_truth, L3)["ours"]
    return Table3Tables(
        mean=table_iii(res, "mean_mm"),
        rmse=table_iii(res, "rmse_mm"),
        max=table_iii(res, "max_mm"),
        summary=summary,
        errors=res,
        vs_truth=table_iii(res_truth, "mean_mm"),
        true_strains=table_iii(marker_error_tables(floor, "truth"), "mean_mm"),
        tracking=table_iii(tracking_errors(three), "mean_mm"),
        errors_truth=res_truth,
    )


def position_errors(ev: ShapeEvaluation) -> tuple[np.ndarray, list[str]]:
    """The reconstruction's error against the tracked positions over a take.

    Parameters
    ----------
    ev : ShapeEvaluation
        An evaluated take.

    Returns
    -------
    err : (n, M) numpy.ndarray
        Euclidean distance (m) of each marker (or, without markers, of the tip: ``M = 1``)
        at each sample; NaN where it was not tracked.
    names : list of str
        ``m1 .. mM``, or ``["tip"]``.
    """
    from hallnb.shape.reconstruct import marker_distances, tip_errors

    if ev.shape.markers is not None:
        err = marker_distances(ev.shape.markers, ev.tracked_markers)
        return err, [f"m{i + 1}" for i in range(err.shape[1])]
    return tip_errors(ev.shape.tip, ev.tracked_tip)[:, None], ["tip"]


def rod_lengths_mm(evals: Evaluations) -> dict[int, float]:
    """The rod length of each number of segments in ``evals``, mm (``{1: 50.0, ...}``).

    Parameters
    ----------
    evals : mapping
        ``(segments, program)`` -> :class:`ShapeEvaluation`.

    Returns
    -------
    dict
        Segments -> the sum of the segment lengths, mm (for :func:`headline_results`).
    """
    return {s: 1e3 * float(sum(ev.manipulator.lengths)) for (s, _), ev in evals.items()}


def shape_results(
    evals: Evaluations, tip_table: pd.DataFrame | None, table3: Table3Tables | None
) -> dict:
    """Notebook 05's recorded results: :func:`headline_results` and, on simulated takes,
    the same numbers against the truth, and the clock-map error of every take.

    Parameters
    ----------
    evals : mapping
        ``(segments, program)`` -> :class:`ShapeEvaluation`.
    tip_table : pandas.DataFrame or None
        :func:`one_segment_tip_table`.
    table3 : Table3Tables or None
        :func:`table3_tables`.

    Returns
    -------
    dict
        The headline keys (``one_segment``, ``table3``, ``three_segments``, mm and % of
        the rod length), then ``one_segment_vs_truth`` (the tip error against the true
        tip, mm), ``table3_vs_truth`` and ``three_segments_vs_truth`` (against the true
        markers, mm) where there is a truth, and ``clock_error_ms`` (``"<N>seg_<program>"``
        -> mean clock-map error, ms, simulated takes).
    """
    results = headline_results(
        tip_table, None if table3 is None else table3.mean, rod_lengths_mm(evals)
    )
    extra: dict = {}
    if tip_table is not None and "vs truth" in tip_table:
        extra["one_segment_vs_truth"] = {
            "tip_error_mean": {"ours": float(tip_table.loc["mean", "vs truth"]), "unit": "mm"},
            "tip_error_max": {"ours": float(tip_table.loc["max", "vs truth"]), "unit": "mm"},
        }
    if table3 is not None and table3.simulated:
        t3_truth = table3.vs_truth
        extra["table3_vs_truth"] = {
            TABLE3_KEYS[lab]: {
                "ours": [float(t3_truth.loc[lab, f"m{i} ours"]) for i in range(1, 6)],
                "unit": "mm",
            }
            for lab in TABLE3_KEYS
            if np.isfinite(t3_truth.loc[lab, "m1 ours"])
        }
        extra["three_segments_vs_truth"] = {
            "marker_error_max": {
                "ours": float(np.nanmax(table3.errors_truth["mean_mm"])),
                "unit": "mm",
            }
        }
    extra["clock_error_ms"] = {
        f"{s}seg_{p}": 1e3 * ev.clock_error_s
        for (s, p), ev in evals.items()
        if np.isfinite(ev.clock_error_s)
    }
    return {**results, **extra}


# ----------------------------------------------------------------------------- your rigs
def rig_take_results(rows: pd.DataFrame, strain_errors: pd.DataFrame) -> dict:
    """The recorded results of one rig's test takes (notebook 05 on a data folder).

    Parameters
    ----------
    rows : pandas.DataFrame
        :func:`hallnb.face.rigdata.shape_rows` of the rig: one row per test take (``rig``,
        ``take``, position errors in mm).
    strain_errors : pandas.DataFrame
        :func:`hallnb.face.rigdata.strain_errors_from_files` of the rig: one row per take
        and axis, ``mean_abs`` and ``max_abs`` in rad/m.

    Returns
    -------
    dict
        ``takes``: take -> the other columns of its row; ``strain_errors``: take ->
        ``{"mean": [3 axes], "max": [3 axes], "unit": "rad/m"}``.
    """
    return {
        "takes": {
            r["take"]: {k: v for k, v in r.items() if k not in ("rig", "take")}
            for r in rows.to_dict("records")
        },
        "strain_errors": {
            take: {"mean": g.mean_abs.tolist(), "max": g.max_abs.tolist(), "unit": "rad/m"}
            for take, g in strain_errors.groupby("take", sort=False)
        },
    }


def rig_results(shapes: pd.DataFrame, rigs: Mapping[str, dict], source: str) -> dict:
    """Notebook 05's recorded results on a data folder of rigs.

    Parameters
    ----------
    shapes : pandas.DataFrame
        The :func:`hallnb.face.rigdata.shape_rows` of every rig, stacked (may be empty).
    rigs : mapping
        Rig name -> :func:`rig_take_results`.
    source : str
        Where the takes came from (``"your takes in <folder>"``).

    Returns
    -------
    dict
        ``source``, ``rigs`` and, with a one-segment rig, ``one_segment``: the mean tip
        error of the first such rig's test takes (weighted by their tracked samples) and
        their largest, mm, beside the paper's (Sec. IV-A).
    """
    results: dict = {"source": source, "rigs": dict(rigs)}
    one = shapes[shapes["segments"] == 1] if len(shapes) else shapes
    if len(one) and "tip_mean_mm" in one:  # the first one-segment rig's test takes
        first = one[one["rig"] == one["rig"].iloc[0]]
        results["one_segment"] = {
            "rig": str(first["rig"].iloc[0]),
            "tip_error_mean": {
                "ours": float(np.average(first["tip_mean_mm"], weights=first["tracked"])),
                "paper": TIP_ERROR.mean_mm,
                "unit": "mm",
            },
            "tip_error_max": {
                "ours": float(first["tip_max_mm"].max()),
                "paper": TIP_ERROR.max_mm,
                "unit": "mm",
            },
        }
    return results


# ----------------------------------------------------------------------------- figures
def snapshot_frames(ev: ShapeEvaluation, n: int = 4) -> list[int]:
    """``n`` sample indices spread over the take (10 % to 90 %), each with the tracked
    shape seen (all markers, or the tip), for :func:`hallnb.shape._plot.plot_snapshots`."""
    ref = ev.tracked_markers if ev.tracked_markers is not None else ev.tracked_tip[:, None]
    seen = np.flatnonzero(np.all(np.isfinite(ref), axis=(1, 2)))
    if seen.size == 0:
        return []
    want = np.linspace(0.1, 0.9, int(n)) * (ev.t.size - 1)
    pick = seen[np.clip(np.searchsorted(seen, want), 0, seen.size - 1)]
    return sorted({int(k) for k in pick})


def tracked_points(ev: ShapeEvaluation, against: str = "tracked") -> np.ndarray | None:
    """The markers (or, with one segment, the tip as one point) to compare with, (n, M, 3)."""
    _check_against(against)
    mk = ev.tracked_markers if against == "tracked" else ev.true_markers
    tip = ev.tracked_tip if against == "tracked" else ev.true_tip
    if mk is not None:
        return mk
    return None if tip is None else tip[:, None, :]


def with_strains(ev: ShapeEvaluation, q: np.ndarray, name: str | None = None) -> ShapeEvaluation:
    """The same take reconstructed from other strains ``q`` (n, N, 3) rad/m, for example
    the simulator's ``ev.q_true``: its error against the true markers is the floor of
    the PCAS model (three strains per segment) under the true strain profile."""
    import dataclasses

    q = np.asarray(q, dtype=float)
    if q.shape != ev.q_pred.shape:
        raise InputError(f"q: expected shape {ev.q_pred.shape}, got {q.shape}")
    n_points = ev.shape.s.size
    shape = reconstruct(ev.manipulator, q, n_points=n_points)
    return dataclasses.replace(ev, q_pred=q, shape=shape, name=ev.name if name is None else name)


def find_test_take(data_dir: str | Path | None, segments: int, program: str) -> Path | None:
    """A recorded take of a test program in ``data_dir``, or ``None`` (then simulate).

    Looks up to two levels down for a take folder (one with ``manipulator.json``) named
    like the program (``cs-y``), its headline key (``c_s_bending_y``), or, for the
    one-segment program, ``one_segment``; real takes have no ``truth.npz``, so only the
    tracked comparison is made for them.
    """
    if data_dir is None:
        return None
    root = Path(data_dir)
    names = {program, program.replace("-", "_")}
    label = MODE_LABELS.get(program)
    if label is not None:
        names.add(TABLE3_KEYS[label])
    if segments == 1:
        names.add("one_segment")
    for pattern in ("*", "*/*"):
        for p in sorted(root.glob(pattern)):
            if p.name in names and (p / "manipulator.json").is_file() and "takes" not in p.parts:
                return p
    return None
