"""The strains of every mocap frame of a take (:func:`hallnb.data.takes.process_take`):
the Base body's poses, the reference frames, the lengths checked against the rig, and
eq. (6) (one segment, a Tip body) or eq. (7) and the smoother (markers)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hallnb.data.baseframe import (
    BASE_MAX_CONDITION,
    BASE_MAX_STD_DEG,
    BASE_MAX_STD_MM,
    BaseFrame,
    _finite_poses,
    _mean_pose,
    base_frame_from_bodies,
    base_frame_from_markers,
    markers_in_rod_frame,
    reference_frames,
    strains_from_tip,
)
from hallnb.data.markerfit import LABEL_NONE, LABEL_OK, MarkerFit, fit_strains
from hallnb.data.smoother import SmoothedStrains, smooth_strains
from hallnb.errors import HallnbWarning, InputError
from hallnb.kernels.manipulator import Manipulator, MarkerLayout


def _warn_poor_base_frame(frame: BaseFrame, motive: Path) -> None:
    """Warn about a take whose body offsets its motion does not determine."""
    if not frame.poorly_determined:
        return
    sd = np.concatenate([v for _, v in sorted(frame.offset_std.items())])
    rot = float(np.nanmax(np.concatenate([sd[:3], sd[6:9], [0.0]])))
    piv = float(np.nanmax(np.concatenate([sd[3:6], sd[9:12], [0.0]])))
    warnings.warn(
        f"{motive}: the rigid bodies' offsets from the rod are poorly determined by this "
        f"take (expected standard deviations up to {BASE_MAX_STD_DEG:g} deg and "
        f"{BASE_MAX_STD_MM:g} mm and a condition number up to {BASE_MAX_CONDITION:g}, "
        f"got {rot:.3g} deg, {piv:.3g} mm and {frame.condition:.3g} from "
        f"{frame.n_motion_frames} frames of motion): the take bends the rod too little or "
        "in too few directions, so the tip position (and, with a large rotation "
        "uncertainty, the strains) may be off; give the offsets in manipulator.json "
        "(rigid_bodies, docs/data.md) or estimate them from a take that bends the rod every way",
        HallnbWarning,
        stacklevel=3,
    )


def _base_poses(mo, base_body: str, base: str) -> np.ndarray:
    """The Base body's poses ``(n, 4, 4)`` (m): tracked (``base="tracked"``) or their mean
    over the take in every frame (``"static"``)."""
    g_base = mo.rigid_body_poses(base_body)
    if base == "static":
        ok = _finite_poses(g_base)
        if not np.any(ok):
            raise InputError(f"{mo.path}: the {base_body} rigid body is never tracked")
        g_base = np.broadcast_to(_mean_pose(g_base[ok]), g_base.shape).copy()
    elif base != "tracked":
        raise InputError(f"base: expected 'tracked' or 'static', got {base!r}")
    return g_base


def _n_reference(mo, g_base: np.ndarray, points_world: np.ndarray, ref_s: float | None) -> int:
    """Frames of the straight reference pose: those of the first ``ref_s`` seconds, or
    :func:`reference_frames` of the points ``(n, k, 3)`` seen in the Base body's frame
    (at most 5 s)."""
    if ref_s is not None:
        return max(1, int(np.sum(mo.time < mo.time[0] + ref_s)))
    pb = markers_in_rod_frame(g_base, points_world, None)
    return reference_frames(pb, max_frames=int(np.sum(mo.time < mo.time[0] + 5.0)))


#: At rest the Tip body sits about a rod's length from the Base body (both bodies sit
#: near the rod's ends, their pivots millimetres off): beyond this factor either way
#: :func:`process_take` warns (docs/groundtruth.md, "Units and scales").
BODY_SCALE_WARN = 2.0


#: At rest the markers sit as far apart as ``manipulator.json`` places them on the straight
#: rod: beyond this factor either way :func:`process_take` warns.
MARKER_SCALE_WARN = 1.25


#: Beyond this factor either way (a unit error is 10 or more) :func:`process_take`
#: refuses the take unless forced.
SCALE_REFUSE = 5.0


def _check_body_scale(
    mo, man: Manipulator, g_base: np.ndarray, g_tip: np.ndarray, motive: Path, force: bool
) -> None:
    """One segment: the Tip body's distance from the Base body at rest against the rod's
    length."""
    d = np.linalg.norm(g_tip[:, :3, 3] - g_base[:, :3, 3], axis=1)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return
    dist, L = float(np.median(d)), float(man.lengths[0])
    seen = (
        f"at rest the {man.tip_body} body sits {dist:.4g} m from the {man.base_body} body, "
        f"{dist / L:.3g} times the rod's length (manipulator.json lengths_m: {L:g} m; "
        f"expected within a factor of {BODY_SCALE_WARN:g}: the bodies sit near the rod's ends)"
    )
    _check_scale(dist / L, BODY_SCALE_WARN, mo, motive, seen, "lengths_m", force)


def _check_marker_scale(
    mo, lay: MarkerLayout, x_rest: np.ndarray, motive: Path, force: bool
) -> None:
    """Markers: their distances from each other at rest against the straight rod's of
    ``manipulator.json``."""
    model = np.array([lay.s_array, np.zeros(len(lay)), np.zeros(len(lay))]).T + lay.p_array
    i, j = np.triu_indices(len(lay), 1)
    d_model = np.linalg.norm(model[i] - model[j], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a marker occluded at rest
        d_seen = np.nanmedian(np.linalg.norm(x_rest[:, i] - x_rest[:, j], axis=2), axis=0)
    ok = np.isfinite(d_seen) & (d_model > 1e-3)
    if not ok.any():
        return
    ratio = float(np.median(d_seen[ok] / d_model[ok]))
    seen = (
        f"at rest the markers sit {ratio:.3g} times as far apart as manipulator.json places "
        f"them on the straight rod (markers.s, markers.p_local; expected within a factor of "
        f"{MARKER_SCALE_WARN:g})"
    )
    _check_scale(ratio, MARKER_SCALE_WARN, mo, motive, seen, "markers and lengths_m", force)


def _check_scale(
    ratio: float, band: float, mo, motive: Path, seen: str, fields: str, force: bool
) -> None:
    """Warn (beyond ``band``) or refuse (beyond :data:`SCALE_REFUSE`, unless ``force``) a
    take whose mocap lengths are ``ratio`` times what the rig says, naming the Length
    Units that would explain it."""
    from hallnb.data.mocap import LENGTH_UNITS

    if not np.isfinite(ratio) or ratio <= 0 or max(ratio, 1.0 / ratio) <= band:
        return
    unit = mo.length_unit
    alt = {u: ratio * m / LENGTH_UNITS[unit] for u, m in LENGTH_UNITS.items() if u != unit}
    best = min(alt, key=lambda u: abs(np.log(alt[u]))) if unit in LENGTH_UNITS else None
    if best is not None and max(alt[best], 1.0 / alt[best]) <= band:
        hint = (
            f"motive.csv says its Length Units are {unit}, but in {best} the factor would be "
            f"{alt[best]:.3g}: the file is probably in {best} (or {fields} in "
            "manipulator.json are wrong)"
        )
    else:
        hint = f"check {fields} in manipulator.json and the Length Units of motive.csv ({unit})"
    refuse = max(ratio, 1.0 / ratio) > SCALE_REFUSE
    _refuse_or_warn(f"{motive}: {seen}; {hint}.", refuse, force, stacklevel=4)


def _refuse_or_warn(what: str, refuse: bool, force: bool, stacklevel: int) -> None:
    """Refuse a take with the message ``what`` (unless ``force``: then a warning saying it
    was processed anyway), or warn (not ``refuse``); ``stacklevel`` as the caller's."""
    if refuse:
        if not force:
            raise InputError(f"{what} process_take(..., force=True) processes it anyway")
        what += " Processed anyway (force=True)."
    warnings.warn(what, HallnbWarning, stacklevel=stacklevel + 1)


