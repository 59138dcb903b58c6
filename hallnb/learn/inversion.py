"""Per-frame inversion of the calibrated reading model, with its uncertainty.

:func:`invert` solves, per frame, ``B_model(q) + offset = B_measured`` for the segment's
three strains by Levenberg-Marquardt, batched over frames, warm started from the previous
frame, clipped to the Table I range; one Magpylib call per iteration evaluates every frame
and its three finite-difference Jacobian columns. Every frame's covariance, 1-sigma per
axis and ill-conditioning flag come from the Jacobian and the MLX90393's noise and
quantisation (:class:`Inversion`); :func:`coverage_table` checks the stated 1-sigma
against reference strains (docs/calibration.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch, positive_lengths
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.lm import least_squares_batch
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.learn.field_model import (
    STRAIN_LIMIT,
    Calibration,
    _check_R_prev,
    _earth_in_sensor,
    measurement_sigma,
    per_pair,
)
from hallnb.physics.magnetics import Layout, field_at_sensor

#: Forward-difference step of the inversion's Jacobian (rad/m).
FD_STEP = 1e-4


# ----------------------------------------------------------------------------- inversion
@dataclass(frozen=True, eq=False)  # holds arrays: identity equality
class Inversion:
    """Result of :func:`invert` for ``N`` frames (leading shape ``(...)`` of ``B``).

    Attributes
    ----------
    q : (..., 3) array
        Estimated strains (rad/m), inside the bounds.
    cov : (..., 3, 3) array
        Covariance of ``q`` from the measurement noise, linearised at the solution:
        ``J^-1 Sigma J^-T`` with ``J = dB/dq`` (T per rad/m) and ``Sigma`` the diagonal
        of :func:`measurement_sigma` squared ((rad/m)^2).
    std : (..., 3) array
        1-sigma per strain axis, ``sqrt(diag(cov))`` (rad/m).
    worst_std : (...) array
        1-sigma along the worst direction, ``1 / s_min(Sigma^-1/2 J)`` (rad/m).
    cond : (...) array
        Condition number of the whitened Jacobian ``Sigma^-1/2 J``.
    ill_conditioned : (...) bool array
        ``worst_std > max_std`` or ``cond > max_cond`` (see :func:`invert`).
    residual : (..., 3) array
        Modelled minus measured field at the solution (T). Near zero unless the solution
        sits at a bound or the field is outside what the model can produce.
    at_bound : (...) bool array
        Some axis of ``q`` is at the strain bound (the estimate is clipped).
    converged : (...) bool array
        The step fell below ``xtol`` (or the residual vanished) within ``max_iter``.
    n_iter : (...) int array
        Levenberg-Marquardt iterations used (the last solve of the frame).
    """

    q: np.ndarray
    cov: np.ndarray
    std: np.ndarray
    worst_std: np.ndarray
    cond: np.ndarray
    ill_conditioned: np.ndarray
    residual: np.ndarray
    at_bound: np.ndarray
    converged: np.ndarray
    n_iter: np.ndarray


class _Model:
    """A calibration's reading model with its forward-difference Jacobian, and the settings
    of :func:`invert`'s solves (strain bounds ``lo``, ``hi`` in rad/m, ``max_iter``,
    ``xtol``)."""

    def __init__(
        self,
        cal: Calibration,
        R_prev: np.ndarray | None,
        lo: float,
        hi: float,
        max_iter: int,
        xtol: float,
    ) -> None:
        self.layout = cal.layout
        self.offset = np.asarray(cal.offset, dtype=float)
        self.earth = np.asarray(cal.earth, dtype=float)
        self.arc = cal.sensor_arc
        self.sigma = measurement_sigma(cal.settings)
        self.R_prev = R_prev
        self.lo, self.hi, self.max_iter, self.xtol = lo, hi, max_iter, xtol

    def eval_jac(self, q: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field ``(n, 3)`` and Jacobian ``(n, 3, 3)`` (T, T per rad/m) of frames
        ``rows`` at strains ``q (n, 3)``, with one Magpylib call."""
        n = len(q)
        Q = np.concatenate([q[None], q[None] + FD_STEP * np.eye(3)[:, None, :]], axis=0)
        Q = Q.reshape(-1, 3)
        F = field_at_sensor(self.layout, Q) + self.offset
        if self.arc is not None:
            R = None if self.R_prev is None else np.tile(self.R_prev[rows], (4, 1, 1))
            F = F + _earth_in_sensor(self.layout, self.earth, self.arc, Q, R)
        F = F.reshape(4, n, 3)
        J = np.moveaxis((F[1:] - F[0]) / FD_STEP, 0, -1)  # (n, 3 field, 3 strain)
        return F[0], J

    def solve(
        self, rows: np.ndarray, B: np.ndarray, q0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Batched projected Levenberg-Marquardt on ``n`` independent 3x3 problems
        (:func:`hallnb.kernels.lm.least_squares_batch` on the whitened residual).

        Parameters
        ----------
        rows : (n,) int array
            Frames of the take (for ``R_prev``).
        B : (n, 3) array
            Measured field (T).
        q0 : (n, 3) array
            Starts (rad/m), clipped into ``[lo, hi]``.

        Returns
        -------
        q : (n, 3) array
            Strains (rad/m).
        F : (n, 3) array
            Modelled field at the last evaluated point (T).
        J : (n, 3, 3) array
            Its Jacobian (T per rad/m).
        cost : (n,) array
            Whitened cost ``|(F - B) / sigma|^2``.
        converged : (n,) bool array
        n_iter : (n,) int array
        """
        sigma = self.sigma

        def whitened(q: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            F, J = self.eval_jac(q, rows[lanes])
            return (F - B[lanes]) / sigma, J / sigma[:, None]

        tiny = 1e-24  # whitened cost below which a frame is solved (|r| < 1e-12 sigma)
        res = least_squares_batch(
            whitened,
            q0,
            lower=self.lo,
            upper=self.hi,
            max_iter=self.max_iter,
            xtol=self.xtol,
            cost_tol=tiny,
            damping=1e-3,
            shrink=1.0 / 3.0,
            grow=5.0,
            floor=1e-9,
            max_damping=1e8,
        )
        F = B + res.residual * sigma
        J = res.jacobian * sigma[:, None]
        return res.x, F, J, res.cost, res.converged, res.n_iter

    def lookup(self, n_grid: int) -> tuple[cKDTree, np.ndarray]:
        """A tree of the whitened fields of an ``n_grid^3`` grid of strains in the bounds,
        and the grid ``(n_grid^3, 3)``; the Earth term is left out (it is only a start)."""
        g = np.linspace(self.lo, self.hi, n_grid)
        Q = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
        F = field_at_sensor(self.layout, Q) + self.offset
        return cKDTree(F / self.sigma), Q


def invert(
    calibration: Calibration | Layout,
    B: np.ndarray,
    *,
    bound: float | None = STRAIN_LIMIT,
    warm_start: bool = True,
    chain: int = 32,
    max_iter: int = 30,
    xtol: float = 1e-8,
    max_std: float = 0.5,
    max_cond: float = 1e3,
    n_grid: int = 21,
    R_prev: np.ndarray | None = None,
) -> Inversion:
    """Strains from fields: solve ``B_model(q) = B`` per frame, batched.

    Parameters
    ----------
    calibration : Calibration or Layout
        The pair's calibration (a bare Layout means zero offset, default settings).
    B : (..., 3) array
        Measured field in the sensor frame (T). The leading axes are flattened in C order
        and taken as time order for the warm start.
    bound : float or None
        Clip every strain to ``[-bound, bound]`` rad/m (default the Table I range);
        None: +-3 x 30 rad/m (the lookup grid then spans it too).
    warm_start : bool
        Start each frame from the previous frame's solution (see Notes). False: every
        frame starts from the nearest point of a lookup grid.
    chain : int
        Frames per warm-started chain; the take is cut into ``ceil(N / chain)``
        consecutive chains that advance together, one frame per step.
    max_iter : int
        Levenberg-Marquardt iterations per frame and solve.
    xtol : float
        Step size (rad/m) below which a frame has converged.
    max_std, max_cond : float
        Ill-conditioning thresholds: a frame is flagged when its worst-direction
        1-sigma ``1 / s_min(Sigma^-1/2 J)`` exceeds ``max_std`` rad/m (default 0.5), or
        the condition number of ``Sigma^-1/2 J`` exceeds ``max_cond`` (default 1000).
    n_grid : int
        Points per axis of the lookup grid used for chain starts and fallbacks.
    R_prev : (..., 3, 3) array, optional
        Only for a calibration that models the Earth's field (``sensor_arc``): rotation
        of the segment's base relative to the rod's base per frame (None: identity).

    Returns
    -------
    Inversion
        Strains ``(..., 3)`` rad/m with covariance, 1-sigma, flags.

    Notes
    -----
    Each Levenberg-Marquardt iteration makes one Magpylib call for all active frames:
    the trial point and its three forward-difference neighbours (step ``1e-4`` rad/m),
    so an accepted step already holds the next Jacobian. Damping is per frame
    (Marquardt scaling, divided by 3 on success, times 5 on failure); steps are
    projected on the bounds. Chain starts begin at the nearest of ``n_grid^3``
    precomputed fields; frames whose misfit stays above the noise (whitened residual
    norm > 1) or that did not converge are solved again from the lookup grid and keep
    the better solution (the lookup grid leaves out the Earth term: it is only a
    start). ``B_model`` is :meth:`Calibration.field`. The covariance assumes Gaussian
    noise and a locally linear map; quantisation is treated as uniform noise of variance
    ``LSB^2 / 12``.
    """
    cal = calibration if isinstance(calibration, Calibration) else Calibration.nominal(calibration)
    B = as_batch(B, (3,), "B (field, T)")
    batch = B.shape[:-1]
    Bf = B.reshape(-1, 3)
    if bound is None:
        bound = 3 * STRAIN_LIMIT
    if not np.isfinite(bound) or bound <= 0:
        raise InputError(f"bound: expected a positive strain limit in rad/m, got {bound!r}")
    if int(chain) < 1:
        raise InputError(f"chain: expected a positive number of frames, got {chain!r}")
    if int(max_iter) < 1:
        raise InputError(f"max_iter: expected a positive number of iterations, got {max_iter!r}")
    lo, hi = -float(bound), float(bound)
    model = _Model(cal, _check_R_prev(R_prev, batch), lo, hi, max_iter, xtol)
    q, F, J, conv, nit = _solve_chains(model, Bf, warm_start, int(chain), n_grid)
    cov, std, worst, cond = _uncertainty(J, model.sigma)
    ill = (worst > max_std) | (cond > max_cond) | ~np.isfinite(worst)
    at_bound = np.any((q <= lo + 1e-12) | (q >= hi - 1e-12), axis=-1)
    parts = (q, cov, std, worst, cond, ill, F - Bf, at_bound, conv, nit)  # Inversion's order
    return Inversion(*(a.reshape(*batch, *a.shape[1:]) for a in parts))


def _solve_chains(
    model: _Model, Bf: np.ndarray, warm_start: bool, chain: int, n_grid: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The solves of :func:`invert` for fields ``Bf (N, 3)``: warm-started chains, then the
    frames that stayed above the noise again from the lookup grid (see its Notes).

    Returns strains ``(N, 3)``, fields ``(N, 3)``, Jacobians ``(N, 3, 3)``, converged and
    iterations ``(N,)``.
    """
    n = len(Bf)
    sigma = model.sigma
    q = np.zeros((n, 3))
    F = np.zeros((n, 3))
    J = np.zeros((n, 3, 3))
    cost = np.zeros(n)
    conv = np.zeros(n, dtype=bool)
    nit = np.zeros(n, dtype=np.int64)
    if n:
        tree, Qg = model.lookup(n_grid)
        step = chain if warm_start else 1
        n_chains = -(-n // step)
        starts = np.arange(n_chains) * step
        for j in range(step):
            idx = starts + j
            idx = idx[idx < n]
            if idx.size == 0:
                break
            if j == 0:
                q0 = Qg[tree.query(Bf[idx] / sigma)[1]]
            elif j == 1:
                q0 = q[idx - 1]
            else:  # linear predictor from the two previous frames
                q0 = 2.0 * q[idx - 1] - q[idx - 2]
            out = model.solve(idx, Bf[idx], q0)
            q[idx], F[idx], J[idx], cost[idx], conv[idx], nit[idx] = out
        redo = np.flatnonzero((cost > 1.0) | ~conv)
        if warm_start and redo.size:
            q0 = Qg[tree.query(Bf[redo] / sigma)[1]]
            out = model.solve(redo, Bf[redo], q0)
            better = out[3] < cost[redo]
            b = redo[better]
            q[b], F[b], J[b], cost[b], conv[b], nit[b] = (o[better] for o in out)
    return q, F, J, conv, nit


def _uncertainty(
    J: np.ndarray, sigma: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Covariance ``(J^T Sigma^-1 J)^-1``, per-axis std, worst std and condition number."""
    Jw = J / sigma[:, None]
    if len(J):
        _, s, vt = np.linalg.svd(Jw)
    else:
        s, vt = np.zeros((0, 3)), np.zeros((0, 3, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        worst = 1.0 / s[:, -1]
        cond = s[:, 0] / s[:, -1]
    cov = np.full((len(J), 3, 3), np.inf)
    ok = np.isfinite(cond) & (cond < 1e12)
    if ok.any():
        # (Jw^T Jw)^-1 = V diag(1/s^2) V^T: from the SVD, so that a nearly singular
        # (cond up to 1e12) Jacobian does not fail in a matrix inverse of cond^2
        v = vt[ok]
        cov[ok] = np.einsum("nki,nk,nkj->nij", v, 1.0 / s[ok] ** 2, v)
    std = np.sqrt(np.einsum("nii->ni", cov))
    return cov, std, worst, cond


def invert_pairs(
    calibrations: Sequence[Calibration | Layout],
    B: np.ndarray,
    *,
    lengths: Sequence[float] | None = None,
    **kwargs: Any,
) -> Inversion:
    """:func:`invert` for every pair of a rod.

    Pairs are solved from the base to the tip. Where a calibration models the Earth's
    field (``sensor_arc``) behind the first segment, the segment lengths turn it
    through the previous segments' *estimated* strains (eq. (4), as
    :meth:`~hallnb.kernels.rod.Rod.segment_base_poses`).

    Parameters
    ----------
    calibrations : sequence of Calibration or Layout
        One per pair (a bare Layout: zero offset, default settings).
    B : (N, n_segments, 3) array
        Measured field of every pair in its sensor frame (T), in time order.
    lengths : sequence of float, optional
        Segment lengths (m); needed where a pair behind the first models the Earth's field.
    **kwargs
        Passed to :func:`invert` (``bound``, ``warm_start``, ``chain``...).

    Returns
    -------
    Inversion
        Its arrays with a segment axis: ``q (N, n_segments, 3)`` rad/m,
        ``cov (N, n_segments, 3, 3)``, flags ``(N, n_segments)``...
    """
    B = as_batch(B, (None, 3), "B (field, T)")
    if B.ndim != 3:
        raise InputError(f"B (field, T): expected shape (N, n_segments, 3), got {B.shape}")
    n_pairs = B.shape[1]
    cals = per_pair(calibrations, n_pairs, "calibrations")
    earthy = [
        i for i, c in enumerate(cals) if isinstance(c, Calibration) and c.sensor_arc is not None
    ]
    if any(i > 0 for i in earthy) and lengths is None:
        raise InputError(
            "lengths: expected the segment lengths (m) to turn the Earth's field through the "
            "previous segments, got None"
        )
    if lengths is not None:
        lengths = positive_lengths(lengths)
        if len(lengths) != n_pairs:
            raise InputError(f"lengths: expected one per pair ({n_pairs}), got {len(lengths)}")
    parts: list[Inversion] = []
    R = np.broadcast_to(np.eye(3), (len(B), 3, 3))
    for i in range(n_pairs):
        R_prev = R if i in earthy and i > 0 else None
        parts.append(invert(cals[i], B[:, i], R_prev=R_prev, **kwargs))
        if lengths is not None:
            R = R @ exp_so3(lengths[i] * parts[-1].q)
    return Inversion(
        **{
            k: np.stack([getattr(p, k) for p in parts], axis=1)
            for k in Inversion.__dataclass_fields__
        }
    )


# ----------------------------------------------------------------------------- coverage
def _pairs(x: Any, name: str) -> np.ndarray:
    """``x`` as ``(N, n_segments, 3)``; ``(N, 3)`` is one pair."""
    a = as_batch(x, (3,), name, finite=False)
    if a.ndim not in (2, 3):
        raise InputError(f"{name}: expected shape (N, 3) or (N, n_segments, 3), got {a.shape}")
    return a[:, None, :] if a.ndim == 2 else a


def coverage(err: np.ndarray, std: np.ndarray, k: float = 1.0) -> np.ndarray:
    """Fraction of frames with ``|err| <= k std``, per segment and axis.

    Parameters
    ----------
    err, std : (N, n_segments, 3) or (N, 3) arrays
        Errors and stated standard deviations (rad/m); non-finite errors are left out.
    k : float
        In standard deviations: 0.683 of Gaussian errors fall within ``k = 1``, 0.954
        within ``k = 2``.

    Returns
    -------
    (n_segments, 3) array
    """
    e, s = _pairs(err, "err"), _pairs(std, "std")
    if e.shape != s.shape:
        raise InputError(f"coverage: expected err and std of one shape, got {e.shape}, {s.shape}")
    ok = np.isfinite(e)
    inside = (np.abs(e) <= k * s) & ok
    return inside.sum(axis=0) / np.maximum(ok.sum(axis=0), 1)


def coverage_table(inv: Inversion, errors: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """How often an inversion's stated 1-sigma (and 2-sigma) holds, for several errors.

    Parameters
    ----------
    inv : Inversion
        ``std (N, n_segments, 3)`` rad/m.
    errors : mapping
        A reference's name (``"mocap"``, ``"noise only"``...) to ``q_estimate -
        q_reference`` ``(N, n_segments, 3)``.

    Returns
    -------
    pandas.DataFrame
        Index ``(reference, segment, axis)``; ``within_1sigma``, ``within_2sigma``
        (fractions; 0.683 and 0.954 for Gaussian errors), ``rms_z`` (RMS of err / std;
        1 if the stated sigma is right), ``mean_std`` and ``mean_abs_err`` (rad/m).
    """
    std = _pairs(inv.std, "inv.std")
    rows = []
    for ref, err in errors.items():
        e = _pairs(err, f"errors[{ref!r}]")
        c1, c2 = coverage(e, std, 1.0), coverage(e, std, 2.0)
        z = e / std
        for s, a in np.ndindex(e.shape[1], 3):
            zs = z[:, s, a][np.isfinite(z[:, s, a])]
            rows.append(
                {
                    "reference": ref,
                    "segment": s + 1,
                    "axis": STRAIN_AXIS_LABELS[a],
                    "within_1sigma": float(c1[s, a]),
                    "within_2sigma": float(c2[s, a]),
                    "rms_z": float(np.sqrt(np.mean(zs**2))) if zs.size else np.nan,
                    "mean_std": float(np.mean(std[:, s, a])),
                    "mean_abs_err": float(np.nanmean(np.abs(e[:, s, a]))),
                }
            )
    return pd.DataFrame(rows).set_index(["reference", "segment", "axis"])
