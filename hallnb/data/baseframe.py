"""The robot base frame from the mocap bodies or markers, and eq. (6) for one segment."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch, positive_lengths
from hallnb.kernels.lie import exp_se3, exp_so3, inverse_se3, log_se3
from hallnb.kernels.manipulator import MarkerLayout
from hallnb.kernels.rod import (
    Rod,
    strain_and_residual_from_relative_pose,
    strain_from_relative_pose,
)


# =============================================================================== frames
@dataclass(frozen=True, eq=False)
class BaseFrame:
    """Fixed transforms between the rigid bodies and the rod frames of a take.

    Attributes
    ----------
    base_to_rod : (4, 4) array
        Pose of the rod's base frame (clamped end, x along the rod) in the ``Base`` rigid
        body's frame.
    tip_to_rod_tip : (4, 4) array or None
        Pose of the rod's tip frame in the ``Tip`` rigid body's frame (one segment).
    n_frames : int
        Reference frames used.
    residual_m : float
        RMS misfit (m): marker distances in the reference pose (markers), the spread of
        the per-frame estimates (:func:`base_frame_from_tip`) or the residual of the
        body-offset fit (:func:`base_frame_from_bodies`).
    method : str
        ``"tip"``, ``"bodies"`` or ``"markers"``.
    body_offsets : dict of str to (4, 4) arrays
        Pose of each rigid body in the rod frame it stands for (``"Base"``: rod base
        frame, ``"Tip"``: rod tip frame; the inverses of ``base_to_rod`` and
        ``tip_to_rod_tip``), keyed ``"Base"`` / ``"Tip"``.
    offset_std : dict of str to (6,) arrays
        Standard deviation of each body's offset as estimated: rotation (deg, about the
        rod frame's x, y, z) then pivot (mm, along x, y, z); NaN where not estimated
        (given in ``manipulator.json``, or the Base body's roll about the rod axis,
        which no motion shows: docs/groundtruth.md).
    offset_source : dict of str to str
        ``"given"`` (``manipulator.json``), ``"estimated"`` (from the take) or
        ``"markers"`` (Kabsch on the straight-pose markers).
    condition : float
        Condition number of the body-offset fit's Jacobian, columns scaled to unit norm
        (NaN when nothing was fitted).
    n_motion_frames : int
        Frames of the motion the body-offset fit used (besides the reference frames).
    poorly_determined : bool
        The fit's stated uncertainty or condition number is above
        :data:`BASE_MAX_STD_DEG`, :data:`BASE_MAX_STD_MM` or
        :data:`BASE_MAX_CONDITION`: too little motion to see the offsets.
    """

    base_to_rod: np.ndarray
    tip_to_rod_tip: np.ndarray | None
    n_frames: int
    residual_m: float
    method: str
    body_offsets: dict = field(default_factory=dict)
    offset_std: dict = field(default_factory=dict)
    offset_source: dict = field(default_factory=dict)
    condition: float = float("nan")
    n_motion_frames: int = 0
    poorly_determined: bool = False


def _finite_poses(g: np.ndarray) -> np.ndarray:
    """Mask ``(...)`` of the poses ``(..., 4, 4)`` with every entry finite."""
    return np.all(np.isfinite(g), axis=(-2, -1))


def reference_frames(
    points: np.ndarray, *, tol_m: float | None = None, max_frames: int | None = None
) -> int:
    """Number of frames at the start of a take in which the rod still holds its first pose.

    The reference pose lasts until any point, averaged over 9 frames, has moved more than
    ``tol_m`` from its average over the first 9 frames. A take whose motion starts at once
    (no held pose) gets only its first few frames, which are nearly straight; a held pose
    gets all of its frames.

    Parameters
    ----------
    points : (n, k, 3) array
        Tracked positions in the Base body's frame (the tip body's origin and two points
        beside it, or the markers; m; NaN where occluded).
    tol_m : float, optional
        How far a point may move and still count as held (m); default 6 times the
        per-coordinate marker noise (from the frame-to-frame differences of the first 50
        frames), at least 0.5 mm.
    max_frames : int, optional
        The most frames returned.

    Returns
    -------
    int
        At least 3 (or ``n`` when the take is shorter), at most ``max_frames``.
    """
    x = as_batch(points, (3,), "points (m)", finite=False)
    x = x.reshape(x.shape[0], -1, 3)
    n = x.shape[0]
    if n <= 3:
        return n
    w = 9  # frames averaged before comparing: the noise of a mean of w frames is 1/3
    with np.errstate(invalid="ignore"):
        head = np.diff(x[: min(n, 50)], axis=0)
        # per-coordinate noise from frame-to-frame differences (robust; a held pose
        # has none of its own)
        noise = np.nanmedian(np.abs(head - np.nanmedian(head, axis=0))) * 1.4826 / np.sqrt(2)
        noise = float(noise) if np.isfinite(noise) else 0.0
        if tol_m is None:
            tol_m = max(5e-4, 6.0 * noise)
        ok = np.isfinite(x)
        csum = np.concatenate([np.zeros_like(x[:1]), np.cumsum(np.where(ok, x, 0.0), axis=0)])
        ccnt = np.concatenate([np.zeros_like(ok[:1], dtype=int), np.cumsum(ok, axis=0)])
        hi = np.minimum(np.arange(n) + w, n)
        xs = (csum[hi] - csum[np.arange(n)]) / (ccnt[hi] - ccnt[np.arange(n)])
        x0 = xs[0]
        d = np.linalg.norm(xs - x0, axis=-1)  # (n, k): window starting at each frame
        d = np.nanmax(np.where(np.isfinite(d), d, -np.inf), axis=1)
    d = np.where(np.isfinite(d), d, 0.0)
    moved = np.flatnonzero(d > tol_m)
    # the first window that sees motion starts at frame k: frames before it are held
    k = int(moved[0]) if moved.size else n
    k = max(3, min(k, n))
    return min(k, n if max_frames is None else int(max_frames))


def base_frame_from_tip(
    g_base: np.ndarray,
    g_tip: np.ndarray,
    length: float,
    tip_to_rod_tip: np.ndarray | None = None,
) -> BaseFrame:
    """The base frame of a one-segment rod from reference frames where it is straight.

    In the straight pose the rod's tip frame is its base frame moved by ``L`` along x, so
    the rod base frame in the Base body's frame is
    ``C = g_w,B^-1 g_w,T D exp(-L e_x^)``, averaged over the frames (rotation mean by
    scipy, translation mean).

    Parameters
    ----------
    g_base, g_tip : (n, 4, 4) poses of the Base and Tip rigid bodies in the mocap world
        during the reference pose (m); NaN frames are skipped.
    length : segment length ``L`` (m).
    tip_to_rod_tip : (4, 4), optional
        ``D``, the rod tip frame in the Tip body's frame; identity when the Tip body's
        pivot and axes were set to the tip cross-section (x along the rod) in Motive.

    Returns
    -------
    BaseFrame
        ``method="tip"``: ``base_to_rod`` the mean ``C``, ``tip_to_rod_tip`` ``D``,
        ``residual_m`` the RMS spread of the per-frame translations (m).
    """
    g_base = as_batch(g_base, (4, 4), "g_base", finite=False).reshape(-1, 4, 4)
    g_tip = as_batch(g_tip, (4, 4), "g_tip", finite=False).reshape(-1, 4, 4)
    D = np.eye(4) if tip_to_rod_tip is None else as_batch(tip_to_rod_tip, (4, 4), "tip offset")
    ok = _finite_poses(g_base) & _finite_poses(g_tip)
    if not np.any(ok):
        raise InputError("base_frame_from_tip: no reference frame with both Base and Tip tracked")
    back = exp_se3(np.array([0.0, 0.0, 0.0, -float(length), 0.0, 0.0]))
    C = inverse_se3(g_base[ok]) @ g_tip[ok] @ D @ back
    mean = _mean_pose(C)
    spread = float(np.sqrt(np.mean(np.sum((C[:, :3, 3] - mean[:3, 3]) ** 2, axis=1))))
    offsets = {"Base": inverse_se3(mean), "Tip": inverse_se3(D)}
    source = {"Base": "estimated", "Tip": "given" if tip_to_rod_tip is not None else "identity"}
    return BaseFrame(
        mean, D, int(ok.sum()), spread, "tip", body_offsets=offsets, offset_source=source
    )


#: :func:`process_take` warns when a body offset estimated from the take has a stated
#: standard deviation (:attr:`BaseFrame.offset_std`) above these: rotation, deg ...
BASE_MAX_STD_DEG = 0.5
#: ... pivot, mm ...
BASE_MAX_STD_MM = 0.5
#: ... or a condition number of the fit (:attr:`BaseFrame.condition`) above this.
BASE_MAX_CONDITION = 1e4


def _mean_pose(g: np.ndarray) -> np.ndarray:
    """Mean of poses ``(n, 4, 4)``: scipy's rotation mean and the mean translation."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(g[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = g[:, :3, 3].mean(axis=0)
    return out


