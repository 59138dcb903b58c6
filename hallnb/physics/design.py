"""Layout design: the sensitivity cost Omega of eq. (5) and the grid search of Table II.

Omega of a layout is the worst-case sensitivity of the strain-to-field map over a set
of strain samples ``xi_i`` (rad/m) and their fields ``B_i`` (T):

.. math:: \\Omega = \\min_{i < j} \\frac{\\|B_i - B_j\\|}{\\|\\xi_i - \\xi_j\\|}   \\qquad (5)

:func:`omega` computes it exactly (the same number as :func:`omega_bruteforce`, which
visits every pair) with a dual-tree branch and bound that runs in about linear time on
smooth maps; :func:`grid_search` evaluates it over the (h, d, theta) box of Table I.

Pairs of samples with the same strain (``||xi_i - xi_j|| = 0``) have no defined ratio and
are skipped by both functions; if no pair is left, they raise
:class:`~hallnb.errors.InputError`.
"""

from __future__ import annotations

import concurrent.futures as cf
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels._checks import as_batch
from hallnb.paper import TABLE1_RANGES, table2_frame
from hallnb.physics.magnetics import Layout, field_at_sensor
from hallnb.physics.mlx90393 import ANALOG_RANGE_T

__all__ = [
    "INTERPRETATIONS",
    "Interpretation",
    "best_feasible",
    "fabrication_corners",
    "field_range",
    "grid_search",
    "interpretation_study",
    "omega",
    "omega_bruteforce",
    "omega_of_layout",
    "omega_vs_tilt",
    "plot_field_vs_strain",
    "plot_layout",
    "plot_omega_slices",
    "plot_strain_state",
    "rig_layout_study",
    "sampling_study",
    "strain_grid",
    "table2",
    "table2_layouts",
    "update_strain_state",
    "worst_case_peak_field",
]

LEAF_SIZE = 8  # points per leaf cell of the tree (brute-forced)
_N_SEED = 8  # tree-order neighbours used for the first upper bound
_PAIR_CHUNK = 16384  # leaf pairs per vectorised brute-force block
_SAFETY = 1e-10  # relative slack of the pruning tests against rounding
_FRAME_STEP = 4  # tree levels between local affine frames


# --------------------------------------------------------------------------- inputs


def _check_pairs(B: object, xi: object) -> tuple[np.ndarray, np.ndarray]:
    B = as_batch(B, (None,), "B (fields)")
    xi = as_batch(xi, (None,), "xi (strains)")
    if B.ndim != 2 or xi.ndim != 2:
        raise InputError(
            f"omega: expected B of shape (n, m) and xi of shape (n, k), got {B.shape} and "
            f"{xi.shape}"
        )
    if len(B) != len(xi):
        raise InputError(f"omega: expected as many fields as strains, got {len(B)} and {len(xi)}")
    if len(B) < 2:
        raise InputError(f"omega: expected at least 2 samples, got {len(B)}")
    return B, xi


