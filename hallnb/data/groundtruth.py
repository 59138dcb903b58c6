"""Ground-truth strains from motion capture: frames, clock alignment, eq. (6) and eq. (7).

A take (docs/data.md) holds the sensor stream on the board's clock (``serial.log``) and the
Motive export on the mocap clock (``motive.csv``). This module turns them into the training
table of (field per sensor, strain per segment) pairs (Sections III-B and III-C of the
paper; format in docs/groundtruth.md):

1. **Robot base frame.** The rigid body ``Base`` on the clamp gives ``g_w,B(t)``; a fixed
   calibration ``C`` (Base body -> rod base frame, rod x axis along its length) comes from
   the straight reference pose held at the start of every take, and, for one segment,
   from the motion of the whole take (or from ``manipulator.json``, where measured):

   - one segment (:func:`calibrate_bodies`): the relative pose of the Base and Tip bodies
     must stay on the PCAS family ``O_B^-1 exp(L [k; e_x]^) O_T``; the straight pose
     (``k = 0``) fixes one relation and a least squares over the whole take the Tip
     body's offset ``O_T`` and the Base body's pivot (the Base body's axes are the
     clamp's: a roll shared by both bodies cannot be seen), hand-eye style, with the
     uncertainty of the estimate; ``C = O_B^-1``, ``D = O_T^-1``;
   - markers (:func:`calibrate_markers`): the straight-pose model positions
     ``p_i = (s_i, 0, 0) + p_i,l`` are matched to the markers seen in the Base frame by
     Kabsch/Procrustes.

2. **Clock map** (:func:`estimate_clock_map`): ``t_mocap = offset + (1 + drift) t_board``,
   found by cross-correlating the field's rate of change (``sum_sensors |dB/dt|``) with the
   markers' or tip's speed in windows along the take and regressing the window lags on
   time. :func:`resample` puts mocap-derived quantities on the sensor timestamps without
   interpolating across occlusion gaps.

3. **Strains.** One segment: eq. (6), ``xi_1 = log(g_tr)^vee / L_1``
   (:func:`strains_from_tip`). Several segments: eq. (7), the least-squares fit of the
   marker positions over the ``3N`` strains for every frame (:func:`fit_strains`), batched:
   the take is cut into blocks (lanes) that step together, one Levenberg-Marquardt
   iteration per step, every frame warm started from the previous one of its block;
   per-frame damping, relative convergence tests, a closed-form Jacobian and an unrolled
   batched Cholesky solve of the ``3N x 3N`` normal equations, frames along the last axis.

4. **Conditioning** (:func:`marker_conditioning`, :func:`conditioning_table`): the smallest
   singular value of the marker Jacobian and the Cramér-Rao bound
   ``sigma^2 (J^T J)^-1`` of the strains for marker noise ``sigma``.

Nothing here reads a simulator's truth file; real and simulated takes take the same road.
"""

from __future__ import annotations

import functools
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d
from scipy.signal import correlate
from scipy.spatial.transform import Rotation

from hallnb.errors import HallnbWarning, InputError
from hallnb.kernels._checks import as_batch, positive_lengths
from hallnb.kernels._poly import poly_features
from hallnb.kernels.lie import exp_se3, exp_so3, inverse_se3, log_se3
from hallnb.kernels.manipulator import MARKER_LAYOUTS, Manipulator, MarkerLayout
from hallnb.kernels.rod import STRAIN_AXES, Rod, strain_and_residual_from_relative_pose

__all__ = [
    "CALIB_MAX_CONDITION",
    "CALIB_MAX_STD_DEG",
    "CALIB_MAX_STD_MM",
    "CLOCK_FORMAT",
    "DRIFT_FITTED",
    "DRIFT_GIVEN",
    "DRIFT_NONE",
    "FIT_AT_BOUND",
    "FIT_ILL_CONDITIONED",
    "FIT_MAX_ITER",
    "FIT_OK",
    "FIT_TOO_FEW_MARKERS",
    "LABEL_BRIDGED",
    "LABEL_NONE",
    "LABEL_OK",
    "LABEL_UNCERTAIN",
    "BaseCalibration",
    "ClockMap",
    "LayoutCheck",
    "MarkerFit",
    "ProcessedTake",
    "calibrate_bodies",
    "calibrate_markers",
    "calibrate_tip",
    "check_marker_layout",
    "conditioning_table",
    "drift_from_take",
    "estimate_clock_map",
    "fit_strains",
    "marker_conditioning",
    "markers_in_rod_frame",
    "process_rig_takes",
    "process_take",
    "read_clock_json",
    "reference_frames",
    "resample",
    "strains_from_tip",
    "synthetic_strains",
    "training_table",
    "write_clock_json",
]

#: Status codes of :class:`MarkerFit` (per frame).
FIT_OK = 0  #: converged
FIT_MAX_ITER = 1  #: the iteration limit was reached (the last iterate is kept)
FIT_TOO_FEW_MARKERS = 2  #: fewer scalar equations than strains: NaN
FIT_ILL_CONDITIONED = 3  #: enough markers, but the Jacobian is (near) singular: NaN
#: the best fit inside the strain bound lies on it (the unbounded optimum is a strain the
#: rod cannot take, a wrong minimum): NaN
FIT_AT_BOUND = 4

#: Label status per frame (the ``label_status`` column of the processed table): a label
#: whose uncertainty is within the rule of docs/groundtruth.md ...
LABEL_OK = 0
#: ... one whose standard deviation exceeds it (kept, flagged: not used for training) ...
LABEL_UNCERTAIN = 1
#: ... one bridged over an occlusion gap by the smoother's motion prior, within the rule ...
LABEL_BRIDGED = 2
#: ... and no label (too few markers and no informative prior, or outside the take).
LABEL_NONE = 3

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


# =============================================================================== eq. (7)
@dataclass(frozen=True, eq=False)
class MarkerFit:
    """Result of the batched eq. (7) fit, one row per mocap frame.

    Attributes
    ----------
    q : (n, N, 3) array
        Fitted strains (rad/m); NaN where the frame could not be fitted (see ``status``).
    residual : (n, M) array
        Distance between each measured marker and the model's (m); NaN where missing.
    cost : (n,) array
        ``sum_i |p_i^m - p_i(q)|^2`` (m^2), the objective of eq. (7).
    status : (n,) int8 array
        :data:`FIT_OK`, :data:`FIT_MAX_ITER`, :data:`FIT_TOO_FEW_MARKERS`,
        :data:`FIT_ILL_CONDITIONED` or :data:`FIT_AT_BOUND`.
    iterations : (n,) int array
        Levenberg-Marquardt iterations spent on each frame.
    n_markers : (n,) int array
        Markers present in each frame.
    sigma_min : (n,) array
        Smallest singular value of the (present markers') Jacobian at the solution
        (m per rad/m).
    crb_unit : (n, N, 3) array
        ``sqrt(diag((J^T J)^-1))`` at the solution (rad/m per m of marker noise): the
        Cramér-Rao standard deviation of each strain is ``sigma * crb_unit``.
    counts : dict
        Number of frames per status; ``blocks`` (lanes of the forward pass),
        ``blocks_refitted`` (block starts the repair improved) and ``frames_repaired``
        (frames whose cost the repair lowered).
    """

    q: np.ndarray
    residual: np.ndarray
    cost: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    n_markers: np.ndarray
    sigma_min: np.ndarray
    crb_unit: np.ndarray
    counts: dict = field(default_factory=dict)

    def crb_std(self, sigma: float) -> np.ndarray:
        """Cramér-Rao standard deviation ``(n, N, 3)`` (rad/m) for marker noise ``sigma``
        (m, per coordinate)."""
        return float(sigma) * self.crb_unit


