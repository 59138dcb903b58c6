"""Shape reconstruction from predicted strains, and the errors of Section IV.

Predicted strains ``q`` ``(T, N, 3)`` rad/m of a PCAS rod give, through eq. (2) and
eq. (4) (:class:`hallnb.kernels.rod.Rod`), the poses along the rod, its backbone, its tip and
the positions of the tracked markers (eq. (7)'s ``p_i = g_s(s_i) p_i,l``). Comparing
those with the tracked ones gives the paper's error figures:

- one segment (Sec. IV-A): the tip position error, mean and maximum, and as % of the
  rod's length (paper: mean < 1 mm, max 3.1 mm, "< 2 %" of 50 mm);
- several segments (Sec. IV-B, Table III): the error of each marker ``m1 .. m5`` per
  deformation mode, and the largest as % of the total length (paper: 11 mm, < 5 % of
  240 mm).

What the statistics are
-----------------------
The error of a marker in one frame is the Euclidean distance ``e = |p_pred - p_true|``
(m). Over the frames of a take, per marker: ``mean = mean(e)``, ``rmse = sqrt(mean(e^2))``
and ``max = max(e)``. Table III's header says "MSE Marker Positions (mm)", but a mean
*squared* error would be in mm², and the text calls the table's largest cell (11.5 mm,
m5) "the maximum marker position error of 11 mm": the cells must be distances averaged
over the take. We read them as the mean Euclidean error (the plain reading of "mean ...
error" in mm) and report the RMSE (the root of an MSE over distances, the other
possible reading) and the per-frame maximum beside it. docs/reconstruct.md says more.

Occluded markers are NaN in the tracked positions; they are left out frame by frame
and counted (``n_missing``).

All inputs are SI (metres); the tables are printed in mm like the paper.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.manipulator import Manipulator, MarkerLayout
from hallnb.kernels.rod import Rod
from hallnb.paper import TABLE3, THREE_SEGMENT, TIP_ERROR

if TYPE_CHECKING:
    from hallnb.data.clock import ClockMap

_MM = 1e3

#: The paper's Table III row -> its results key (``table3.<key>``).
TABLE3_KEYS = dict(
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
#: Test take name -> the paper's Table III row: the simulator's program names, and the
#: results keys, by which a lab may name its takes (``c_s_bending_y``).
MODE_LABELS: dict[str, str] = {
    **dict(zip(("cs-y", "cs-yz", "c-torsion", "s-torsion", "combined"), TABLE3)),
    **{key: label for label, key in TABLE3_KEYS.items()},
}


# ----------------------------------------------------------------------------- shapes
@dataclass(frozen=True)
class Reconstruction:
    """The reconstructed shape of a take, all in the base frame (m).

    Parameters
    ----------
    q : (T, N, 3) array
        Strains (rad/m) it was made from.
    backbone : (T, P, 3) array
        Centreline points at ``s`` (m), eq. (4).
    s : (P,) array
        Arc lengths of the backbone points (m).
    tip : (T, 3) array
        Tip position (m).
    tip_pose : (T, 4, 4) array
        Tip frame (rotation, position in m).
    markers : (T, M, 3) array or None
        Marker positions (m), eq. (7), or ``None`` without a marker layout.
    marker_names : tuple of str
        Names of the markers (empty without a layout).
    """

    q: np.ndarray
    backbone: np.ndarray
    s: np.ndarray
    tip: np.ndarray
    tip_pose: np.ndarray
    markers: np.ndarray | None
    marker_names: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class TakeShape:
    """One take, reconstructed and aligned with what was tracked; positions in the rod's
    base frame (m), on the sensor samples.

    Attributes
    ----------
    name : str
        The take's name.
    manipulator : Manipulator
        Its rig.
    t, seq : (n,) arrays
        Board time (s) and sequence number of each intact sensor sample.
    B : (n, S, 3) array
        Measured field (T).
    q_pred : (n, N, 3) array
        Predicted strains (rad/m).
    shape : Reconstruction
        The shape of ``q_pred`` (backbone, tip, markers).
    tracked_markers : (n, M, 3) array or None
        Tracked markers on the sensor samples, NaN in occlusion gaps (several segments).
    tracked_tip : (n, 3) array or None
        Tracked tip (one segment, the ``Tip`` body).
    clock : hallnb.data.clock.ClockMap
        The board-to-mocap map used (the first board session's, after a reset).
    t_mocap : (n,) array
        The Motive time of each sample (s), through its board session's map.
    true_markers, true_tip, q_true : arrays or None
        The same from a simulator's truth (noise free, true base frame), where known.
    clock_error_s : float
        Mean of (estimated - true) mocap time of the samples (s); NaN without a truth.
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
    clock: ClockMap
    t_mocap: np.ndarray | None = None
    true_markers: np.ndarray | None = None
    true_tip: np.ndarray | None = None
    q_true: np.ndarray | None = None
    clock_error_s: float = float("nan")

    @property
    def n_segments(self) -> int:
        """Number of segments."""
        return self.manipulator.n_segments

    def points(self, against: str = "tracked") -> np.ndarray | None:
        """The markers, or with one segment the tip as one point, to compare with.

        Parameters
        ----------
        against : {"tracked", "truth"}

        Returns
        -------
        (n, M, 3) array or None
        """
        if against not in ("tracked", "truth"):
            raise InputError(f"against: expected 'tracked' or 'truth', got {against!r}")
        mk = self.tracked_markers if against == "tracked" else self.true_markers
        tip = self.tracked_tip if against == "tracked" else self.true_tip
        if mk is not None:
            return mk
        return None if tip is None else tip[:, None, :]

    def position_errors(self) -> tuple[np.ndarray, list[str]]:
        """The reconstruction's error against the tracked positions over the take.

        Returns
        -------
        err : (n, M) array
            Euclidean distance (m) of each marker (or of the tip: ``M = 1``); NaN where
            it was not tracked.
        names : list of str
            ``m1 .. mM``, or ``["tip"]``.
        """
        if self.shape.markers is not None:
            err = marker_distances(self.shape.markers, self.tracked_markers)
            return err, [f"m{i + 1}" for i in range(err.shape[1])]
        return tip_errors(self.shape.tip, self.tracked_tip)[:, None], ["tip"]

    def snapshot_frames(self, n: int = 4) -> list[int]:
        """``n`` sample indices spread over the take (10 % to 90 %), each with the tracked
        shape seen.

        Parameters
        ----------
        n : int

        Returns
        -------
        list of int
        """
        ref = self.points()
        if ref is None:
            return []
        seen = np.flatnonzero(np.all(np.isfinite(ref), axis=(1, 2)))
        if seen.size == 0:
            return []
        want = np.linspace(0.1, 0.9, int(n)) * (self.t.size - 1)
        pick = seen[np.clip(np.searchsorted(seen, want), 0, seen.size - 1)]
        return sorted({int(k) for k in pick})


def _rod_and_markers(
    model: Manipulator | Rod, markers: MarkerLayout | None, name: str = "model"
) -> tuple[Rod, MarkerLayout | None]:
    """The rod and the marker layout (``markers``, else the Manipulator's)."""
    if isinstance(model, Manipulator):
        return model.rod, markers if markers is not None else model.markers
    if isinstance(model, Rod):
        return model, markers
    raise InputError(f"{name}: expected a Manipulator or a Rod, got {type(model).__name__}")


def marker_positions(rod: Rod, q: object, layout: MarkerLayout) -> np.ndarray:
    """Marker positions ``g_s(s_i) p_i,l`` (eq. (4), (7)).

    Parameters
    ----------
    rod : Rod
        The rod.
    q : (..., N, 3) array
        Strains per segment (rad/m).
    layout : MarkerLayout
        Arc length and cross-section offset of each marker.

    Returns
    -------
    (..., M, 3) array
        Marker positions in the base frame (m).
    """
    if not isinstance(layout, MarkerLayout):
        raise InputError(f"layout: expected a MarkerLayout, got {type(layout).__name__}")
    return rod.points(q, layout.s_array, layout.p_array)


def reconstruct(
    model: Manipulator | Rod,
    q: object,
    n_points: int = 50,
    markers: MarkerLayout | None = None,
) -> Reconstruction:
    """Shape of the rod for strains ``q`` ``(T, N, 3)`` rad/m: eq. (2) and (4).

    Parameters
    ----------
    model : Manipulator or Rod
        The rod; a Manipulator also brings its marker layout.
    q : (T, N, 3) array, or (N, 3) for one frame
        Strains per segment (rad/m), for example a network's predictions.
    n_points : int
        Backbone points, evenly spaced from base to tip (>= 2).
    markers : MarkerLayout, optional
        Overrides the Manipulator's layout.

    Returns
    -------
    Reconstruction
        With a leading frame axis even for a single ``(N, 3)`` frame.
    """
    rod, layout = _rod_and_markers(model, markers)
    q = rod.check_q(q)
    if q.ndim == 2:
        q = q[None]
    if q.ndim != 3:
        raise InputError(f"q (strains, rad/m): expected shape (T, N, 3), got {q.shape}")
    if int(n_points) < 2:
        raise InputError(f"n_points: expected an integer >= 2, got {n_points}")
    s = np.linspace(0.0, rod.total_length, int(n_points))
    poses = rod.poses(q, s)
    tip_pose = poses[:, -1]
    pts = None if layout is None else marker_positions(rod, q, layout)
    return Reconstruction(
        q=q,
        backbone=poses[..., :3, 3],
        s=s,
        tip=tip_pose[:, :3, 3],
        tip_pose=tip_pose,
        markers=pts,
        marker_names=() if layout is None else layout.names,
    )


# ----------------------------------------------------------------------------- errors
def _distances(pred: object, true: object, what: str) -> np.ndarray:
    """``|pred - true|`` (m) of checked positions, NaN where ``true`` is."""
    p = as_batch(pred, (3,), f"{what} predicted (m)")
    t = as_batch(true, (3,), f"{what} tracked (m)", finite=False)
    if p.shape != t.shape:
        raise InputError(
            f"{what}: predicted and tracked positions must have the same shape, got "
            f"{p.shape} and {t.shape}"
        )
    if np.any(np.isinf(t)):
        raise InputError(f"{what} tracked (m): expected finite values or NaN (occluded), got inf")
    return np.linalg.norm(p - t, axis=-1)


def marker_distances(pred_pts: object, true_pts: object) -> np.ndarray:
    """Euclidean distance per frame and marker.

    Parameters
    ----------
    pred_pts : (T, M, 3) array
        Marker positions of the reconstructed shape (m), finite.
    true_pts : (T, M, 3) array
        Tracked marker positions (m), NaN where occluded.

    Returns
    -------
    (T, M) array
        ``|pred - true|`` (m); NaN where the tracked marker is occluded (any NaN
        coordinate).
    """
    return _distances(pred_pts, true_pts, "marker positions")


def _stats(e: np.ndarray) -> dict[str, np.ndarray]:
    """Mean, RMSE, max (mm) and counts of distances ``e`` (m) along axis 0, NaN skipped."""
    ok = np.isfinite(e)
    n = ok.sum(axis=0)
    ez = np.where(ok, e, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, ez.sum(axis=0) / np.maximum(n, 1), np.nan)
        rmse = np.where(n > 0, np.sqrt((ez**2).sum(axis=0) / np.maximum(n, 1)), np.nan)
    mx = np.where(n > 0, np.where(ok, e, -np.inf).max(axis=0, initial=-np.inf), np.nan)
    return {
        "mean_mm": mean * _MM,
        "rmse_mm": rmse * _MM,
        "max_mm": mx * _MM,
        "n_frames": n,
        "n_missing": e.shape[0] - n,
    }


def marker_errors(
    pred_pts: object, true_pts: object, names: Sequence[str], mode: str = ""
) -> pd.DataFrame:
    """Error of each marker over a take, as a tidy table (one row per marker).

    Parameters
    ----------
    pred_pts : (T, M, 3) array
        Marker positions from the reconstructed shape (m), finite.
    true_pts : (T, M, 3) array
        Tracked marker positions (m); NaN where occluded, left out frame by frame.
    names : sequence of M str
        Marker names in layout order (m1 first, ``m5`` at the tip on our rig).
    mode : str
        Deformation mode (a row label of Table III, or any name).

    Returns
    -------
    DataFrame
        Columns ``mode``, ``marker`` (name), ``m`` (``"m1"`` .. in order), ``mean_mm``
        (mean Euclidean error), ``rmse_mm`` (root mean square of the distances),
        ``max_mm`` (largest single-frame distance), ``n_frames`` (frames with the marker
        seen), ``n_missing`` (occluded frames). Statistics are NaN for a marker never seen.
    """
    e = marker_distances(pred_pts, true_pts)
    if e.ndim != 2:
        raise InputError(f"marker positions: expected shape (T, M, 3), got {(*e.shape, 3)}")
    names = [str(n) for n in names]
    if len(names) != e.shape[1]:
        raise InputError(f"names: expected {e.shape[1]} marker names, got {len(names)}")
    st = _stats(e)
    return pd.DataFrame(
        {
            "mode": str(mode),
            "marker": names,
            "m": [f"m{i + 1}" for i in range(len(names))],
            **st,
        }
    )


def _errors_frame(results_by_mode: Mapping[str, pd.DataFrame] | pd.DataFrame) -> pd.DataFrame:
    if isinstance(results_by_mode, pd.DataFrame):
        df = results_by_mode
    elif isinstance(results_by_mode, Mapping):
        parts = []
        for mode, part in results_by_mode.items():
            if not isinstance(part, pd.DataFrame):
                raise InputError(
                    f"results_by_mode[{mode!r}]: expected a DataFrame from marker_errors, got "
                    f"{type(part).__name__}"
                )
            parts.append(part.assign(mode=str(mode)))
        df = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    else:
        raise InputError(
            "results_by_mode: expected a mapping mode -> marker_errors() DataFrame, or one "
            f"concatenated DataFrame, got {type(results_by_mode).__name__}"
        )
    missing = {"mode", "m", "mean_mm", "rmse_mm", "max_mm"} - set(df.columns)
    if missing:
        raise InputError(
            f"results_by_mode: expected the columns of marker_errors(), missing {sorted(missing)}"
        )
    return df


def table_iii(
    results_by_mode: Mapping[str, pd.DataFrame] | pd.DataFrame,
    stat: str = "mean_mm",
    labels: Mapping[str, str] | None = None,
) -> pd.DataFrame:
    """Table III with our values beside the paper's, cell by cell.

    Parameters
    ----------
    results_by_mode : mapping mode -> DataFrame, or one DataFrame
        Outputs of :func:`marker_errors` (several modes concatenated, or keyed by mode;
        with a mapping the key sets the mode).
    stat : {"mean_mm", "rmse_mm", "max_mm"}
        Our statistic in the ``ours`` columns; the paper's cells are read as the mean
        Euclidean error (module docstring), so ``"mean_mm"`` is the like-for-like one.
    labels : mapping, optional
        Our mode name -> the paper's row label (keys of :data:`hallnb.paper.TABLE3`), for
        modes that are not named like the paper's rows.

    Returns
    -------
    DataFrame
        Index: mode (the paper's five rows first, in its order, then any others);
        columns ``m1 ours``, ``m1 paper``, ..., ``m5 ours``, ``m5 paper``, and
        ``max ours``, ``max paper`` (largest cell of the row). Cells we have no value for
        are NaN; paper cells come only from :data:`hallnb.paper.TABLE3`.
    """
    if stat not in ("mean_mm", "rmse_mm", "max_mm"):
        raise InputError(f"stat: expected 'mean_mm', 'rmse_mm' or 'max_mm', got {stat!r}")
    df = _errors_frame(results_by_mode).copy()
    labels = dict(labels or {})
    df["mode"] = df["mode"].map(lambda m: labels.get(m, m))
    dup = df.duplicated(["mode", "m"])
    if dup.any():
        mode, m = df.loc[dup, ["mode", "m"]].iloc[0].tolist()
        raise InputError(
            f"results_by_mode: marker {m} of mode {mode!r} appears more than once; "
            "expected one marker_errors() table per mode (concatenate the frames of several "
            "takes of one mode before computing it)"
        )
    ours = df.pivot_table(index="mode", columns="m", values=stat, aggfunc="first", dropna=False)
    return _beside_the_paper(ours)


def _beside_the_paper(ours: pd.DataFrame) -> pd.DataFrame:
    """Our cells (index mode, columns ``m1`` ..) and Table III's, column by column, with
    the largest cell of each row."""
    ms = sorted(set(ours.columns) | {f"m{i}" for i in range(1, 6)}, key=lambda m: int(m[1:]))
    modes = list(TABLE3) + [m for m in ours.index if m not in TABLE3]
    out = pd.DataFrame(index=pd.Index(modes, name="mode"))
    for m in ms:
        k = int(m[1:]) - 1
        out[f"{m} ours"] = ours[m].reindex(modes) if m in ours.columns else np.nan
        out[f"{m} paper"] = [
            TABLE3[mode][k] if mode in TABLE3 and k < 5 else np.nan for mode in modes
        ]
    our_cols = [f"{m} ours" for m in ms]
    paper_cols = [f"{m} paper" for m in ms]
    out["max ours"] = out[our_cols].max(axis=1, skipna=True)
    out["max paper"] = out[paper_cols].max(axis=1, skipna=True)
    return out.astype(float)


def marker_error_summary(
    results_by_mode: Mapping[str, pd.DataFrame] | pd.DataFrame, total_length: float
) -> pd.DataFrame:
    """The headline of Sec. IV-B: the largest marker error and its share of the length.

    Parameters
    ----------
    results_by_mode : mapping mode -> DataFrame, or one DataFrame
        Outputs of :func:`marker_errors`, as for :func:`table_iii`.
    total_length : float
        The rod's length (m), for the % rows.

    Returns
    -------
    DataFrame
        Rows: the largest per-marker mean error over all modes (the statistic the
        paper's "maximum marker position error of 11 mm" refers to), the same as % of
        ``total_length``, the largest RMSE cell, and the largest single-frame error (mm
        and %), which the paper does not give. Columns ``ours``, ``paper``, ``paper is``
        (``"value"``, ``"upper bound"`` or ``"not reported"``), ``unit``.
    """
    L_mm = _length_mm(total_length, "total_length")
    df = _errors_frame(results_by_mode)
    cell, rms, peak = (float(df[c].max()) for c in ("mean_mm", "rmse_mm", "max_mm"))
    P = THREE_SEGMENT
    rows = [
        ("largest mean marker error", cell, P.max_marker_mm, "value", "mm"),
        ("largest mean marker error / length", 100 * cell / L_mm, P.pct_of_length,
         "upper bound", "%"),
        ("largest marker RMSE", rms, np.nan, "not reported", "mm"),
        ("largest single-frame marker error", peak, np.nan, "not reported", "mm"),
        ("largest single-frame marker error / length", 100 * peak / L_mm, np.nan,
         "not reported", "%"),
    ]  # fmt: skip
    return _summary(rows)


def _length_mm(length: float, name: str) -> float:
    """A rod's length (m), checked, in mm."""
    if not (np.isfinite(length) and length > 0):
        raise InputError(f"{name}: expected a positive length in m, got {length}")
    return length * _MM


def _summary(rows: list[tuple]) -> pd.DataFrame:
    """A headline table: rows of (statistic, ours, paper, paper is, unit)."""
    columns = ["statistic", "ours", "paper", "paper is", "unit"]
    return pd.DataFrame(rows, columns=columns).set_index("statistic")


def tip_errors(pred_tip: object, true_tip: object) -> np.ndarray:
    """Tip position error per frame (Sec. IV-A).

    Parameters
    ----------
    pred_tip : (T, 3) array
        Reconstructed tip positions (m), finite.
    true_tip : (T, 3) array
        Tracked tip positions (m), NaN where not tracked.

    Returns
    -------
    (T,) array
        ``|pred - true|`` (m); NaN where not tracked.
    """
    return _distances(pred_tip, true_tip, "tip positions")


def tip_error_summary(pred_tip: object, true_tip: object, length: float) -> pd.DataFrame:
    """Tip position error of a single segment beside the paper's (Sec. IV-A).

    Parameters
    ----------
    pred_tip, true_tip : (T, 3) arrays
        Reconstructed and tracked tip positions (m); tracked NaN frames are left out.
    length : float
        Rod length (m), for the % figures.

    Returns
    -------
    DataFrame
        Rows ``mean``, ``rmse``, ``max`` (mm), ``mean / length``, ``max / length`` (%),
        ``frames``; columns ``ours``, ``paper``, ``paper is`` (``"upper bound"``,
        ``"value"``, ``"not reported"``), ``unit``. The paper's "< 2 % of the length"
        bounds the mean (1 mm of 50 mm); its max of 3.1 mm is 6.2 % of 50 mm, shown
        as a value derived from the paper's two numbers.
    """
    L_mm = _length_mm(length, "length")
    e = tip_errors(pred_tip, true_tip)
    if e.ndim != 1:
        raise InputError(f"tip positions: expected shape (T, 3), got {(*e.shape, 3)}")
    st = _stats(e[:, None])
    mean, rmse, mx = (float(st[k][0]) for k in ("mean_mm", "rmse_mm", "max_mm"))
    P = TIP_ERROR
    rows = [
        ("mean", mean, P.mean_mm, "upper bound", "mm"),
        ("rmse", rmse, np.nan, "not reported", "mm"),
        ("max", mx, P.max_mm, "value", "mm"),
        ("mean / length", 100 * mean / L_mm, P.pct_of_length, "upper bound", "%"),
        ("max / length", 100 * mx / L_mm, P.max_pct_of_length,
         "value (derived)", "%"),
        ("frames", float(st["n_frames"][0]), np.nan, "not reported", "count"),
    ]  # fmt: skip
    return _summary(rows)


def takes_table_iii(shapes: Mapping[tuple[str, str], TakeShape], against: str = "tracked") -> dict:
    """Table III of every multi-segment rig at its own markers, one row per take.

    A take named like one of the paper's modes (:data:`MODE_LABELS`) takes that row.

    Parameters
    ----------
    shapes : mapping
        ``(rig, take)`` -> :class:`TakeShape`.
    against : {"tracked", "truth"}
        The tracked markers (the paper's numbers) or a simulator's true ones.

    Returns
    -------
    dict
        Rig name -> ``{"mean", "rmse", "max"}`` (:func:`table_iii` of each statistic, mm),
        ``"errors"`` (:func:`marker_errors` of every take) and ``"summary"``
        (:func:`marker_error_summary`); rigs without markers are absent.
    """
    parts: dict[str, list[pd.DataFrame]] = {}
    length = {}
    for (rig, take), ev in shapes.items():
        ref = ev.points(against)
        if ev.shape.markers is None or ref is None:
            continue
        mode = MODE_LABELS.get(take, take)
        parts.setdefault(rig, []).append(
            marker_errors(ev.shape.markers, ref, ev.shape.marker_names, mode)
        )
        length[rig] = ev.manipulator.rod.total_length
    out = {}
    for rig, p in parts.items():
        errors = pd.concat(p, ignore_index=True)
        out[rig] = {
            **{k: table_iii(errors, f"{k}_mm") for k in ("mean", "rmse", "max")},
            "errors": errors,
            "summary": marker_error_summary(errors, length[rig]),
        }
    return out
