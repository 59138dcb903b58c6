"""Ground truth over the whole take: eq. (7) with a motion prior, and the labels' uncertainty.

The paper fits eq. (7) frame by frame (:func:`hallnb.data.markerfit.fit_strains`). Where the
markers determine a segment poorly, that fit switches between neighbouring minima for runs
of frames whose residual is as low as the right answer's. A soft rod moves smoothly at the
mocap rate, so :func:`smooth_strains` estimates the strains of all frames of a take at once:
the maximum a posteriori strains of

.. math::

    \\sum_k \\frac{w_k}{\\sigma^2} |y_k - p(q_k)|^2
    + \\sum_k \\sum_j \\frac{\\omega_{kj}}{v_j} (q_{k+1,j} - 2 q_{k,j} + q_{k-1,j})^2

with ``p(q)`` the marker positions of eq. (7) (eq. (4) along the rod), a constant-velocity
motion prior per strain (white acceleration: the second difference of each strain over
three frames has variance ``v_j``), robust weights ``w_k`` (frames whose markers the smooth
path cannot match) and ``omega_kj`` (fast flicks, which a Gaussian prior would smear), by
iteratively reweighted Gauss-Newton. Each iteration linearises eq. (7) at the current
path (one batched kinematics call over all frames) and solves one banded system over the
take (block size ``3N``, bandwidth ``6N``; LAPACK's banded Cholesky).

Where the noise levels come from (:func:`noise_levels`; nothing is taken from a truth file):

- the *marker noise* ``sigma``: the frame-to-frame scatter of the per-frame strains, from
  the second differences of each strain at lags of 1 and ``lag`` frames (the motion's part
  grows as ``lag^3``, the noise's does not), divided by the median Cramér-Rao factor
  ``sqrt((J^T J)^-1)`` of that strain; the median over the strains;
- the *process noise* ``v_j``: the same two second differences solved for the motion's part,
  at least the per-frame noise variance over ``max_window^4`` (the prior never averages over
  more than about ``max_window`` frames);
- robust (median absolute deviation) variances throughout, so that the frames in a wrong
  minimum do not set the noise levels.

The labels' uncertainty (:attr:`SmoothedStrains.sd`, :func:`label_covariance`): on a real
rig, as on the simulator, the error of eq. (7) is mostly PCAS model error, not marker
noise: the markers sit millimetres off the best constant-strain fit, the error is smooth in
time, and no motion prior removes it. The covariance has two parts: the marker noise,
``sigma^2 (J^T J)^-1`` scaled by what the prior leaves of it (:func:`smoothing_factor`),
and the model error of a strain that varies along each segment (Legendre profiles P1, P2
relative to the strain, of a size that makes the expected misfit match the markers'
residual at the label, a running median over ``resid_window`` frames).

A frame the markers do not determine (occluded, too few markers, ill-conditioned, at the
strain bound, or rejected by the robust weight) is *bridged* by the prior from its
measured neighbours ``a`` and ``b`` at ``tau_a`` and ``tau_b`` frames: its variance is the
neighbours' (interpolated) plus the prior's ``v tau_a^3 tau_b^3 / (2 (tau_a^3 +
tau_b^3))`` (two one-sided extrapolations of a white acceleration, ``v tau^3 / 2`` each
with ``v`` the second-difference variance, combined).

Label status (:data:`hallnb.data.markerfit.LABEL_OK` ...): a label whose standard deviation
on some strain exceeds ``flag_factor`` (3) times the take's median for that strain, or that
lies on the strain bound, is :data:`~hallnb.data.markerfit.LABEL_UNCERTAIN` (kept in the
tables, left out of training); a bridged frame within that limit is
:data:`~hallnb.data.markerfit.LABEL_BRIDGED`, beyond it
:data:`~hallnb.data.markerfit.LABEL_NONE`
(no strain).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solveh_banded
from scipy.ndimage import median_filter

from hallnb.data._labels import _bridge, _label_status, label_covariance, smoothing_factor
from hallnb.errors import InputError
from hallnb.kernels.rod import Rod

#: Median of |x| / sigma for a normal x: the median absolute deviation's factor.
_MAD = 0.6744897501960817


def _robust_var(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Variance from the median absolute deviation about the median, NaN ignored."""
    med = np.nanmedian(x, axis=axis, keepdims=True)
    return (np.nanmedian(np.abs(x - med), axis=axis) / _MAD) ** 2