def _chol(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lanes-last Cholesky factor ``L (n, n, K)`` of symmetric ``A (n, n, K)`` and a mask
    ``(K,)`` of the lanes that were positive definite (the others get a unit pivot)."""
    n, K = A.shape[0], A.shape[-1]
    L = np.zeros_like(A)
    ok = np.ones(K, dtype=bool)
    for j in range(n):
        d = A[j, j] - np.einsum("aK,aK->K", L[j, :j], L[j, :j]) if j else A[0, 0].copy()
        pos = d > 0
        ok &= pos
        dj = np.sqrt(np.where(pos, d, 1.0))
        L[j, j] = dj
        if j + 1 < n:
            s = A[j + 1 :, j]
            if j:
                s = s - np.einsum("iaK,aK->iK", L[j + 1 :, :j], L[j, :j])
            L[j + 1 :, j] = s / dj
    return L, ok


def _chol_solve(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``A x = b`` for lanes-last symmetric positive definite ``A (n, n, K)`` and
    ``b (n, K)`` by Cholesky, unrolled over the small dimension ``n`` so that every numpy
    call runs over all ``K`` systems; returns ``x`` and a mask of the positive definite
    systems."""
    L, ok = _chol(A)
    n = A.shape[0]
    y = np.empty_like(b)
    for i in range(n):  # forward substitution
        s = b[i] - np.einsum("aK,aK->K", L[i, :i], y[:i]) if i else b[0]
        y[i] = s / L[i, i]
    x = np.empty_like(b)
    for i in range(n - 1, -1, -1):  # back substitution
        s = y[i] - np.einsum("aK,aK->K", L[i + 1 :, i], x[i + 1 :]) if i < n - 1 else y[i]
        x[i] = s / L[i, i]
    return x, ok


def _normal_equations(J: np.ndarray, r: np.ndarray, beyond) -> tuple[np.ndarray, np.ndarray]:
    """Lanes last: ``J^T J (3N, 3N, K)`` and ``J^T r (3N, K)`` from the (weighted)
    Jacobian ``(M, N, 3, 3, K)`` and residual ``(M, 3, K)``. Block ``(i, j)`` of ``J^T J``
    sums only over ``beyond[j]``, the markers moved by segment ``j >= i`` (the other
    markers' blocks are zero)."""
    N, K = J.shape[1], J.shape[-1]
    H = np.empty((N, 3, N, 3, K))
    for j in range(N):
        S = beyond[j]
        blk = np.einsum("mjabK,macK->jbcK", J[S, : j + 1], J[S, j])  # blocks (i <= j, j)
        H[: j + 1, :, j] = blk
        H[j, :, :j] = blk[:j].transpose(2, 0, 1, 3)
    g = np.einsum("mjabK,maK->jbK", J, r)
    return H.reshape(3 * N, 3 * N, K), g.reshape(3 * N, K)


class _Lanes:
    """The lanes of the batched fit, lanes last: each lane fits one frame at a time and
    walks through its range of frames; all lanes take one LM iteration per step."""

    def __init__(self, fit, f, q, lam, lo, hi, step, repair, cap):
        self.fit = fit
        self.f, self.lo, self.hi, self.step = f, lo, hi, step
        self.cap = cap  # largest rotation of a segment per step (rad)
        self.q = q  # (3N, K) current iterate
        self.lam = lam
        self.repair = repair
        self.p, self.J = fit.kin.eval(q.reshape(fit.N, 3, -1))  # at q
        self.it = np.zeros(f.size, dtype=np.int64)
        self.y, self.w = fit.yT[..., f], fit.wT[:, f]
        self.alpha = np.ones(f.size)

    def keep(self, k):
        for name in ("f", "lo", "hi", "step", "cap", "alpha", "q", "lam", "p", "J", "it", "y", "w"):
            setattr(self, name, getattr(self, name)[..., k])

    def run(self):
        fit = self.fit
        kin = fit.kin
        n_q = fit.n_q
        dg = np.arange(n_q)
        seg_len = np.repeat(kin.L, 3)[:, None]
        alive = np.ones(self.f.size, dtype=bool)
        while True:
            if not np.all(alive):
                if not np.any(alive):
                    return
                if alive.sum() < 0.75 * alive.size or alive.size < 64:
                    self.keep(np.flatnonzero(alive))
                    alive = np.ones(self.f.size, dtype=bool)
            K = self.f.size
            # residual and normal equations at the current iterate and frame
            r = (self.p - self.y) * self.w[:, None]
            cost = np.einsum("maK,maK->K", r, r)
            Jw = self.J if fit.all_present else self.J * self.w[:, None, None, None]
            H, g = _normal_equations(Jw, r, kin.beyond)
            if fit.bounded:
                # strains held at the bound where the descent direction points outside it
                # (active set): those rows and columns drop out of the step
                b = fit.bound
                act = ((self.q >= b * (1 - 1e-12)) & (g < 0)) | (
                    (self.q <= -b * (1 - 1e-12)) & (g > 0)
                )
                if np.any(act):
                    H = np.where(act[:, None] | act[None], 0.0, H)
                    H[dg, dg] = np.where(act, 1.0, H[dg, dg])
                    g = np.where(act, 0.0, g)
            # Levenberg-Marquardt step with Marquardt scaling diag(J^T J)
            d = H[dg, dg]
            d = np.maximum(d, 1e-12 * d.max(axis=0) + 1e-300)
            A = H.copy()
            A[dg, dg] += self.lam * d
            dq, pd = _chol_solve(A, -g)
            dq = np.where(pd, dq, 0.0)
            # predicted reduction of the linear model; relative convergence tests
            Hdq = np.einsum("ijK,jK->iK", H, dq)
            pred = -np.einsum("iK,iK->K", dq, 2.0 * g + Hdq)
            qn = np.sqrt(np.einsum("iK,iK->K", self.q, self.q))
            dn = np.sqrt(np.einsum("iK,iK->K", dq, dq))
            # (a slowly converging frame, a weak direction with model error, stops on the
            # predicted reduction alone after a quarter of max_iter)
            small = (pred <= fit.ftol * cost + 1e-30) & (
                (dn <= fit.qtol) | (self.it >= fit.max_iter // 4)
            )
            conv = pd & (small | (dn <= fit.xtol * (qn + fit.xtol)))
            self.it += 1
            stuck = self.lam > 1e10
            out_of_iter = (self.it >= fit.max_iter) & ~conv & ~stuck
            stop = np.flatnonzero(alive & (conv | stuck | out_of_iter))
            if stop.size:
                # finished frames; the converged ones take their last, tiny step unevaluated
                q_fin = self.q[:, stop] + np.where(conv[stop], dq[:, stop], 0.0)
                if fit.bounded:
                    q_fin = np.clip(q_fin, -fit.bound, fit.bound)
                status = np.where(out_of_iter[stop], FIT_MAX_ITER, FIT_OK).astype(np.int8)
                fs = self.f[stop]
                go = fit.record(
                    fs,
                    q_fin,
                    self.q[:, stop],
                    cost[stop],
                    H[..., stop],
                    self.it[stop],
                    status,
                    self.repair,
                )
                # the next frame starts from this one's solution, damping carried
                nxt = np.where(
                    self.step[stop] > 0, fit.ge[np.minimum(fs + 1, fit.n)], fit.le_prev(fs)
                )
                inside = go & (nxt >= self.lo[stop]) & (nxt < self.hi[stop])
                inside &= (nxt >= 0) & (nxt < fit.n)
                alive[stop[~inside]] = False
                cont = stop[inside]
                if cont.size:
                    fc = nxt[inside]
                    self.f[cont] = fc
                    self.y[..., cont] = fit.yT[..., fc]
                    self.w[:, cont] = fit.wT[:, fc]
                    self.it[cont] = 0
                    self.lam[cont] = np.clip(self.lam[cont] * 10.0, fit.warm_damping, fit.damping)
                    self.cap[cont] = fit.max_step
                    self.alpha[cont] = 1.0
            # trial step for the lanes still iterating on their frame
            trial = alive.copy()
            trial[stop] = False
            if not np.any(trial):
                continue
            dt = np.where(trial & pd, dq, 0.0)
            rot = (dt * seg_len).reshape(kin.N, 3, K)
            rot = np.sqrt(np.einsum("jaK,jaK->jK", rot, rot)).max(axis=0)
            dt *= np.minimum(1.0, self.cap / np.maximum(rot, 1e-300)) * self.alpha
            qt = self.q + dt
            if fit.bounded:
                qt = np.clip(qt, -fit.bound, fit.bound)
                dt = qt - self.q
            pt, Jt = kin.eval(qt.reshape(kin.N, 3, K))
            rt = (pt - self.y) * self.w[:, None]
            ct = np.einsum("maK,maK->K", rt, rt)
            acc = trial & pd & np.isfinite(ct) & (ct < cost)
            # gain ratio of the step (actual over predicted reduction): large residuals
            # (model error) make the Gauss-Newton model too flat along weak directions;
            # the damping follows the ratio (Nielsen) and the next step is shortened to
            # the minimum of the parabola through the cost along this one
            a = -2.0 * np.einsum("iK,iK->K", g, dt)
            p_t = a - np.einsum("iK,ijK,jK->K", dt, H, dt)
            with np.errstate(divide="ignore", invalid="ignore"):
                rho = (cost - ct) / p_t
                b_true = ct - cost + a
                alpha = np.where(b_true > 0, a / (2.0 * b_true), 1.0)
            rho = np.where(np.isfinite(rho), rho, 0.0)
            up = np.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            self.alpha = np.where(acc, np.clip(np.nan_to_num(alpha, nan=1.0), 0.25, 1.0), 1.0)
            self.q = np.where(acc, qt, self.q)
            self.p = np.where(acc, pt, self.p)
            self.J = np.where(acc, Jt, self.J)
            self.lam = np.where(
                acc,
                np.maximum(self.lam * up, 1e-9),
                np.where(trial, self.lam * 10.0, self.lam),
            )


class _Fit:
    """Data, options and per-frame results of one :func:`fit_strains` call."""

    def __init__(self, kin, y, w, det, opts):
        self.kin = kin
        self.M, self.N = kin.M, kin.N
        self.n_q = 3 * kin.N
        self.n = n = y.shape[0]
        self.__dict__.update(opts)
        b = np.broadcast_to(np.asarray(opts["bound"], dtype=float), (self.n_q,))
        self.bounded = bool(np.any(np.isfinite(b)))
        self.bound = b.reshape(-1, 1).copy()
        self.yT = np.ascontiguousarray(np.nan_to_num(y).transpose(1, 2, 0))  # (M, 3, n)
        self.wT = np.ascontiguousarray(w.T)  # (M, n)
        self.all_present = bool(np.all(w[det] > 0))
        self.det = det
        idx = np.arange(n)
        # first determined frame >= f (n if none) and last <= f (-1 if none)
        self.ge = np.append(np.minimum.accumulate(np.where(det, idx, n)[::-1])[::-1], n)
        self.le = np.maximum.accumulate(np.where(det, idx, -1))
        self.q = np.full((n, self.n_q), np.nan)
        self.qe = np.full((n, self.n_q), np.nan)
        self.cost = np.full(n, np.inf)
        self.H = np.zeros((n, self.n_q, self.n_q))
        self.iters = np.zeros(n, dtype=np.int64)
        self.status = np.where(det, FIT_MAX_ITER, FIT_TOO_FEW_MARKERS).astype(np.int8)
        self.changed = np.zeros(n, dtype=bool)
        self.level = np.inf
        self.n_improved = 0

    def le_prev(self, f):
        return np.where(f > 0, self.le[np.maximum(f - 1, 0)], -1)

    def record(self, f, q_fin, q_eval, cost, H, it, status, repair):
        """Store finished frames; in repair mode only where the cost is lower. Returns
        whether each lane goes on."""
        dof = np.maximum(3.0 * self.wT[:, f].sum(axis=0) - self.n_q, 1.0)
        if repair:
            old = self.cost[f]
            # kept where it is lower by more than the convergence tolerance; propagated on
            # only where it is clearly another minimum (a gain of repair_gain), not the
            # same one reached a little closer (slow convergence under model error)
            better = cost < old * (1.0 - 1e-7) - 1e-30
            moved = np.max(np.abs(q_eval.T - self.qe[f]) * np.repeat(self.kin.L, 3), axis=1)
            moved = np.where(np.isfinite(old), moved, np.inf)
            go = (cost < old * (1.0 - self.repair_gain) - 1e-30) & (moved > self.merge_tol)
            k = np.flatnonzero(better)
            self.n_improved += int(k.size)
            self.changed[f[k]] = True
            self.iters[f] += it
        else:
            # a lane whose frame is stuck, or fits far worse than the others (a wrong
            # minimum, slow to converge), stops; the repair fills its block from either end
            k = np.arange(f.size)
            per = cost / dof
            if f.size >= 8:
                self.level = float(np.median(per))
            go = (status == FIT_OK) & (per <= self.outlier * self.level + 1e-24)
            self.iters[f] = it
        fk = f[k]
        self.q[fk] = q_fin[:, k].T
        self.qe[fk] = q_eval[:, k].T
        self.cost[fk] = cost[k]
        self.H[fk] = np.moveaxis(H[..., k], -1, 0)
        self.status[fk] = status[k]
        return go

    def sweep(self, f, q_start, lo, hi, step, lam, repair, cap):
        if f.size:
            q = np.ascontiguousarray(q_start.T)
            lanes = _Lanes(self, f, q, lam, lo, hi, step, repair, np.full(f.size, float(cap)))
            lanes.run()


def _jtj_stats(H: np.ndarray, rcond_min: float, chunk: int = 8192):
    """Smallest singular value, reciprocal condition and ``sqrt(diag(H^-1))`` of a stack of
    normal matrices ``(n, m, m)`` (``inf`` where ill-conditioned)."""
    n, m = H.shape[:2]
    smin, rcond, crb = np.zeros(n), np.zeros(n), np.full((n, m), np.inf)
    for a in range(0, n, chunk):
        Hc = H[a : a + chunk]
        ev = np.linalg.eigvalsh(Hc)
        lo_, hi_ = np.maximum(ev[:, 0], 0.0), np.maximum(ev[:, -1], 1e-300)
        smin[a : a + chunk] = np.sqrt(lo_)
        rc = np.sqrt(lo_ / hi_)
        rcond[a : a + chunk] = rc
        # diag(H^-1) = column sums of squares of L^-1 (lanes-last Cholesky)
        L, ok = _chol(np.ascontiguousarray(Hc.transpose(1, 2, 0)))
        X = np.zeros_like(L)  # X = L^-1, lower triangular
        for i in range(m):
            X[i, i] = 1.0 / L[i, i]
            for j in range(i):
                X[i, j] = -np.einsum("aK,aK->K", L[i, j:i], X[j:i, j]) / L[i, i]
        var = np.einsum("kiK,kiK->iK", X, X).T
        good = ok & (rc >= rcond_min)
        crb[a : a + chunk] = np.where(good[:, None], np.sqrt(var), np.inf)
    return smin, rcond, crb


def _strain_bound(bound: object, N: int) -> np.ndarray:
    """``(3N,)`` bound on ``|q|`` (rad/m) from None (no bound), a number, one per axis
    ``(3,)`` or one per segment and axis ``(N, 3)``."""
    if bound is None:
        return np.full(3 * N, np.inf)
    b = np.asarray(bound, dtype=float)
    if b.shape not in ((), (3,), (N, 3)):
        raise InputError(
            f"bound (rad/m): expected a number, 3 values or ({N}, 3), got shape {b.shape}"
        )
    if np.any(np.isnan(b)) or np.any(b <= 0):
        raise InputError(f"bound (rad/m): expected positive values, got {b.tolist()}")
    return np.broadcast_to(b, (N, 3)).reshape(-1).copy()


def fit_strains(
    markers: np.ndarray,
    rod: Rod,
    layout: MarkerLayout,
    q0: np.ndarray | None = None,
    *,
    damping: float = 1.0,
    warm_damping: float = 1e-4,
    max_iter: int = 40,
    ftol: float = 1e-7,
    xtol: float = 1e-10,
    qtol: float = 1e-4,
    max_step: float = 1.0,
    cold_step: float = 1.0,
    min_block: int = 32,
    max_blocks: int = 2048,
    rcond_min: float = 1e-6,
    repair_rounds: int = 4,
    jump_factor: float = 8.0,
    merge_tol: float = 1e-6,
    repair_gain: float = 1e-4,
    outlier: float = 10.0,
    bound: object = None,
) -> MarkerFit:
    """Strains of every frame from the marker positions, eq. (7), batched.

    For each frame, ``min_q sum_i |p_i^m - p_i(q)|^2`` over the markers present, with
    ``p_i(q) = g_s(s_i; q) p_i,l`` by eq. (4) (``Rod.points``) and its closed-form
    Jacobian, by Levenberg-Marquardt with per-frame damping and Marquardt scaling
    (``diag(J^T J)``).

    The frames are cut into at most ``max_blocks`` contiguous blocks of at least
    ``min_block`` frames, one *lane* each; all lanes step together, one LM iteration per
    step, so every numpy call runs over all lanes (strains, Jacobians and ``3N x 3N``
    normal equations are stored lanes-last and solved by an unrolled batched Cholesky).
    When a lane's frame has converged it moves on to the next frame of its block, started
    from this frame's solution, whose positions and Jacobian are already known (a new
    frame costs no extra kinematics). The first frame of a block starts from ``q0`` (the
    straight rod by default, as every take starts straight) with damping ``damping``
    (1.0; the pre-study's 0.1 left 1.5% of cold starts in a wrong minimum here, 1.0 0.7%);
    later frames carry their predecessor's final damping, bounded to
    ``[warm_damping, damping]``. A step turns no segment by more than ``max_step`` rad
    (cold starts otherwise walk into the torsion aliases ``2 pi / L`` away).

    Convergence is relative, so that it does not assume that the residual reaches the
    marker noise (model error): a frame is done when the damped Gauss-Newton step
    predicts a cost reduction below ``ftol`` times the cost and is shorter than ``qtol``
    (rad/m; waived after ``max_iter // 4`` iterations), and that last, tiny step is taken
    without evaluating it; or when the step is below ``xtol`` relative to ``q``, or no step
    lowers the cost; ``max_iter`` iterations at most (:data:`FIT_MAX_ITER`). With large
    residuals the Gauss-Newton model is too flat along weak directions: the damping
    follows the gain ratio (actual over predicted reduction, Nielsen's rule) and the next
    step is shortened to the minimum of the parabola through the cost along the last one.
    A lane whose frame stalls, or fits ``outlier`` times worse per degree of freedom than
    the frames finishing with it (a wrong minimum), stops; the repair fills the rest of
    its block from either end.

    Repair, only where needed: across every block boundary, across every jump of the
    solution between consecutive fitted frames larger than ``jump_factor`` times its
    running median, and around frames at the iteration limit, a frame is refitted from its
    neighbour's solution; where that lowers the cost (by more than 1e-7 relative) it is
    kept, and where it lowers it by more than ``repair_gain`` (another minimum, not the
    same one reached a little closer) the new solution is propagated frame by frame in
    that direction for as long as it keeps doing so and differs from the old one (by more
    than ``merge_tol`` rad in some segment), so a block
    that started in a wrong minimum, or a run of frames that tracked one, is replaced from
    either end. The ends of the replaced runs are checked again (``repair_rounds``).

    Parameters
    ----------
    markers : (n, M, 3) array
        Measured marker positions in the rod's base frame (m), NaN where occluded
        (:func:`markers_in_rod_frame`).
    rod : Rod
    layout : MarkerLayout
        Arc length and local offset of each marker, in the order of ``markers``.
    q0 : (N, 3) array, optional
        Start of the first frame of each block (rad/m); zeros by default.
    rcond_min : float
        Frames whose Jacobian (present markers) has ``sigma_min / sigma_max`` below this
        are ill-conditioned: NaN and :data:`FIT_ILL_CONDITIONED`.
    bound : float, (3,) or (N, 3) array, optional
        Largest ``|q|`` (rad/m) per strain component, per axis or per segment and axis; no
        bound by default. The fit is then a projected Levenberg-Marquardt: components at
        the bound whose descent points outside it are held there (active set) and trial
        steps are clipped into the box. A frame whose best fit inside the box lies on its
        surface is NaN with :data:`FIT_AT_BOUND`: eq. (7) has minima at strains the rod
        cannot take (a segment that curls through a full turn brings its markers back near
        their places), and with model error they can fit better than the true shape
        (docs/groundtruth.md). :func:`process_take` passes the manipulator's
        :attr:`~hallnb.kernels.manipulator.Manipulator.strain_bound`.

    Returns
    -------
    MarkerFit
        Frames with fewer than ``3N`` scalar equations (fewer than ``N`` markers) are NaN
        with :data:`FIT_TOO_FEW_MARKERS`; their successors start from the last fitted
        frame.
    """
    y = as_batch(markers, (len(layout), 3), "markers (m)", finite=False)
    if y.ndim != 3:
        raise InputError(f"markers (m): expected shape (n, {len(layout)}, 3), got {y.shape}")
    kin = _MarkerKinematics(rod, layout)
    n, M = y.shape[:2]
    N = rod.n_segments
    start_q = np.zeros((N, 3)) if q0 is None else rod.check_q(q0).reshape(N, 3)
    w = np.all(np.isfinite(y), axis=-1).astype(float)
    n_present = w.sum(axis=1).astype(np.int64)
    determined = 3 * n_present >= 3 * N
    opts = dict(
        damping=float(damping),
        warm_damping=float(warm_damping),
        max_iter=int(max_iter),
        ftol=float(ftol),
        xtol=float(xtol),
        qtol=float(qtol),
        max_step=float(max_step),
        merge_tol=float(merge_tol),
        repair_gain=float(repair_gain),
        outlier=float(outlier),
        bound=_strain_bound(bound, N),
    )
    fit = _Fit(kin, y, w, determined, opts)

    # forward pass: one lane per block
    n_blocks = int(max(1, min(max_blocks, n // max(1, min_block))))
    edges = np.linspace(0, n, n_blocks + 1).round().astype(np.int64)
    starts, ends = edges[:-1], edges[1:]
    first = fit.ge[starts] if n else starts
    ok = first < ends
    fit.sweep(
        first[ok],
        np.broadcast_to(start_q.reshape(-1), (int(ok.sum()), 3 * N)),
        starts[ok],
        ends[ok],
        np.ones(int(ok.sum()), dtype=np.int64),
        np.full(int(ok.sum()), float(damping)),
        repair=False,
        cap=cold_step,
    )

    # repair: refit from neighbours where a wrong minimum may sit, propagate improvements
    seg = np.repeat(kin.L, 3)
    refitted = 0
    fitted_idx = np.flatnonzero(np.isfinite(fit.qe[:, 0]))
    seeds_f: list[np.ndarray] = []  # frames to refit from their predecessor (forward)
    seeds_b: list[np.ndarray] = []  # frames to refit from their successor (backward)
    if n_blocks > 1 and fitted_idx.size > 1:
        seeds_f.append(first[1:][ok[1:]])
        seeds_b.append(fit.le_prev(starts[1:]))
    for rnd in range(repair_rounds + 1 if fitted_idx.size > 1 else 0):
        fi = np.flatnonzero(np.isfinite(fit.qe[:, 0]))
        if rnd == 0:
            # jumps between consecutive fitted frames, and frames at the iteration limit
            dq = np.abs(np.diff(fit.qe[fi], axis=0)) * seg
            jump = np.sqrt(np.add.reduceat(dq**2, np.arange(0, 3 * N, 3), axis=1)).max(axis=1)
            from scipy.ndimage import median_filter

            med = median_filter(jump, size=101, mode="nearest")
            t = np.flatnonzero(jump > jump_factor * med + 1e-12)
            seeds_f.append(fi[t + 1])
            seeds_b.append(fi[t])
            mi = np.flatnonzero(fit.status == FIT_MAX_ITER)
            seeds_f.append(mi)
            seeds_b.append(mi)
        else:
            ch = fit.changed.copy()
            fit.changed[:] = False
            c = np.flatnonzero(ch)
            if c.size:
                run_start = c[np.r_[True, np.diff(c) > 1]]
                run_end = c[np.r_[np.diff(c) > 1, True]]
                # the frames just outside a replaced run, refitted from the run's ends
                seeds_f.append(fit.ge[np.minimum(run_end + 1, n)])
                seeds_b.append(fit.le_prev(run_start))
        # frames not fitted yet (the rest of a block whose lane stopped), from either side
        unfitted = np.flatnonzero(determined & ~np.isfinite(fit.qe[:, 0]))
        if rnd and not seeds_f and unfitted.size == 0:
            break
        seeds_f.append(unfitted)
        seeds_b.append(unfitted)
        sf = np.unique(np.concatenate(seeds_f)) if seeds_f else np.zeros(0, np.int64)
        sb = np.unique(np.concatenate(seeds_b)) if seeds_b else np.zeros(0, np.int64)
        seeds_f, seeds_b = [], []
        sf = sf[(sf >= 0) & (sf < n)]
        sb = sb[(sb >= 0) & (sb < n)]
        src_f = fit.le_prev(sf)
        src_b = fit.ge[np.minimum(sb + 1, n)]
        okf = (src_f >= 0) & determined[sf] if sf.size else np.zeros(0, bool)
        okb = (src_b < n) & determined[sb] if sb.size else np.zeros(0, bool)
        okf[okf] = np.isfinite(fit.qe[src_f[okf], 0])
        okb[okb] = np.isfinite(fit.qe[src_b[okb], 0])
        sf, src_f, sb, src_b = sf[okf], src_f[okf], sb[okb], src_b[okb]
        f_all = np.concatenate([sf, sb])
        if f_all.size == 0:
            continue
        fit.sweep(
            f_all,
            fit.qe[np.concatenate([src_f, src_b])],
            np.zeros(f_all.size, dtype=np.int64),
            np.full(f_all.size, n, dtype=np.int64),
            np.concatenate([np.ones(sf.size, np.int64), -np.ones(sb.size, np.int64)]),
            np.full(f_all.size, float(warm_damping)),
            repair=True,
            cap=max_step,
        )
        if rnd == 0:
            refitted = int(np.sum(fit.changed[first[1:][ok[1:]]]))

    left = np.flatnonzero(determined & ~np.isfinite(fit.qe[:, 0]))
    if left.size:  # no fitted neighbour reached them: cold starts, frame by frame
        fit.sweep(
            left,
            np.broadcast_to(start_q.reshape(-1), (left.size, 3 * N)),
            left,
            left + 1,
            np.ones(left.size, dtype=np.int64),
            np.full(left.size, float(damping)),
            repair=False,
            cap=cold_step,
        )

    # the last, unevaluated step of converged frames: keep it where it lowers the cost
    out_q = fit.q.reshape(n, N, 3)
    p = kin.points(np.nan_to_num(out_q)) if n else np.zeros((0, M, 3))
    res2 = np.where(w[:, :, None] > 0, p - np.nan_to_num(y), 0.0)
    c_fin = np.einsum("kma,kma->k", res2, res2)
    back = np.flatnonzero(determined & ~(c_fin <= fit.cost))
    if back.size:
        out_q[back] = fit.qe[back].reshape(-1, N, 3)
        p[back] = kin.points(out_q[back])
        r_b = np.where(w[back, :, None] > 0, p[back] - np.nan_to_num(y[back]), 0.0)
        c_fin[back] = np.einsum("kma,kma->k", r_b, r_b)
    out_cost = np.where(determined, c_fin, np.nan)
    out_status = fit.status

    smin, rcond, crb = _jtj_stats(fit.H, rcond_min) if n else (np.zeros(0),) * 3
    ill = determined & (rcond < rcond_min)
    out_status[ill] = FIT_ILL_CONDITIONED
    if fit.bounded:
        at = np.any(np.abs(out_q.reshape(n, -1)) >= fit.bound[:, 0] * (1 - 1e-9), axis=1)
        out_status[determined & ~ill & at] = FIT_AT_BOUND
    bad = out_status >= FIT_TOO_FEW_MARKERS
    out_q[bad] = np.nan
    out_cost[bad] = np.nan
    crb = crb.reshape(n, N, 3)
    crb[bad] = np.nan
    smin = np.where(bad & ~ill, np.nan, smin)
    resid = np.linalg.norm(p - y, axis=-1)
    resid[bad] = np.nan
    counts = {
        "frames": int(n),
        "ok": int(np.sum(out_status == FIT_OK)),
        "max_iter": int(np.sum(out_status == FIT_MAX_ITER)),
        "too_few_markers": int(np.sum(out_status == FIT_TOO_FEW_MARKERS)),
        "ill_conditioned": int(np.sum(out_status == FIT_ILL_CONDITIONED)),
        "at_bound": int(np.sum(out_status == FIT_AT_BOUND)),
        "frames_with_missing_markers": int(np.sum(n_present < M)),
        "blocks": int(n_blocks),
        "blocks_refitted": int(refitted),
        "frames_repaired": int(fit.n_improved),
    }
    return MarkerFit(out_q, resid, out_cost, out_status, fit.iters, n_present, smin, crb, counts)


# =============================================================================== conditioning
def marker_conditioning(
    rod: Rod, layout: MarkerLayout, q: np.ndarray, sigma: float = 2e-4
) -> tuple[np.ndarray, np.ndarray]:
    """Conditioning of eq. (7) at strains ``q``.

    Parameters
    ----------
    q : (K, N, 3) strains (rad/m).
    sigma : marker noise (m, standard deviation per coordinate).

    Returns
    -------
    sigma_min : (K,) smallest singular value of the ``3M x 3N`` marker Jacobian
        (m per rad/m).
    crb_std : (K, N, 3) Cramér-Rao bound of the strains' standard deviation,
        ``sqrt(diag(sigma^2 (J^T J)^-1))`` (rad/m); ``inf`` along a null direction.
    """
    q = rod.check_q(q)
    if q.ndim == 2:
        q = q[None]
    kin = _MarkerKinematics(rod, layout)
    _, J = kin.points_and_jacobian(q.reshape(-1, rod.n_segments, 3))
    Jf = J.reshape(J.shape[0], -1, J.shape[-1])
    sv = np.linalg.svd(Jf, compute_uv=False)
    smin = sv[:, -1]
    good = sv > 1e-9 * sv[:, :1]
    _, _, Vt = np.linalg.svd(Jf, full_matrices=False)
    inv = np.where(good, 1.0 / np.where(good, sv, 1.0) ** 2, 0.0)
    var = np.einsum("kji,kj->ki", Vt * Vt, inv)
    null = np.einsum("kji,kj->ki", Vt * Vt, (~good).astype(float)) > 1e-9
    var = np.where(null, np.inf, var)
    return smin, sigma * np.sqrt(var).reshape(-1, rod.n_segments, 3)


def conditioning_table(
    layouts: dict[str, MarkerLayout] | None = None,
    rod: Rod | None = None,
    *,
    sigma: float = 2e-4,
    n_samples: int = 200,
    q_max: float = 10.0,
    seed: int = 0,
) -> pd.DataFrame:
    """The marker-layout conditioning study of SPEC section 6, as a tidy table.

    Strains are drawn uniformly in ``[-q_max, q_max]`` rad/m (``n_samples`` frames, seeded).
    One row per (layout, segment, axis): the median smallest singular value of the Jacobian
    over the samples and at the straight rod (m per rad/m, the same for all rows of a
    layout), the median and RMS Cramér-Rao bound of that strain over the samples and its
    value at the straight rod (rad/m) for marker noise ``sigma``, and whether the layout is
    well posed (non-singular over the samples and at the straight reference pose, where
    every take starts). Markers on the centreline see torsion only through the helix a
    bent, twisted segment makes: their Jacobian is singular at the straight rod and
    weak near it.
    Defaults: :data:`hallnb.kernels.manipulator.MARKER_LAYOUTS` on three 80 mm segments.
    """
    layouts = MARKER_LAYOUTS if layouts is None else layouts
    rod = Rod((0.08, 0.08, 0.08)) if rod is None else rod
    q = _condition_samples(rod, n_samples, q_max, seed)
    rows = []
    for name, layout in layouts.items():
        smin, crb = marker_conditioning(rod, layout, q, sigma)
        s0, crb0 = marker_conditioning(rod, layout, np.zeros((1, rod.n_segments, 3)), sigma)
        posed = bool(np.all(np.isfinite(crb)) and np.all(np.isfinite(crb0)))
        posed &= bool(np.median(smin) > 1e-9 and s0[0] > 1e-9)
        for i in range(rod.n_segments):
            for a, axis in enumerate(STRAIN_AXES):
                c = crb[:, i, a]
                rows.append(
                    {
                        "layout": name,
                        "segment": i + 1,
                        "axis": axis,
                        "sigma_min_median_m_per_rad_per_m": float(np.median(smin)),
                        "sigma_min_straight_m_per_rad_per_m": float(s0[0]),
                        "crb_std_median_rad_per_m": float(np.median(c)),
                        "crb_std_rms_rad_per_m": float(np.sqrt(np.mean(c**2))),
                        "crb_std_straight_rad_per_m": float(crb0[0, i, a]),
                        "well_posed": posed,
                    }
                )
    return pd.DataFrame(rows)


def _condition_samples(rod: Rod, n_samples: int, q_max: float, seed: int) -> np.ndarray:
    """The strains of the conditioning study: ``(n_samples, N, 3)`` uniform in ``+-q_max``."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-q_max, q_max, (n_samples, rod.n_segments, 3))


@dataclass(frozen=True, eq=False)
class LayoutCheck:
    """The conditioning of eq. (7) for one manipulator's marker layout
    (:func:`check_marker_layout`).

    ``table``: :func:`conditioning_table`'s rows for the layout (per segment and axis),
    with ``over_bound`` where the median Cramér-Rao bound exceeds ``max_bound``;
    ``candidates``: per flagged segment, one added marker at each position tried and the
    segment's worst median bound with it; ``messages``: what to tell the user (empty
    when every segment is within the bound and the layout is well posed).
    """

    table: pd.DataFrame
    candidates: pd.DataFrame
    messages: list[str]
    max_bound: float

    @property
    def ok(self) -> bool:
        return not self.messages

    def results(self) -> dict:
        """An entry for :func:`hallnb.face.outputs.record_results` (the report shows it)."""
        worst = self.table.groupby("segment")["crb_std_median_rad_per_m"].max()
        out: dict = {
            "well_posed": bool(self.table["well_posed"].all()),
            "crb_median_worst_per_segment": {
                "ours": [float(v) for v in worst.to_numpy()],
                "unit": "rad/m",
                "labels": [f"segment {int(i)}" for i in worst.index],
            },
            "max_bound_rad_per_m": float(self.max_bound),
            "warnings": list(self.messages),
        }
        if len(self.candidates):
            best = self.candidates.loc[self.candidates.groupby("segment")["bound_after"].idxmin()]
            out["suggested_marker"] = [
                {
                    "segment": int(r.segment),
                    "s_mm": 1e3 * float(r.s_m),
                    "angle_deg": float(r.angle_deg),
                    "radius_mm": 1e3 * float(r.radius_m),
                    "crb_before_rad_per_m": float(r.bound_before),
                    "crb_after_rad_per_m": float(r.bound_after),
                }
                for r in best.itertuples()
            ]
        return out


def check_marker_layout(
    manipulator: Manipulator,
    *,
    sigma: float = 2e-4,
    n_samples: int = 200,
    q_max: float = 10.0,
    seed: int = 0,
    max_bound: float = 1.0,
    fractions: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0),
    angles_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0),
) -> LayoutCheck:
    """The conditioning and Cramér-Rao bound of eq. (7) for a manipulator's own markers.

    :func:`conditioning_table` for ``manipulator.markers`` on ``manipulator.rod`` (marker
    noise ``sigma``, strains uniform in ``+-q_max``, ``n_samples`` seeded frames and the
    straight rod). A segment whose median bound exceeds ``max_bound`` rad/m on any axis is
    flagged: one marker is added at ``fractions`` of its length from its start, at
    ``angles_deg`` about the axis and at the existing markers' median distance from the
    centreline (12 mm if all are on it), and the position that lowers the segment's worst
    median bound most is suggested. A layout that is singular (not ``well_posed``) is
    flagged too. Nothing is raised or warned through :mod:`warnings`: the messages are
    returned for the caller to print and record.

    Returns
    -------
    LayoutCheck
    """
    layout = manipulator.markers
    if layout is None:
        raise InputError(
            f"check_marker_layout: expected a manipulator with markers (eq. (7)), got "
            f"{manipulator.name!r} without (a tip body: eq. (6))"
        )
    rod = manipulator.rod
    name = manipulator.name
    tab = conditioning_table(
        {name: layout}, rod, sigma=sigma, n_samples=n_samples, q_max=q_max, seed=seed
    )
    tab["over_bound"] = tab["crb_std_median_rad_per_m"] > max_bound
    q = _condition_samples(rod, n_samples, q_max, seed)  # the frames of the table
    radii = np.hypot(layout.p_array[:, 1], layout.p_array[:, 2])
    radius = float(np.median(radii[radii > 0])) if np.any(radii > 0) else 12e-3
    starts = np.asarray(rod.segment_starts, dtype=float)
    messages, rows = [], []
    if not bool(tab["well_posed"].iloc[0]):
        messages.append(
            f"{name}: the marker layout is singular (the marker Jacobian of eq. (7) loses "
            "rank over the sampled strains or at the straight rod, where every take "
            "starts): some strains cannot be told apart from the markers"
        )
    for seg, grp in tab[tab["over_bound"]].groupby("segment"):
        i = int(seg) - 1
        worst = grp.loc[grp["crb_std_median_rad_per_m"].idxmax()]
        before = float(worst["crb_std_median_rad_per_m"])
        for f in fractions:
            s_new = float(starts[i] + f * rod.lengths[i])
            for a in angles_deg:
                ar = np.deg2rad(a)
                p_new = (0.0, radius * np.cos(ar), radius * np.sin(ar))
                trial = MarkerLayout(
                    (*layout.names, "candidate"), (*layout.s, s_new), (*layout.p_local, p_new)
                )
                _, crb = marker_conditioning(rod, trial, q, sigma)
                after = float(np.max(np.median(crb[:, i, :], axis=0)))
                rows.append(
                    {
                        "segment": int(seg),
                        "s_m": s_new,
                        "angle_deg": float(a),
                        "radius_m": radius,
                        "bound_before": before,
                        "bound_after": after,
                    }
                )
        best = min((r for r in rows if r["segment"] == int(seg)), key=lambda r: r["bound_after"])
        n_tried = len(fractions) * len(angles_deg)
        messages.append(
            f"{name}, segment {int(seg)}: the Cramér-Rao bound of {worst['axis']} is "
            f"{before:.2f} rad/m for {1e3 * sigma:g} mm marker noise (median over strains in "
            f"+-{q_max:g} rad/m), above {max_bound:g} rad/m: the markers pin this segment's "
            f"strains down poorly. One more marker at s = {1e3 * best['s_m']:.0f} mm "
            f"({1e3 * radius:.0f} mm off the axis at {best['angle_deg']:.0f} deg) lowers the "
            f"segment's worst bound to {best['bound_after']:.2f} rad/m (best of {n_tried} "
            "positions tried)"
        )
    cand = pd.DataFrame(
        rows, columns=["segment", "s_m", "angle_deg", "radius_m", "bound_before", "bound_after"]
    )
    return LayoutCheck(tab, cand, messages, float(max_bound))


# =============================================================================== frames
@dataclass(frozen=True, eq=False)
class BaseCalibration:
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
        the per-frame calibrations (:func:`calibrate_tip`) or the residual of the
        body-offset fit (:func:`calibrate_bodies`).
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
        :data:`CALIB_MAX_STD_DEG`, :data:`CALIB_MAX_STD_MM` or
        :data:`CALIB_MAX_CONDITION`: too little motion to see the offsets.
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

    def offsets_table(self) -> pd.DataFrame:
        """One row per rigid body: the offset's rotation vector (deg) and pivot (mm) in
        its rod frame, their standard deviations (NaN: not estimated) and the source."""
        rows = []
        for name, g in self.body_offsets.items():
            rv = np.rad2deg(Rotation.from_matrix(g[:3, :3]).as_rotvec())
            sd = self.offset_std.get(name, np.full(6, np.nan))
            row = {"body": name, "source": self.offset_source.get(name, "")}
            for i, ax in enumerate("xyz"):
                row[f"rot_{ax}_deg"] = float(rv[i])
            for i, ax in enumerate("xyz"):
                row[f"pivot_{ax}_mm"] = float(1e3 * g[i, 3])
            for i, ax in enumerate("xyz"):
                row[f"rot_{ax}_std_deg"] = float(sd[i])
            for i, ax in enumerate("xyz"):
                row[f"pivot_{ax}_std_mm"] = float(sd[3 + i])
            rows.append(row)
        return pd.DataFrame(rows)


def _ref_frames(n_ref: int | None, n: int) -> int:
    if n_ref is None:
        return n
    return int(max(1, min(n, n_ref)))


def _finite_poses(g: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(g), axis=(-2, -1))


def reference_frames(
    points: np.ndarray, *, tol_m: float | None = None, max_frames: int | None = None
) -> int:
    """Number of frames at the start of a take in which the rod still holds its first pose.

    ``points`` (n, k, 3) are tracked positions in the Base body's frame (the tip body's
    origin, or the markers; m; NaN where occluded). The reference pose lasts until any
    point, averaged over 9 frames, has moved more than ``tol_m`` from its average over the
    first 9 frames; ``tol_m`` defaults to 6 times the per-coordinate marker noise (from the
    frame-to-frame differences of the first frames), at least 0.5 mm. At least 3 frames
    (or ``n``) and at most ``max_frames``.
    A take whose motion starts at once (no held pose) gets only its first few frames,
    which are nearly straight; a held pose gets all of its frames.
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
        csum = np.cumsum(np.where(ok, x, 0.0), axis=0)
        ccnt = np.cumsum(ok, axis=0)
        pad = lambda a: np.concatenate([np.zeros_like(a[:1]), a], axis=0)  # noqa: E731
        csum, ccnt = pad(csum), pad(ccnt)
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


def calibrate_tip(
    g_base: np.ndarray,
    g_tip: np.ndarray,
    length: float,
    tip_to_rod_tip: np.ndarray | None = None,
) -> BaseCalibration:
    """Base calibration of a one-segment rod from reference frames where it is straight.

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
    """
    g_base = as_batch(g_base, (4, 4), "g_base", finite=False).reshape(-1, 4, 4)
    g_tip = as_batch(g_tip, (4, 4), "g_tip", finite=False).reshape(-1, 4, 4)
    D = np.eye(4) if tip_to_rod_tip is None else as_batch(tip_to_rod_tip, (4, 4), "tip offset")
    ok = _finite_poses(g_base) & _finite_poses(g_tip)
    if not np.any(ok):
        raise InputError("calibrate_tip: no reference frame with both Base and Tip tracked")
    back = exp_se3(np.array([0.0, 0.0, 0.0, -float(length), 0.0, 0.0]))
    C = inverse_se3(g_base[ok]) @ g_tip[ok] @ D @ back
    rot = Rotation.from_matrix(C[:, :3, :3])
    mean = np.eye(4)
    mean[:3, :3] = rot.mean().as_matrix()
    mean[:3, 3] = C[:, :3, 3].mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((C[:, :3, 3] - mean[:3, 3]) ** 2, axis=1))))
    offsets = {"Base": inverse_se3(mean), "Tip": inverse_se3(D)}
    source = {"Base": "estimated", "Tip": "given" if tip_to_rod_tip is not None else "identity"}
    return BaseCalibration(
        mean, D, int(ok.sum()), spread, "tip", body_offsets=offsets, offset_source=source
    )