def _spread_frames(k: np.ndarray, candidates: np.ndarray, bin_size: float, max_frames: int):
    """At most ``max_frames`` of the frames ``candidates``, spread over their strains
    ``k (n, 3)``: all of them if they are few enough, else the first frame of every
    occupied cell of a strain grid, the cells ``bin_size`` (rad/m) or, while that leaves
    more than ``max_frames``, 1.5 times larger each round."""
    if candidates.size <= max_frames:
        return candidates
    kc = k[candidates]
    while True:
        cells = np.floor(kc / bin_size).astype(np.int64)
        _, first = np.unique(cells, axis=0, return_index=True)
        if first.size <= max_frames:
            return np.sort(candidates[first])
        bin_size *= 1.5


def base_frame_from_bodies(
    g_base: np.ndarray,
    g_tip: np.ndarray,
    length: float,
    n_ref: int,
    *,
    base_offset: np.ndarray | None = None,
    tip_offset: np.ndarray | None = None,
    max_frames: int = 3000,
    bin_rad_per_m: float = 0.5,
    max_strain: float | None = None,
) -> BaseFrame:
    """Offsets of the Base and Tip rigid bodies from the rod frames, from a whole take.

    The relative pose ``A = g_w,B^-1 g_w,T`` of the two bodies is ``O_B^-1 P(k) O_T``
    with ``O_B``, ``O_T`` the bodies' poses in the rod's base and tip frames and
    ``P(k) = exp(L [k; 1, 0, 0]^)`` the one-segment PCAS family (eq. (2)). In the
    straight reference pose (the first ``n_ref`` frames) ``k = 0``; in every other frame
    ``k`` is a nuisance, eliminated in closed form: ``log(O_B A O_T^-1)^vee = L [k; v]``
    and only ``L (v - e_x)`` (zero on the PCAS family) is left. A nonlinear least squares
    (:func:`scipy.optimize.least_squares`, Levenberg-Marquardt) over the unknown offsets
    minimises ``L (v - e_x)`` on up to ``max_frames`` frames of motion (all of them, or
    one per cell of a strain grid of at least ``bin_rad_per_m``, :func:`_spread_frames`)
    and ``L (xi - [0; e_x])`` (rotation weighted by ``L``) on
    up to 200 reference frames.

    Unknowns (docs/groundtruth.md): a roll about the rod axis shared by both bodies
    leaves every relative pose on the family, so no motion shows it, and a tilt of the
    rod axis against the Base body is confused with PCAS model error; the rod's base
    frame is the clamp's, so the Base body's axes are taken as the clamp's (they fix the
    bending axes) unless ``base_offset`` is given. Estimated: the Base body's pivot (3)
    and the Tip body's rotation and pivot (6). The strains of eq. (6) depend on the
    rotations alone; the pivots place the tip. A given offset is used as it is (with a
    given ``tip_offset`` alone, the Base body's offset is estimated whole, 6).

    The uncertainty is ``s^2 (J^T J)^-1`` with the Jacobian ``J`` at the solution and
    ``s^2`` the residual variance (independent residuals assumed).

    Parameters
    ----------
    g_base, g_tip : (n, 4, 4) poses of the Base and Tip rigid bodies in the mocap world
        over the take (m); NaN where occluded.
    length : segment length ``L`` (m).
    n_ref : number of frames at the start in the straight reference pose.
    base_offset, tip_offset : (4, 4), optional
        Measured poses of the Base body in the rod's base frame and of the Tip body in
        the rod's tip frame (``manipulator.json``).
    max_frames : most motion frames in the fit.
    bin_rad_per_m : smallest cell of the strain grid the motion frames are spread over.
    max_strain : frames whose strain (with the starting offsets) exceeds this are left
        out (rad/m); default ``pi / L``.

    Returns
    -------
    BaseFrame
        ``method="bodies"``, with ``body_offsets``, ``offset_std``, ``condition`` and
        ``poorly_determined``.
    """
    L = float(positive_lengths([length], "length")[0])
    A, ok, n_ref, ref = _relative_poses(g_base, g_tip, n_ref)
    given_b = None if base_offset is None else as_batch(base_offset, (4, 4), "base offset")
    given_t = None if tip_offset is None else as_batch(tip_offset, (4, 4), "tip offset")
    starts = _starting_offsets(_mean_pose(A[ref]), L, given_b, given_t)
    free = _free_parameters(given_b, given_t)
    n_p = sum(len(rot) + 3 * piv for rot, piv in free)
    if max_strain is None:
        max_strain = np.pi / L
    mot = _motion_frames(A, ok, n_ref, starts, L, max_strain, bin_rad_per_m, max_frames)
    A_ref, A_mot = A[ref], A[mot]

    def residual(theta: np.ndarray) -> np.ndarray:
        return _offsets_residual(theta, starts, free, A_ref, A_mot, L)

    theta, std, cond = _fit_offsets(residual, n_p)
    OB, OT = _offsets_at(theta, starts, free)
    res_all = residual(theta)
    sd = _std_per_body(std, free)
    source = {
        "Base": "given" if given_b is not None else "estimated",
        "Tip": "given" if given_t is not None else "estimated",
    }
    return BaseFrame(
        inverse_se3(OB),
        inverse_se3(OT),
        int(ref.size),
        float(np.sqrt(np.mean(res_all**2))) if res_all.size else 0.0,
        "bodies",
        body_offsets={"Base": OB, "Tip": OT},
        offset_std=sd,
        offset_source=source,
        condition=cond,
        n_motion_frames=int(mot.size),
        poorly_determined=_poorly_determined(n_p, cond, sd),
    )


