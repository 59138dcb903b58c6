"""Fast twins of :class:`hallnb.kernels.rod.Rod`: PCAS kinematics, eq. (2) and (4), for
many frames at once.

:class:`~hallnb.kernels.rod.Rod` is the reference: batch-first, checked, one exponential
per segment and point. The two classes here compute the same positions, restructured for
the two hot paths of the pipeline, and are tested against it
(tests/kernels/test_kernels_equivalence.py):

- :class:`MarkerKinematics`: the marker positions ``p_i(q)`` of eq. (7) and their Jacobian
  in closed form, every frame along the last axis ("lanes last"); the twin of
  :meth:`Rod.points <hallnb.kernels.rod.Rod.points>` and
  :meth:`Rod.points_jacobian <hallnb.kernels.rod.Rod.points_jacobian>`, used by the marker
  fit (:mod:`hallnb.data.markerfit`) and the smoother (:mod:`hallnb.data.smoother`);
- :class:`FrameKinematics`: the positions of fixed points (a backbone, the markers), one
  frame on Python floats or a batch; the twin of :meth:`Rod.points
  <hallnb.kernels.rod.Rod.points>`, used by the live estimator (:mod:`hallnb.shape.live`).

The coefficients of the exponential and their series near zero are those of
:mod:`hallnb.kernels.lie` (:data:`~hallnb.kernels.lie.SERIES_ANGLE`);
:class:`FrameKinematics` writes them in half-angle forms that need no series.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise
from math import cos, sin, sqrt
from typing import cast

import numpy as np

from hallnb.kernels.checks import point_offsets
from hallnb.kernels.lie import _hat_so3, _rodrigues_coefficients
from hallnb.kernels.manipulator import MarkerLayout
from hallnb.kernels.rod import Rod

# =============================================================================== lanes last
# MarkerKinematics works "lanes last": every array holds one frame (or lane) per element of
# its last axis, so that each numpy call runs over thousands of frames with contiguous
# inner loops, and the small dimensions (3, 3 x 3, 3N) are spelled out in front.


def _mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Lanes last ``(..., 3, 3, K) @ (..., 3, 3, K)``."""
    return np.einsum("...ikK,...kjK->...ijK", A, B)