#: :func:`process_take` warns when a body offset estimated from the take has a stated
#: standard deviation (:attr:`BaseCalibration.offset_std`) above these: rotation, deg ...
CALIB_MAX_STD_DEG = 0.5
#: ... pivot, mm ...
CALIB_MAX_STD_MM = 0.5
#: ... or a condition number of the fit (:attr:`BaseCalibration.condition`) above this.
CALIB_MAX_CONDITION = 1e4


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


def calibrate_bodies(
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
) -> BaseCalibration:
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
    BaseCalibration
        ``method="bodies"``, with ``body_offsets``, ``offset_std``, ``condition`` and
        ``poorly_determined``.
    """
    from scipy.optimize import least_squares

    L = float(positive_lengths([length], "length")[0])
    gb = as_batch(g_base, (4, 4), "g_base", finite=False).reshape(-1, 4, 4)
    gtp = as_batch(g_tip, (4, 4), "g_tip", finite=False).reshape(-1, 4, 4)
    if gb.shape != gtp.shape:
        raise InputError(
            f"calibrate_bodies: expected as many Base as Tip poses, got {gb.shape[0]} and "
            f"{gtp.shape[0]}"
        )
    ok = _finite_poses(gb) & _finite_poses(gtp)
    n_ref = int(max(1, min(int(n_ref), gb.shape[0])))
    ref = np.flatnonzero(ok[:n_ref])
    if ref.size == 0:
        raise InputError("calibrate_bodies: no reference frame with both Base and Tip tracked")
    A = np.full_like(gb, np.nan)
    A[ok] = inverse_se3(gb[ok]) @ gtp[ok]
    if ref.size > 200:
        ref = ref[np.linspace(0, ref.size - 1, 200).round().astype(int)]
    A0 = _mean_pose(A[ref])
    TL = exp_se3(np.array([0.0, 0.0, 0.0, L, 0.0, 0.0]))
    TLi = inverse_se3(TL)
    given_b = None if base_offset is None else as_batch(base_offset, (4, 4), "base offset")
    given_t = None if tip_offset is None else as_batch(tip_offset, (4, 4), "tip offset")
    # starting offsets: at rest O_B A0 O_T^-1 = T_L
    if given_b is not None:
        OB0 = given_b
    elif given_t is not None:
        OB0 = TL @ given_t @ inverse_se3(A0)
    else:
        OB0 = np.eye(4)
    OT0 = given_t if given_t is not None else TLi @ OB0 @ A0
    # free parameters: (which rotation components, pivot?) per body
    if given_b is not None:
        b_rot, b_piv = [], False
    elif given_t is not None:
        b_rot, b_piv = [0, 1, 2], True
    else:
        b_rot, b_piv = [], True  # the Base body's axes are the clamp's
    t_rot, t_piv = ([], False) if given_t is not None else ([0, 1, 2], True)
    n_p = len(b_rot) + 3 * b_piv + len(t_rot) + 3 * t_piv

    def offsets(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = 0
        out = []
        for g0, rot, piv in ((OB0, b_rot, b_piv), (OT0, t_rot, t_piv)):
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

    ex = np.array([L, 0.0, 0.0])
    if max_strain is None:
        max_strain = np.pi / L
    with np.errstate(invalid="ignore"):
        G0 = OB0 @ A[ok] @ inverse_se3(OT0)
        k0 = np.full((gb.shape[0], 3), np.nan)
        k0[ok] = log_se3(G0)[:, :3] / L
        cand = np.flatnonzero(
            ok & (np.arange(gb.shape[0]) >= n_ref) & np.all(np.abs(k0) <= max_strain, axis=1)
        )
    mot = _spread_frames(k0, cand, float(bin_rad_per_m), int(max_frames))
    A_ref, A_mot = A[ref], A[mot]

    def residual(theta: np.ndarray) -> np.ndarray:
        OB, OT = offsets(theta)
        OTi = inverse_se3(OT)
        xr = log_se3(OB @ A_ref @ OTi)
        xm = log_se3(OB @ A_mot @ OTi)
        return np.concatenate(
            [(L * xr[:, :3]).ravel(), (xr[:, 3:] - ex).ravel(), (xm[:, 3:] - ex).ravel()]
        )

    theta = np.zeros(n_p)
    std = np.full(n_p, np.nan)
    cond = float("nan")
    if n_p:
        r0 = residual(theta)
        if r0.size > n_p:
            sol = least_squares(residual, theta, method="lm", x_scale="jac")
            theta, J, r = sol.x, sol.jac, sol.fun
            s2 = float(r @ r) / max(r.size - n_p, 1)
            _, S, Vt = np.linalg.svd(J, full_matrices=False)
            with np.errstate(divide="ignore", invalid="ignore"):
                var = np.sum((Vt.T / np.where(S > 0, S, 0.0)) ** 2, axis=1) * s2
                cn = np.linalg.norm(J, axis=0)
                Sn = np.linalg.svd(J / np.where(cn > 0, cn, 1.0), compute_uv=False)
                cond = float(Sn[0] / Sn[-1]) if Sn[-1] > 0 else float("inf")
            std = np.sqrt(np.where(np.isfinite(var), var, np.inf))
        else:
            std[:] = np.inf
            cond = float("inf")
    OB, OT = offsets(theta)
    res_all = residual(theta)
    # standard deviations per body: rotation (deg) then pivot (mm), NaN where not fitted
    sd = {}
    i = 0
    for name, rot, piv in (("Base", b_rot, b_piv), ("Tip", t_rot, t_piv)):
        v = np.full(6, np.nan)
        v[rot] = np.rad2deg(std[i : i + len(rot)])
        i += len(rot)
        if piv:
            v[3:] = 1e3 * std[i : i + 3]
            i += 3
        sd[name] = v
    rot_sd = np.concatenate([sd["Base"][:3], sd["Tip"][:3]])
    piv_sd = np.concatenate([sd["Base"][3:], sd["Tip"][3:]])
    poor = bool(
        n_p > 0
        and (
            not cond <= CALIB_MAX_CONDITION
            or np.any(np.nan_to_num(rot_sd, nan=0.0) > CALIB_MAX_STD_DEG)
            or np.any(np.nan_to_num(piv_sd, nan=0.0) > CALIB_MAX_STD_MM)
        )
    )
    source = {
        "Base": "given" if given_b is not None else "estimated",
        "Tip": "given" if given_t is not None else "estimated",
    }
    return BaseCalibration(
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
        poorly_determined=poor,
    )


def calibrate_markers(
    g_base: np.ndarray,
    markers_world: np.ndarray,
    rod: Rod,
    layout: MarkerLayout,
    base_offset: np.ndarray | None = None,
) -> BaseCalibration:
    """Base calibration from markers in the straight reference pose (Kabsch/Procrustes).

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
    g_base : (n, 4, 4) Base rigid-body poses in the mocap world (m).
    markers_world : (n, M, 3) marker positions in the mocap world (m), NaN if occluded.
    base_offset : (4, 4), optional
        The measured pose of the Base body in the rod's base frame.
    """
    g_base = as_batch(g_base, (4, 4), "g_base", finite=False).reshape(-1, 4, 4)
    x = as_batch(markers_world, (len(layout), 3), "markers_world", finite=False)
    x = x.reshape(-1, len(layout), 3)
    ok = _finite_poses(g_base)
    if not np.any(ok):
        raise InputError("calibrate_markers: the Base rigid body is not tracked in any frame")
    gi = inverse_se3(g_base[ok])
    yb = np.einsum("kab,kmb->kma", gi[:, :3, :3], x[ok]) + gi[:, None, :3, 3]
    Y = np.nanmean(np.where(np.isfinite(yb), yb, np.nan), axis=0) if yb.size else yb
    seen = np.all(np.isfinite(Y), axis=1)
    if seen.sum() < 3:
        raise InputError(
            f"calibrate_markers: expected at least 3 markers seen in the reference pose, got "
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
    return BaseCalibration(
        C,
        None,
        int(ok.sum()),
        res,
        "markers",
        body_offsets={"Base": inverse_se3(C)},
        offset_source={"Base": source},
    )


def markers_in_rod_frame(
    g_base: np.ndarray, markers_world: np.ndarray, calib: BaseCalibration | None
) -> np.ndarray:
    """Marker positions in the rod's base frame: ``(g_w,B C)^-1 x``, ``(n, M, 3)`` (m);
    NaN where the marker or the Base body is missing. ``calib=None``: ``g_base`` already
    is the rod's base frame (``C`` the identity)."""
    g = g_base if calib is None else g_base @ calib.base_to_rod
    ok = _finite_poses(g)
    gi = np.full_like(g, np.nan)
    gi[ok] = inverse_se3(g[ok])
    return np.einsum("kab,kmb->kma", gi[:, :3, :3], markers_world) + gi[:, None, :3, 3]