def _relative_poses(
    g_base: np.ndarray, g_tip: np.ndarray, n_ref: int
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """The relative poses ``A = g_w,B^-1 g_w,T`` ``(n, 4, 4)`` (NaN where a body is
    missing), the mask ``(n,)`` of frames with both bodies, ``n_ref`` clipped to ``[1, n]``
    and the reference frames used (at most 200, evenly spread)."""
    gb = as_batch(g_base, (4, 4), "g_base", finite=False).reshape(-1, 4, 4)
    gtp = as_batch(g_tip, (4, 4), "g_tip", finite=False).reshape(-1, 4, 4)
    if gb.shape != gtp.shape:
        raise InputError(
            f"base_frame_from_bodies: expected as many Base as Tip poses, got {gb.shape[0]} "
            f"and {gtp.shape[0]}"
        )
    ok = _finite_poses(gb) & _finite_poses(gtp)
    n_ref = int(max(1, min(int(n_ref), gb.shape[0])))
    ref = np.flatnonzero(ok[:n_ref])
    if ref.size == 0:
        raise InputError(
            "base_frame_from_bodies: no reference frame with both Base and Tip tracked"
        )
    A = np.full_like(gb, np.nan)
    A[ok] = inverse_se3(gb[ok]) @ gtp[ok]
    if ref.size > 200:
        ref = ref[np.linspace(0, ref.size - 1, 200).round().astype(int)]
    return A, ok, n_ref, ref


def _starting_offsets(
    A0: np.ndarray, L: float, given_b: np.ndarray | None, given_t: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Starting offsets ``(O_B, O_T)``, each ``(4, 4)``, from the mean relative pose ``A0``
    of the reference frames: at rest ``O_B A0 O_T^-1 = exp(L e_x^)``, given offsets kept,
    the Base body's axes the clamp's when neither is given."""
    TL = exp_se3(np.array([0.0, 0.0, 0.0, L, 0.0, 0.0]))
    TLi = inverse_se3(TL)
    if given_b is not None:
        OB0 = given_b
    elif given_t is not None:
        OB0 = TL @ given_t @ inverse_se3(A0)
    else:
        OB0 = np.eye(4)
    OT0 = given_t if given_t is not None else TLi @ OB0 @ A0
    return OB0, OT0


def _free_parameters(given_b: np.ndarray | None, given_t: np.ndarray | None) -> tuple:
    """Per body (Base, Tip), the rotation components and whether the pivot are estimated:
    ``((rot, pivot), (rot, pivot))``."""
    base: tuple[list[int], bool]
    if given_b is not None:
        base = ([], False)
    elif given_t is not None:
        base = ([0, 1, 2], True)
    else:
        base = ([], True)  # the Base body's axes are the clamp's
    tip = ([], False) if given_t is not None else ([0, 1, 2], True)
    return base, tip


def _offsets_at(theta: np.ndarray, starts: tuple, free: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The offsets ``(O_B, O_T)`` at parameters ``theta``: per body a rotation vector
    (rad) applied on the left of the start's rotation and a pivot shift (m)."""
    i = 0
    out = []
    for g0, (rot, piv) in zip(starts, free, strict=True):
        w = np.zeros(3)
        w[rot] = theta[i : i + len(rot)]
        i += len(rot)
        g = g0.copy()
        g[:3, :3] = exp_so3(w) @ g0[:3, :3]
        if piv:
            g[:3, 3] = g0[:3, 3] + theta[i : i + 3]
            i += 3
        out.append(g)
    return out[0], out[1]


def _motion_frames(
    A: np.ndarray,
    ok: np.ndarray,
    n_ref: int,
    starts: tuple,
    L: float,
    max_strain: float,
    bin_rad_per_m: float,
    max_frames: int,
) -> np.ndarray:
    """Indices of the motion frames of the fit: after the reference pose, both bodies
    tracked, every strain at the starting offsets within ``max_strain`` (rad/m), spread
    over the strains by :func:`_spread_frames`."""
    OB0, OT0 = starts
    n = A.shape[0]
    with np.errstate(invalid="ignore"):
        G0 = OB0 @ A[ok] @ inverse_se3(OT0)
        k0 = np.full((n, 3), np.nan)
        k0[ok] = strain_from_relative_pose(G0, L)  # eq. (6) at the starting offsets
        cand = np.flatnonzero(
            ok & (np.arange(n) >= n_ref) & np.all(np.abs(k0) <= max_strain, axis=1)
        )
    return _spread_frames(k0, cand, float(bin_rad_per_m), int(max_frames))


def _offsets_residual(
    theta: np.ndarray,
    starts: tuple,
    free: tuple,
    A_ref: np.ndarray,
    A_mot: np.ndarray,
    L: float,
) -> np.ndarray:
    """Residual of the body-offset fit: ``L k`` (rad) and ``L (v - e_x)`` (m) on the
    reference frames, ``L (v - e_x)`` on the motion frames, with
    ``log(O_B A O_T^-1)^vee = L [k; v]``."""
    OB, OT = _offsets_at(theta, starts, free)
    OTi = inverse_se3(OT)
    xr = log_se3(OB @ A_ref @ OTi)
    xm = log_se3(OB @ A_mot @ OTi)
    ex = np.array([L, 0.0, 0.0])
    return np.concatenate(
        [(L * xr[:, :3]).ravel(), (xr[:, 3:] - ex).ravel(), (xm[:, 3:] - ex).ravel()]
    )


def _fit_offsets(residual, n_p: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Levenberg-Marquardt over the ``n_p`` free parameters from zero; returns them, their
    standard deviations ``sqrt(diag(s^2 (J^T J)^-1))`` (inf when there are no more
    residuals than parameters) and the condition number of ``J`` with unit-norm columns."""
    from scipy.optimize import least_squares

    theta = np.zeros(n_p)
    if not n_p:
        return theta, np.zeros(0), float("nan")
    if residual(theta).size <= n_p:
        return theta, np.full(n_p, np.inf), float("inf")
    sol = least_squares(residual, theta, method="lm", x_scale="jac")
    theta, J, r = sol.x, sol.jac, sol.fun
    s2 = float(r @ r) / max(r.size - n_p, 1)
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = np.sum((Vt.T / np.where(S > 0, S, 0.0)) ** 2, axis=1) * s2
        cn = np.linalg.norm(J, axis=0)
        Sn = np.linalg.svd(J / np.where(cn > 0, cn, 1.0), compute_uv=False)
        cond = float(Sn[0] / Sn[-1]) if Sn[-1] > 0 else float("inf")
    return theta, np.sqrt(np.where(np.isfinite(var), var, np.inf)), cond


def _std_per_body(std: np.ndarray, free: tuple) -> dict:
    """Standard deviations per body, ``{"Base": (6,), "Tip": (6,)}``: rotation (deg) then
    pivot (mm), NaN where not fitted."""
    sd = {}
    i = 0
    for name, (rot, piv) in zip(("Base", "Tip"), free, strict=True):
        v = np.full(6, np.nan)
        v[rot] = np.rad2deg(std[i : i + len(rot)])
        i += len(rot)
        if piv:
            v[3:] = 1e3 * std[i : i + 3]
            i += 3
        sd[name] = v
    return sd


def _poorly_determined(n_p: int, cond: float, sd: dict) -> bool:
    """Whether the fit's condition number or a standard deviation is above
    :data:`BASE_MAX_CONDITION`, :data:`BASE_MAX_STD_DEG` or :data:`BASE_MAX_STD_MM`."""
    rot_sd = np.concatenate([sd["Base"][:3], sd["Tip"][:3]])
    piv_sd = np.concatenate([sd["Base"][3:], sd["Tip"][3:]])
    return bool(
        n_p > 0
        and (
            not cond <= BASE_MAX_CONDITION
            or np.any(np.nan_to_num(rot_sd, nan=0.0) > BASE_MAX_STD_DEG)
            or np.any(np.nan_to_num(piv_sd, nan=0.0) > BASE_MAX_STD_MM)
        )
    )


def base_frame_from_markers(
    g_base: np.ndarray,
    markers_world: np.ndarray,
    rod: Rod,
    layout: MarkerLayout,
    base_offset: np.ndarray | None = None,
) -> BaseFrame:
    """The base frame from markers in the straight reference pose (Kabsch/Procrustes).

    The markers seen in the Base body's frame, averaged over the reference frames, are
    matched to the straight-rod model positions ``p_i = (s_i, 0, 0) + p_i,l`` by the
    rotation and translation that minimise the squared distances (Kabsch, with the
    reflection guard). With collinear markers (the centreline layout) the roll about
    their line is undetermined; the result is then one of the equally good frames.

    The markers fix the whole rod base frame, its roll about the rod axis included (the
    ring of off-axis markers turns with it), so the Base body's own axes do not matter.
    A ``base_offset`` (the Base body's pose in the rod's base frame, measured:
    ``manipulator.json``) is used instead of the Kabsch estimate; ``residual_m`` is then
    the markers' misfit under it.

    Parameters
    ----------
    g_base : (n, 4, 4) array
        Base rigid-body poses in the mocap world during the reference pose (m); NaN
        frames are skipped.
    markers_world : (n, M, 3) array
        Marker positions in the mocap world (m), NaN if occluded.
    rod : Rod
        The segments (lengths, m).
    layout : MarkerLayout
        Arc length (m) and local offset (m) of each marker, in the order of
        ``markers_world``.
    base_offset : (4, 4), optional
        The measured pose of the Base body in the rod's base frame.

    Returns
    -------
    BaseFrame
        ``method="markers"``, ``tip_to_rod_tip`` None, ``residual_m`` the RMS distance
        (m) of the averaged markers from the straight-rod model under ``base_to_rod``.
    """
    g_base = as_batch(g_base, (4, 4), "g_base", finite=False).reshape(-1, 4, 4)
    x = as_batch(markers_world, (len(layout), 3), "markers_world", finite=False)
    x = x.reshape(-1, len(layout), 3)
    ok = _finite_poses(g_base)
    if not np.any(ok):
        raise InputError("base_frame_from_markers: the Base rigid body is not tracked in any frame")
    gi = inverse_se3(g_base[ok])
    yb = np.einsum("kab,kmb->kma", gi[:, :3, :3], x[ok]) + gi[:, None, :3, 3]
    Y = np.nanmean(np.where(np.isfinite(yb), yb, np.nan), axis=0) if yb.size else yb
    seen = np.all(np.isfinite(Y), axis=1)
    if seen.sum() < 3:
        raise InputError(
            f"base_frame_from_markers: expected at least 3 markers seen in the reference pose, got "
            f"{int(seen.sum())}"
        )
    P = rod.points(np.zeros((rod.n_segments, 3)), layout.s_array, layout.p_array)
    P, Ys = P[seen], Y[seen]
    pc, yc = P.mean(axis=0), Ys.mean(axis=0)
    H = (P - pc).T @ (Ys - yc)
    U, _, Vt = np.linalg.svd(H)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ S @ U.T
    C = np.eye(4)
    C[:3, :3] = R
    C[:3, 3] = yc - R @ pc
    source = "markers"
    if base_offset is not None:
        C = inverse_se3(as_batch(base_offset, (4, 4), "base offset"))
        R, source = C[:3, :3], "given"
    res = float(np.sqrt(np.mean(np.sum((P @ R.T + C[:3, 3] - Ys) ** 2, axis=1))))
    return BaseFrame(
        C,
        None,
        int(ok.sum()),
        res,
        "markers",
        body_offsets={"Base": inverse_se3(C)},
        offset_source={"Base": source},
    )


def markers_in_rod_frame(
    g_base: np.ndarray, markers_world: np.ndarray, base_frame: BaseFrame | None
) -> np.ndarray:
    """Marker positions in the rod's base frame, ``(g_w,B C)^-1 x``.

    Parameters
    ----------
    g_base : (n, 4, 4) array
        Base rigid-body poses in the mocap world (m); NaN where occluded.
    markers_world : (n, M, 3) array
        Marker positions in the mocap world (m); NaN where occluded.
    base_frame : BaseFrame or None
        Its ``base_to_rod`` is ``C``; None: ``g_base`` already is the rod's base frame
        (``C`` the identity).

    Returns
    -------
    (n, M, 3) array
        Positions in the rod's base frame (m); NaN where the marker or the Base body is
        missing.
    """
    g = g_base if base_frame is None else g_base @ base_frame.base_to_rod
    ok = _finite_poses(g)
    gi = np.full_like(g, np.nan)
    gi[ok] = inverse_se3(g[ok])
    return np.einsum("kab,kmb->kma", gi[:, :3, :3], markers_world) + gi[:, None, :3, 3]


# =============================================================================== eq. (6)
def strains_from_tip(
    g_base: np.ndarray, g_tip: np.ndarray, length: float, base_frame: BaseFrame
) -> np.ndarray:
    """Strain of a one-segment rod from the Base and Tip rigid bodies, eq. (6).

    ``g_tr = (g_w,B C)^-1 g_w,T D`` is the tip frame in the rod's base frame and
    ``xi_1 = log(g_tr)^vee / L_1``; the angular part is the strain.

    Parameters
    ----------
    g_base, g_tip : (n, 4, 4) poses in the mocap world (m); NaN where occluded.
    length : L_1 (m).
    base_frame : from :func:`base_frame_from_tip` or :func:`base_frame_from_bodies`.

    Returns
    -------
    (n, 1, 3) array
        ``(k1, k2, k3)`` (rad/m); NaN where either body is missing.
    """
    g_base = as_batch(g_base, (4, 4), "g_base", finite=False)
    g_tip = as_batch(g_tip, (4, 4), "g_tip", finite=False)
    D = np.eye(4) if base_frame.tip_to_rod_tip is None else base_frame.tip_to_rod_tip
    g_rb = g_base @ base_frame.base_to_rod
    ok = _finite_poses(g_rb) & _finite_poses(g_tip)
    q = np.full((*ok.shape, 3), np.nan)
    if np.any(ok):
        g_tr = inverse_se3(g_rb[ok]) @ g_tip[ok] @ D
        q[ok] = strain_and_residual_from_relative_pose(g_tr, length)[0]
    return q[..., None, :]