def _second_difference(q: np.ndarray, lag: int) -> np.ndarray:
    """``q[k + 2 lag] - 2 q[k + lag] + q[k]`` along the first axis (NaN propagates)."""
    return q[2 * lag :] - 2.0 * q[lag:-lag] + q[: -2 * lag]


@dataclass(frozen=True, eq=False)
class SmoothedStrains:
    """Result of :func:`smooth_strains`, one row per mocap frame.

    Attributes
    ----------
    q : (n, N, 3) array
        Smoothed strains (rad/m); NaN where the frame has no label
        (:data:`~hallnb.data.markerfit.LABEL_NONE`).
    sd : (n, N, 3) array
        Standard deviation of each label (rad/m), see the module docs.
    cov : (n, 3N, 3N) array
        The label's covariance (rad^2/m^2); diagonal on bridged frames.
    status : (n,) int8 array
        :data:`~hallnb.data.markerfit.LABEL_OK`, ``LABEL_UNCERTAIN``, ``LABEL_BRIDGED`` or
        ``LABEL_NONE``.
    weight : (n,) array
        The robust weight of each frame's markers in the last iteration (0 for frames
        with too few markers).
    residual : (n, M) array
        Distance of each marker from the model at the smoothed strains (m).
    per_frame : MarkerFit
        The per-frame eq. (7) fit the smoother started from.
    noise : dict
        ``marker_sigma_m``, ``process_sd`` (``(N, 3)``, the standard deviation of the
        second difference of each strain per frame, rad/m), ``lag``.
    counts : dict
        Frames per status, ``iterations``, ``changed_gt_5`` (frames where some strain
        moved more than 5 rad/m from the per-frame fit), ``rejected`` (frames whose
        markers got a robust weight below 0.1).
    """

    q: np.ndarray
    sd: np.ndarray
    cov: np.ndarray
    status: np.ndarray
    weight: np.ndarray
    residual: np.ndarray
    per_frame: object
    noise: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)


def _jacobians(kin, q: np.ndarray, y: np.ndarray, w: np.ndarray, chunk: int = 20000):
    """``J^T J (n, d, d)``, ``J^T r (n, d)`` and ``|r|^2 (n,)`` at strains ``q (n, d)``
    for markers ``y (n, M, 3)`` with presence weights ``w (n, M)``, in chunks of frames."""
    from hallnb.data.markerfit import normal_equations

    n, d = q.shape
    N = d // 3
    JtJ = np.zeros((n, d, d))
    Jtr = np.zeros((n, d))
    r2 = np.zeros(n)
    res = np.zeros((n, kin.M))
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        qt = np.ascontiguousarray(q[a:b].T.reshape(N, 3, b - a))
        p, J = kin.eval(qt)
        wt = w[a:b].T  # (M, K)
        r = (np.nan_to_num(y[a:b]).transpose(1, 2, 0) - p) * wt[:, None, :]
        H, g = normal_equations(J * wt[:, None, None, None, :], r, kin.beyond)
        JtJ[a:b] = H.transpose(2, 0, 1)
        Jtr[a:b] = g.T
        r2[a:b] = np.einsum("maK,maK->K", r, r)
        res[a:b] = np.sqrt(np.einsum("maK,maK->Km", r, r))
    return JtJ, Jtr, r2, res


