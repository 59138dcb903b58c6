"""Omega of eq. (5): the worst-case sensitivity of a strain-to-field map.

Omega of a layout is the worst-case sensitivity of the strain-to-field map over a set
of strain samples ``xi_i`` (rad/m) and their fields ``B_i`` (T):

.. math:: \\Omega = \\min_{i < j} \\frac{\\|B_i - B_j\\|}{\\|\\xi_i - \\xi_j\\|}   \\qquad (5)

:func:`omega` computes it exactly (the same number as :func:`omega_bruteforce`, which
visits every pair) with a dual-tree branch and bound that runs in about linear time on
smooth maps. Both work on arrays of any field and strain dimension; the layouts, the
strain samples of Table I and the grid search are in :mod:`hallnb.physics.design`.

Pairs of samples with the same strain (``||xi_i - xi_j|| = 0``) have no defined ratio and
are skipped by both functions; if no pair is left, they raise
:class:`~hallnb.errors.InputError`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch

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


def _local_frames(
    B: np.ndarray, xi: np.ndarray, starts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotate centred ``xi`` and ``B`` into the singular frames of their affine fit, for
    each contiguous segment ``[starts[r], starts[r+1])``.

    In these frames ``Y[:, c] ~ s[c] X[:, c]``; rotations keep every distance, so bounds
    computed in them hold for eq. (5). Returns per-point rotated coordinates ``X (n, k)``,
    ``Y (n, m)`` (each point in the frames of its own segment) and the gains
    ``s (segments, min(k, m))``, clipped to a range where ``Y - s X`` loses no precision.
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


class _Boxes(NamedTuple):
    """Per-node bounding intervals of the rotated strain X, field Y and residual E."""

    xlo: np.ndarray
    xhi: np.ndarray
    ylo: np.ndarray
    yhi: np.ndarray
    elo: np.ndarray
    ehi: np.ndarray


def _boxes(X: np.ndarray, Y: np.ndarray, E: np.ndarray, starts: np.ndarray) -> _Boxes:
    """The :class:`_Boxes` of the nodes ``[starts[j], starts[j+1])``."""
    lo, hi = np.minimum.reduceat, np.maximum.reduceat
    return _Boxes(*(f(A, starts[:-1], axis=0) for A in (X, Y, E) for f in (lo, hi)))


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
    depth = _tree_depth(n, leaf_size)
    if depth == 0:
        return omega_bruteforce(B, xi)

    X, Y, s = _local_frames(B, xi, np.array([0, n]))  # the global frame
    s0 = s[0]

    # 2-3. tree orders and the first upper bound from their neighbours
    steps = range(1, min(_N_SEED, n - 1) + 1)
    yperm = _kd_order(Y, depth)
    best = _best_of_neighbours(B[yperm], xi[yperm], steps, (np.inf, 0.0))
    perm = _kd_order(X, depth)
    B, xi, X, Y = B[perm], xi[perm], X[perm], Y[perm]
    best = _best_of_neighbours(B, xi, steps, best)
    if best[1] > 0 and best[0] == 0:
        return 0.0

    frames = _tree_frames(B, xi, X, Y, s0, depth)
    a, b = _refine(frames, n, depth, best)
    return _finish(*_best_of_leaf_pairs(B, xi, a, b, depth, best))


def _tree_depth(n: int, leaf_size: int) -> int:
    """Levels of the implicit KD tree over ``n`` points: the least depth whose leaves hold
    at most ``leaf_size`` points."""
    depth = 0
    while -(-n // 2**depth) > leaf_size:
        depth += 1
    return depth


def _tree_frames(
    B: np.ndarray, xi: np.ndarray, X: np.ndarray, Y: np.ndarray, s0: np.ndarray, depth: int
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """The local frames: the affine fit of each node at levels 0, 4, 8 ... of the tree.

    Returns one ``(level, X, Y, E, s)`` per frame level: rotated strains ``(n, k)`` and
    fields ``(n, m)`` of every point in the frame of its node, the residuals
    ``E = Y[:, :c] - s X[:, :c]`` ``(n, c)`` and the gains ``s (nodes, c)``. Level 0 is
    the global frame ``X, Y, s0`` (the whole set as one segment).
    """
    n = len(B)
    frames = []
    for f in sorted({0, *range(_FRAME_STEP, depth, _FRAME_STEP)}):
        Xf, Yf, sf = (X, Y, s0[None]) if f == 0 else _local_frames(B, xi, _starts(n, f))
        c = sf.shape[1]
        seg = np.repeat(np.arange(len(sf)), np.diff(_starts(n, f)))
        frames.append((f, Xf, Yf, Yf[:, :c] - sf[seg] * Xf[:, :c], sf))
    return frames


def _refine(
    frames: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    n: int,
    depth: int,
    best: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Step 4 of :func:`omega`: refine cell pairs ``(a, b)``, ``a <= b``, level by level.

    A pair is dropped where :func:`_can_prune` proves that it cannot beat the ratio
    ``best = (num, den)``, bounded in the frame of the pair's deepest common ancestor
    among ``frames`` (:func:`_tree_frames`). Returns the surviving leaf pairs, two
    ``(pairs,)`` int arrays of leaf indices.
    """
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
            bx = _boxes(Xf, Yf, Ef, starts)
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
    return a, b


def _best_of_leaf_pairs(
    B: np.ndarray,
    xi: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    depth: int,
    best: tuple[float, float],
) -> tuple[float, float]:
    """Brute force of the surviving leaf pairs ``(a, b)`` of samples in tree order.

    Short leaves are padded by repeating their last point: a padded pair either repeats a
    real pair or pairs a point with itself (zero strain distance, skipped), so the minimum
    is unchanged. A leaf paired with itself visits (i, j) and (j, i): the same ratio twice.
    Returns the updated ``best = (num, den)``.
    """
    n = len(B)
    starts = _starts(n, depth)
    local = np.arange(int(np.diff(starts).max()))
    idx = np.minimum(starts[:-1, None] + local[None, :], starts[1:, None] - 1)
    Z = np.concatenate([B, xi], axis=1)[idx]  # (leaves, width, m + k)
    m = B.shape[1]
    for c0 in range(0, len(a), _PAIR_CHUNK):
        ca, cb = a[c0 : c0 + _PAIR_CHUNK], b[c0 : c0 + _PAIR_CHUNK]
        Dz = Z[ca][:, :, None, :] - Z[cb][:, None, :, :]
        best = _best_of_diffs(Dz[..., :m], Dz[..., m:], best)
    return best