def _ratio2(dB: np.ndarray, dx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared numerator and denominator of eq. (5) for pair differences (..., m/k).

    Both :func:`omega` and :func:`omega_bruteforce` use this one formula, so the pair
    that attains the minimum gives bit-identical values in both.
    """
    return np.einsum("...i,...i->...", dB, dB), np.einsum("...i,...i->...", dx, dx)


def _finish(num: float, den: float) -> float:
    if den == 0:
        raise InputError(
            "omega: every pair of samples has the same strain (||xi_i - xi_j|| = 0); "
            "eq. (5) needs at least two distinct strains"
        )
    return float(np.sqrt(num / den))


# --------------------------------------------------------------------------- baseline


def omega_bruteforce(B: np.ndarray, xi: np.ndarray, chunk: int = 512) -> float:
    """Omega of eq. (5) by visiting all ``n (n - 1) / 2`` pairs, in row chunks.

    The reference for :func:`omega`. Memory grows as ``chunk * n``.

    Parameters
    ----------
    B : (n, m) array
        Fields (any unit; Omega comes out in that unit per unit of ``xi``).
    xi : (n, k) array
        Strains (rad/m).
    chunk : int
        Rows per block.

    Returns
    -------
    float
        ``min ||B_i - B_j|| / ||xi_i - xi_j||`` over pairs ``i < j`` with distinct strains.
    """
    B, xi = _check_pairs(B, xi)
    n = len(B)
    best_num, best_den = np.inf, 0.0
    for s in range(0, n - 1, chunk):
        e = min(s + chunk, n)
        num, den = _ratio2(B[s:e, None, :] - B[None, s:, :], xi[s:e, None, :] - xi[None, s:, :])
        # keep j > i only
        upper = np.arange(s, n)[None, :] > np.arange(s, e)[:, None]
        ok = upper & (den > 0)
        if not ok.any():
            continue
        r = np.where(ok, num / np.where(ok, den, 1.0), np.inf)
        k = np.unravel_index(np.argmin(r), r.shape)
        if r[k] < (best_num / best_den if best_den > 0 else np.inf):
            best_num, best_den = num[k], den[k]
    return _finish(best_num, best_den)


# --------------------------------------------------------------------------- fast exact


def _affine_frames(B: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotate centred ``xi`` and ``B`` into the singular frames of their affine fit.

    Returns ``(X, Y, s)``: rotated strains ``(n, k)``, rotated fields ``(n, m)`` and the
    gains ``s (min(k, m),)`` so that ``Y[:, c] ~ s[c] X[:, c]``. Rotations keep every
    distance, so bounds computed in these frames hold for eq. (5).
    """
    X, Y, s = _local_frames(B, xi, np.array([0, len(B)]))
    return X, Y, s[0]


def _local_frames(
    B: np.ndarray, xi: np.ndarray, starts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_affine_frames` for each contiguous segment ``[starts[r], starts[r+1])``.

    Returns per-point rotated coordinates ``X (n, k)``, ``Y (n, m)`` (each point in the
    frames of its own segment) and the gains ``s (segments, min(k, m))``, clipped to a
    range where ``Y - s X`` loses no precision.
    """
    s0 = starts[:-1]
    cnt = np.diff(starts).astype(float)[:, None]
    seg = np.repeat(np.arange(len(s0)), np.diff(starts))
    xc = xi - (np.add.reduceat(xi, s0, axis=0) / cnt)[seg]
    bc = B - (np.add.reduceat(B, s0, axis=0) / cnt)[seg]
    Cxx = np.add.reduceat(xc[:, :, None] * xc[:, None, :], s0, axis=0)
    Cxb = np.add.reduceat(xc[:, :, None] * bc[:, None, :], s0, axis=0)
    A = np.linalg.pinv(Cxx, rcond=1e-10) @ Cxb  # bc ~ xc @ A, (segments, k, m)
    U, s, Vt = np.linalg.svd(A, full_matrices=True)
    X = np.einsum("ni,nij->nj", xc, U[seg])
    Y = np.einsum("ni,nji->nj", bc, Vt[seg])
    # gains far above the field's spread over the strain's spread only cost precision
    ymax = np.abs(bc).max(initial=0.0)
    xmin = np.abs(xc).max(initial=0.0)
    cap = 1e3 * ymax / xmin if xmin > 0 else 0.0
    return X, Y, np.clip(s, 0.0, cap)


def _kd_order(P: np.ndarray, depth: int) -> np.ndarray:
    """Permutation that makes every node of an implicit balanced KD tree contiguous.

    Level ``L`` has ``2**L`` nodes; node ``j`` holds positions ``[start_j, start_j+1)``
    with ``start_j = (j * n) >> L`` (sizes differ by at most one); each node is split at
    its middle along its widest coordinate.
    """
    n = len(P)
    perm = np.arange(n)
    span = np.ptp(P, axis=0)
    span = np.where(span > 0, span, 1.0)
    Pn = (P - P.min(axis=0)) / span * 0.5  # in [0, 0.5]: node id + key sorts by node first
    for level in range(depth):
        starts = _starts(n, level)
        seg = np.repeat(np.arange(len(starts) - 1), np.diff(starts))
        Q = Pn[perm]
        ext = np.maximum.reduceat(Q, starts[:-1], axis=0) - np.minimum.reduceat(
            Q, starts[:-1], axis=0
        )
        dim = np.argmax(ext, axis=1)
        key = Q[np.arange(n), dim[seg]] + seg
        perm = perm[np.argsort(key)]
    return perm


def _starts(n: int, level: int) -> np.ndarray:
    return (np.arange(2**level + 1, dtype=np.int64) * n) >> level


@dataclass
class _Boxes:
    """Per-node bounding intervals of the rotated strain X, field Y and residual E."""

    xlo: np.ndarray
    xhi: np.ndarray
    ylo: np.ndarray
    yhi: np.ndarray
    elo: np.ndarray
    ehi: np.ndarray

    @classmethod
    def of(cls, X: np.ndarray, Y: np.ndarray, E: np.ndarray, starts: np.ndarray) -> _Boxes:
        s0 = starts[:-1]
        lo, hi = np.minimum.reduceat, np.maximum.reduceat
        return cls(
            lo(X, s0, axis=0),
            hi(X, s0, axis=0),
            lo(Y, s0, axis=0),
            hi(Y, s0, axis=0),
            lo(E, s0, axis=0),
            hi(E, s0, axis=0),
        )


def _can_prune(bx: _Boxes, a: np.ndarray, b: np.ndarray, s: np.ndarray, r2: float) -> np.ndarray:
    """True where no pair of points in cells ``a``, ``b`` has a ratio below ``sqrt(r2)``.

    ``s (pairs, c)`` are the gains of the frame the boxes were taken in. Two lower bounds
    on ``||dB||^2 - r^2 ||dxi||^2`` over the cell pair; prune if either is >= 0:

    - box bound: ``dist(Ybox_a, Ybox_b)^2 - r^2 maxdist(Xbox_a, Xbox_b)^2``;
    - separable bound: with ``dY_c = s_c dX_c + dE_c`` per component ``c``, the sum over
      components of the minimum of ``(s_c dX + dE)^2 - r^2 dX^2`` over the box of
      ``(dX_c, dE_c)`` (an indefinite quadratic: its minimum lies on an edge, found in
      closed form). Components of ``Y`` beyond ``c`` only add ``dY^2``.

    Both get a relative slack against rounding.
    """
    Xl, Xh = bx.xlo[a] - bx.xhi[b], bx.xhi[a] - bx.xlo[b]
    Yl, Yh = bx.ylo[a] - bx.yhi[b], bx.yhi[a] - bx.ylo[b]
    ygap2 = np.maximum(np.maximum(Yl, -Yh), 0.0) ** 2  # min dY^2 per component
    xmax2 = np.maximum(Xl * Xl, Xh * Xh)
    rx = r2 * xmax2.sum(axis=1)
    prune = ygap2.sum(axis=1) >= rx * (1 + _SAFETY)
    k = s.shape[1]
    if k == 0:
        return prune
    El, Eh = bx.elo[a] - bx.ehi[b], bx.ehi[a] - bx.elo[b]
    xl, xh, el, eh = Xl[:, :k], Xh[:, :k], El, Eh

    def f(dx, de):
        return (s * dx + de) ** 2 - r2 * dx * dx

    cand = np.minimum(f(xl, np.clip(-s * xl, el, eh)), f(xh, np.clip(-s * xh, el, eh)))
    a2 = s * s - r2
    pos = a2 > 0
    safe = np.where(pos, a2, 1.0)
    for e in (el, eh):
        dx = np.where(pos, np.clip(-s * e / safe, xl, xh), xl)
        cand = np.minimum(cand, f(dx, e))
    scale = (s * np.maximum(-xl, xh) + np.maximum(-el, eh)) ** 2
    sep = cand.sum(axis=1) + ygap2[:, k:].sum(axis=1) - r2 * xmax2[:, k:].sum(axis=1)
    return prune | (sep >= _SAFETY * (scale.sum(axis=1) + rx))


def _best_of_neighbours(B, xi, steps, best):
    """Update ``best = (num, den)`` with the pairs ``(t, t + step)`` of rows in order."""
    for step in steps:
        best = _best_of_diffs(B[step:] - B[:-step], xi[step:] - xi[:-step], best)
    return best


def _best_of_diffs(dB, dx, best):
    """Update ``best = (num, den)`` with the pairs whose differences are ``dB, dx``."""
    num, den = _ratio2(dB, dx)
    r = np.divide(num, den, out=np.full(num.shape, np.inf), where=den > 0)
    t = np.unravel_index(np.argmin(r), r.shape)
    if not np.isfinite(r[t]):
        return best
    if best[1] == 0 or r[t] < best[0] / best[1]:
        return float(num[t]), float(den[t])
    return best


def omega(B: np.ndarray, xi: np.ndarray, leaf_size: int = LEAF_SIZE) -> float:
    """Omega of eq. (5), exactly, by a dual-tree branch and bound.

    Equal to :func:`omega_bruteforce` (the same pair attains the minimum, evaluated by
    the same formula) but visits only the cell pairs that could beat the best ratio so
    far. Steps:

    1. fit ``B`` to an affine map of ``xi`` and rotate both (centred) into the singular
       frames of the fit, so that each field component follows one strain component
       with gain ``s_c`` plus a residual ``E_c`` (rotations keep distances); the same
       again for every node of every 4th tree level (local frames), and each cell pair
       is bounded in the frame of its deepest common ancestor;
    2. order the samples as an implicit balanced KD tree on the rotated strains, with
       leaves of at most ``leaf_size`` points, and a second one on the fields;
    3. seed the best ratio with each sample's ``8`` neighbours in both tree orders;
    4. refine pairs of cells level by level (vectorised over all live pairs), dropping
       a pair when a box bound or the per-component (separable) bound proves it cannot
       beat the best ratio; the survivors at the leaves are brute-forced.

    Time is about linear in ``n`` on smooth maps; memory is ``O(n + live pairs)``.

    Parameters
    ----------
    B : (n, m) array
        Fields (T, or any unit).
    xi : (n, k) array
        Strains (rad/m).
    leaf_size : int
        Largest leaf (points).

    Returns
    -------
    float
        ``min ||B_i - B_j|| / ||xi_i - xi_j||`` over all unique pairs with distinct
        strains, in the unit of ``B`` per unit of ``xi``. Pairs with equal strains are
        skipped; :class:`~hallnb.errors.InputError` if none is left (for example n = 2
        with equal strains).
    """
    B, xi = _check_pairs(B, xi)
    n = len(B)
    if leaf_size < 2:
        raise InputError(f"omega: expected leaf_size >= 2, got {leaf_size}")
    depth = 0
    while -(-n // 2**depth) > leaf_size:
        depth += 1
    if depth == 0:
        return omega_bruteforce(B, xi)

    X, Y, s0 = _affine_frames(B, xi)

    # 2-3. tree orders and the first upper bound from their neighbours
    steps = range(1, min(_N_SEED, n - 1) + 1)
    yperm = _kd_order(Y, depth)
    best = _best_of_neighbours(B[yperm], xi[yperm], steps, (np.inf, 0.0))
    perm = _kd_order(X, depth)
    B, xi, X, Y = B[perm], xi[perm], X[perm], Y[perm]
    best = _best_of_neighbours(B, xi, steps, best)
    if best[1] > 0 and best[0] == 0:
        return 0.0

    # local frames: the affine fit of each node at a few levels of the tree
    frames = []
    for f in sorted({0, *range(_FRAME_STEP, depth, _FRAME_STEP)}):
        Xf, Yf, sf = (X, Y, s0[None]) if f == 0 else _local_frames(B, xi, _starts(n, f))
        c = sf.shape[1]
        seg = np.repeat(np.arange(len(sf)), np.diff(_starts(n, f)))
        frames.append((f, Xf, Yf, Yf[:, :c] - sf[seg] * Xf[:, :c], sf))

    # 4. level-by-level refinement of cell pairs (a <= b)
    a = np.zeros(1, dtype=np.int64)
    b = np.zeros(1, dtype=np.int64)
    for level in range(depth + 1):
        starts = _starts(n, level)
        r2 = best[0] / best[1] * (1 - _SAFETY) if best[1] > 0 else np.inf
        # each pair is bounded in the frame of its deepest common ancestor among frames
        which = np.zeros(len(a), dtype=np.int64)
        for t, (f, *_rest) in enumerate(frames):
            if f <= level:
                which[(a >> (level - f)) == (b >> (level - f))] = t
        keep = np.ones(len(a), dtype=bool)
        for t, (f, Xf, Yf, Ef, sf) in enumerate(frames):
            if f > level or not np.isfinite(r2):
                continue
            sel = np.flatnonzero(which == t)
            if len(sel) == 0:
                continue
            bx = _Boxes.of(Xf, Yf, Ef, starts)
            keep[sel] = ~_can_prune(bx, a[sel], b[sel], sf[a[sel] >> (level - f)], r2)
            if t == 0:
                # a cell that holds one strain only has no pair to offer (all are skipped)
                same = (a == b) & np.all(bx.xlo[a] == bx.xhi[a], axis=1)
                keep &= ~same
        a, b = a[keep], b[keep]
        if level == depth:
            break
        # children: (a0, a0), (a0, a1), (a1, a1) for a == b; 4 pairs otherwise
        diag = a == b
        ad, bd = a[~diag], b[~diag]
        cd = a[diag]
        a = np.concatenate([2 * ad, 2 * ad, 2 * ad + 1, 2 * ad + 1, 2 * cd, 2 * cd, 2 * cd + 1])
        b = np.concatenate([2 * bd, 2 * bd + 1, 2 * bd, 2 * bd + 1, 2 * cd, 2 * cd + 1, 2 * cd + 1])

    # brute force of the surviving leaf pairs. Short leaves are padded by repeating
    # their last point: a padded pair either repeats a real pair or pairs a point with
    # itself (zero strain distance, skipped), so the minimum is unchanged. A leaf paired
    # with itself visits (i, j) and (j, i): the same ratio twice.
    starts = _starts(n, depth)
    local = np.arange(int(np.diff(starts).max()))
    idx = np.minimum(starts[:-1, None] + local[None, :], starts[1:, None] - 1)
    Z = np.concatenate([B, xi], axis=1)[idx]  # (leaves, width, m + k)
    m = B.shape[1]
    for c0 in range(0, len(a), _PAIR_CHUNK):
        ca, cb = a[c0 : c0 + _PAIR_CHUNK], b[c0 : c0 + _PAIR_CHUNK]
        Dz = Z[ca][:, :, None, :] - Z[cb][:, None, :, :]
        best = _best_of_diffs(Dz[..., :m], Dz[..., m:], best)
    return _finish(*best)


# --------------------------------------------------------------------------- layouts


def strain_grid(n_per_axis: int = 31, strain_range: tuple[float, float] = TABLE1_RANGES["strain"]):
    """Regular grid of strains over the cube of Table I: ``(n_per_axis**3, 3)`` rad/m."""
    if int(n_per_axis) != n_per_axis or n_per_axis < 2:
        raise InputError(f"strain_grid: expected n_per_axis >= 2 (an int), got {n_per_axis!r}")
    lo, hi = (float(v) for v in strain_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"strain_grid: expected a range lo < hi, got {strain_range!r}")
    g = np.linspace(lo, hi, int(n_per_axis))
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


@dataclass(frozen=True)
class Interpretation:
    """A reading of the geometry that the paper leaves open (SPEC section 3).

    ``tilt_from`` and ``tilt_azimuth`` (deg) are passed to
    :class:`~hallnb.physics.magnetics.Layout`.
    """

    name: str
    tilt_from: str = "axis"
    tilt_azimuth_deg: float = 90.0

    def layout(self, h_mm: float, d_mm: float, theta_deg: float, **kw: object) -> Layout:
        return Layout.from_mm_deg(
            h_mm,
            d_mm,
            theta_deg,
            tilt_from=self.tilt_from,
            tilt_azimuth=float(np.deg2rad(self.tilt_azimuth_deg)),
            **kw,
        )


#: The readings compared in notebook 01. "axis-tangential" is the package default.
INTERPRETATIONS = (
    Interpretation("axis-tangential", "axis", 90.0),
    Interpretation("axis-offset-plane", "axis", 0.0),
    Interpretation("plane-tangential", "plane", 90.0),
    Interpretation("plane-offset-plane", "plane", 0.0),
    Interpretation("axis-az20", "axis", 20.0),
    Interpretation("axis-az70", "axis", 70.0),
)


def omega_of_layout(layout: Layout, q: np.ndarray | None = None, n_per_axis: int = 11) -> float:
    """Omega of eq. (5) for one layout, T per rad/m.

    ``q (n, 3)`` are the strain samples (rad/m); by default a regular grid of
    ``n_per_axis**3`` points over the cube of Table I.
    """
    q = strain_grid(n_per_axis) if q is None else as_batch(q, (3,), "q (strains, rad/m)")
    return omega(field_at_sensor(layout, q), q)


def field_range(layout: Layout, q: np.ndarray | None = None, n_per_axis: int = 11) -> dict:
    """Field statistics over the strain samples: peak |component|, peak and least |B|,
    mean field change from rest (all T)."""
    q = strain_grid(n_per_axis) if q is None else as_batch(q, (3,), "q (strains, rad/m)")
    B = field_at_sensor(layout, q)
    B0 = field_at_sensor(layout, np.zeros(3))
    norm = np.linalg.norm(B, axis=1)
    return {
        "peak_component_T": float(np.abs(B).max()),
        "peak_norm_T": float(norm.max()),
        "min_norm_T": float(norm.min()),
        "mean_change_T": float(np.linalg.norm(B - B0, axis=1).mean()),
        "rest_field_T": B0,
    }


def fabrication_corners(
    layout: Layout,
    dh: float = 0.3e-3,
    dd: float = 0.3e-3,
    dtheta: float = float(np.deg2rad(3.0)),
    dJ: float = 0.05,
) -> list[Layout]:
    """The layout and the 16 corners of its fabrication tolerance box (h, d, theta, J).

    Corners that are not buildable (overlap, tilt outside [0, 90] deg) are left out.
    """
    out = [layout]
    for sh, sd, st, sj in itertools.product((-1, 1), repeat=4):
        try:
            out.append(
                layout.with_(
                    h=max(layout.h + sh * dh, 0.0),
                    d=layout.d + sd * dd,
                    theta=float(np.clip(layout.theta + st * dtheta, 0.0, np.pi / 2)),
                    polarization=layout.polarization * (1 + sj * dJ),
                )
            )
        except InputError:
            continue
    return out


def worst_case_peak_field(layout: Layout, n_per_axis: int = 11, **tolerances: float) -> float:
    """Largest |field component| (T) over the strain cube and the fabrication corners."""
    q = strain_grid(n_per_axis)
    return max(
        field_range(c, q)["peak_component_T"] for c in fabrication_corners(layout, **tolerances)
    )


# --------------------------------------------------------------------------- Table II


def table2_layouts(interp: Interpretation = INTERPRETATIONS[0]) -> pd.DataFrame:
    """The ten rows of Table II with their layouts (``None`` where not buildable)."""
    rows = []
    for rec in table2_frame().itertuples(index=False):
        try:
            lay = interp.layout(rec.h_mm, rec.d_mm, rec.theta_deg)
            note = ""
        except InputError as exc:
            lay, note = None, str(exc)
        rows.append({**rec._asdict(), "layout": lay, "note": note})
    return pd.DataFrame(rows)


def table2(
    interp: Interpretation = INTERPRETATIONS[0], n_per_axis: int = 11
) -> tuple[pd.DataFrame, float]:
    """Our Omega beside the paper's for the ten rows of Table II, and their Spearman rho.

    Returns the table (Omega in microtesla per rad/m, the paper's unit ``1e-3 mT``
    per rad/m) and the Spearman rank correlation over the buildable rows.
    """
    from scipy.stats import spearmanr

    q = strain_grid(n_per_axis)
    df = table2_layouts(interp)
    ours, peak = [], []
    for lay in df["layout"]:
        if lay is None:
            ours.append(np.nan)
            peak.append(np.nan)
            continue
        B = field_at_sensor(lay, q)
        ours.append(omega(B, q) * 1e6)
        peak.append(np.abs(B).max() * 1e3)
    df["omega_ours_uT_per_rad_m"] = ours
    df["ratio_ours_over_paper"] = df["omega_ours_uT_per_rad_m"] / df["omega_paper_uT_per_rad_m"]
    df["peak_component_mT"] = peak
    df["note"] = df.pop("note")
    ok = df["omega_ours_uT_per_rad_m"].notna()
    rho = float(
        spearmanr(df.loc[ok, "omega_paper_uT_per_rad_m"], df.loc[ok, "omega_ours_uT_per_rad_m"])[0]
    )
    return df.drop(columns=["layout"]), rho


# --------------------------------------------------------------------------- grid search


def _evaluate_designs(args: tuple) -> list[dict]:
    """Worker of :func:`grid_search`: Omega and peak field for a batch of designs."""
    designs, interp, n_per_axis, layout_kw = args
    q = strain_grid(n_per_axis)
    out = []
    for h_mm, d_mm, theta_deg in designs:
        rec = {"h_mm": h_mm, "d_mm": d_mm, "theta_deg": theta_deg}
        try:
            lay = interp.layout(h_mm, d_mm, theta_deg, **layout_kw)
        except InputError as exc:
            out.append(
                {
                    **rec,
                    "omega_uT_per_rad_m": np.nan,
                    "peak_component_mT": np.nan,
                    "worst_case_peak_mT": np.nan,
                    "feasible": False,
                    "note": str(exc),
                }
            )
            continue
        B = field_at_sensor(lay, q)
        worst = max(float(np.abs(field_at_sensor(c, q)).max()) for c in fabrication_corners(lay))
        feasible = worst < ANALOG_RANGE_T
        out.append(
            {
                **rec,
                "omega_uT_per_rad_m": omega(B, q) * 1e6,
                "peak_component_mT": float(np.abs(B).max() * 1e3),
                "worst_case_peak_mT": worst * 1e3,
                "feasible": feasible,
                "note": ""
                if feasible
                else (
                    f"field beyond the sensor's {ANALOG_RANGE_T * 1e3:g} mT range "
                    f"({worst * 1e3:.1f} mT worst case over the fabrication tolerances)"
                ),
            }
        )
    return out


def grid_search(
    h_mm: Sequence[float] | int = 4,
    d_mm: Sequence[float] | int = 4,
    theta_deg: Sequence[float] | int = 5,
    *,
    interp: Interpretation = INTERPRETATIONS[0],
    n_per_axis: int = 11,
    executor: cf.Executor | Any | None = None,
    batch: int = 4,
    progress: bool = True,
    layout_kw: dict | None = None,
) -> pd.DataFrame:
    """Omega of eq. (5) over a grid of designs in the box of Table I.

    Parameters
    ----------
    h_mm, d_mm, theta_deg : sequence of floats, or int
        Values of each design parameter (mm, mm, deg); an int ``k`` means ``k`` values
        evenly spaced over Table I's range.
    interp : Interpretation
        The geometry reading.
    n_per_axis : int
        Strain samples per axis (``n_per_axis**3`` samples over Table I's cube).
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where to run the batches: any Executor (a process pool, a thread pool, a cluster
        executor such as dask.distributed's ``Client.get_executor()``) or a
        ``distributed.Client`` itself (its executor is used); neither is shut down here.
        By default a ``ProcessPoolExecutor`` is created and shut down here. The batches
        and their results travel by pickle; the workers need the same ``hallnb``.
    batch : int
        Designs per task.
    progress : bool
        Show a tqdm progress bar.
    layout_kw : dict, optional
        Extra :class:`~hallnb.physics.magnetics.Layout` fields (magnet size, polarization...).

    Returns
    -------
    pandas.DataFrame
        One row per design, sorted by the design: ``h_mm, d_mm, theta_deg,
        omega_uT_per_rad_m`` (microtesla per rad/m, the paper's unit),
        ``peak_component_mT`` (largest field component over the strain samples, nominal
        design), ``worst_case_peak_mT`` (the same over the fabrication tolerances of
        :func:`fabrication_corners`), ``feasible`` (buildable and the worst case inside the
        MLX90393's range, :data:`~hallnb.physics.mlx90393.ANALOG_RANGE_T`), ``rank`` (1 for the
        feasible design of largest Omega, 2 for the next...; NaN for infeasible designs,
        which are never ranked) and ``note`` (why a design is infeasible).
    """
    from hallnb.face.interactive import progress as tqdm

    axes = []
    for name, v in (("h_mm", h_mm), ("d_mm", d_mm), ("theta_deg", theta_deg)):
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            if v < 1:
                raise InputError(f"grid_search: expected {name} >= 1 values, got {v}")
            lo, hi = TABLE1_RANGES[name]
            axes.append(np.linspace(lo, hi, int(v)) if v > 1 else np.array([(lo + hi) / 2]))
        else:
            arr = np.atleast_1d(np.asarray(v, dtype=float))
            if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
                raise InputError(f"grid_search: expected {name} as finite values, got {v!r}")
            axes.append(arr)
    if batch < 1:
        raise InputError(f"grid_search: expected batch >= 1, got {batch}")
    designs = [tuple(float(x) for x in t) for t in itertools.product(*axes)]
    tasks = [
        (designs[i : i + batch], interp, int(n_per_axis), dict(layout_kw or {}))
        for i in range(0, len(designs), batch)
    ]
    from hallnb.face.cluster import is_client

    own = executor is None
    ex = cf.ProcessPoolExecutor() if own else executor
    if is_client(ex):
        ex = ex.get_executor(pure=False)
    rows: list[dict] = []
    try:
        futures = [ex.submit(_evaluate_designs, t) for t in tasks]
        with tqdm(total=len(designs), desc="grid search", disable=not progress) as bar:
            for fut in cf.as_completed(futures):
                res = fut.result()
                rows.extend(res)
                bar.update(len(res))
    finally:
        if own:
            ex.shutdown()
    df = pd.DataFrame(rows).sort_values(["h_mm", "d_mm", "theta_deg"]).reset_index(drop=True)
    df["feasible"] = df["feasible"].astype(bool)
    om = df["omega_uT_per_rad_m"].where(df["feasible"])
    df.insert(len(df.columns) - 1, "rank", om.rank(ascending=False, method="min"))
    return df


def best_feasible(grid: pd.DataFrame) -> pd.Series | None:
    """The feasible design of largest Omega in a :func:`grid_search` table (``None`` if no
    design is feasible)."""
    ok = grid[grid["feasible"]]
    return None if ok.empty else ok.loc[ok["omega_uT_per_rad_m"].idxmax()]


# --------------------------------------------------------------------------- studies


def omega_vs_tilt(
    h_mm: float,
    d_mm: float,
    theta_deg: Sequence[float],
    interp: Interpretation = INTERPRETATIONS[0],
    n_per_axis: int = 11,
) -> pd.DataFrame:
    """Omega (microtesla per rad/m) against the tilt at fixed h and d (Fig. 3f style)."""
    q = strain_grid(n_per_axis)
    rows = []
    for t in theta_deg:
        try:
            w = omega_of_layout(interp.layout(h_mm, d_mm, float(t)), q) * 1e6
        except InputError:
            w = np.nan
        rows.append({"theta_deg": float(t), "omega_uT_per_rad_m": w})
    return pd.DataFrame(rows)


def interpretation_study(n_per_axis: int = 11) -> pd.DataFrame:
    """Spearman agreement with Table II and the chosen row's Omega, per interpretation."""
    rows = []
    for it in INTERPRETATIONS:
        df, rho = table2(it, n_per_axis)
        chosen = df.iloc[-1]
        ratio = df["ratio_ours_over_paper"].dropna()
        rows.append(
            {
                "interpretation": it.name,
                "tilt_from": it.tilt_from,
                "tilt_azimuth_deg": it.tilt_azimuth_deg,
                "spearman": rho,
                "median_ratio_ours_over_paper": float(ratio.median()),
                "chosen_omega_uT_per_rad_m": chosen["omega_ours_uT_per_rad_m"],
                "rank_of_chosen": int(df["omega_ours_uT_per_rad_m"].rank(ascending=False).iloc[-1]),
            }
        )
    return pd.DataFrame(rows).set_index("interpretation")


def rig_layout_study(
    h_mm: float = 1.8,
    theta_deg: float = 65.0,
    d_mm: Sequence[float] = (4.8, 5.5, 6.0, 6.5, 7.0),
    n_per_axis: int = 11,
    interp: Interpretation = INTERPRETATIONS[0],
) -> pd.DataFrame:
    """Field range against the gap at the paper's h and theta: nominal and worst-case
    (fabrication corners) peak component (mT), mean field change (mT) and Omega."""
    q = strain_grid(n_per_axis)
    rows = []
    for d in d_mm:
        lay = interp.layout(h_mm, d, theta_deg)
        fr = field_range(lay, q)
        rows.append(
            {
                "d_mm": float(d),
                "peak_component_mT": fr["peak_component_T"] * 1e3,
                "worst_case_peak_mT": worst_case_peak_field(lay, n_per_axis) * 1e3,
                "peak_norm_mT": fr["peak_norm_T"] * 1e3,
                "mean_change_mT": fr["mean_change_T"] * 1e3,
                "omega_uT_per_rad_m": omega(field_at_sensor(lay, q), q) * 1e6,
                "clearance_mm": lay.clearance() * 1e3,
            }
        )
    return pd.DataFrame(rows).set_index("d_mm")


def sampling_study(
    layout: Layout, n_per_axis: Sequence[int] = (5, 7, 9, 11), seed: int = 0
) -> pd.DataFrame:
    """Omega (microtesla per rad/m) against the number of strain samples, on a regular
    grid and on as many uniform random samples (``numpy.random.default_rng(seed)``).

    The paper does not say how it sampled the strain cube; Omega depends on it.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for k in n_per_axis:
        qg = strain_grid(k)
        qr = rng.uniform(*TABLE1_RANGES["strain"], size=qg.shape)
        rows.append(
            {
                "n_per_axis": int(k),
                "n_samples": len(qg),
                "omega_grid": omega_of_layout(layout, qg) * 1e6,
                "omega_random": omega_of_layout(layout, qr) * 1e6,
            }
        )
    return pd.DataFrame(rows).set_index("n_per_axis")


# --------------------------------------------------------------------------- figures


def _cylinder_outline(layout: Layout, n: int = 60) -> np.ndarray:
    """Points ``(2, n, 3)`` on the two rims of the magnet at rest, sensor frame (m)."""
    from hallnb.physics.magnetics import magnet_rotation

    R = magnet_rotation(layout)
    t = np.linspace(0, 2 * np.pi, n)
    r = layout.magnet_diameter / 2
    rims = []
    for z in (-layout.magnet_height / 2, layout.magnet_height / 2):
        local = np.stack([r * np.cos(t), r * np.sin(t), np.full_like(t, z)], -1)
        rims.append(local @ R.T + [layout.d, layout.h, 0.0])
    return np.array(rims)


def plot_layout(layout: Layout, ax=None):
    """Drawing of the layout at rest: side view (x-y) and end view (z-y), in mm."""
    import matplotlib.pyplot as plt

    from hallnb.physics.magnetics import magnet_rotation

    if ax is None:
        _, ax = plt.subplots(1, 2, figsize=(9, 4))
    rims = _cylinder_outline(layout) * 1e3
    axis = magnet_rotation(layout)[:, 2]
    c = np.array([layout.d, layout.h, 0.0]) * 1e3
    for a, (i, j), title in zip(ax, ((0, 1), (2, 1)), ("side view", "end view")):
        for rim in rims:
            a.plot(rim[:, i], rim[:, j], color="tab:red")
        for k in range(0, rims.shape[1], 10):
            a.plot(rims[:, k, i], rims[:, k, j], color="tab:red", lw=0.5)
        a.add_patch(plt.Rectangle((-1.5, -0.5), 3, 1, color="k", alpha=0.6))
        a.annotate(
            "",
            c[[i, j]] + 2 * axis[[i, j]],
            c[[i, j]],
            arrowprops=dict(arrowstyle="->", color="tab:blue"),
        )
        a.axhline(0, color="0.6", lw=0.8, ls="--")
        a.set_aspect("equal")
        a.set_title(title)
        a.set_xlabel(["x (rod axis), mm", "y, mm", "z, mm"][i])
        a.set_ylabel("y (offset), mm")
    ax[0].annotate(
        "", (layout.d * 1e3, -1.0), (0.0, -1.0), arrowprops=dict(arrowstyle="<->", color="0.3")
    )
    ax[0].text(layout.d * 500, -1.4, f"d = {layout.d * 1e3:g} mm", ha="center", va="top")
    ax[0].text(layout.d * 1e3 + 0.2, 0.3, f"h = {layout.h * 1e3:g} mm", color="tab:red")
    ax[0].set_ylim(min(-2.5, layout.h * 1e3 - 4.5), layout.h * 1e3 + 4.5)
    ax[0].figure.suptitle(
        f"sensor (black) and magnet (red), tilt {np.rad2deg(layout.theta):g} deg "
        f"from the {layout.tilt_from}, azimuth {np.rad2deg(layout.tilt_azimuth):g} deg"
    )
    return ax[0].figure


def plot_field_vs_strain(layout: Layout, n: int = 121, strain_range=TABLE1_RANGES["strain"]):
    """Field components (mT) against each strain axis, the other two at zero, with the
    sensor's range; the title names the layout."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True, layout="constrained")
    s = np.linspace(*strain_range, n)
    names = ("torsion k1", "bending y k2", "bending z k3")
    lim = ANALOG_RANGE_T * 1e3
    for i, a in enumerate(ax):
        q = np.zeros((n, 3))
        q[:, i] = s
        B = field_at_sensor(layout, q) * 1e3
        for c, lab in enumerate("xyz"):
            a.plot(s, B[:, c], label=f"B{lab}")
        for sign in (1, -1):
            a.axhline(sign * lim, color="r", ls="--", lw=0.8,
                      label=f"sensor range +-{lim:g} mT" if sign > 0 else None)  # fmt: skip
        a.set_xlabel(f"{names[i]} (rad/m)")
        a.grid(alpha=0.3)
    ax[0].set_ylabel("field at the sensor (mT)")
    ax[0].legend(fontsize=8, loc="center left")
    fig.suptitle(
        f"layout h = {layout.h * 1e3:.2g} mm, d = {layout.d * 1e3:.2g} mm, "
        f"theta = {np.rad2deg(layout.theta):.0f} deg: field against each strain alone",
        fontsize=10,
    )
    return fig


def plot_omega_slices(df: pd.DataFrame, n_panels: int = 4):
    """Omega over (h, d) at a few tilts, from a :func:`grid_search` table.

    The panels share one logarithmic colour scale from the 2nd to the 98th percentile of
    Omega (one extreme cell would otherwise leave the other panels uniformly dark), and
    a cross marks each infeasible design (``feasible`` column, when present).
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    thetas = np.unique(df["theta_deg"])
    pick = thetas[np.linspace(0, len(thetas) - 1, min(n_panels, len(thetas))).round().astype(int)]
    fig, ax = plt.subplots(
        1,
        len(pick),
        figsize=(2.9 * len(pick) + 1.2, 3.3),
        squeeze=False,
        sharey=True,
        layout="constrained",
    )
    om = df["omega_uT_per_rad_m"].to_numpy(dtype=float)
    pos = om[np.isfinite(om) & (om > 0)]
    lo, hi = np.percentile(pos, [2, 98]) if pos.size else (1e-3, 1.0)
    norm = LogNorm(vmin=lo, vmax=max(hi, lo * 1.01), clip=True)
    im = None
    for a, t in zip(ax[0], pick):
        sub = df[df.theta_deg == t]
        grid = sub.pivot(index="h_mm", columns="d_mm", values="omega_uT_per_rad_m")
        im = a.pcolormesh(grid.columns, grid.index, grid.values, norm=norm, shading="nearest")
        if "feasible" in sub:
            bad = sub[~sub["feasible"].astype(bool)]
            a.scatter(bad.d_mm, bad.h_mm, marker="x", color="w", s=18, lw=1)
        a.set_title(f"theta = {t:g} deg", fontsize=10)
        a.set_xlabel("d (mm)")
    ax[0, 0].set_ylabel("h (mm)")
    fig.colorbar(im, ax=ax[0].tolist(), label="Omega (uT per rad/m), log scale")
    if "feasible" in df:
        fig.suptitle(
            "x: infeasible (field beyond the sensor's range)", fontsize=9, x=0.01, ha="left"
        )
    return fig


def _strain_state_data(layout: Layout, q: np.ndarray, length: float):
    """Rod points (40, 3) mm, the equal-scale axis limits and the field (3,) mT."""
    from hallnb.kernels.lie import exp_se3
    from hallnb.kernels.rod import screw_strain

    X = np.linspace(0, length, 40)
    p = exp_se3(screw_strain(q)[None] * X[:, None])[:, :3, 3] * 1e3
    span = max(float(np.ptp(p, axis=0).max()), 1.0)
    mid = (p.max(axis=0) + p.min(axis=0)) / 2
    limits = [(m - span / 2, m + span / 2) for m in mid]
    return p, limits, field_at_sensor(layout, q) * 1e3


def _strain_state_title(q: np.ndarray) -> str:
    return f"rod, q = ({q[0]:.0f}, {q[1]:.0f}, {q[2]:.0f}) rad/m\n(torsion, bend y, bend z)"


def plot_strain_state(layout: Layout, q: np.ndarray, length: float = 50e-3, ax=None):
    """The rod (PCAS, constant strain) and the field at its sensor for one strain.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    q : array_like, shape (3,)
        Torsion, bending y and bending z (rad/m).
    length : float
        Rod length (m).
    ax : pair of Axes, optional
        A 3D axes for the rod and an axes for the field; default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
        Redraw it for another strain with :func:`update_strain_state`.
    """
    import matplotlib.pyplot as plt

    q = np.asarray(q, dtype=float)
    if ax is None:
        fig = plt.figure(figsize=(10, 4.2))
        gs = fig.add_gridspec(1, 2, width_ratios=(1.25, 1), wspace=0.3)
        ax = (fig.add_subplot(gs[0], projection="3d"), fig.add_subplot(gs[1]))
    p, limits, B = _strain_state_data(layout, q, length)
    ax[0].plot(p[:, 0], p[:, 1], p[:, 2], lw=3, gid="strain-state-rod")
    ax[0].scatter(*p[0], color="k", s=20, label="clamped base")
    for set_lim, lim in zip((ax[0].set_xlim, ax[0].set_ylim, ax[0].set_zlim), limits):
        set_lim(*lim)  # equal scale on the three axes
    ax[0].set_xlabel("x (mm)", labelpad=2)
    ax[0].set_ylabel("y (mm)", labelpad=2)
    ax[0].set_zlabel("z (mm)", labelpad=2)
    ax[0].tick_params(labelsize=7, pad=0)
    ax[0].set_title(_strain_state_title(q), fontsize=10)
    ax[0].set_gid("strain-state-rod-axes")
    bars = ax[1].bar(["Bx", "By", "Bz"], B, color=["tab:blue", "tab:orange", "tab:green"])
    for i, bar in enumerate(bars):
        bar.set_gid(f"strain-state-B{i}")
    lim = ANALOG_RANGE_T * 1e3
    ax[1].axhline(lim, color="r", ls="--", lw=0.8, label=f"sensor range +-{lim:g} mT")
    ax[1].axhline(-lim, color="r", ls="--", lw=0.8)
    ax[1].set_ylim(-1.2 * lim, 1.2 * lim)
    ax[1].set_ylabel("field (mT)")
    ax[1].set_title("field at the sensor", fontsize=10)
    ax[1].legend(loc="lower left", fontsize=8)
    ax[1].grid(axis="y", alpha=0.3)
    return ax[0].figure


def _by_gid(fig, gid: str):
    found = fig.findobj(lambda a: a.get_gid() == gid)
    if not found:
        raise InputError(f"fig: expected a figure of plot_strain_state, found no {gid!r}")
    return found[0]


def update_strain_state(fig, layout: Layout, q: np.ndarray, length: float = 50e-3):
    """Redraw a figure of :func:`plot_strain_state` in place for the strain ``q``.

    One field evaluation and the rod's 40 points; the artists are moved, not rebuilt
    (for a live canvas: :func:`hallnb.face.interactive.slider_or_static` with ``update``).
    Returns the figure.
    """
    q = np.asarray(q, dtype=float)
    p, limits, B = _strain_state_data(layout, q, length)
    rod = _by_gid(fig, "strain-state-rod")
    rod.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
    ax = _by_gid(fig, "strain-state-rod-axes")
    for set_lim, lim in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), limits):
        set_lim(*lim)
    ax.set_title(_strain_state_title(q), fontsize=10)
    for i in range(3):
        _by_gid(fig, f"strain-state-B{i}").set_height(B[i])
    return fig