def noise_levels(
    q: np.ndarray,
    crb2: np.ndarray,
    lag: int = 8,
    *,
    need_sigma: bool = True,
) -> tuple[float, np.ndarray]:
    """Marker noise and process noise from the per-frame strains (module docs).

    Parameters
    ----------
    q : (n, d) array
        Per-frame strains (rad/m), NaN where not fitted.
    crb2 : (n, d) array
        ``diag((J^T J)^-1)`` per frame ((rad/m)^2 per m^2 of marker noise), inf where
        undetermined.
    lag : int
        The longer lag of the second differences (frames).
    need_sigma : bool
        Raise an :class:`~hallnb.errors.InputError` when the marker noise cannot be
        estimated (else it is NaN).

    Returns
    -------
    sigma : float
        Marker noise (m, per coordinate).
    v : (d,) array
        Variance of each strain's second difference over three consecutive frames
        ((rad/m)^2) under the motion prior, before :func:`smooth_strains` raises it to its
        floor (``max_window``).
    """
    q = np.asarray(q, dtype=float)
    if q.shape[0] < 2 * lag + 3:
        raise InputError(
            f"smooth_strains: expected a take of at least {2 * lag + 3} frames, got {q.shape[0]}"
        )
    v1 = _robust_var(_second_difference(q, 1))
    vh = _robust_var(_second_difference(q, lag))
    # v1 = v + 6 s^2 and vh = v lag^3 + 6 s^2 (white noise s^2, white acceleration v)
    v = np.maximum((vh - v1) / (lag**3 - 1.0), 0.0)
    s2 = np.maximum(v1 - v, 0.0) / 6.0
    c = np.nanmedian(np.where(np.isfinite(crb2), crb2, np.nan), axis=0)
    ratio = s2 / c
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    sigma = float(np.sqrt(np.median(ratio))) if ratio.size else float("nan")
    if need_sigma and not (np.isfinite(sigma) and sigma > 0):
        raise InputError(
            "smooth_strains: could not estimate the marker noise from the per-frame strains "
            "(a take without motion or without fitted frames); pass marker_sigma="
        )
    return sigma, v


def _process_floor(v: np.ndarray, noise_var: np.ndarray, max_window: float) -> np.ndarray:
    """``v`` raised to at least ``noise_var / max_window^4``: the prior never averages over
    more than about ``max_window`` frames (the steady-state smoother of a white acceleration
    averages over about ``(s^2 / v)^(1/4)`` frames for per-frame noise variance ``s^2``).
    Where the motion's part of the second differences is lost in the noise (slow motion, a
    noisy strain), this floor is the prior."""
    floor = np.where(np.isfinite(noise_var), noise_var, 1.0) / float(max_window) ** 4
    return np.maximum(v, np.maximum(floor, 1e-300))


def flicks(y: np.ndarray, sigma: float, sigmas: float = 5.0) -> np.ndarray:
    """Frames around which the markers jump.

    A jump: the median over the markers of ``|y[k+1] - 2 y[k] + y[k-1]|`` above
    ``sigmas * sqrt(6 * 3) * sigma`` (the noise of a second difference of one marker).

    Parameters
    ----------
    y : (n, M, 3) array
        Marker positions (m), NaN where occluded.
    sigma : float
        Marker noise (m, per coordinate).
    sigmas : float
        The threshold in noise standard deviations.

    Returns
    -------
    (n,) bool array
        The frame of each jump and its two neighbours.
    """
    n = y.shape[0]
    out = np.zeros(n, dtype=bool)
    if n < 3:
        return out
    dd = np.linalg.norm(y[2:] - 2.0 * y[1:-1] + y[:-2], axis=-1)  # (n - 2, M)
    with np.errstate(all="ignore"):
        med = np.ma.median(np.ma.masked_invalid(dd), axis=1).filled(np.nan)  # no All-NaN warning
    big = np.zeros(n, dtype=bool)
    big[1:-1] = med > sigmas * np.sqrt(18.0) * sigma
    out |= big
    out[1:] |= big[:-1]
    out[:-1] |= big[1:]
    return out


def _banded_solve(Lam, rhs, pri, ridge):
    """Solve ``(blockdiag(Lam) + prior + ridge I) x = rhs`` for the strains of all frames.

    ``Lam (n, d, d)``, ``rhs (n, d)``, ``pri (n, d)``: the weight ``omega / v`` of the
    second difference centred on each frame (0 at the ends). Banded lower storage with
    bandwidth ``2d``.
    """
    n, d = rhs.shape
    u = 2 * d
    ab = np.zeros((u + 1, n * d))
    # measurement blocks: entry (k d + i, k d + j), i >= j, at row i - j
    for i in range(d):
        for j in range(i + 1):
            ab[i - j, np.arange(n) * d + j] += Lam[:, i, j]
    # prior: second difference centred on frame k couples k-1, k, k+1 (coefficients 1 -2 1)
    P = np.zeros((n + 2, d))
    P[1:-1] = pri  # P[k + 1] = weight of the difference centred on k
    diag = P[:-2] + 4.0 * P[1:-1] + P[2:]  # frame m: centred on m+1, m, m-1
    off1 = -2.0 * (P[1:-1] + P[2:])  # pair (m, m+1): centred on m and m+1
    off2 = P[2:]  # pair (m, m+2): centred on m+1
    ab[0] += (diag + ridge).reshape(-1)
    ab[d, : (n - 1) * d] += off1[:-1].reshape(-1)
    ab[2 * d, : (n - 2) * d] += off2[:-2].reshape(-1)
    x = solveh_banded(ab, rhs.reshape(-1), lower=True, check_finite=False)
    return x.reshape(n, d)


