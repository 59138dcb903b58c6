"""The labels' uncertainty and status (:func:`hallnb.data.smoother.smooth_strains`): the
covariance of an eq. (7) label (marker noise and PCAS model error), what the motion prior
leaves of the marker noise, the variance of bridged frames, and the label status rule."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import median_filter

from hallnb.kernels.rod import Rod


def smoothing_factor(noise_var: np.ndarray, v: np.ndarray, frames: int = 401) -> np.ndarray:
    """Posterior over per-frame variance of the smoother's white-noise part, per strain.

    A frame in the middle of a long take with per-frame noise variance ``noise_var`` and
    the second-difference prior of variance ``v``: the central diagonal element of the
    inverse of the scalar problem's banded matrix (``frames`` frames), times the
    measurement's information. 1 without smoothing; the steady state for a take whose
    noise level does not change.

    Parameters
    ----------
    noise_var : (d,) array
        Per-frame noise variance of each strain ((rad/m)^2).
    v : (d,) array or float
        Variance of each strain's second difference under the prior ((rad/m)^2).
    frames : int
        Length of the scalar problem (frames).

    Returns
    -------
    (d,) array
        The factor, in ``[0, 1]`` (1 where ``noise_var`` or ``v`` is not positive).
    """
    noise_var = np.atleast_1d(np.asarray(noise_var, dtype=float))
    v = np.broadcast_to(np.asarray(v, dtype=float), noise_var.shape)
    m = int(frames)
    c = m // 2
    D = np.zeros((m - 2, m))
    i = np.arange(m - 2)
    D[i, i], D[i, i + 1], D[i, i + 2] = 1.0, -2.0, 1.0
    DtD = D.T @ D
    out = np.ones(noise_var.shape)
    for j, (s2, vj) in enumerate(zip(noise_var, v)):
        if not (np.isfinite(s2) and s2 > 0 and vj > 0):
            continue
        H = np.eye(m) / s2 + DtD / vj
        e = np.zeros(m)
        e[c] = 1.0
        out[j] = float(np.linalg.solve(H, e)[c]) / s2
    return np.clip(out, 0.0, 1.0)


def _bridge(var: np.ndarray, cov: np.ndarray, measured: np.ndarray, v: np.ndarray) -> None:
    """The variance ``(n, d)`` and covariance ``(n, d, d)`` of the frames not measured, in
    place: the neighbours' variance, interpolated (their errors are alike: model error is
    smooth in time), plus the prior's, one-sided extrapolations of a white acceleration,
    ``v tau^3 / 2`` each, combined; inf without a measured neighbour."""
    n, d = var.shape
    prev, nxt = _gaps(measured)
    bridged = ~measured
    if not np.any(bridged):
        return
    kb = np.flatnonzero(bridged)
    ta = (kb - prev[kb]).astype(float)
    tb = (nxt[kb] - kb).astype(float)
    has_a, has_b = prev[kb] >= 0, nxt[kb] < n
    va = var[np.maximum(prev[kb], 0)]
    vb = var[np.minimum(nxt[kb], n - 1)]
    both = (has_a & has_b)[:, None]
    fa = (tb / np.maximum(ta + tb, 1.0))[:, None]
    vn = np.where(both, fa * va + (1.0 - fa) * vb, np.where(has_a[:, None], va, vb))
    ea = np.where(has_a[:, None], 0.5 * v * ta[:, None] ** 3, np.inf)
    eb = np.where(has_b[:, None], 0.5 * v * tb[:, None] ** 3, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        vbr = vn + 1.0 / (1.0 / ea + 1.0 / eb)
    vbr = np.where((has_a | has_b)[:, None], vbr, np.inf)
    var[kb] = vbr
    cov[kb] = 0.0
    cov[kb[:, None], np.arange(d), np.arange(d)] = vbr


def _label_status(
    sd: np.ndarray,
    x: np.ndarray,
    bnd: np.ndarray,
    measured: np.ndarray,
    flag_factor: float,
    per_frame_only: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Label status per frame (the rule of the module docs), the frames without a label,
    and the take's typical standard deviation per strain ``(d,)`` (rad/m)."""
    from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_NONE, LABEL_OK, LABEL_UNCERTAIN

    n = sd.shape[0]
    # the rule (module docs): a label much less certain than the take's typical one
    typical = np.nanmedian(np.where(measured[:, None], sd, np.nan), axis=0)
    limit = flag_factor * typical
    good = np.all(sd <= limit, axis=1) & ~np.any(np.abs(x) >= bnd * (1 - 1e-9), axis=1)
    status = np.full(n, LABEL_OK, dtype=np.int8)
    status[measured & ~good] = LABEL_UNCERTAIN
    status[~measured & good] = LABEL_BRIDGED
    none = ~measured if per_frame_only else ~measured & ~good  # per frame: nothing bridged
    status[none] = LABEL_NONE
    return status, none, typical


def _profile_modes(rod: Rod, layout, sub: int = 4):
    """Kinematics of the rod cut into ``sub`` equal pieces per segment, and the weights
    ``(2, sub)`` of the Legendre profiles P1, P2 at the pieces' midpoints."""
    from hallnb.kernels.lanes import MarkerKinematics

    L = np.asarray(rod.lengths, dtype=float)
    fine = Rod(tuple(np.repeat(L / sub, sub)))
    xs = (np.arange(sub) + 0.5) / sub * 2.0 - 1.0
    return MarkerKinematics(fine, layout), np.stack([xs, 0.5 * (3.0 * xs**2 - 1.0)])