# =============================================================================== eq. (6)
def strains_from_tip(
    g_base: np.ndarray, g_tip: np.ndarray, length: float, base_calib: BaseCalibration
) -> np.ndarray:
    """Strain of a one-segment rod from the Base and Tip rigid bodies, eq. (6).

    ``g_tr = (g_w,B C)^-1 g_w,T D`` is the tip frame in the rod's base frame and
    ``xi_1 = log(g_tr)^vee / L_1``; the angular part is the strain.

    Parameters
    ----------
    g_base, g_tip : (n, 4, 4) poses in the mocap world (m); NaN where occluded.
    length : L_1 (m).
    base_calib : from :func:`calibrate_tip`.

    Returns
    -------
    (n, 1, 3) array
        ``(k1, k2, k3)`` (rad/m); NaN where either body is missing.
    """
    g_base = as_batch(g_base, (4, 4), "g_base", finite=False)
    g_tip = as_batch(g_tip, (4, 4), "g_tip", finite=False)
    D = np.eye(4) if base_calib.tip_to_rod_tip is None else base_calib.tip_to_rod_tip
    g_rb = g_base @ base_calib.base_to_rod
    ok = _finite_poses(g_rb) & _finite_poses(g_tip)
    q = np.full((*ok.shape, 3), np.nan)
    if np.any(ok):
        g_tr = inverse_se3(g_rb[ok]) @ g_tip[ok] @ D
        q[ok] = strain_and_residual_from_relative_pose(g_tr, length)[0]
    return q[..., None, :]