def _running_median(x: np.ndarray, ok: np.ndarray, size: int) -> np.ndarray:
    """Running median of ``x`` over ``size`` frames, using only ``ok`` frames (the
    nearest ``ok`` value fills the others)."""
    n = x.size
    if not np.any(ok):
        return np.full(n, np.nan)
    idx = np.flatnonzero(ok)
    filled = np.interp(np.arange(n), idx, x[idx])
    return median_filter(filled, size=max(1, int(size)), mode="nearest")


def smooth_strains(
    markers: np.ndarray,
    rod: Rod,
    layout,
    fit=None,
    *,
    bound: object = None,
    fit_options: dict | None = None,
    marker_sigma: float | None = None,
    lag: int = 8,
    max_window: float = 10.0,
    nu: float = 4.0,
    flick_sigmas: float = 5.0,
    max_iter: int = 4,
    tol: float = 0.05,
    resid_window: int = 51,
    flag_factor: float = 3.0,
    min_weight: float = 0.1,
    cov_stride: int = 10,
    per_frame_only: bool = False,
) -> SmoothedStrains:
    """The strains of every frame of a take at once, with a motion prior (module docs).

    Parameters
    ----------
    markers : (n, M, 3) array
        Measured marker positions in the rod's base frame (m), NaN where occluded, frames
        at the mocap rate (:func:`hallnb.data.baseframe.markers_in_rod_frame`).
    rod : Rod
    layout : MarkerLayout
    fit : MarkerFit, optional
        The per-frame eq. (7) fit of the same markers (:func:`hallnb.data.markerfit.fit_strains`,
        made with ``bound`` and ``fit_options`` when not given): the start of the
        iteration and the source of the noise levels.
    bound : float, (3,) or (N, 3), optional
        The strain bound of the per-frame fit; smoothed frames beyond it are flagged.
    marker_sigma : float, optional
        Marker noise (m per coordinate); estimated from the per-frame strains by default
        (:func:`noise_levels`).
    lag : int
        Longer lag (frames) of the noise estimate.
    max_window : float
        The motion prior never averages over more than about this many frames: the process
        noise is at least the per-frame noise variance over ``max_window^4``.
    nu : float
        Degrees of freedom of the Student-t weight of each frame's markers: smaller is
        more robust.
    flick_sigmas : float
        Where the markers jump by more than this many noise standard deviations between
        frames (:func:`flicks`), the prior lets the strains jump (a fast flick is not
        smeared).
    max_iter : int
        Iterations of the reweighted Gauss-Newton at most.
    tol : float
        Stop when no strain moves more than this (rad/m) in an iteration.
    resid_window : int
        Frames of the running median of the residual variance (the labels' covariance).
    flag_factor : float
        A label whose standard deviation on some strain exceeds ``flag_factor`` times the
        take's median for that strain (over the measured frames) is flagged
        (:data:`~hallnb.data.markerfit.LABEL_UNCERTAIN`); a frame the markers do not
        determine is bridged by the prior only within the same limit, else it has no label
        (:data:`~hallnb.data.markerfit.LABEL_NONE`).
    min_weight : float
        Frames whose robust weight ends below this count as not measured (bridged).
    per_frame_only : bool
        No smoothing: the per-frame fit's strains with the same covariance model (the
        marker-noise part without the prior's reduction) and status (nothing bridged):
        the ``"per-frame"`` ground truth of :func:`hallnb.data.takes.process_take`.
    cov_stride : int
        The model-error part of the labels' covariance is computed on every
        ``cov_stride``-th measured frame and interpolated between them
        (:func:`label_covariance`).

    Returns
    -------
    SmoothedStrains
    """
    from hallnb.data.markerfit import FIT_AT_BOUND, _strain_bound, fit_strains
    from hallnb.kernels.lanes import MarkerKinematics

    y = np.asarray(markers, dtype=float)
    N = rod.n_segments
    d = 3 * N
    if fit is None:
        fit = fit_strains(y, rod, layout, bound=bound, **(fit_options or {}))
    n = y.shape[0]
    kin = MarkerKinematics(rod, layout)
    w_present = np.all(np.isfinite(y), axis=-1).astype(float)  # (n, M)
    # a frame whose markers are best fitted beyond the strain bound (a segment curled
    # through a turn: the rod cannot take it) tells nothing about the strains: bridged
    w_present[np.asarray(fit.status) == FIT_AT_BOUND] = 0.0
    m_present = w_present.sum(axis=1)
    q_pf = fit.q.reshape(n, d)
    fitted = np.all(np.isfinite(q_pf), axis=1)
    if fitted.sum() < 2 * lag + 3:
        raise InputError(
            f"a take too short for the smoothed ground truth: expected at least {2 * lag + 3} "
            f"frames fitted by eq. (7) (the noise levels come from their scatter), got "
            f"{int(fitted.sum())} of {n}"
        )
    x = _interpolated_start(q_pf, fitted)
    sig_est, sigma, noise_var, v = _take_noise(fit, q_pf, fitted, lag, marker_sigma, max_window)
    bnd = _strain_bound(bound, N)
    x, w, JtJ, r2, res, steps = _reweighted_gauss_newton(
        kin,
        np.clip(x, -bnd, bnd),
        y,
        w_present,
        sigma,
        v,
        flicks(y, sigma, flick_sigmas),
        bnd,
        nu=nu,
        max_iter=0 if per_frame_only else max_iter,
        tol=tol,
        resid_window=resid_window,
    )
    measured = _measured_frames(
        w, m_present, d, min_weight, fitted if per_frame_only else None, JtJ
    )
    rho = np.ones(d) if per_frame_only else smoothing_factor(noise_var, v)
    cov = label_covariance(
        rod,
        layout,
        x.reshape(n, N, 3),
        y,
        JtJ,
        r2,
        measured,
        sigma,
        rho=rho,
        window=resid_window,
        stride=cov_stride,
    )
    var = np.einsum("kii->ki", cov).copy()
    _bridge(var, cov, measured, v)
    sd = np.sqrt(var)
    status, none, typical = _label_status(sd, x, bnd, measured, flag_factor, per_frame_only)
    q, sd = x.reshape(n, N, 3).copy(), sd.reshape(n, N, 3)
    for a in (q, sd, cov):
        a[none] = np.nan  # no label
    res[m_present == 0] = np.nan
    res[w_present == 0] = np.nan
    moved = np.any(np.abs(q.reshape(n, d) - q_pf) > 5.0, axis=1) & fitted
    counts = _smooth_counts(status, steps, w, m_present, min_weight, moved)
    noise = {
        "marker_sigma_m": sigma,
        "typical_sd": typical.reshape(N, 3),
        "marker_sigma_estimated_m": sig_est,
        "process_sd": np.sqrt(v).reshape(N, 3),
        "lag": int(lag),
        "smoothing_factor": rho.reshape(N, 3),
    }
    return SmoothedStrains(q, sd, cov, status, w, res, fit, noise, counts)