@dataclass(frozen=True, eq=False)
class _MocapStrains:
    """The strains of every mocap frame of a take and what came with them."""

    frame: BaseFrame
    q: np.ndarray  # (n, N, 3) rad/m
    sd: np.ndarray  # (n, N, 3) rad/m
    label: np.ndarray  # (n,) label status
    motion: np.ndarray  # what the activity correlation of the clock map follows
    fit_status: np.ndarray  # (n,)
    fit_rms: np.ndarray  # (n,) m
    n_ref: int
    fit: MarkerFit | None = None
    smoothed: SmoothedStrains | None = None


def _tip_body_strains(
    mo, man: Manipulator, g_base: np.ndarray, ref_s, take_dir: Path, force: bool = False
):
    """One segment: the body offsets from the whole take and eq. (6) in every frame."""
    g_tip = mo.rigid_body_poses(man.tip_body)
    # the tip body's origin and two points 20 mm off it: twisting moves only these
    arm = np.array([[0.0, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.02]])
    pts = np.einsum("kab,mb->kma", g_tip[:, :3, :3], arm) + g_tip[:, None, :3, 3]
    n_ref = _n_reference(mo, g_base, pts, ref_s)
    _check_body_scale(mo, man, g_base[:n_ref], g_tip[:n_ref], take_dir / "motive.csv", force)
    frame = base_frame_from_bodies(
        g_base,
        g_tip,
        man.lengths[0],
        n_ref,
        base_offset=man.body_offset(man.base_body),
        tip_offset=man.body_offset(man.tip_body),
    )
    _warn_poor_base_frame(frame, take_dir / "motive.csv")
    q_m = strains_from_tip(g_base, g_tip, man.lengths[0], frame)
    has_q = np.all(np.isfinite(q_m), axis=(1, 2))
    return _MocapStrains(
        frame,
        q_m,
        np.full(q_m.shape, np.nan),
        np.where(has_q, LABEL_OK, LABEL_NONE),
        g_tip[:, :3, 3],
        np.zeros(mo.n_frames, dtype=np.int8),
        np.full(mo.n_frames, np.nan),
        n_ref,
    )