def _cross_rows(d: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Lanes last ``d^ @ W`` for ``d (P, 3, K)`` and ``W (P, 3, 3, K)``."""
    return d[:, [1, 2, 0], None] * W[:, [2, 0, 1]] - d[:, [2, 0, 1], None] * W[:, [1, 2, 0]]


def _hat_lanes(v: np.ndarray) -> np.ndarray:
    """Lanes last ``v^`` ``(S, 3, 3, K)`` of vectors ``v (S, 3, K)``."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    o = np.zeros_like(x)
    return np.stack([np.stack(row, axis=1) for row in ((o, -z, y), (z, o, -x), (-y, x, o))], 1)


def _stretch(phi: np.ndarray, ell: np.ndarray, jac: bool) -> tuple[np.ndarray, ...]:
    """Constant-strain stretches, lanes last: ``phi = ell q`` ``(S, 3, K)`` (rotation vector)
    over arc lengths ``ell (S,)``.

    eq. (2) gives ``R = exp(phi^)`` and the end position ``r = ell V(phi) e_x``,
    ``V = I + a phi^ + b phi^2``. Returned: ``R (S, 3, 3, K)``, ``r (S, 3, K)`` and, with
    ``jac``, ``Jr`` (right Jacobian of SO(3), ``d exp(phi^) y = -R y^ Jr dphi``) and
    ``D = dr/dq = ell^2 dV(phi)e_x/dphi``.
    """
    p0, p1, p2 = phi[:, 0], phi[:, 1], phi[:, 2]
    t2 = p0 * p0 + p1 * p1 + p2 * p2
    sinc, a, b, *derivatives = _rodrigues_coefficients(t2, derivatives=jac)
    e = ell[:, None]
    # R = cos t I + a phi phi^T + sinc phi^  (one full-size product, the rest per entry)
    R = (a[:, None] * phi)[:, :, None] * phi[:, None, :]
    R += _hat_lanes(sinc[:, None] * phi)
    R[:, [0, 1, 2], [0, 1, 2]] += (1.0 - a * t2)[:, None]
    # V e_x = e_x + a (phi x e_x) + b (phi phi_1 - e_x t^2), r = ell V e_x
    bp0 = b * p0
    r = np.empty_like(phi)
    r[:, 0] = (1.0 + bp0 * p0 - b * t2) * e
    r[:, 1] = (a * p2 + bp0 * p1) * e
    r[:, 2] = (bp0 * p2 - a * p1) * e
    if not jac:
        return R, r
    # Jr = (1 - b t^2) I + b phi phi^T - a phi^
    Jr = (b[:, None] * phi)[:, :, None] * phi[:, None, :]
    Jr -= _hat_lanes(a[:, None] * phi)
    Jr[:, [0, 1, 2], [0, 1, 2]] += (1.0 - b * t2)[:, None]
    # dVe/dphi = (da pxe + db ppe) phi^T + b d(phi phi_1 - e_x t^2)/dphi - a e_x^, times ell^2
    da, db = derivatives
    e2 = e * e
    da2, db2, b2, a2 = da * e2, db * e2, b * e2, a * e2
    v = np.empty_like(phi)
    v[:, 0] = db2 * (p0 * p0 - t2)
    v[:, 1] = da2 * p2 + db2 * p0 * p1
    v[:, 2] = db2 * p0 * p2 - da2 * p1
    D = v[:, :, None] * phi[:, None, :]
    bq = b2 * p0
    bp = b2[:, None] * phi
    D[:, 0, 0] += bq - bp[:, 0]
    D[:, 1, 1] += bq
    D[:, 2, 2] += bq
    D[:, 1, 0] += bp[:, 1]
    D[:, 2, 0] += bp[:, 2]
    D[:, 0, 1] -= 2.0 * bp[:, 1]
    D[:, 0, 2] -= 2.0 * bp[:, 2]
    D[:, 1, 2] += a2
    D[:, 2, 1] -= a2
    return R, r, Jr, D


class MarkerKinematics:
    """Marker positions ``p_i(q) = g_s(s_i) p_i,l`` of eq. (7) and their Jacobian.

    The fast twin of :meth:`Rod.points <hallnb.kernels.rod.Rod.points>` and
    :meth:`Rod.points_jacobian <hallnb.kernels.rod.Rod.points_jacobian>`, equal to them
    to rounding (tests/kernels/test_kernels_equivalence.py), restructured for the eq. (7) fit over
    a whole take: one rotation, end position and their derivatives per stretch (every
    segment but the last, and each marker's partial stretch of its own segment), by
    eq. (2) in SO(3) form (``R = exp(X q^)``, ``r = X V(X q) e_x``), composed along the
    rod by eq. (4), all frames along the last axis (:meth:`eval`). No input checks on
    ``q``: the caller checks it once.

    Parameters
    ----------
    rod : Rod
        The rod (segment lengths in m).
    layout : MarkerLayout
        The markers: arc lengths ``s_i`` (m) and offsets ``p_i,l`` (m) in their
        cross-sections.
    """

    def __init__(self, rod: Rod, layout: MarkerLayout) -> None:
        self.rod = rod
        self.N = N = rod.n_segments
        self.M = M = len(layout)
        idx, X = rod.segment_of(layout.s_array)
        self.idx, self.X = idx, X
        self.p_local = layout.p_array
        self.L = np.asarray(rod.lengths, dtype=float)
        # distinct stretches (segment, arc length): full segments 0..N-2, marker partials
        keys = [(j, float(self.L[j])) for j in range(N - 1)]
        keys += [(int(i), float(x)) for i, x in zip(idx, X)]
        uniq = sorted(set(keys))
        pos = {k: n for n, k in enumerate(uniq)}
        self.st_seg = np.array([k[0] for k in uniq], dtype=np.int64)
        self.st_ell = np.array([k[1] for k in uniq])
        self.st_full = np.array([pos[k] for k in keys[: N - 1]], dtype=np.int64)
        self.st_mark = np.array([pos[k] for k in keys[N - 1 :]], dtype=np.int64)
        self.pl_hat = _hat_so3(self.p_local)  # (M, 3, 3)
        pairs = [(m, j) for m in range(M) for j in range(int(idx[m]))]
        self.pair_m = np.array([m for m, _ in pairs], dtype=np.int64)
        self.pair_j = np.array([j for _, j in pairs], dtype=np.int64)
        self.flat_own = np.arange(M) * N + idx
        self.flat_pair = self.pair_m * N + self.pair_j
        self.beyond = [np.flatnonzero(idx >= j) for j in range(N)]  # markers moved by q_j

    def eval(self, qt: np.ndarray, jac: bool = True) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Marker positions and their Jacobian, lanes last.

        Block ``(m, j)`` of the Jacobian for a marker beyond segment ``j``:
        ``R_j D_j - L_j (p_m - o_j+1)^ R_j+1 Jr_j``, with ``R_j, o_j`` the frame at the
        start of segment ``j`` (eq. (4)) and ``D_j = dr_j/dq_j``; for the marker's own
        segment ``R_i (D_m - X_m R_m p_m,l^ Jr_m)`` with the partial stretch ``X_m``. Zero
        for segments beyond the marker.

        Parameters
        ----------
        qt : (N, 3, K) array
            Strains (rad/m) of ``K`` frames, frames along the last axis.
        jac : bool
            Also return the Jacobian.

        Returns
        -------
        p : (M, 3, K) array
            Marker positions in the rod's base frame (m).
        J : (M, N, 3, 3, K) array
            With ``jac``: block ``[m, j]`` is ``dp_m / dq_j`` (m per rad/m).
        """
        N, M, K = self.N, self.M, qt.shape[-1]
        phi = qt[self.st_seg] * self.st_ell[:, None, None]
        st = _stretch(phi, self.st_ell, jac)
        R, r = st[0], st[1]
        Rs = np.empty((N, 3, 3, K))  # frame at the start of each segment, eq. (4)
        os = np.empty((N, 3, K))
        Rs[0] = 0.0
        Rs[0, [0, 1, 2], [0, 1, 2]] = 1.0
        os[0] = 0.0
        if N > 1:
            Rs[1], os[1] = R[self.st_full[0]], r[self.st_full[0]]
        for j in range(1, N - 1):
            f = self.st_full[j]
            Rs[j + 1] = _mm(Rs[j : j + 1], R[f : f + 1])[0]
            os[j + 1] = os[j] + np.einsum("abK,bK->aK", Rs[j], r[f])
        sm = self.st_mark
        Rm = R[sm]
        u = r[sm] + np.einsum("mabK,mb->maK", Rm, self.p_local)  # in the segment's frame
        Ri = Rs[self.idx]
        p = os[self.idx] + np.einsum("mabK,mbK->maK", Ri, u)
        if not jac:
            return p
        Jr, D = st[2], st[3]
        blocks = np.empty((M + self.pair_m.size, 3, 3, K))
        # own segment: R_i (D_m - X_m (R_m p_l^) Jr_m)
        RmH = np.einsum("mabK,mbc->macK", Rm, self.pl_hat)
        loc = D[sm] - self.X[:, None, None, None] * _mm(RmH, Jr[sm])
        blocks[:M] = _mm(Ri, loc)
        if self.pair_m.size:
            pj, pm = self.pair_j, self.pair_m
            # per segment j < N-1: A_j = R_j D_j and W_j = R_j+1 Jr_j
            fu = self.st_full
            AW = _mm(np.concatenate([Rs[:-1], Rs[1:]]), np.concatenate([D[fu], Jr[fu]]))
            d = p[pm] - os[pj + 1]
            blocks[M:] = AW[pj] - self.L[pj][:, None, None, None] * _cross_rows(d, AW[N - 1 + pj])
        J = np.zeros((M * N, 3, 3, K))
        J[self.flat_own] = blocks[:M]
        J[self.flat_pair] = blocks[M:]
        return p, J.reshape(M, N, 3, 3, K)

    def points(self, q: np.ndarray) -> np.ndarray:
        """Marker positions, frames first: :meth:`Rod.points
        <hallnb.kernels.rod.Rod.points>` at the layout's markers.

        Parameters
        ----------
        q : (K, N, 3) array
            Strains (rad/m) of ``K`` frames.

        Returns
        -------
        (K, M, 3) array
            Marker positions in the rod's base frame (m).
        """
        qt = np.ascontiguousarray(np.moveaxis(np.asarray(q, dtype=float), 0, -1))
        p = cast(np.ndarray, self.eval(qt, jac=False))  # (no Jacobian: the array alone)
        return np.moveaxis(p, -1, 0)

    def points_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Marker positions and their Jacobian, frames first: :meth:`Rod.points
        <hallnb.kernels.rod.Rod.points>` and :meth:`Rod.points_jacobian
        <hallnb.kernels.rod.Rod.points_jacobian>` at the layout's markers.

        Parameters
        ----------
        q : (K, N, 3) array
            Strains (rad/m) of ``K`` frames.

        Returns
        -------
        p : (K, M, 3) array
            Marker positions in the rod's base frame (m).
        J : (K, M, 3, 3N) array
            ``dp / dq`` (m per rad/m), column ``3 j + c`` for component ``c`` of segment
            ``j``.
        """
        qt = np.ascontiguousarray(np.moveaxis(np.asarray(q, dtype=float), 0, -1))
        p, J = self.eval(qt)
        K = qt.shape[-1]
        Jk = np.moveaxis(J, -1, 0).transpose(0, 1, 3, 2, 4).reshape(K, self.M, 3, 3 * self.N)
        return np.moveaxis(p, -1, 0), Jk


# =============================================================================== one frame
#: Added to angles so that ``sin(h) / h`` needs no branch at zero.
_TINY = 1e-300


def _segment_chain(q: Sequence[tuple], lengths: Sequence[float], sin, cos, sqrt) -> list[tuple]:
    """Base frame of every PCAS segment, eq. (2) and (4), component by component.

    ``q[i]`` is ``(k1, k2, k3)`` of segment ``i`` as floats (one frame) or as equal-shape
    arrays (a batch, frames last); ``sin``, ``cos``, ``sqrt`` come from :mod:`math` or
    numpy to match. Returns per segment ``(k, u, Rb, m1, m2, pb)``: ``|q|``, ``q / |q|``,
    the base rotation (9 components, row-major), ``Rb (q x e1)``, ``Rb (u u1 - e1)`` and
    the base origin. The rotation's first column ``Rb e1`` is ``Rb[0], Rb[3], Rb[6]``.

    Written out so that one frame costs no numpy calls and a batch costs a fixed number
    of operations on contiguous arrays, whatever its size.
    """
    tiny = _TINY
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    out = []
    last = len(q) - 1
    for i, (a, b, c) in enumerate(q):
        k = sqrt(a * a + b * b + c * c)
        inv = 1.0 / (k + tiny)
        ux, uy, uz = a * inv, b * inv, c * inv
        m1 = (r01 * c - r02 * b, r11 * c - r12 * b, r21 * c - r22 * b)  # Rb (q x e1)
        v0, v1, v2 = ux * ux - 1.0, uy * ux, uz * ux  # u (u . e1) - e1
        m2 = (
            r00 * v0 + r01 * v1 + r02 * v2,
            r10 * v0 + r11 * v1 + r12 * v2,
            r20 * v0 + r21 * v1 + r22 * v2,
        )
        out.append(
            (k, (ux, uy, uz), (r00, r01, r02, r10, r11, r12, r20, r21, r22), m1, m2, (px, py, pz))
        )
        if i == last:
            break
        Li = lengths[i]
        t = k * Li + tiny
        h = 0.5 * t
        sh = sin(h) / h
        ch = cos(h)
        cA = 0.5 * Li * Li * sh * sh  # (1 - cos t) / k^2
        cB = Li * (1.0 - sh * ch)  # L (1 - sin t / t)
        px = px + Li * r00 + cA * m1[0] + cB * m2[0]
        py = py + Li * r10 + cA * m1[1] + cB * m2[1]
        pz = pz + Li * r20 + cA * m1[2] + cB * m2[2]
        # R_seg = I + sin t [u]x + (1 - cos t) [u]x^2, [u]x^2 = u u^T - |u|^2 I
        st = 2.0 * t * 0.5 * sh * ch  # sin t = 2 sin(t/2) cos(t/2)
        oc = 0.5 * t * t * sh * sh  # 1 - cos t = 2 sin^2(t/2)
        uu = ux * ux + uy * uy + uz * uz
        s00 = 1.0 + oc * (ux * ux - uu)
        s11 = 1.0 + oc * (uy * uy - uu)
        s22 = 1.0 + oc * (uz * uz - uu)
        oxy, oxz, oyz = oc * ux * uy, oc * ux * uz, oc * uy * uz
        sx, sy, sz = st * ux, st * uy, st * uz
        s01, s10 = oxy - sz, oxy + sz
        s02, s20 = oxz + sy, oxz - sy
        s12, s21 = oyz - sx, oyz + sx
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
            r00 * s00 + r01 * s10 + r02 * s20,
            r00 * s01 + r01 * s11 + r02 * s21,
            r00 * s02 + r01 * s12 + r02 * s22,
            r10 * s00 + r11 * s10 + r12 * s20,
            r10 * s01 + r11 * s11 + r12 * s21,
            r10 * s02 + r11 * s12 + r12 * s22,
            r20 * s00 + r21 * s10 + r22 * s20,
            r20 * s01 + r21 * s11 + r22 * s21,
            r20 * s02 + r21 * s12 + r22 * s22,
        )
    return out