# =============================================================================== clocks
#: :attr:`ClockMap.drift_source` of a drift fitted on the take's own window lags.
DRIFT_FITTED = "fitted on this take"
#: :attr:`ClockMap.drift_source` of a map without drift (not fitted, no prior).
DRIFT_NONE = "none"
#: :attr:`ClockMap.drift_source` of a map made by hand (``ClockMap(offset, drift)``).
DRIFT_GIVEN = "given"


def drift_from_take(name: str) -> str:
    """:attr:`ClockMap.drift_source` of a drift taken from another take: ``"from take <name>"``."""
    return f"from take {name}"


@dataclass(frozen=True)
class ClockMap:
    """Affine map from the board clock to the mocap clock.

    ``t_mocap = offset + (1 + drift) * t_board`` (s). ``lags`` holds, per window used, the
    board time of its centre, the measured lag ``t_mocap - t_board`` (s) and the peak
    correlation; ``residual_s`` is the RMS misfit of the lags to the line. ``correlation``
    is that of the field with the field its model in the mocap features predicts at the
    map, over the whole take (NaN when the map was found without features): near 1 when
    the field follows the tracked strains, lower when the two files are not of the same
    take (:func:`process_take` checks it).

    How it was found: ``drift_source`` is :data:`DRIFT_FITTED` (``"fitted on this take"``),
    ``"from take <name>"`` (:func:`drift_from_take`, a prior from a longer take of the same
    board), :data:`DRIFT_NONE` (``"none"``: drift 0) or :data:`DRIFT_GIVEN` (made by hand);
    ``drift_se`` is the standard error of the slope of the take's own window lags (NaN where
    it was not tested); ``method`` is ``"field model"``, ``"activity correlation"`` or
    ``"given"``; ``window_s`` the window length; ``t_board_first`` the board time of the
    take's first sensor line (s), so that :attr:`first_line_mocap_s` gives the offset in a
    form that does not depend on how long the board had been running.
    """

    offset: float
    drift: float
    residual_s: float = float("nan")
    lags: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    correlation: float = float("nan")
    drift_source: str = DRIFT_GIVEN
    drift_se: float = float("nan")
    method: str = "given"
    window_s: float = float("nan")
    t_board_first: float = float("nan")

    def to_mocap(self, t_board: np.ndarray) -> np.ndarray:
        return self.offset + (1.0 + self.drift) * np.asarray(t_board, dtype=float)

    def to_board(self, t_mocap: np.ndarray) -> np.ndarray:
        return (np.asarray(t_mocap, dtype=float) - self.offset) / (1.0 + self.drift)

    def with_first_line(self, t_board_first: float) -> ClockMap:
        """The same map with ``t_board_first`` set (the board time of the first line, s)."""
        from dataclasses import replace

        return replace(self, t_board_first=float(t_board_first))

    @property
    def drift_ppm(self) -> float:
        """The drift in parts per million, ``1e6 drift``."""
        return 1e6 * self.drift

    @property
    def first_line_mocap_s(self) -> float:
        """Mocap (Motive) time of the take's first sensor line (s; NaN when
        ``t_board_first`` is unknown): the offset relative to the first line. ``offset``
        itself is the mocap time at board time 0, the board's start, and reads as about
        -4.2e3 s on a board that had been running for 70 minutes."""
        return float(self.to_mocap(self.t_board_first))

    def summary(self) -> str:
        """One line for people: the Motive time of the first sensor line, the drift and
        where it came from, the window-lag misfit."""
        first = self.first_line_mocap_s
        head = (
            f"Motive time of the first sensor line {first:.4f} s"
            if np.isfinite(first)
            else f"offset {self.offset:.4f} s (first sensor line unknown)"
        )
        text = f"{head}, drift {self.drift_ppm:+.1f} ppm ({self.drift_source})"
        if np.isfinite(self.residual_s):
            text += f", window lags {1e3 * self.residual_s:.2f} ms RMS about the line"
        return text