def label_covariance(
    rod: Rod,
    layout,
    q: np.ndarray,
    y: np.ndarray,
    JtJ: np.ndarray,
    r2: np.ndarray,
    measured: np.ndarray,
    sigma: float,
    *,
    rho: np.ndarray | None = None,
    window: int = 51,
    stride: int = 10,
    sub: int = 4,
) -> np.ndarray:
    """Covariance ``(n, 3N, 3N)`` of the eq. (7) strains of the measured frames (zero
    elsewhere): marker noise plus PCAS model error.

    - marker noise: ``sigma^2 (J^T J)^-1``, each strain's row and column scaled by the
      square root of ``rho`` (:func:`smoothing_factor`: what the motion prior leaves of
      the per-frame variance; 1, the per-frame fit's, by default);
    - model error: the strain of a real segment is not constant along it. Let it vary as
      ``q_ia (1 + c_iam P_m(x))`` (Legendre P1 and P2 along the segment, ``x`` in
      [-1, 1]) with unknown relative coefficients ``c ~ N(0, tau^2)``. The markers then
      move by ``D c`` (``D``: their derivative, on the rod cut into ``sub`` pieces per
      segment); the fit absorbs ``G = (J^T J)^-1 J^T D`` into the strains and leaves
      ``(D - J G)`` in the residual. ``tau^2`` is what makes the expected misfit of the
      label ``sigma^2 3m + tau^2 |D - J G|_F^2`` match ``r2``, the squared residual of the
      markers at the label (``m`` markers present; at the true strains all ``3m``
      coordinates carry noise), per frame, as a running median over ``window`` frames
      (negative values count as 0); the strains' covariance gets ``tau^2 G G^T``.

    ``D`` costs a Jacobian on the finer rod: it is computed on every ``stride``-th measured
    frame and the model-error covariance interpolated linearly between them.

    Parameters
    ----------
    rod : Rod
    layout : MarkerLayout
    q : (n, N, 3) array
        The labels' strains (rad/m).
    y : (n, M, 3) array
        Marker positions in the rod's base frame (m), NaN where occluded.
    JtJ : (n, 3N, 3N) array
        ``J^T J`` of the present markers at ``q`` (m^2 per (rad/m)^2).
    r2 : (n,) array
        Squared residual of the markers at ``q`` (m^2).
    measured : (n,) bool array
        The frames the markers determine.
    sigma : float
        Marker noise (m, per coordinate).
    rho : (3N,) array, optional
        :func:`smoothing_factor` per strain.
    window : int
        Frames of the running median of the excess misfit.
    stride : int
        Every ``stride``-th measured frame gets ``D``.
    sub : int
        Pieces per segment of the finer rod.

    Returns
    -------
    (n, 3N, 3N) array
        The covariance ((rad/m)^2); zero on the frames not measured.
    """
    n, N = q.shape[:2]
    d = 3 * N
    cov = np.zeros((n, d, d))
    km = np.flatnonzero(measured)
    if km.size == 0:
        return cov
    cov[km] = np.linalg.inv(JtJ[km]) * sigma**2
    if rho is not None:
        r = np.sqrt(np.clip(np.asarray(rho, dtype=float).reshape(d), 0.0, 1.0))
        cov[km] *= r[:, None] * r[None, :]
    kin_f, P = _profile_modes(rod, layout, sub)
    ks = km[:: max(1, int(stride))]
    if ks[-1] != km[-1]:
        ks = np.append(ks, km[-1])
    qs = np.repeat(q[ks], sub, axis=1)
    _, Jf = kin_f.points_and_jacobian(qs)  # (K, M, 3, 3 N sub)
    K, M = Jf.shape[:2]
    wm = np.all(np.isfinite(y[ks]), axis=-1)
    Jf = Jf.reshape(K, M, 3, N, sub, 3) * wm[:, :, None, None, None, None]
    Jf = Jf.reshape(K, 3 * M, N, sub, 3)
    J = Jf.sum(axis=3).reshape(K, 3 * M, d)
    D = np.einsum("krnsa,ms->krnam", Jf, P) * q[ks][:, None, :, :, None]
    D = D.reshape(K, 3 * M, -1)
    G = np.linalg.solve(JtJ[ks], np.einsum("kri,krm->kim", J, D))
    rD = D - np.einsum("kri,kim->krm", J, G)
    T = np.einsum("krm,krm->k", rD, rD)
    # the misfit beyond the noise, a running median over every measured frame (a noise-
    # only take gives about zero: the median of a chi-square is below its mean)
    m_all = np.all(np.isfinite(y[km]), axis=-1).sum(axis=1)
    excess = np.zeros(n)
    excess[km] = median_filter(r2[km] - sigma**2 * 3.0 * m_all, size=max(1, int(window)),
                               mode="nearest")  # fmt: skip
    with np.errstate(divide="ignore", invalid="ignore"):
        tau2 = np.where(T > 0, np.maximum(excess[ks], 0.0) / T, 0.0)
    B = tau2[:, None, None] * np.einsum("kim,kjm->kij", G, G)
    # linear interpolation of the model-error part between the sampled frames
    j = np.clip(np.searchsorted(ks, km), 1, max(1, ks.size - 1))
    if ks.size == 1:
        cov[km] += B[0]
        return cov
    a, b = ks[j - 1], ks[j]
    f = np.clip((km - a) / np.maximum(b - a, 1), 0.0, 1.0)[:, None, None]
    cov[km] += (1.0 - f) * B[j - 1] + f * B[j]
    return cov


def _gaps(measured: np.ndarray):
    """Per frame, the last measured frame at or before it and the first at or after it
    (-1 / n where none)."""
    n = measured.size
    idx = np.arange(n)
    prev = np.maximum.accumulate(np.where(measured, idx, -1))
    nxt = np.minimum.accumulate(np.where(measured, idx, n)[::-1])[::-1]
    return prev, nxt
