"""Lanes-last PCAS kinematics: eq. (2) and (4) for many frames at once, frames along the last axis.

The fast twin of :class:`hallnb.kernels.rod.Rod` for the marker fit of eq. (7).
"""

from __future__ import annotations

import numpy as np

from hallnb.kernels.manipulator import MarkerLayout
from hallnb.kernels.rod import Rod

__all__ = [
    "_SERIES_BELOW",
    "_MarkerKinematics",
    "_coefficients",
    "_cross_rows",
    "_hat",
    "_mm",
    "_stretch",
]

_SERIES_BELOW = 0.1  # rad; below it the coefficient functions use their Taylor series


# =============================================================================== kinematics
# The fit works "lanes last": every array holds one frame (or lane) per element of its
# last axis, so that each numpy call runs over thousands of frames with contiguous inner
# loops, and the small dimensions (3, 3 x 3, 3N) are spelled out in front.


def _coefficients(t2: np.ndarray) -> tuple[np.ndarray, ...]:
    """sin t/t, (1-cos t)/t^2, (t-sin t)/t^3 and the derivatives a'/t, b'/t, from t^2."""
    small = t2 < _SERIES_BELOW**2
    ts2 = np.where(small, 1.0, t2)
    t = np.sqrt(ts2)
    s, c = np.sin(t), np.cos(t)
    inv2 = 1.0 / ts2
    inv3 = inv2 / t
    sinc = s / t
    a = (1 - c) * inv2
    b = (t - s) * inv3
    da = (t * s - 2 + 2 * c) * (inv2 * inv2)
    db = (3 * s - 2 * t - t * c) * (inv2 * inv3)
    if np.any(small):  # Taylor series (Horner in t^2) where t < _SERIES_BELOW
        k = np.nonzero(small)
        u = t2[k]
        sinc[k] = 1 + u * (-1 / 6 + u * (1 / 120 + u * (-1 / 5040 + u / 362880)))
        a[k] = 0.5 + u * (-1 / 24 + u * (1 / 720 + u * (-1 / 40320 + u / 3628800)))
        b[k] = 1 / 6 + u * (-1 / 120 + u * (1 / 5040 + u * (-1 / 362880 + u / 39916800)))
        da[k] = -1 / 12 + u * (1 / 180 + u * (-1 / 6720 + u / 453600))
        db[k] = -1 / 60 + u * (1 / 1260 + u * (-1 / 60480 + u / 4989600))
    return sinc, a, b, da, db