def _activity_field(t: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dB = np.diff(B.reshape(B.shape[0], -1, 3), axis=0)
    dt = np.diff(t)
    rate = np.nansum(np.linalg.norm(dB, axis=-1), axis=1) / np.where(dt > 0, dt, np.nan)
    return 0.5 * (t[1:] + t[:-1]), rate


def _activity_motion(t: np.ndarray, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if motion.ndim == 1:
        return t, motion
    pts = motion.reshape(motion.shape[0], -1, 3)
    v = np.linalg.norm(np.diff(pts, axis=0), axis=-1) / np.diff(t)[:, None]
    with np.errstate(invalid="ignore"):
        cnt = np.sum(np.isfinite(v), axis=1)
        speed = np.where(cnt > 0, np.nansum(v, axis=1) / np.maximum(cnt, 1), np.nan)
    return 0.5 * (t[1:] + t[:-1]), speed


def _on_grid(t: np.ndarray, x: np.ndarray, grid: np.ndarray, sigma: float) -> np.ndarray:
    ok = np.isfinite(x) & np.isfinite(t)
    g = np.interp(grid, t[ok], x[ok])
    g = np.log(np.maximum(g, 1e-12 * max(float(np.max(g)), 1e-300)))
    g = gaussian_filter1d(g, sigma) - gaussian_filter1d(g, 10.0 * sigma) if sigma > 0 else g
    g = g - g.mean()
    s = g.std()
    return g / s if s > 0 else g


def _smooth_nan(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (``sigma`` in samples) that skips NaN samples and
    leaves NaN where less than half of the kernel's weight is data."""
    ok = np.isfinite(x)
    num = gaussian_filter1d(np.where(ok, x, 0.0), sigma, axis=0, mode="nearest")
    den = gaussian_filter1d(ok.astype(float), sigma, axis=0, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[den < 0.5] = np.nan
    return out


def _default_degree(k: int) -> int:
    """Polynomial degree of the field model in ``k`` features: 3 up to three features
    (a sensor on its own segment's strains), 2 up to nine, else 1."""
    return 3 if k <= 3 else 2 if k <= 9 else 1


class _FieldModel:
    """Least-squares polynomial maps from mocap-side features to the field, and the field
    they predict on the mocap timeline (used to align the two clocks).

    ``groups`` is a list of ``(field columns, feature columns)``: each group of field
    columns (a sensor's three axes, say) is fitted on its own features only.
    """

    def __init__(self, t_mocap, feats, degree, groups):
        self.t = t_mocap
        ok = np.all(np.isfinite(feats), axis=1)
        self.mu = feats[ok].mean(axis=0)
        self.sd = feats[ok].std(axis=0) + 1e-300
        self.z = (feats - self.mu) / self.sd
        self.degree = degree
        self.groups = groups
        self.phi_m = []
        for _, fc in groups:
            zg = self.z[:, fc]
            okm = np.all(np.isfinite(zg), axis=1)
            Phi = np.full((zg.shape[0], _n_terms(len(fc), degree)), np.nan)
            Phi[okm] = poly_features(zg[okm], degree)
            self.phi_m.append(Phi)

    def fit(self, t_query, Y, stride=1):
        """Fit ``Y (n, c)`` at mocap times ``t_query``; return the prediction on the mocap
        timeline ``(m, c)`` (NaN where a feature is missing)."""
        tq, Yq = t_query[::stride], Y[::stride]
        P = np.full((self.z.shape[0], Y.shape[1]), np.nan)
        for (yc, _), Phi_m in zip(self.groups, self.phi_m, strict=True):
            Phi = _interp_rows(tq, self.t, Phi_m)
            ok = np.all(np.isfinite(Phi), axis=1) & np.all(np.isfinite(Yq[:, yc]), axis=1)
            if ok.sum() < 4 * Phi.shape[1]:
                raise InputError(
                    "estimate_clock_map: too few samples where both streams overlap to fit "
                    "the field against the mocap features"
                )
            A, Yo = Phi[ok], Yq[ok][:, yc]
            G = A.T @ A
            G[np.diag_indices_from(G)] += 1e-9 * np.trace(G) / G.shape[0]  # tiny ridge
            W = np.linalg.solve(G, A.T @ Yo)
            P[:, yc] = Phi_m @ W
        return P


def _n_terms(k: int, degree: int) -> int:
    from math import comb

    return comb(k + degree, degree)


def _interp_rows(tq: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Linear interpolation of the rows of ``v`` (m, c) at ``tq``; NaN outside ``t`` or
    next to a NaN sample."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    w = ((tq - t[i]) / (t[i + 1] - t[i]))[:, None]
    out = (1.0 - w) * v[i] + w * v[i + 1]
    out[(tq < t[0]) | (tq > t[-1])] = np.nan
    return out


def _sse_lag(tq, Y, tP, P, lags):
    """Mean squared misfit ``|Y - P(tq + lag)|^2`` per lag, over the samples valid at all
    lags (so that the curves compare the same samples)."""
    preds = [_interp_rows(tq + d, tP, P) for d in lags]
    ok = np.all(np.isfinite(Y), axis=1)
    for p in preds:
        ok &= np.all(np.isfinite(p), axis=1)
    if ok.sum() < 10:
        return np.full(len(lags), np.nan), int(ok.sum())
    return np.array([np.mean(np.sum((Y[ok] - p[ok]) ** 2, axis=1)) for p in preds]), int(ok.sum())


def _parabola_min(x: np.ndarray, y: np.ndarray) -> float:
    k = int(np.nanargmin(y))
    if 0 < k < len(y) - 1 and np.all(np.isfinite(y[k - 1 : k + 2])):
        den = y[k - 1] - 2 * y[k] + y[k + 1]
        if den > 0:
            return float(x[k] + 0.5 * (y[k - 1] - y[k + 1]) / den * (x[1] - x[0]))
    return float(x[k])


def _refine_by_field_model(
    ts,
    Bv,
    tm,
    feats,
    offset,
    *,
    degree,
    groups,
    window_s,
    search_s,
    fit_drift,
    min_drift_span_s,
    max_lag_s=None,
    max_drift=5e-4,
    max_samples=16000,
    drift_sigmas=3.0,
    drift_prior=None,
    prior_source=DRIFT_GIVEN,
):
    """Offset and drift refined by matching the field to its polynomial model in the mocap
    features (see :func:`estimate_clock_map`). Returns ``offset, drift, residual, lags,
    correlation, drift_se, drift_source``."""
    Y = Bv.reshape(Bv.shape[0], -1)
    Y = (Y - np.nanmean(Y, axis=0)) / (np.nanstd(Y, axis=0) + 1e-300)
    feats = feats.reshape(feats.shape[0], -1)
    if groups is None:
        groups = [(np.arange(Y.shape[1]), np.arange(feats.shape[1]))]
    model = _FieldModel(tm, feats, degree, groups)
    tc = 0.5 * (ts[0] + ts[-1])  # lag(t) = a + b (t - tc): a and b decouple
    a = offset  # lag at tc (drift 0 so far)
    lag_start = float(tm[0] - ts[0])  # both streams starting together
    b = 0.0
    stride = max(1, ts.size // max_samples)
    tsub, Ysub = ts[::stride], Y[::stride]

    def cost(a_, b_, sub=1, with_rows=False):
        tq = tsub[::sub] + a_ + b_ * (tsub[::sub] - tc)
        try:
            P = model.fit(tq, Ysub[::sub])
        except InputError:  # too little overlap at this trial map
            return (np.nan, 0) if with_rows else np.nan
        sse, rows = _sse_lag(tq, Ysub[::sub], tm, P, [0.0])
        return (sse[0], rows) if with_rows else sse[0]

    def search(f, centre, half, step):
        x = centre + np.arange(-half, half + 0.5 * step, step)
        y = np.array([f(v) for v in x])
        if not np.any(np.isfinite(y)):  # too little overlap at every trial: keep
            return float(centre)
        return _parabola_min(x, np.where(np.isfinite(y), y, np.nanmax(y)))

    # the model is refitted at every trial map (a model fitted at a wrong lag absorbs
    # part of it and pulls the minimum towards that lag)
    # coarse: the activity lag (``offset``) can pick a false peak on a short or slow
    # take, so scan the model misfit over the whole plausible range on a coarse grid too
    n_sub = max(1, tsub.size // 1000)
    half = float(max_lag_s) if max_lag_s is not None else min(0.5 * (ts[-1] - ts[0]), 60.0)
    step = 0.1 if half <= 20.0 else 0.2
    grid = np.concatenate(
        [lag_start + np.arange(-half, half + 0.5 * step, step), a + np.arange(-1.0, 1.01, 0.1)]
    )
    c_grid, n_grid = np.array([cost(v, b, n_sub, with_rows=True) for v in grid]).T
    # a trial that overlaps the other stream in few samples fits them too easily
    c_grid[n_grid < 0.7 * np.max(n_grid)] = np.nan
    if np.any(np.isfinite(c_grid)):
        a = float(grid[np.nanargmin(c_grid)])
    a = search(lambda v: cost(v, b, 4), a, min(search_s, 0.3), 0.05)
    a = search(lambda v: cost(v, b, 2), a, 0.06, 0.01)
    a = search(lambda v: cost(v, b), a, 0.01, 0.002)
    a = search(lambda v: cost(v, b), a, 0.002, 0.0004)
    span_all = float(ts[-1] - ts[0])
    if window_s is None:
        window_s = float(np.clip(span_all / 6.0, 5.0, 30.0))

    @functools.cache  # the drift test, its fit and the diagnostic share maps
    def window_lags(a_, b_):
        # the lag of each window (50 % overlap) against the model fitted at the map (a_, b_)
        tq = ts + a_ + b_ * (ts - tc)
        P = model.fit(tq[::stride], Y[::stride])
        lags = np.arange(-0.03, 0.0305, 0.001)
        rows = []
        w0 = ts[0]
        while w0 + window_s <= ts[-1] + 1e-9:
            sel = (ts >= w0) & (ts < w0 + window_s)
            sse, n_ok = _sse_lag(tq[sel], Y[sel], tm, P, lags)
            if n_ok >= 0.5 * sel.sum() and np.all(np.isfinite(sse)):
                d = _parabola_min(lags, sse)
                t_w = float(np.mean(ts[sel]))
                rows.append((t_w, a_ + b_ * (t_w - tc) + d, 1.0 - float(np.min(sse)) / Y.shape[1]))
            w0 += 0.5 * window_s
        return np.asarray(rows).reshape(-1, 3)

    se = float("nan")
    if fit_drift is None:
        # fit the drift only where the take is long enough and the window lags of the
        # offset-only map show a slope (a flat, noisy misfit otherwise walks the drift
        # search to its bounds): |slope| above drift_sigmas standard errors
        fit_own = span_all >= min_drift_span_s
        if fit_own:
            W0 = window_lags(a, 0.0)
            fit_own = len(W0) >= 4
            if fit_own:
                slope, se = _slope_se(W0[:, 0], W0[:, 1])
                fit_own = abs(slope) > drift_sigmas * se
    else:
        fit_own = bool(fit_drift)
    a0 = a
    if fit_own:
        # the drift from the slope of the window lags (the misfit of the whole take is too
        # flat in the drift to search it directly), the offset searched again at it
        for _ in range(3):
            Wd = window_lags(a, b)
            if len(Wd) < 3:
                break
            c1 = np.polyfit(Wd[:, 0] - tc, Wd[:, 1], 1)
            b = float(np.clip(c1[0], -max_drift, max_drift))
            a = search(lambda v, b=b: cost(v, b), float(c1[1]), 0.004, 0.0004)
    source = DRIFT_FITTED if fit_own else DRIFT_NONE
    # the prior (the board's drift from a longer take) unless the drift was asked for, or
    # the take's own drift is significant and differs from it by drift_sigmas errors
    if drift_prior is not None and fit_drift is not True:
        if not fit_own or abs(b - drift_prior) <= drift_sigmas * se:
            b, source = float(drift_prior), prior_source
            a = search(lambda v: cost(v, b), a0, 0.004, 0.0004)
    # window lags against the final model (a diagnostic of the line's fit)
    W = window_lags(a, b)
    line = a + b * (W[:, 0] - tc)
    resid = float(np.sqrt(np.mean((W[:, 1] - line) ** 2))) if len(W) else float("nan")
    corr = _model_correlation(model, tsub + a + b * (tsub - tc), Ysub)
    return a - b * tc, b, resid, W, corr, se, source


def _slope_se(t: np.ndarray, lag: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of ``lag`` on ``t`` and its standard error (NaN below three
    points)."""
    x = np.asarray(t, dtype=float) - np.mean(t)
    y = np.asarray(lag, dtype=float) - np.mean(lag)
    sxx = float(np.sum(x**2))
    if len(x) < 3 or sxx <= 0:
        return float("nan"), float("nan")
    slope = float(np.sum(x * y) / sxx)
    r = y - slope * x
    return slope, float(np.sqrt(np.sum(r**2) / (len(x) - 2) / sxx))


def _model_correlation(model: _FieldModel, tq: np.ndarray, Y: np.ndarray) -> float:
    """Correlation of the standardised field ``Y (n, c)`` at mocap times ``tq`` with the
    field the model, fitted there, predicts (all columns pooled); NaN without overlap."""
    try:
        P = _interp_rows(tq, model.t, model.fit(tq, Y))
    except InputError:
        return float("nan")
    ok = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(Y), axis=1)
    if ok.sum() < 2:
        return float("nan")
    y = Y[ok] - Y[ok].mean(axis=0)
    p = P[ok] - P[ok].mean(axis=0)
    den = float(np.sqrt(np.sum(y * y) * np.sum(p * p)))
    return float(np.sum(y * p) / den) if den > 0 else 0.0


def estimate_clock_map(
    t_sensor: np.ndarray,
    B: np.ndarray,
    t_mocap: np.ndarray,
    motion: np.ndarray,
    *,
    window_s: float | None = None,
    search_s: float = 1.0,
    max_lag_s: float | None = None,
    grid_hz: float = 50.0,
    smooth_s: float = 0.1,
    min_corr: float = 0.3,
    fit_drift: bool | None = None,
    min_drift_span_s: float = 120.0,
    min_drift_span_model_s: float = 90.0,
    features: np.ndarray | None = None,
    feature_groups: list | None = None,
    degree: int | None = None,
    feature_smooth_s: float = 0.04,
    drift_sigmas: float = 3.0,
    drift_ppm: float | None = None,
    drift_from: str | None = None,
) -> ClockMap:
    """Offset and drift of the mocap clock against the board clock.

    The field's rate of change ``sum_sensors |dB/dt|`` (board clock) and the mocap motion
    (mocap clock) rise and fall together. Both are put on a ``grid_hz`` grid,
    log-compressed, band-passed (Gaussian ``smooth_s`` minus Gaussian ``10 smooth_s``) and
    standardised; a full cross-correlation gives a coarse lag,
    then windows of ``window_s`` along the take each give a lag (searched within
    ``search_s`` of the coarse one, refined by a parabola through the peak); the line
    ``lag = t_mocap - t_board = offset + drift t_board`` is fitted to the window lags by
    least squares with rounds of 3-MAD outlier rejection. ``window_s`` defaults to a sixth
    of the take, between 5 and 30 s. The drift is fitted when ``fit_drift`` is true, or by
    default when the windows span at least ``min_drift_span_s`` (a crystal's 1e-4 moves the
    lag by only 12 ms over 120 s, less than the scatter of one window's lag); otherwise,
    and with fewer than three windows, only the offset is estimated (drift 0).

    With ``features`` (m, k), mocap-side quantities that the field is a smooth function of
    (the strains, eq. (6)/(7)), the coarse lag is refined by matching the field to a
    polynomial in them (degree ``degree``, default 3 up to three features per group; per
    sensor the columns ``feature_groups[i]``), refitted at every trial map; the map with
    the smallest misfit wins (docs/groundtruth.md). The drift is then fitted when the
    take spans ``min_drift_span_model_s`` or more and the lags of windows along the take
    (against the offset-only map) have a slope of more than ``drift_sigmas`` standard
    errors; it is the slope of the window lags (the misfit of the whole take is too flat
    in the drift to search directly), refined twice. Before that, the features and the field
    are both smoothed by a Gaussian of ``feature_smooth_s`` (zero phase, so no lag of its
    own): frame-to-frame scatter of fitted strains (marker noise through eq. (7)) flattens
    the misfit curve until its minimum wanders by several ms, and the motion is far slower
    than the smoothing.

    The drift is the board crystal's, the same on every take of a board, but a short take
    cannot measure it (100 ppm moves the lag by 6 ms over 60 s, the scatter of a few window
    lags). ``drift_ppm`` gives it from a longer take of the same board (``drift_from``: that
    take's name, recorded as ``drift_source = "from take <name>"``; :func:`process_rig_takes`
    passes the longest take's): the offset is still found on this take, at that drift. The
    take's own drift is used instead only where it is fitted by the rule above (long enough,
    significant slope) and differs from ``drift_ppm`` by more than ``drift_sigmas`` of its
    standard errors, or where ``fit_drift`` is true. ``fit_drift=False`` with ``drift_ppm``
    uses the prior. Without the features the same holds with ``min_drift_span_s`` for the
    rule (the line through the window lags, no significance test; it is used in place of
    the prior only where it differs from it by ``drift_sigmas`` standard errors).

    Parameters
    ----------
    t_sensor : (n,) board timestamps (s), increasing.
    B : (n, n_sensors, 3) field (T); NaN rows are skipped.
    t_mocap : (m,) mocap timestamps (s), increasing.
    motion : (m,) motion signal (for example marker speed, m/s) or (m, k, 3) positions
        (m) whose mean speed is used.
    max_lag_s : bound on the coarse lag ``|t_mocap - t_board - (t_mocap[0] - t_sensor[0])|``
        (s); the whole take by default.
    drift_ppm : prior drift of the board (ppm of ``drift``: ``t_mocap = offset + (1 +
        drift_ppm 1e-6) t_board``), within +-500 ppm; ``None``: none.
    drift_from : name of the take ``drift_ppm`` was estimated on (``drift_source``
        ``"from take <name>"``; without it ``"given"``).

    Returns
    -------
    ClockMap
        With ``drift_source``, ``drift_se``, ``method``, ``window_s`` and
        ``t_board_first = t_sensor[0]``.
    """
    ts = as_batch(t_sensor, (), "t_sensor (s)").ravel()
    tm = as_batch(t_mocap, (), "t_mocap (s)").ravel()
    prior, prior_source = _drift_prior(drift_ppm, drift_from)
    Bv = as_batch(B, (3,), "B (T)", finite=False)
    mo = as_batch(motion, (), "motion", finite=False)
    if Bv.shape[0] != ts.size or mo.shape[0] != tm.size:
        raise InputError(
            f"estimate_clock_map: expected B with {ts.size} rows and motion with {tm.size}, "
            f"got {Bv.shape[0]} and {mo.shape[0]}"
        )
    ta, a = _activity_field(ts, Bv)
    tb, m = _activity_motion(tm, mo)
    dt = 1.0 / grid_hz
    ts0, tm0 = ts[0], tm[0]
    ua = np.arange(0.0, ts[-1] - ts0, dt)
    um = np.arange(0.0, tm[-1] - tm0, dt)
    if ua.size < 10 or um.size < 10:
        raise InputError("estimate_clock_map: expected at least 10 grid samples of each stream")
    sig = smooth_s * grid_hz
    A = _on_grid(ta - ts0, a, ua, sig)
    Mg = _on_grid(tb - tm0, m, um, sig)

    # coarse lag c: A(u) ~ Mg(u + c), c in grid steps
    xc = correlate(Mg, A, mode="full", method="fft")
    lags = np.arange(-A.size + 1, Mg.size)
    if max_lag_s is not None:
        keep = np.abs(lags) <= max_lag_s * grid_hz
        xc, lags = xc[keep], lags[keep]
    c0 = int(lags[np.argmax(xc)])
    if features is not None:
        fv = np.asarray(features, dtype=float)
        if fv.shape[0] != tm.size:
            raise InputError(
                f"estimate_clock_map: expected features with {tm.size} rows (one per mocap "
                f"frame), got {fv.shape}"
            )
        fv = fv.reshape(tm.size, -1)
        Bm = Bv
        if feature_smooth_s > 0:
            fv = _smooth_nan(fv, feature_smooth_s / float(np.median(np.diff(tm))))
            Bm = _smooth_nan(
                Bv.reshape(ts.size, -1), feature_smooth_s / float(np.median(np.diff(ts)))
            ).reshape(Bv.shape)
        n_s = Bv.reshape(Bv.shape[0], -1, 3).shape[1]
        groups = None
        if feature_groups is not None:
            if len(feature_groups) != n_s:
                raise InputError(
                    f"feature_groups: expected one list of feature columns per sensor "
                    f"({n_s}), got {len(feature_groups)}"
                )
            groups = [
                (np.arange(3 * i, 3 * i + 3), np.asarray(fc, dtype=np.int64).ravel())
                for i, fc in enumerate(feature_groups)
            ]
        k = fv.shape[1] if groups is None else max(g[1].size for g in groups)
        deg = _default_degree(k) if degree is None else int(degree)
        offset, drift, resid, W, corr, se, source = _refine_by_field_model(
            ts,
            Bm,
            tm,
            fv,
            tm0 - ts0 + c0 * dt,
            degree=deg,
            groups=groups,
            max_lag_s=max_lag_s,
            window_s=window_s,
            search_s=search_s,
            fit_drift=fit_drift,
            min_drift_span_s=min_drift_span_model_s,
            drift_sigmas=drift_sigmas,
            drift_prior=prior,
            prior_source=prior_source,
        )
        win = float(np.clip((ts[-1] - ts0) / 6.0, 5.0, 30.0)) if window_s is None else window_s
        return ClockMap(
            offset, drift, resid, W, corr, source, se, "field model", float(win), float(ts0)
        )
    if window_s is None:
        window_s = float(np.clip(ua[-1] / 6.0, 5.0, 30.0))
    meta = {"method": "activity correlation", "window_s": float(window_s), "t_board_first": ts0}

    nw = round(window_s * grid_hz)
    ns = round(search_s * grid_hz)
    rows = []
    for s0 in range(0, max(1, A.size - nw + 1), max(1, nw // 2)):
        aw = A[s0 : s0 + nw]
        lo = s0 + c0 - ns
        hi = s0 + c0 + ns + aw.size
        if lo < 0 or hi > Mg.size or aw.std() == 0:
            continue
        seg = Mg[lo:hi]
        cs = np.correlate(seg, aw - aw.mean(), mode="valid")
        csum = np.cumsum(np.concatenate([[0.0], seg]))
        csq = np.cumsum(np.concatenate([[0.0], seg * seg]))
        mean = (csum[nw:] - csum[:-nw]) / nw
        var = (csq[nw:] - csq[:-nw]) / nw - mean**2
        r = cs / (nw * aw.std() * np.sqrt(np.maximum(var, 1e-300)))
        k = int(np.argmax(r))
        if k == 0 or k == r.size - 1 or r[k] < min_corr:
            continue
        den = r[k - 1] - 2 * r[k] + r[k + 1]
        frac = 0.5 * (r[k - 1] - r[k + 1]) / den if den < 0 else 0.0
        lag_steps = c0 - ns + k + frac
        tc = ts0 + (s0 + 0.5 * (aw.size - 1)) * dt
        rows.append((tc, tm0 - ts0 + lag_steps * dt, r[k]))
    if not rows:
        raise InputError(
            f"estimate_clock_map: no window of {window_s:g} s correlates (peak >= "
            f"{min_corr}); the take is too short or too still to align"
        )
    W = np.asarray(rows)
    span = float(W[:, 0].max() - W[:, 0].min())
    fit_own = span >= min_drift_span_s if fit_drift is None else bool(fit_drift)

    def at_drift(b: float, source: str, se: float) -> ClockMap:  # offset only, drift b
        lag = W[:, 1] - b * W[:, 0]
        med = float(np.median(lag))
        keep = np.abs(lag - med) <= max(3 * 1.4826 * np.median(np.abs(lag - med)), 1e-4)
        off = float(np.mean(lag[keep]))
        return ClockMap(off, b, float(np.std(lag[keep])), W[keep], float("nan"), source, se, **meta)

    if len(W) < 3 or not fit_own:
        if prior is not None:
            return at_drift(prior, prior_source, float("nan"))
        return at_drift(0.0, DRIFT_NONE, float("nan"))
    keep = np.ones(len(W), dtype=bool)
    for _ in range(3):
        coef = np.polyfit(W[keep, 0], W[keep, 1], 1)
        res = W[:, 1] - np.polyval(coef, W[:, 0])
        mad = np.median(np.abs(res[keep] - np.median(res[keep])))
        new = np.abs(res) <= max(3 * 1.4826 * mad, 1e-4)
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
    coef = np.polyfit(W[keep, 0], W[keep, 1], 1)
    drift, offset = float(coef[0]), float(coef[1])
    se = _slope_se(W[keep, 0], W[keep, 1])[1]
    if prior is not None and fit_drift is not True and not abs(drift - prior) > drift_sigmas * se:
        return at_drift(prior, prior_source, se)
    resid = float(np.sqrt(np.mean((W[keep, 1] - np.polyval(coef, W[keep, 0])) ** 2)))
    return ClockMap(offset, drift, resid, W[keep], float("nan"), DRIFT_FITTED, se, **meta)


def _drift_prior(drift_ppm: object, drift_from: object) -> tuple[float | None, str]:
    """The checked prior drift (dimensionless, or ``None``) and its ``drift_source``."""
    if drift_ppm is None:
        return None, DRIFT_NONE
    try:
        v = float(drift_ppm)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(drift_ppm, bool) or not abs(v) <= 500.0:
        raise InputError(f"drift_ppm: expected a number of ppm in [-500, 500], got {drift_ppm!r}")
    if drift_from is None:
        return 1e-6 * v, DRIFT_GIVEN
    return 1e-6 * v, drift_from_take(str(drift_from))


def resample(
    t_target: np.ndarray,
    t_source: np.ndarray,
    values: np.ndarray,
    *,
    max_gap: float | None = None,
) -> tuple[np.ndarray, int]:
    """Linear interpolation of ``values`` onto ``t_target`` that never bridges a gap.

    Parameters
    ----------
    t_target : (k,) times on the source's clock (s): map board times first with
        :meth:`ClockMap.to_mocap`.
    t_source : (n,) increasing source times (s).
    values : (n, ...) samples; NaN marks an occluded or unfitted sample.
    max_gap : largest source spacing to interpolate across (s); default 1.5 times the
        median spacing, so dropped frames count as gaps.

    Returns
    -------
    out : (k, ...) array
        NaN where a bracketing sample is NaN, the bracketing samples are further apart
        than ``max_gap``, or ``t_target`` lies outside the source's span.
    n_missing : int
        Number of target samples with any NaN.
    """
    tt = as_batch(t_target, (), "t_target (s)", finite=False).ravel()
    ts = as_batch(t_source, (), "t_source (s)").ravel()
    v = np.asarray(values, dtype=float)
    if v.shape[0] != ts.size:
        raise InputError(f"values: expected {ts.size} rows (one per source time), got {v.shape}")
    if ts.size < 2 or np.any(np.diff(ts) <= 0):
        raise InputError("t_source (s): expected at least two strictly increasing times")
    gap = 1.5 * float(np.median(np.diff(ts))) if max_gap is None else float(max_gap)
    i = np.clip(np.searchsorted(ts, tt, side="right") - 1, 0, ts.size - 2)
    w = (tt - ts[i]) / (ts[i + 1] - ts[i])
    inside = np.isfinite(tt) & (tt >= ts[0]) & (tt <= ts[-1]) & (ts[i + 1] - ts[i] <= gap)
    wb = w.reshape(-1, *([1] * (v.ndim - 1)))
    with np.errstate(invalid="ignore"):
        out = (1.0 - wb) * v[i] + wb * v[i + 1]
    # a NaN neighbour poisons the sample even with weight 0
    nan_nb = ~np.isfinite(v[i]) | ~np.isfinite(v[i + 1])
    out = np.where(nan_nb, np.nan, out)
    out[~inside] = np.nan
    missing = ~np.all(np.isfinite(out.reshape(out.shape[0], -1)), axis=1)
    return out, int(missing.sum())


# =============================================================================== tables
def training_table(
    t: np.ndarray,
    B: np.ndarray,
    q: np.ndarray,
    *,
    seq: np.ndarray | None = None,
    sensor_status: np.ndarray | None = None,
    fit_status: np.ndarray | None = None,
    fit_rms_m: np.ndarray | None = None,
    q_sd: np.ndarray | None = None,
    label_status: np.ndarray | None = None,
) -> pd.DataFrame:
    """The processed training table (docs/groundtruth.md), one row per sensor sample.

    Parameters
    ----------
    t : (n,) sensor time on the board clock (s).
    B : (n, S, 3) field per sensor (T).
    q : (n, N, 3) strains per segment (rad/m), NaN where there is no ground truth.
    seq, sensor_status, fit_status, fit_rms_m : optional quality columns, (n,), (n, S),
        (n,) and (n,).
    q_sd : (n, N, 3), optional
        Standard deviation of each strain label (rad/m): columns ``q{i}_{a}_sd``.
    label_status : (n,), optional
        :data:`LABEL_OK`, :data:`LABEL_UNCERTAIN`, :data:`LABEL_BRIDGED` or
        :data:`LABEL_NONE` per row (column ``label_status``); ``label_ok`` is
        ``truth_ok`` and the status :data:`LABEL_OK` or :data:`LABEL_BRIDGED`. Without
        it ``label_ok`` equals ``truth_ok``.
    """
    t = np.asarray(t, dtype=float).ravel()
    B = np.asarray(B, dtype=float)
    q = np.asarray(q, dtype=float)
    n = t.size
    if B.shape[0] != n or B.ndim != 3 or B.shape[-1] != 3:
        raise InputError(f"B (T): expected shape ({n}, S, 3), got {B.shape}")
    if q.shape[0] != n or q.ndim != 3 or q.shape[-1] != 3:
        raise InputError(f"q (rad/m): expected shape ({n}, N, 3), got {q.shape}")
    cols: dict[str, np.ndarray] = {"t": t}
    if seq is not None:
        cols["seq"] = np.asarray(seq).astype(np.int64)
    for i in range(B.shape[1]):
        for a, ax in enumerate("xyz"):
            cols[f"B{i + 1}_{ax}"] = B[:, i, a]
    for i in range(q.shape[1]):
        for a in range(3):
            cols[f"q{i + 1}_{a + 1}"] = q[:, i, a]
    sensor_ok = np.all(np.isfinite(B.reshape(n, -1)), axis=1)
    if sensor_status is not None:
        st = np.asarray(sensor_status).astype(np.uint8).reshape(n, -1)
        for i in range(st.shape[1]):
            cols[f"st{i + 1}"] = st[:, i]
        sensor_ok &= np.all((st & 0x10) == 0, axis=1)  # ERROR bit (SPEC section 4)
    truth_ok = np.all(np.isfinite(q.reshape(n, -1)), axis=1)
    if fit_status is not None:
        cols["fit_status"] = np.asarray(fit_status).astype(np.int8)
    if fit_rms_m is not None:
        cols["fit_rms_m"] = np.asarray(fit_rms_m, dtype=float)
    if q_sd is not None:
        sd = np.asarray(q_sd, dtype=float)
        if sd.shape != q.shape:
            raise InputError(f"q_sd (rad/m): expected shape {q.shape}, got {sd.shape}")
        for i in range(q.shape[1]):
            for a in range(3):
                cols[f"q{i + 1}_{a + 1}_sd"] = sd[:, i, a]
    label_ok = truth_ok.copy()
    if label_status is not None:
        ls = np.asarray(label_status).astype(np.int8).ravel()
        if ls.shape != (n,):
            raise InputError(f"label_status: expected shape ({n},), got {ls.shape}")
        cols["label_status"] = ls
        label_ok &= (ls == LABEL_OK) | (ls == LABEL_BRIDGED)
    cols["sensor_ok"] = sensor_ok
    cols["truth_ok"] = truth_ok
    cols["valid"] = sensor_ok & truth_ok
    cols["label_ok"] = label_ok
    return pd.DataFrame(cols)


@dataclass(frozen=True, eq=False)
class ProcessedTake:
    """What :func:`process_take` found: the table and how it was made."""

    table: pd.DataFrame
    clock: ClockMap
    calibration: BaseCalibration
    fit: MarkerFit | None
    counts: dict
    #: The smoothed eq. (7) ground truth (:func:`hallnb.data.smoother.smooth_strains`) where
    #: the table holds it (``ground_truth="smoothed"``, marker takes), else None.
    smoothed: object | None = None


def _nearest(t_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_src, t), 1, t_src.size - 1)
    return np.where(np.abs(t - t_src[i - 1]) <= np.abs(t_src[i] - t), i - 1, i)


#: Below this correlation of the field with its model in the tracked strains
#: (:attr:`ClockMap.correlation`) :func:`process_take` refuses a take unless forced.
MIN_CLOCK_CORRELATION = 0.95
#: Below this correlation :func:`process_take` warns (docs/groundtruth.md).
WARN_CLOCK_CORRELATION = 0.98


def _check_correlation(
    clock: ClockMap, serial: Path, motive: Path, min_correlation: float, force: bool
) -> None:
    """Refuse (or, forced, warn about) a take whose field does not follow its strains."""
    r = clock.correlation
    if not np.isfinite(r) or r >= max(min_correlation, WARN_CLOCK_CORRELATION):
        return
    if r < min_correlation:
        what = (
            f"{serial} and {motive}: the field does not follow the tracked strains (expected "
            f"a correlation of at least {min_correlation:g} of the field with its model in "
            f"the strains at the clock map, got {r:.3f}); are the serial capture and the "
            "mocap export of the same take?"
        )
        if not force:
            raise InputError(f"{what} process_take(..., force=True) processes it anyway")
        what += " Processed anyway (force=True)."
    else:
        what = (
            f"{serial} and {motive}: the field follows the tracked strains less well than "
            f"usual (correlation {r:.3f}, below {WARN_CLOCK_CORRELATION:g}); check that "
            "they are of the same take"
        )
    warnings.warn(what, HallnbWarning, stacklevel=3)


def _check_calibration(calib: BaseCalibration, motive: Path) -> None:
    """Warn about a take whose body offsets its motion does not determine."""
    if not calib.poorly_determined:
        return
    sd = np.concatenate([v for _, v in sorted(calib.offset_std.items())])
    rot = float(np.nanmax(np.concatenate([sd[:3], sd[6:9], [0.0]])))
    piv = float(np.nanmax(np.concatenate([sd[3:6], sd[9:12], [0.0]])))
    warnings.warn(
        f"{motive}: the rigid bodies' offsets from the rod are poorly determined by this "
        f"take (expected standard deviations up to {CALIB_MAX_STD_DEG:g} deg and "
        f"{CALIB_MAX_STD_MM:g} mm and a condition number up to {CALIB_MAX_CONDITION:g}, "
        f"got {rot:.3g} deg, {piv:.3g} mm and {calib.condition:.3g} from "
        f"{calib.n_motion_frames} frames of motion): the take bends the rod too little or "
        "in too few directions, so the tip position (and, with a large rotation "
        "uncertainty, the strains) may be off; give the offsets in manipulator.json "
        "(rigid_bodies, docs/data.md) or calibrate on a take that bends the rod every way",
        HallnbWarning,
        stacklevel=3,
    )


def process_take(
    take_dir: str | Path,
    out: str | Path | None = None,
    *,
    ref_s: float | None = None,
    base: str = "tracked",
    clock: ClockMap | None = None,
    fit_options: dict | None = None,
    clock_options: dict | None = None,
    clock_max_strain: float = 60.0,
    length_units: str | None = None,
    min_correlation: float = MIN_CLOCK_CORRELATION,
    force: bool = False,
    drift_ppm: float | None = None,
    drift_from: str | None = None,
    manipulator: str | Path | Manipulator | None = None,
    ground_truth: str = "smoothed",
    smooth_options: dict | None = None,
) -> ProcessedTake:
    """Turn a take folder into the training table (docs/groundtruth.md).

    Reads ``manipulator.json`` (:class:`~hallnb.kernels.manipulator.Manipulator`; or
    ``manipulator``, a file or a Manipulator, when given: a rig's, docs/data.md), ``motive.csv``
    (:func:`hallnb.data.mocap.read_motive`) and ``serial.log``
    (``hallnb.rig.board.reader.read_capture``: ``t_board_s`` (n,), ``B`` (n, S, 3) T, ``seq``,
    ``status``); calibrates the base frame from the first ``ref_s`` seconds (straight
    reference pose; by default the frames before the rod first moves,
    :func:`reference_frames`) and, for one segment, the rigid bodies' offsets from the
    whole take (:func:`calibrate_bodies`; offsets given in ``manipulator.json`` are used
    as they are; a :class:`~hallnb.errors.HallnbWarning` naming ``motive.csv`` when the
    take determines them poorly, :attr:`BaseCalibration.poorly_determined`); finds the
    strains per mocap frame by eq. (6) (one segment, ``Tip`` rigid body) or eq. (7)
    (markers); estimates the clock map (unless ``clock`` is given);
    resamples the strains onto the sensor timestamps without bridging gaps; and writes the
    table to ``out`` (Parquet) when given.

    ``base="tracked"`` uses the Base body's pose of every frame; ``"static"`` its mean over
    the take (a clamp that does not move; less noise). ``length_units`` is the unit of a
    ``motive.csv`` without a ``Length Units`` key (:func:`hallnb.data.mocap.read_motive`).

    The estimated clock map's :attr:`ClockMap.correlation` (the field against its model
    in the tracked strains) tells whether ``serial.log`` and ``motive.csv`` are of the
    same take: below ``min_correlation`` (default :data:`MIN_CLOCK_CORRELATION`, 0.95)
    the take is refused with an :class:`~hallnb.errors.InputError` naming both files,
    unless ``force``; below :data:`WARN_CLOCK_CORRELATION` (0.98), or forced, a
    :class:`~hallnb.errors.HallnbWarning` is given. A ``clock`` passed in is not checked.

    ``drift_ppm`` (and ``drift_from``, the name of the take it was found on) is the board's
    clock drift from a longer take of the same rig, for a take too short to measure its own
    (:func:`estimate_clock_map`; :func:`process_rig_takes` does this for a rig's takes).

    ``ground_truth`` (marker takes): ``"smoothed"`` (default) estimates the strains of the
    whole take at once with a motion prior (:func:`hallnb.data.smoother.smooth_strains`, options
    ``smooth_options``), starting from the per-frame eq. (7) fit; ``"per-frame"`` keeps the
    per-frame fit, as the paper does. Either way the table gets each label's standard
    deviation (``q{i}_{a}_sd``) and ``label_status`` (docs/groundtruth.md); for the
    per-frame fit the standard deviation is the smoother's covariance model at the
    per-frame strains and no frame is bridged. One-segment (eq. (6)) takes have no
    standard deviation (NaN) and status ok wherever there is a strain.
    """
    from hallnb.data.mocap import read_motive
    from hallnb.rig.board.reader import read_capture  # the capture reader (rig stage)

    take_dir = Path(take_dir)
    try:
        r_min = float(min_correlation)
    except (TypeError, ValueError):
        r_min = float("nan")
    if not -1.0 <= r_min <= 1.0:
        raise InputError(f"min_correlation: expected a number in [-1, 1], got {min_correlation!r}")
    if ground_truth not in ("smoothed", "per-frame"):
        raise InputError(f"ground_truth: expected 'smoothed' or 'per-frame', got {ground_truth!r}")
    man = _manipulator_of(take_dir, manipulator)
    mo = read_motive(take_dir / "motive.csv", length_units=length_units)
    cap = read_capture(take_dir / "serial.log")
    t_board = np.asarray(cap.t_board_s, dtype=float)
    B = np.asarray(cap.B, dtype=float)

    g_base = mo.rigid_body_poses(man.base_body)
    if base == "static":
        ok = _finite_poses(g_base)
        if not np.any(ok):
            raise InputError(f"{mo.path}: the {man.base_body} rigid body is never tracked")
        mean = np.eye(4)
        mean[:3, :3] = Rotation.from_matrix(g_base[ok, :3, :3]).mean().as_matrix()
        mean[:3, 3] = g_base[ok, :3, 3].mean(axis=0)
        g_base = np.broadcast_to(mean, g_base.shape).copy()
    elif base != "tracked":
        raise InputError(f"base: expected 'tracked' or 'static', got {base!r}")
    fit = None
    smoothed = None
    gi = np.full_like(g_base, np.nan)
    okb = _finite_poses(g_base)
    gi[okb] = inverse_se3(g_base[okb])

    def n_reference(points_world: np.ndarray) -> int:
        if ref_s is not None:
            return max(1, int(np.sum(mo.time < mo.time[0] + ref_s)))
        pb = np.einsum("kab,kmb->kma", gi[:, :3, :3], points_world) + gi[:, None, :3, 3]
        return reference_frames(pb, max_frames=int(np.sum(mo.time < mo.time[0] + 5.0)))

    if man.markers is None:
        if man.tip_body is None:
            raise InputError(f"{take_dir}: manipulator has neither markers nor a tip body")
        g_tip = mo.rigid_body_poses(man.tip_body)
        # the tip body's origin and two points 20 mm off it: twisting moves only these
        arm = np.array([[0.0, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.02]])
        pts = np.einsum("kab,mb->kma", g_tip[:, :3, :3], arm) + g_tip[:, None, :3, 3]
        n_ref = n_reference(pts)
        calib = calibrate_bodies(
            g_base,
            g_tip,
            man.lengths[0],
            n_ref,
            base_offset=man.body_offset(man.base_body),
            tip_offset=man.body_offset(man.tip_body),
        )
        _check_calibration(calib, take_dir / "motive.csv")
        q_m = strains_from_tip(g_base, g_tip, man.lengths[0], calib)
        motion = g_tip[:, :3, 3]
        fit_status = np.zeros(mo.n_frames, dtype=np.int8)
        fit_rms = np.full(mo.n_frames, np.nan)
        q_sd = np.full(q_m.shape, np.nan)
        has_q = np.all(np.isfinite(q_m.reshape(len(q_m), -1)), axis=1)
        label = np.where(has_q, LABEL_OK, LABEL_NONE)
    else:
        x = mo.marker_positions(man.markers.names)
        n_ref = n_reference(x)
        calib = calibrate_markers(
            g_base[:n_ref], x[:n_ref], man.rod, man.markers, man.body_offset(man.base_body)
        )
        y = markers_in_rod_frame(g_base, x, calib)
        fit = fit_strains(
            y, man.rod, man.markers, **{"bound": man.strain_bound, **(fit_options or {})}
        )
        from hallnb.data.smoother import smooth_strains

        try:
            smoothed = smooth_strains(
                y,
                man.rod,
                man.markers,
                fit,
                bound=man.strain_bound,
                per_frame_only=ground_truth == "per-frame",
                **(smooth_options or {}),
            )
        except InputError as exc:
            raise InputError(f"{take_dir / 'motive.csv'}: {exc}") from None
        q_m = smoothed.q
        q_sd = smoothed.sd
        label = smoothed.status
        motion = x
        fit_status = fit.status
        r2 = np.where(np.isfinite(fit.residual), fit.residual**2, 0.0)
        n_r = np.sum(np.isfinite(fit.residual), axis=1)
        fit_rms = np.where(n_r > 0, np.sqrt(r2.sum(axis=1) / np.maximum(n_r, 1)), np.nan)
    if clock is None:
        # the field is a smooth function of the strains of the sensor's own segment: match
        # it to a polynomial in them (see estimate_clock_map)
        seg_of_sensor, _ = man.rod.segment_of(np.asarray(man.sensor_s, dtype=float))
        feats = q_m.reshape(q_m.shape[0], -1).copy()
        # frames with implausible strains (a wrong minimum) would only blur the model
        feats[np.any(np.abs(feats) > clock_max_strain, axis=1)] = np.nan
        opts = {
            "features": feats,
            "feature_groups": [[3 * j, 3 * j + 1, 3 * j + 2] for j in seg_of_sensor],
            "drift_ppm": drift_ppm,
            "drift_from": drift_from,
            **(clock_options or {}),
        }
        clock = estimate_clock_map(t_board, B, mo.time, motion, **opts)
        _check_correlation(
            clock, take_dir / "serial.log", take_dir / "motive.csv", r_min, bool(force)
        )
    elif not np.isfinite(clock.t_board_first) and t_board.size:
        clock = clock.with_first_line(float(t_board[0]))
    tq = clock.to_mocap(t_board)
    q_s, n_missing = resample(tq, mo.time, q_m)
    near = _nearest(mo.time, tq)
    label_s = np.where(
        np.all(np.isfinite(q_s.reshape(len(q_s), -1)), axis=1), label[near], LABEL_NONE
    )
    table = training_table(
        t_board,
        B,
        q_s,
        seq=getattr(cap, "seq", None),
        sensor_status=getattr(cap, "status", None),
        fit_status=fit_status[near],
        fit_rms_m=fit_rms[near],
        q_sd=np.where(np.isfinite(q_s), q_sd[near], np.nan),
        label_status=label_s,
    )
    counts = {
        "sensor_samples": int(t_board.size),
        "mocap_frames": int(mo.n_frames),
        "samples_without_truth": n_missing,
        "valid_samples": int(table["valid"].sum()),
        "reference_frames": int(n_ref),
        "ground_truth": "eq. (6)" if fit is None else ground_truth,
        "labels_flagged": int(np.sum(table["valid"] & ~table["label_ok"])),
        **({} if fit is None else {f"fit_{k}": v for k, v in fit.counts.items()}),
        **(
            {}
            if smoothed is None
            else {f"smooth_{k}": v for k, v in smoothed.counts.items() if k != "steps"}
        ),
    }
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        table.to_parquet(out, index=False)
    return ProcessedTake(table, clock, calib, fit, counts, smoothed)


def _manipulator_of(take_dir: Path, manipulator: str | Path | Manipulator | None) -> Manipulator:
    """The take's rig: ``manipulator`` when given (a Manipulator or its file), else the
    take folder's ``manipulator.json``."""
    if isinstance(manipulator, Manipulator):
        return manipulator
    path = manipulator if manipulator is not None else take_dir / "manipulator.json"
    return Manipulator.load(path)


# =============================================================================== a rig's takes
def _take_span_s(take_dir: Path) -> float:
    """Board-time span of a take's sensor lines (s)."""
    from hallnb.rig.board.reader import read_capture

    if not (take_dir / "serial.log").exists():
        raise InputError(f"{take_dir}: not a take folder (no serial.log; see docs/data.md)")
    t = np.asarray(read_capture(take_dir / "serial.log").t_board_s, dtype=float)
    return float(t.max() - t.min()) if t.size else 0.0


def process_rig_takes(
    take_dirs: list[str | Path],
    out_dir: str | Path | None = None,
    *,
    manipulators: list[str | Path | Manipulator | None] | None = None,
    **options: object,
) -> dict[str, ProcessedTake]:
    """Process the takes of one rig, the board's clock drift measured on the longest.

    The drift is the board crystal's, the same on every take, but a take shorter than
    ``min_drift_span_model_s`` (90 s), or one whose window lags show no significant slope,
    cannot measure it and gets drift 0 (docs/groundtruth.md). So the longest take (by the
    board-time span of ``serial.log``) is processed first; where its drift was fitted
    (``drift_source == "fitted on this take"``), every other take is processed with it as
    the prior (``drift_ppm``, ``drift_from=<its folder name>``; :func:`estimate_clock_map`):
    each take still gets its own offset, and its own drift only where that is fitted and
    differs from the prior by more than ``drift_sigmas`` (3) standard errors.

    Parameters
    ----------
    take_dirs : take folders of one rig (one board), named uniquely.
    out_dir : when given, each table goes to ``<out_dir>/<name>.parquet`` and its clock
        file to ``<out_dir>/<name>.clock.json`` (:func:`write_clock_json`).
    manipulators : per take, its rig (a ``manipulator.json`` or a Manipulator; ``None``:
        the take folder's own), as :func:`process_take`'s ``manipulator``.
    **options : passed to :func:`process_take` for every take (not ``clock``,
        ``drift_ppm``, ``drift_from`` or ``manipulator``, which this sets).

    Returns
    -------
    dict
        Folder name -> :class:`ProcessedTake`, in the order of ``take_dirs``; each one's
        ``counts["process_s"]`` is its processing wall time (s).
    """
    import time

    folders = [Path(d) for d in take_dirs]
    if not folders:
        raise InputError("take_dirs: expected at least one take folder, got none")
    names = [f.name for f in folders]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"take_dirs: expected folders with distinct names, got {dup} twice")
    mans = list(manipulators) if manipulators is not None else [None] * len(folders)
    if len(mans) != len(folders):
        raise InputError(f"manipulators: expected one per take ({len(folders)}), got {len(mans)}")
    bad = sorted({"clock", "drift_ppm", "drift_from", "out", "manipulator"} & set(options))
    if bad:
        raise InputError(f"process_rig_takes: {bad} are set per take here; expected none of them")
    spans = [_take_span_s(f) for f in folders]
    first = int(np.argmax(spans))
    order = [first] + [i for i in range(len(folders)) if i != first]
    done: dict[str, ProcessedTake] = {}
    prior: dict[str, object] = {}
    for i in order:
        folder = folders[i]
        out = None if out_dir is None else Path(out_dir) / f"{folder.name}.parquet"
        t0 = time.perf_counter()
        res = process_take(
            folder,
            out,
            manipulator=mans[i],
            **prior,
            **options,  # type: ignore[arg-type]
        )
        res.counts["process_s"] = time.perf_counter() - t0
        if out is not None:
            write_clock_json(res, out.with_suffix(".clock.json"), take=folder.name)
        if i == first and res.clock.drift_source == DRIFT_FITTED:
            prior = {"drift_ppm": res.clock.drift_ppm, "drift_from": folder.name}
        done[folder.name] = res
    return {n: done[n] for n in names}


# =============================================================================== clock.json
#: The ``format`` of a clock file (docs/data.md).
CLOCK_FORMAT = "hallnb-clock 1"


def _finite_or_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def write_clock_json(
    processed: ProcessedTake | ClockMap, path: str | Path, *, take: str | None = None
) -> Path:
    """Write the clock map of a processed take to a JSON file (format in docs/data.md).

    The relation is ``t_motive = offset_s + (1 + drift_ppm 1e-6) t_board`` with ``t_board``
    the ``t_us`` of serial.log in seconds (unwrapped) and ``t_motive`` in the Motive CSV's
    own time base, ``Frame / Export Frame Rate``; ``first_line_motive_s`` is the Motive time
    of the first sensor line (``first_line_board_s``), the offset a person can check
    against the recording. How the map was found: ``method``, ``window_s``, the window lags
    ``windows``, their RMS ``window_lag_rms_ms`` about the line, ``correlation``, and where
    the drift came from (``drift_source``, ``drift_se_ppm``).

    Parameters
    ----------
    processed : a :class:`ProcessedTake` (the board time of the first line is its
        table's first ``t`` when the map does not hold it) or a :class:`ClockMap`.
    path : the file to write (its folder is made).
    take : the take's name, recorded as ``take``.

    Returns
    -------
    Path
    """
    if isinstance(processed, ProcessedTake):
        clock = processed.clock
        if not np.isfinite(clock.t_board_first) and len(processed.table):
            clock = clock.with_first_line(float(processed.table["t"].iloc[0]))
    elif isinstance(processed, ClockMap):
        clock = processed
    else:
        raise InputError(
            f"write_clock_json: expected a ProcessedTake or a ClockMap, got {type(processed)}"
        )
    W = np.asarray(clock.lags, dtype=float).reshape(-1, 3)
    doc = {
        "format": CLOCK_FORMAT,
        "take": take,
        "relation": "t_motive = offset_s + (1 + drift_ppm * 1e-6) * t_board",
        "t_board": "serial.log t_us * 1e-6 (s), unwrapped",
        "t_motive": "motive.csv Frame / Export Frame Rate (s)",
        "first_line_board_s": _finite_or_none(clock.t_board_first),
        "first_line_motive_s": _finite_or_none(clock.first_line_mocap_s),
        "offset_s": float(clock.offset),
        "drift_ppm": float(clock.drift_ppm),
        "drift_source": clock.drift_source,
        "drift_se_ppm": _finite_or_none(1e6 * clock.drift_se),
        "method": clock.method,
        "window_s": _finite_or_none(clock.window_s),
        "window_lag_rms_ms": _finite_or_none(1e3 * clock.residual_s),
        "correlation": _finite_or_none(clock.correlation),
        "windows_columns": ["t_board_s", "lag_s", "score"],
        "windows": [[_finite_or_none(v) for v in row] for row in W],
    }
    # one key per line, one window per line
    lines = [f" {json.dumps(k)}: {json.dumps(v)}" for k, v in doc.items() if k != "windows"]
    rows = ",\n".join(f"  {json.dumps(r)}" for r in doc["windows"])
    lines.append(f' "windows": [\n{rows}\n ]' if rows else ' "windows": []')
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("{\n" + ",\n".join(lines) + "\n}\n")
    return path


def _clock_number(doc: dict, key: str, path: Path, *, optional: bool = False) -> float:
    if key not in doc:
        raise InputError(f"{path}: field {key!r}: expected a number, got nothing (missing)")
    v = doc[key]
    if v is None and optional:
        return float("nan")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        want = "a number or null" if optional else "a number"
        raise InputError(f"{path}: field {key!r}: expected {want}, got {v!r}")
    return float(v)


def read_clock_json(path: str | Path) -> ClockMap:
    """The :class:`ClockMap` of a clock file written by :func:`write_clock_json`.

    Every field the map needs is checked; a message names the file and the field.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such clock file") from None
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{path}: line {exc.lineno}: expected JSON (a clock file, docs/data.md), got {exc.msg}"
        ) from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: expected UTF-8 JSON text, got binary data") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    if doc.get("format") != CLOCK_FORMAT:
        raise InputError(
            f"{path}: field 'format': expected {CLOCK_FORMAT!r}, got {doc.get('format')!r}"
        )
    W = doc.get("windows", [])
    try:
        lags = np.asarray(W, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        raise InputError(
            f"{path}: field 'windows': expected rows of 3 numbers [t_board_s, lag_s, score]"
        ) from None
    for key in ("drift_source", "method"):
        if not isinstance(doc.get(key), str):
            raise InputError(f"{path}: field {key!r}: expected a string, got {doc.get(key)!r}")
    return ClockMap(
        offset=_clock_number(doc, "offset_s", path),
        drift=1e-6 * _clock_number(doc, "drift_ppm", path),
        residual_s=1e-3 * _clock_number(doc, "window_lag_rms_ms", path, optional=True),
        lags=lags,
        correlation=_clock_number(doc, "correlation", path, optional=True),
        drift_source=doc["drift_source"],
        drift_se=1e-6 * _clock_number(doc, "drift_se_ppm", path, optional=True),
        method=doc["method"],
        window_s=_clock_number(doc, "window_s", path, optional=True),
        t_board_first=_clock_number(doc, "first_line_board_s", path, optional=True),
    )


# =============================================================================== synthetic
def synthetic_strains(
    n_frames: int,
    n_segments: int,
    rng: np.random.Generator,
    *,
    rate_hz: float = 100.0,
    q_max: float = 10.0,
    corr_s: float = 0.5,
) -> np.ndarray:
    """Smooth random strain trajectories for checks and benchmarks, ``(n, N, 3)`` rad/m.

    Gaussian-filtered white noise (time scale ``corr_s``), standardised and squashed by
    ``q_max tanh(z / 1.5)`` so that every strain stays inside ``(-q_max, q_max)``; the
    first ``0.05 n`` frames (at most 1 s) ramp up from the straight rod.
    """
    z = rng.standard_normal((int(n_frames), int(n_segments), 3))
    z = gaussian_filter1d(z, corr_s * rate_hz, axis=0, mode="reflect")
    z /= z.std(axis=0, keepdims=True) + 1e-300
    q = q_max * np.tanh(z / 1.5)
    n_ramp = int(min(rate_hz, 0.05 * n_frames))
    if n_ramp > 1:
        q[:n_ramp] *= (0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n_ramp)))[:, None, None]
    return q