def _interpolated_start(q_pf: np.ndarray, fitted: np.ndarray) -> np.ndarray:
    """The start of the iteration: the per-frame strains ``(n, d)``, the frames not
    fitted filled by linear interpolation."""
    n, d = q_pf.shape
    idx = np.flatnonzero(fitted)
    return np.stack([np.interp(np.arange(n), idx, q_pf[idx, j]) for j in range(d)], axis=1)


def _take_noise(
    fit,
    q_pf: np.ndarray,
    fitted: np.ndarray,
    lag: int,
    marker_sigma: float | None,
    max_window: float,
) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The noise levels of a take from its per-frame fit (:func:`noise_levels`): the
    estimated and the used marker noise (m), each strain's per-frame noise variance
    ``(d,)`` ((rad/m)^2) and the process noise ``(d,)`` raised to its floor."""
    n, d = q_pf.shape
    crb2 = np.where(fitted[:, None], np.asarray(fit.crb_unit).reshape(n, d) ** 2, np.inf)
    sig_est, v = noise_levels(
        np.where(fitted[:, None], q_pf, np.nan), crb2, lag, need_sigma=marker_sigma is None
    )
    sigma = float(marker_sigma) if marker_sigma is not None else sig_est
    noise_var = sigma**2 * np.nanmedian(np.where(np.isfinite(crb2), crb2, np.nan), axis=0)
    v = _process_floor(v, noise_var, max_window)
    return sig_est, sigma, noise_var, v


def _reweighted_gauss_newton(
    kin,
    x: np.ndarray,
    y: np.ndarray,
    w_present: np.ndarray,
    sigma: float,
    v: np.ndarray,
    flick: np.ndarray,
    bnd: np.ndarray,
    *,
    nu: float,
    max_iter: int,
    tol: float,
    resid_window: int,
):
    """The MAP strains ``(n, d)`` by iteratively reweighted Gauss-Newton from ``x``, with
    the frames' robust weights ``(n,)`` and ``J^T J``, ``|r|^2`` and the marker residuals
    at the result, and the largest strain step (rad/m) of each iteration.

    Where the markers themselves jump (``flick``: their second difference far above the
    noise) the prior lets the strains jump too; elsewhere a jump of the strains with
    markers that do not move is another minimum of eq. (7), not motion."""
    n, d = x.shape
    m_present = w_present.sum(axis=1)
    inv_s2 = 1.0 / sigma**2
    omega = np.ones((n, d))
    omega[flick] = 1e-9
    ridge = 1e-9 / np.max(v)
    w = (m_present > 0).astype(float)
    eq = 3.0 * np.maximum(m_present, 1.0)
    steps: list[float] = []
    for it in range(1, max_iter + 1):
        JtJ, Jtr, r2, res = _jacobians(kin, x, y, w_present)
        if it > 1:
            # robust weights at this path: the markers, against the local residual level
            s2_cur = _running_median(r2 / eq, m_present > 0, resid_window)
            s2_cur = np.maximum(s2_cur, sigma**2)
            w = np.where(m_present > 0, (nu + eq) / (nu + r2 / s2_cur), 0.0)
            w = np.minimum(w, 1.0)
            if steps[-1] < tol:
                break
        Lam = JtJ * (w * inv_s2)[:, None, None]
        rhs = np.einsum("kij,kj->ki", Lam, x) + Jtr * (w * inv_s2)[:, None]
        pri = np.zeros((n, d))
        pri[1:-1] = omega[1:-1] / v
        x_new = np.clip(_banded_solve(Lam, rhs, pri, ridge), -bnd, bnd)  # the strain bound
        steps.append(float(np.max(np.abs(x_new - x))))
        x = x_new
    else:
        JtJ, _, r2, res = _jacobians(kin, x, y, w_present)
    return x, w, JtJ, r2, res, steps


def _measured_frames(
    w: np.ndarray,
    m_present: np.ndarray,
    d: int,
    min_weight: float,
    fitted: np.ndarray | None,
    JtJ: np.ndarray,
) -> np.ndarray:
    """Frames ``(n,)`` the markers determine: weight at least ``min_weight``, enough
    markers, ``J^T J`` not singular and, for the per-frame ground truth, ``fitted``."""
    measured = (w >= min_weight) & (3 * m_present >= d)
    if fitted is not None:
        measured &= fitted
    if np.any(measured):
        km = np.flatnonzero(measured)
        ev = np.linalg.eigvalsh(JtJ[km])
        measured[km[~(ev[:, 0] > 1e-12 * np.maximum(ev[:, -1], 1e-300))]] = False
    return measured


def _smooth_counts(
    status: np.ndarray,
    steps: list,
    w: np.ndarray,
    m_present: np.ndarray,
    min_weight: float,
    moved: np.ndarray,
) -> dict:
    """:attr:`SmoothedStrains.counts`."""
    from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_NONE, LABEL_OK, LABEL_UNCERTAIN

    return {
        "frames": int(status.size),
        "ok": int(np.sum(status == LABEL_OK)),
        "uncertain": int(np.sum(status == LABEL_UNCERTAIN)),
        "bridged": int(np.sum(status == LABEL_BRIDGED)),
        "none": int(np.sum(status == LABEL_NONE)),
        "iterations": len(steps),
        "steps": [round(v, 4) for v in steps],
        "rejected": int(np.sum((w < min_weight) & (m_present > 0))),
        "changed_gt_5": int(np.sum(moved)),
    }