def _hat(v: np.ndarray) -> np.ndarray:
    """``(..., 3)`` vectors -> ``(..., 3, 3)`` skew matrices."""
    out = np.zeros((*v.shape, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Lanes last ``(..., 3, 3, K) @ (..., 3, 3, K)``."""
    return np.einsum("...ikK,...kjK->...ijK", A, B)


def _cross_rows(d: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Lanes last ``d^ @ W`` for ``d (P, 3, K)`` and ``W (P, 3, 3, K)``."""
    return d[:, [1, 2, 0], None] * W[:, [2, 0, 1]] - d[:, [2, 0, 1], None] * W[:, [1, 2, 0]]


def _stretch(phi: np.ndarray, ell: np.ndarray, jac: bool):
    """Constant-strain stretches, lanes last: ``phi = ell q`` ``(S, 3, K)`` (rotation vector)
    over arc lengths ``ell (S,)``.

    eq. (2) gives ``R = exp(phi^)`` and the end position ``r = ell V(phi) e_x``,
    ``V = I + a phi^ + b phi^2``. Returned: ``R (S, 3, 3, K)``, ``r (S, 3, K)`` and, with
    ``jac``, ``Jr`` (right Jacobian of SO(3), ``d exp(phi^) y = -R y^ Jr dphi``) and
    ``D = dr/dq = ell^2 dV(phi)e_x/dphi``.
    """
    p0, p1, p2 = phi[:, 0], phi[:, 1], phi[:, 2]
    t2 = p0 * p0 + p1 * p1 + p2 * p2
    sinc, a, b, da, db = _coefficients(t2)
    e = ell[:, None]
    # R = cos t I + a phi phi^T + sinc phi^  (one full-size product, the rest per entry)
    R = (a[:, None] * phi)[:, :, None] * phi[:, None, :]
    sp = sinc[:, None] * phi
    cs = 1.0 - a * t2
    R[:, 0, 0] += cs
    R[:, 1, 1] += cs
    R[:, 2, 2] += cs
    R[:, 0, 1] -= sp[:, 2]
    R[:, 1, 0] += sp[:, 2]
    R[:, 0, 2] += sp[:, 1]
    R[:, 2, 0] -= sp[:, 1]
    R[:, 1, 2] -= sp[:, 0]
    R[:, 2, 1] += sp[:, 0]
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
    ap = a[:, None] * phi
    cj = 1.0 - b * t2
    Jr[:, 0, 0] += cj
    Jr[:, 1, 1] += cj
    Jr[:, 2, 2] += cj
    Jr[:, 0, 1] += ap[:, 2]
    Jr[:, 1, 0] -= ap[:, 2]
    Jr[:, 0, 2] -= ap[:, 1]
    Jr[:, 2, 0] += ap[:, 1]
    Jr[:, 1, 2] += ap[:, 0]
    Jr[:, 2, 1] -= ap[:, 0]
    # dVe/dphi = (da pxe + db ppe) phi^T + b d(phi phi_1 - e_x t^2)/dphi - a e_x^, times ell^2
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


class _MarkerKinematics:
    """Marker positions ``p_i(q)`` of eq. (7) and their Jacobian, batched and closed form.

    Equals :meth:`hallnb.kernels.rod.Rod.points` and :meth:`~hallnb.kernels.rod.Rod.points_jacobian`
    (checked in the tests), restructured for speed: one rotation, end position and their
    derivatives per stretch (every segment but the last, and each marker's partial
    stretch of its own segment), composed along the rod by eq. (4), all frames along the
    last axis (:meth:`eval`).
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
        self.pl_hat = _hat(self.p_local)  # (M, 3, 3)
        pairs = [(m, j) for m in range(M) for j in range(int(idx[m]))]
        self.pair_m = np.array([m for m, _ in pairs], dtype=np.int64)
        self.pair_j = np.array([j for _, j in pairs], dtype=np.int64)
        self.flat_own = np.arange(M) * N + idx
        self.flat_pair = self.pair_m * N + self.pair_j
        self.beyond = [np.flatnonzero(idx >= j) for j in range(N)]  # markers moved by q_j

    def eval(self, qt: np.ndarray, jac: bool = True):
        """Lanes last: strains ``(N, 3, K)`` -> positions ``(M, 3, K)`` and, with ``jac``,
        the Jacobian ``(M, N, 3, 3, K)``: block ``[m, j]`` is ``dp_m/dq_j`` (m per rad/m).

        Block ``(m, j)`` for a marker beyond segment ``j``:
        ``R_j D_j - L_j (p_m - o_j+1)^ R_j+1 Jr_j``, with ``R_j, o_j`` the frame at the
        start of segment ``j`` (eq. (4)) and ``D_j = dr_j/dq_j``; for the marker's own
        segment ``R_i (D_m - X_m R_m p_m,l^ Jr_m)`` with the partial stretch ``X_m``. Zero
        for segments beyond the marker.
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
        """``(K, N, 3)`` strains -> ``(K, M, 3)`` marker positions in the rod base frame."""
        qt = np.ascontiguousarray(np.moveaxis(np.asarray(q, dtype=float), 0, -1))
        return np.moveaxis(self.eval(qt, jac=False), -1, 0)

    def points_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(K, M, 3)`` and Jacobian ``(K, M, 3, 3N)`` (m per rad/m)."""
        qt = np.ascontiguousarray(np.moveaxis(np.asarray(q, dtype=float), 0, -1))
        p, J = self.eval(qt)
        K = qt.shape[-1]
        Jk = np.moveaxis(J, -1, 0).transpose(0, 1, 3, 2, 4).reshape(K, self.M, 3, 3 * self.N)
        return np.moveaxis(p, -1, 0), Jk