def _marker_strains(
    mo,
    man: Manipulator,
    g_base: np.ndarray,
    ref_s,
    take_dir: Path,
    fit_options: dict | None,
    ground_truth: str,
    smooth_options: dict | None,
    force: bool = False,
):
    """Markers: the base frame from the reference pose, eq. (7) per frame and the
    smoothed (or per-frame) ground truth with its uncertainty."""
    layout = man.markers
    if layout is None:
        raise InputError(f"{take_dir}: manipulator has no markers")
    x = mo.marker_positions(layout.names)
    n_ref = _n_reference(mo, g_base, x, ref_s)
    _check_marker_scale(mo, layout, x[:n_ref], take_dir / "motive.csv", force)
    frame = base_frame_from_markers(
        g_base[:n_ref], x[:n_ref], man.rod, layout, man.body_offset(man.base_body)
    )
    y = markers_in_rod_frame(g_base, x, frame)
    fit = fit_strains(y, man.rod, layout, **{"bound": man.strain_bound, **(fit_options or {})})
    try:
        smoothed = smooth_strains(
            y,
            man.rod,
            layout,
            fit,
            bound=man.strain_bound,
            per_frame_only=ground_truth == "per-frame",
            **(smooth_options or {}),
        )
    except InputError as exc:
        raise InputError(f"{take_dir / 'motive.csv'}: {exc}") from None
    r2 = np.where(np.isfinite(fit.residual), fit.residual**2, 0.0)
    n_r = np.sum(np.isfinite(fit.residual), axis=1)
    fit_rms = np.where(n_r > 0, np.sqrt(r2.sum(axis=1) / np.maximum(n_r, 1)), np.nan)
    return _MocapStrains(
        frame,
        smoothed.q,
        smoothed.sd,
        smoothed.status,
        x,
        fit.status,
        fit_rms,
        n_ref,
        fit,
        smoothed,
    )
