"""The marker fit, eq. (7): strains of every frame from the marker positions, batched,
with the repairs of frames the fit left in a wrong minimum."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from hallnb.data._labels import _gaps
from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lanes import MarkerKinematics
from hallnb.kernels.lm import (
    accept,
    cholesky,
    damped_step,
    gain_ratio,
    nielsen_damping,
    predicted_reduction,
    step_model,
)
from hallnb.kernels.manipulator import MarkerLayout
from hallnb.kernels.rod import Rod

#: Status codes of :class:`MarkerFit` (per frame).
FIT_OK = 0  #: converged
FIT_MAX_ITER = 1  #: the iteration limit was reached (the last iterate is kept)
FIT_TOO_FEW_MARKERS = 2  #: fewer scalar equations than strains: NaN
FIT_ILL_CONDITIONED = 3  #: enough markers, but the Jacobian is (near) singular: NaN
#: the best fit inside the strain bound lies on it (the unbounded optimum is a strain the
#: rod cannot take, a wrong minimum): NaN
FIT_AT_BOUND = 4

#: The key of each fit status in :attr:`MarkerFit.counts`.
_FIT_COUNTS = {
    "ok": FIT_OK,
    "max_iter": FIT_MAX_ITER,
    "too_few_markers": FIT_TOO_FEW_MARKERS,
    "ill_conditioned": FIT_ILL_CONDITIONED,
    "at_bound": FIT_AT_BOUND,
}

#: Label status per frame (the ``label_status`` column of the processed table): a label
#: whose uncertainty is within the rule of docs/groundtruth.md ...
LABEL_OK = 0
#: ... one whose standard deviation exceeds it (kept, flagged: not used for training) ...
LABEL_UNCERTAIN = 1
#: ... one bridged over an occlusion gap by the smoother's motion prior, within the rule ...
LABEL_BRIDGED = 2
#: ... and no label (too few markers and no informative prior, or outside the take).
LABEL_NONE = 3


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
        """Cramér-Rao standard deviation of the strains for a marker noise.

        Parameters
        ----------
        sigma : float
            Marker noise (m, standard deviation per coordinate).

        Returns
        -------
        (n, N, 3) array
            ``sigma * crb_unit`` (rad/m).
        """
        return float(sigma) * self.crb_unit

    def residual_table(self, names: list[str] | tuple[str, ...]) -> pd.DataFrame:
        """Distance of each tracked marker from the fitted model, per marker: mean, RMS,
        95th percentile and maximum (mm) over the fitted frames.

        Parameters
        ----------
        names : sequence of str
            The markers' names, in the layout's order.

        Returns
        -------
        pandas.DataFrame
            ``marker``, ``frames``, ``mean_mm``, ``rms_mm``, ``p95_mm``, ``max_mm``.
        """
        rows = []
        for j, marker in enumerate(names):
            v = 1e3 * self.residual[:, j]
            v = v[np.isfinite(v)]
            stats = [np.nan] * 4  # a marker never seen
            if v.size:
                stats = [v.mean(), np.sqrt(np.mean(v**2)), np.percentile(v, 95), v.max()]
            keys = ("mean_mm", "rms_mm", "p95_mm", "max_mm")
            rows.append({"marker": marker, "frames": int(v.size), **dict(zip(keys, stats))})
        return pd.DataFrame(rows)


def normal_equations(J: np.ndarray, r: np.ndarray, beyond) -> tuple[np.ndarray, np.ndarray]:
    """The normal equations of eq. (7) for ``K`` frames at once (lanes last).

    Block ``(i, j)`` of ``J^T J`` sums only over ``beyond[j]``, the markers moved by
    segment ``j >= i`` (the other markers' blocks are zero): the marker chain's sparsity,
    which the dense normal equations of :func:`hallnb.kernels.lm.least_squares_batch` do
    not use. The marker fit and the smoother (:mod:`hallnb.data.smoother`) share it.

    Parameters
    ----------
    J : (M, N, 3, 3, K) array
        The (weighted) marker Jacobian (m per rad/m).
    r : (M, 3, K) array
        The (weighted) marker residuals (m).
    beyond : sequence of N index arrays
        ``beyond[j]``: the markers segment ``j`` moves
        (:attr:`hallnb.kernels.lanes.MarkerKinematics.beyond`).

    Returns
    -------
    JtJ : (3N, 3N, K) array
    Jtr : (3N, K) array
    """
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
    walks through its range of frames; all lanes take one LM iteration per step, built
    from the pieces of :mod:`hallnb.kernels.lm` (step, acceptance, gain ratio, Nielsen's
    damping)."""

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
        """Iterate until every lane has walked through its frames (or stopped)."""
        fit = self.fit
        alive = np.ones(self.f.size, dtype=bool)
        while True:
            if not np.all(alive):
                if not np.any(alive):
                    return
                if alive.sum() < 0.75 * alive.size or alive.size < 64:
                    self.keep(np.flatnonzero(alive))
                    alive = np.ones(self.f.size, dtype=bool)
            cost, H, g = self._normal_equations()
            # Levenberg-Marquardt step with Marquardt scaling diag(J^T J)
            dq, pd = damped_step(H, g, self.lam)
            # predicted reduction of the linear model; relative convergence tests
            pred = predicted_reduction(H, g, dq)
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
                self._finish(stop, conv, out_of_iter, dq, cost, H, alive)
            # trial step for the lanes still iterating on their frame
            trial = alive.copy()
            trial[stop] = False
            if np.any(trial):
                self._try(trial, dq, pd, cost, H, g)

    def _normal_equations(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cost ``(K,)``, ``J^T J (3N, 3N, K)`` and ``J^T r (3N, K)`` at the current
        iterate and frame of every lane, the strains held at the bound taken out."""
        fit = self.fit
        r = (self.p - self.y) * self.w[:, None]
        cost = np.einsum("maK,maK->K", r, r)
        Jw = self.J if fit.all_present else self.J * self.w[:, None, None, None]
        H, g = normal_equations(Jw, r, fit.kin.beyond)
        if fit.bounded:
            # strains held at the bound where the descent direction points outside it
            # (active set): those rows and columns drop out of the step
            b = fit.bound
            act = ((self.q >= b * (1 - 1e-12)) & (g < 0)) | ((self.q <= -b * (1 - 1e-12)) & (g > 0))
            if np.any(act):
                dg = np.arange(fit.n_q)
                H = np.where(act[:, None] | act[None], 0.0, H)
                H[dg, dg] = np.where(act, 1.0, H[dg, dg])
                g = np.where(act, 0.0, g)
        return cost, H, g

    def _finish(self, stop, conv, out_of_iter, dq, cost, H, alive) -> None:
        """Record the frames of lanes ``stop``; move those that go on to their next frame
        (``alive`` is cleared for the others)."""
        fit = self.fit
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
        nxt = np.where(self.step[stop] > 0, fit.ge[np.minimum(fs + 1, fit.n)], fit.le_prev(fs))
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

    def _try(self, trial, dq, pd, cost, H, g) -> None:
        """Evaluate the (capped, clipped, shortened) step of lanes ``trial``; take it where
        it lowers the cost and update the damping."""
        fit = self.fit
        kin = fit.kin
        K = self.f.size
        seg_len = np.repeat(kin.L, 3)[:, None]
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
        acc = trial & accept(cost, ct, pd)
        # gain ratio of the step (actual over predicted reduction): large residuals
        # (model error) make the Gauss-Newton model too flat along weak directions;
        # the damping follows the ratio (Nielsen) and the next step is shortened to
        # the minimum of the parabola through the cost along this one
        a, p_t = step_model(H, g, dt)
        rho = gain_ratio(cost, ct, p_t)
        with np.errstate(divide="ignore", invalid="ignore"):
            b_true = ct - cost + a
            alpha = np.where(b_true > 0, a / (2.0 * b_true), 1.0)
        self.alpha = np.where(acc, np.clip(np.nan_to_num(alpha, nan=1.0), 0.25, 1.0), 1.0)
        self.q = np.where(acc, qt, self.q)
        self.p = np.where(acc, pt, self.p)
        self.J = np.where(acc, Jt, self.J)
        self.lam = nielsen_damping(self.lam, rho, acc, trial, floor=1e-9, grow=10.0)


class _Fit:
    """Data, options and per-frame results of one :func:`fit_strains` call."""

    # the options of fit_strains, set from ``opts``
    damping: float
    warm_damping: float
    max_iter: int
    ftol: float
    xtol: float
    qtol: float
    max_step: float
    merge_tol: float
    repair_gain: float
    outlier: float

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
        # last determined frame <= f (-1 if none) and first >= f (n if none)
        self.le, ge = _gaps(det)
        self.ge = np.append(ge, n)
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
        """Fit from frames ``f`` (one lane each) on through ``[lo, hi)`` in the direction
        ``step``; ``q_start``, ``lo``, ``hi``, ``step`` and ``lam`` per lane or one for all."""
        if f.size:
            K = f.size
            q = np.ascontiguousarray(np.broadcast_to(q_start, (K, self.n_q)).T)
            lo, hi, step = (np.full(K, v, dtype=np.int64) for v in (lo, hi, step))
            lam = np.full(K, lam, dtype=float)
            _Lanes(self, f, q, lam, lo, hi, step, repair, np.full(K, float(cap))).run()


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
        L, ok = cholesky(np.ascontiguousarray(Hc.transpose(1, 2, 0)))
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
    kin = MarkerKinematics(rod, layout)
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
    blocks = _forward_pass(fit, start_q, cold_step, min_block, max_blocks)
    refitted = _repair(fit, blocks, repair_rounds, jump_factor)
    left = np.flatnonzero(determined & ~np.isfinite(fit.qe[:, 0]))
    if left.size:  # no fitted neighbour reached them: cold starts, frame by frame
        fit.sweep(left, start_q.reshape(-1), left, left + 1, 1, fit.damping, False, cold_step)
    return _marker_fit_result(fit, y, w, n_present, rcond_min, blocks[0], refitted)


def _forward_pass(
    fit: _Fit, start_q: np.ndarray, cold_step: float, min_block: int, max_blocks: int
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """The forward pass, one lane per block of frames, each started cold from ``start_q``;
    returns the number of blocks, their first frames, the first determined frame of each
    and a mask of the blocks that have one."""
    n = fit.n
    n_blocks = int(max(1, min(max_blocks, n // max(1, min_block))))
    edges = np.linspace(0, n, n_blocks + 1).round().astype(np.int64)
    starts, ends = edges[:-1], edges[1:]
    first = fit.ge[starts] if n else starts
    ok = first < ends
    fit.sweep(
        first[ok], start_q.reshape(-1), starts[ok], ends[ok], 1, fit.damping, False, cold_step
    )
    return n_blocks, starts, first, ok


def _repair(fit: _Fit, blocks: tuple, repair_rounds: int, jump_factor: float) -> int:
    """Refit from neighbours where a wrong minimum may sit and propagate improvements
    (:func:`fit_strains`); returns the number of block starts the first round improved."""
    n_blocks, starts, first, ok = blocks
    refitted = 0
    fitted_idx = np.flatnonzero(np.isfinite(fit.qe[:, 0]))
    seeds_f: list[np.ndarray] = []  # frames to refit from their predecessor (forward)
    seeds_b: list[np.ndarray] = []  # frames to refit from their successor (backward)
    if n_blocks > 1 and fitted_idx.size > 1:
        seeds_f.append(first[1:][ok[1:]])
        seeds_b.append(fit.le_prev(starts[1:]))
    for rnd in range(repair_rounds + 1 if fitted_idx.size > 1 else 0):
        more_f, more_b = _jump_seeds(fit, jump_factor) if rnd == 0 else _run_end_seeds(fit)
        seeds_f += more_f
        seeds_b += more_b
        # frames not fitted yet (the rest of a block whose lane stopped), from either side
        unfitted = np.flatnonzero(fit.det & ~np.isfinite(fit.qe[:, 0]))
        if rnd and not seeds_f and unfitted.size == 0:
            break
        seeds_f.append(unfitted)
        seeds_b.append(unfitted)
        swept = _refit_from_neighbours(fit, seeds_f, seeds_b)
        seeds_f, seeds_b = [], []
        if swept and rnd == 0:
            refitted = int(np.sum(fit.changed[first[1:][ok[1:]]]))
    return refitted


def _jump_seeds(fit: _Fit, jump_factor: float) -> tuple[list, list]:
    """Seeds of the first repair round: both sides of every jump between consecutive
    fitted frames larger than ``jump_factor`` times its running median (the largest
    rotation of a segment, rad), and the frames at the iteration limit."""
    from scipy.ndimage import median_filter

    N = fit.N
    seg = np.repeat(fit.kin.L, 3)
    fi = np.flatnonzero(np.isfinite(fit.qe[:, 0]))
    dq = np.abs(np.diff(fit.qe[fi], axis=0)) * seg
    jump = np.sqrt(np.add.reduceat(dq**2, np.arange(0, 3 * N, 3), axis=1)).max(axis=1)
    med = median_filter(jump, size=101, mode="nearest")
    t = np.flatnonzero(jump > jump_factor * med + 1e-12)
    mi = np.flatnonzero(fit.status == FIT_MAX_ITER)
    return [fi[t + 1], mi], [fi[t], mi]


def _run_end_seeds(fit: _Fit) -> tuple[list, list]:
    """Seeds of the later repair rounds: the frames just outside each run of frames the
    last round replaced, refitted from the run's ends (none when nothing changed)."""
    n = fit.n
    ch = fit.changed.copy()
    fit.changed[:] = False
    c = np.flatnonzero(ch)
    if not c.size:
        return [], []
    run_start = c[np.r_[True, np.diff(c) > 1]]
    run_end = c[np.r_[np.diff(c) > 1, True]]
    return [fit.ge[np.minimum(run_end + 1, n)]], [fit.le_prev(run_start)]


def _refit_from_neighbours(fit: _Fit, seeds_f: list, seeds_b: list) -> bool:
    """Refit the seed frames from their fitted predecessor (``seeds_f``) or successor
    (``seeds_b``) in repair mode; returns whether any frame was refitted."""
    n, determined = fit.n, fit.det
    sf, sb = (np.unique(np.concatenate([np.zeros(0, np.int64), *s])) for s in (seeds_f, seeds_b))
    sf = sf[(sf >= 0) & (sf < n)]
    sb = sb[(sb >= 0) & (sb < n)]
    src_f = fit.le_prev(sf)
    src_b = fit.ge[np.minimum(sb + 1, n)]
    okf = (src_f >= 0) & determined[sf]
    okb = (src_b < n) & determined[sb]
    okf[okf] = np.isfinite(fit.qe[src_f[okf], 0])
    okb[okb] = np.isfinite(fit.qe[src_b[okb], 0])
    sf, src_f, sb, src_b = sf[okf], src_f[okf], sb[okb], src_b[okb]
    f_all = np.concatenate([sf, sb])
    if f_all.size == 0:
        return False
    q_start = fit.qe[np.concatenate([src_f, src_b])]
    step = np.concatenate([np.ones(sf.size, np.int64), -np.ones(sb.size, np.int64)])
    fit.sweep(f_all, q_start, 0, n, step, fit.warm_damping, True, fit.max_step)
    return True


def _final_strains(fit: _Fit, y: np.ndarray, w: np.ndarray):
    """The strains ``(n, N, 3)``, model marker positions ``(n, M, 3)`` and cost ``(n,)``:
    the last, unevaluated step of converged frames is kept where it lowers the cost."""
    kin, n, N, M = fit.kin, fit.n, fit.N, fit.M
    determined = fit.det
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
    return out_q, p, c_fin


def _marker_fit_result(
    fit: _Fit,
    y: np.ndarray,
    w: np.ndarray,
    n_present: np.ndarray,
    rcond_min: float,
    n_blocks: int,
    refitted: int,
) -> MarkerFit:
    """The :class:`MarkerFit`: the final strains, the frames' status (ill-conditioned, at
    the bound) and NaN where a frame has no fit."""
    n, N, M = fit.n, fit.N, fit.M
    determined = fit.det
    out_q, p, c_fin = _final_strains(fit, y, w)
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
        **{k: int(np.sum(out_status == code)) for k, code in _FIT_COUNTS.items()},
        "frames_with_missing_markers": int(np.sum(n_present < M)),
        "blocks": int(n_blocks),
        "blocks_refitted": int(refitted),
        "frames_repaired": int(fit.n_improved),
    }
    return MarkerFit(out_q, resid, out_cost, out_status, fit.iters, n_present, smin, crb, counts)