def _turned_offsets(chain: list[tuple], offsets: list[tuple], sin, cos) -> list[tuple]:
    """``Rb R(X) p`` of each offset point ``(segment, X, p)``, component by component:
    the turn of its offset ``p`` in its cross-section (Rodrigues, from the segment's
    ``(k, u, Rb)`` of :func:`_segment_chain`), floats or arrays as the chain's."""
    out = []
    for j, x, (p0, p1, p2) in offsets:
        k, (ux, uy, uz), R, *_ = chain[j]
        t = k * x
        st, oc = sin(t), 1.0 - cos(t)
        up = ux * p0 + uy * p1 + uz * p2
        d0 = p0 + st * (uy * p2 - uz * p1) + oc * (ux * up - p0)  # R(X) p
        d1 = p1 + st * (uz * p0 - ux * p2) + oc * (uy * up - p1)
        d2 = p2 + st * (ux * p1 - uy * p0) + oc * (uz * up - p2)
        out.append(
            (
                R[0] * d0 + R[1] * d1 + R[2] * d2,
                R[3] * d0 + R[4] * d1 + R[5] * d2,
                R[6] * d0 + R[7] * d1 + R[8] * d2,
            )
        )
    return out


class FrameKinematics:
    """Positions of fixed points of a PCAS rod, specialised for speed: eq. (2), (4).

    The fast twin of :meth:`Rod.points <hallnb.kernels.rod.Rod.points>` for the live
    estimator (:class:`hallnb.shape.live.LiveEstimator`), equal to it to rounding
    (tests/kernels/test_kernels_equivalence.py). The points (arc lengths ``s``, offsets
    ``p_local`` in their cross-sections) are fixed at construction; :meth:`positions` (a
    batch) and :meth:`positions_frame` (one frame) then map strains to positions with the
    exponential of the PCAS twist ``X [q; 1, 0, 0]`` written out. With ``k = |q|``,
    ``u = q / k``, ``t = X k``, ``sinc x = sin x / x``:

    - ``R(X) = I + sin t [u]x + (1 - cos t) [u]x^2`` (Rodrigues),
    - ``r(X) = X e1 + (X^2 / 2) sinc^2(t / 2) (q x e1) + X (1 - sinc t) (u (u . e1) - e1)``,

    forms without cancellation as ``t -> 0``, so no series branch is needed; chained
    over segments by eq. (4) (:func:`_segment_chain`). A point on segment ``i`` is then
    ``pb_i + X Rb_i e1 + c1 Rb_i (q x e1) + c2 Rb_i (u u1 - e1)``. No input checks on
    ``q``: callers check once (:class:`~hallnb.shape.live.LiveEstimator`).

    Parameters
    ----------
    rod : Rod
        The rod (segment lengths in m).
    s : (P,) array
        Arc lengths of the points' cross-sections from the base (m), in ``[0, L]``.
    p_local : (P, 3) array, optional
        Position of each point in its cross-section's frame (m), ``p_i,l`` of eq. (7);
        None: on the centreline (a backbone).
    """

    def __init__(self, rod: Rod, s: object, p_local: object | None = None) -> None:
        idx, X = rod.segment_of(s)
        self._idx, self._X = idx, X
        self._Lt = tuple(float(v) for v in rod.lengths)
        self._N = N = rod.n_segments
        # the batch path works on the points sorted by segment, so each is a slice
        perm = np.argsort(idx, kind="stable")
        self._inv = np.argsort(perm) if np.any(np.diff(perm) != 1) else None
        bounds = np.searchsorted(idx[perm], np.arange(N + 1))
        self._seg = [slice(int(a), int(b)) for a, b in pairwise(bounds)]
        self._Xs = X[perm]
        self._ap: list[tuple[float, float] | None] = []
        for sl in self._seg:  # arithmetic runs (a backbone): (X_0, dX), else None
            Xs = self._Xs[sl]
            dX = (Xs[-1] - Xs[0]) / (Xs.size - 1) if Xs.size > 2 else 0.0
            even = Xs.size > 2 and dX > 0 and np.allclose(np.diff(Xs), dX, rtol=1e-9, atol=0)
            self._ap.append((float(Xs[0]), float(dX)) if even else None)
        self._X2hs = 0.5 * self._Xs**2
        # offset points (markers): their indices, and (segment, X, p_local) of each
        self._off = np.zeros(0, dtype=np.intp)
        p = np.zeros((0, 3))
        if p_local is not None:
            p = point_offsets(p_local, idx.size)
            self._off = np.flatnonzero(np.any(p != 0.0, axis=1))
            p = p[self._off]
        self._off_sorted = np.argsort(perm)[self._off]  # their positions in the batch path
        self._offsets = [
            (int(idx[m]), float(X[m]), tuple(float(v) for v in pm)) for m, pm in zip(self._off, p)
        ]
        # one-frame path: the fixed part of G (coefficient X and the origin one-hot)
        self._Xh = 0.5 * X
        self._X2h = 0.5 * X * X
        self._G = np.zeros((idx.size, 4 * N))
        self._g_rows = np.arange(idx.size)
        self._G[self._g_rows, 3 * idx] = X
        self._G[self._g_rows, 3 * N + idx] = 1.0
        self._g_c1 = 3 * idx + 1
        self._g_c2 = 3 * idx + 2

    @property
    def n_points(self) -> int:
        """Number of points ``P``."""
        return self._idx.size

    # ------------------------------------------------------------------ a batch
    def positions(self, q: np.ndarray) -> np.ndarray:
        """Point positions for a batch of frames.

        Frames are put last internally, so every operation runs over contiguous arrays
        of all frames at once.

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).

        Returns
        -------
        (..., P, 3) array
            Point positions in the rod's base frame (m).
        """
        q = np.asarray(q, dtype=float)
        lead = q.shape[:-2]
        qT = q.reshape(-1, self._N, 3).transpose(1, 2, 0)  # (N, 3, T)
        comps = [tuple(np.ascontiguousarray(qT[i, j]) for j in range(3)) for i in range(self._N)]
        chain = _segment_chain(comps, self._Lt, np.sin, np.cos, np.sqrt)
        T = qT.shape[-1]
        out = np.empty((3, self.n_points, T))
        tmp = np.empty((max(sl.stop - sl.start for sl in self._seg), T))
        for i, (k, _u, Rb, m1, m2, pb) in enumerate(chain):
            sel = self._seg[i]
            n = sel.stop - sel.start
            if n == 0:
                continue
            X = self._Xs[sel][:, None]  # (p, 1)
            # in place: large temporaries cost more than the arithmetic here
            hp = np.multiply(0.5 * k, X)  # (p, T)
            hp += _TINY
            ap = self._ap[i]
            if ap is not None:
                # evenly spaced points: sin and cos by rotation, z_j = z_0 w^j, |w| = 1
                z = np.empty((n, T), dtype=complex)
                np.exp(1j * (0.5 * k * ap[0] + _TINY), out=z[0])
                w = np.exp(1j * (0.5 * k * ap[1]))
                for j in range(1, n):  # over points of the segment, not frames
                    np.multiply(z[j - 1], w, out=z[j])
                c1 = np.divide(z.imag, hp)  # sinc(t/2)
                c2 = np.multiply(z.real, c1, out=hp)
            else:
                c1 = np.sin(hp)
                c1 /= hp  # sinc(t/2)
                c2 = np.cos(hp, out=hp)
                c2 *= c1
            np.subtract(1.0, c2, out=c2)
            c2 *= X  # X (1 - sinc t)
            c1 *= c1
            c1 *= self._X2hs[sel][:, None]  # X^2/2 sinc^2(t/2)
            t_ = tmp[:n]
            m0 = (Rb[0], Rb[3], Rb[6])
            for a in range(3):
                o = out[a, sel]
                np.multiply(X, m0[a], out=o)
                o += pb[a]
                np.multiply(c1, m1[a], out=t_)
                o += t_
                np.multiply(c2, m2[a], out=t_)
                o += t_
        for m, d in zip(self._off_sorted, _turned_offsets(chain, self._offsets, np.sin, np.cos)):
            for a in range(3):  # offset points (markers)
                out[a, m] += d[a]
        if self._inv is not None:
            out = out[:, self._inv]
        return out.transpose(2, 1, 0).reshape(*lead, self.n_points, 3)

    # ------------------------------------------------------------------ one frame
    def positions_frame(self, q: np.ndarray) -> np.ndarray:
        """:meth:`positions` for one frame ``(N, 3) -> (P, 3)``, the hot path.

        The segment chain and the marker offsets run on Python floats (numpy's per-call
        cost dominates arrays this small); it reuses an internal buffer, so use one
        instance per thread; the rod's part of all points is one product
        ``G @ H``: row ``p`` of ``G`` holds the point's coefficients ``(X, c1, c2)`` in
        its segment's block and a 1 in its segment's origin column; ``H`` stacks every
        segment's ``[Rb e1, Rb (q x e1), Rb (u u1 - e1)]^T`` and base origin.

        Parameters
        ----------
        q : (N, 3) array
            Strains of one frame (rad/m).

        Returns
        -------
        (P, 3) array
            Point positions in the rod's base frame (m).
        """
        chain = _segment_chain(q.tolist(), self._Lt, sin, cos, sqrt)
        H = np.array(
            [col for c in chain for col in ((c[2][0], c[2][3], c[2][6]), c[3], c[4])]
            + [c[5] for c in chain]
        )  # (4N, 3)
        hp = np.array([c[0] for c in chain])[self._idx] * self._Xh
        hp += _TINY
        shp = np.sin(hp)
        shp /= hp  # sinc(t/2)
        G = self._G
        G[self._g_rows, self._g_c1] = self._X2h * shp * shp
        G[self._g_rows, self._g_c2] = self._X - self._X * shp * np.cos(hp)
        out = G @ H
        if self._offsets:
            out[self._off] += _turned_offsets(chain, self._offsets, sin, cos)
        return out
