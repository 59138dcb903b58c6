"""Training the strain network: the options, the history, and the trainers behind one call.

:func:`train` runs MATLAB's ``trainlm`` (Levenberg-Marquardt: ``mu`` starts at 1e-3,
times 0.1 after a step that lowers the training MSE, times 10 after one that does not,
stop above 1e10) or a first-order alternative (Adam on seeded mini-batches, full-batch
L-BFGS), each with validation early stopping after ``max_fail`` epochs without a new
best validation MSE and the weights of the best validation epoch kept (Sec. III-A). It
works on a flat weight vector and scaled tensors (:mod:`hallnb.learn._mlp`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lm import accept, fixed_damping
from hallnb.learn._mlp import DTYPE, forward, jacobian, jtr, unflatten


@dataclass(frozen=True)
class TrainOptions:
    """Training settings. Defaults are MATLAB's ``trainlm`` ones (Sec. III-A).

    Parameters
    ----------
    method : {"lm", "adam", "lbfgs"}
        Levenberg-Marquardt (default), Adam on mini-batches, or full-batch L-BFGS.
    epochs : int
        Most epochs (LM: one damped Gauss-Newton step each; Adam: one pass over the
        training set; L-BFGS: one ``step`` of at most ``lbfgs_iter`` iterations).
    max_fail : int
        Stop after this many epochs in a row without a new best validation MSE.
    mu, mu_dec, mu_inc, mu_max : float
        LM damping: start, factor after a successful step, after a failed one, and the
        stop above which no step is tried.
    min_grad : float
        LM stops when the gradient norm of the training MSE falls below this.
    goal : float
        Stop when the training MSE (scaled units) reaches this.
    lr, batch_size : float, int
        Adam's learning rate and mini-batch size (mini-batches drawn in a seeded random
        order inside the training split; the split itself stays in time order).
    lbfgs_iter : int
        L-BFGS iterations per epoch.
    chunk_size : int
        Samples per chunk when LM accumulates ``J^T J`` and ``J^T r`` (memory: about
        ``chunk_size * 3 * P * 8`` bytes, 20 MB at 4096 and P = 203).
    jtj_float32 : bool
        Build the Gauss-Newton matrix ``J^T J`` from a float32 Jacobian (faster on a
        CPU); the gradient ``J^T r`` (by float64 back-propagation), the step and every
        MSE stay float64, and a step is only taken if it lowers the float64 training
        MSE. Default False.
    time_limit : float
        Stop after this many seconds of training (MATLAB ``trainParam.time``); default
        no limit.
    threads : int
        torch intra-op threads while training (the previous setting is restored after).
        Default 1: the network is small, one thread was 3x faster than two on a busy
        2-core machine, and the result then does not depend on the machine's core count.
    seed : int
        Seed of the ``torch.Generator`` for the initial weights and the batch order.
    val_fraction : float
        When :meth:`StrainNet.fit` gets no validation set: the last part of the training
        frames (in time order) kept for validation.
    """

    method: Literal["lm", "adam", "lbfgs"] = "lm"
    epochs: int = 1000
    max_fail: int = 6
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    min_grad: float = 1e-7
    goal: float = 0.0
    lr: float = 1e-3
    batch_size: int = 256
    lbfgs_iter: int = 20
    chunk_size: int = 4096
    jtj_float32: bool = False
    time_limit: float = float("inf")
    threads: int = 1
    seed: int = 0
    val_fraction: float = 0.15 / 0.85

    def __post_init__(self) -> None:
        if self.method not in ("lm", "adam", "lbfgs"):
            raise InputError(
                f"TrainOptions.method: expected 'lm', 'adam' or 'lbfgs', got {self.method!r}"
            )
        for name in ("epochs", "max_fail", "batch_size", "chunk_size", "lbfgs_iter", "threads"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"TrainOptions.{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("mu", "mu_dec", "mu_inc", "mu_max", "lr"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"TrainOptions.{name}: expected a positive number, got {v!r}")
        if not 0 < self.val_fraction < 1:
            raise InputError(
                f"TrainOptions.val_fraction: expected in (0, 1), got {self.val_fraction}"
            )


@dataclass
class TrainHistory:
    """What happened during training; MSE in scaled output units (``[-1, 1]``).

    Parameters
    ----------
    method : str
        ``TrainOptions.method``.
    train_mse, val_mse : list of float
        Training and validation MSE after each epoch.
    mu : list of float
        LM damping after each epoch (empty for the first-order methods).
    best_epoch : int
        Epoch of the kept weights (0: the initial ones).
    stop_reason : str
        ``"max_fail"``, ``"goal"``, ``"time"``, ``"min_grad"``, ``"mu_max"``,
        ``"epochs"`` or ``"diverged"``.
    seconds : float
        Training time (s).
    n_train, n_val : int
        Training and validation frames.
    initial_val_mse : float
        Validation MSE of the initial weights.
    """

    method: str = ""
    train_mse: list[float] = field(default_factory=list)
    val_mse: list[float] = field(default_factory=list)
    mu: list[float] = field(default_factory=list)
    best_epoch: int = 0
    stop_reason: str = ""
    seconds: float = 0.0
    n_train: int = 0
    n_val: int = 0
    initial_val_mse: float = float("nan")

    @property
    def epochs(self) -> int:
        """Number of epochs run."""
        return len(self.train_mse)

    @property
    def best_val_mse(self) -> float:
        """Validation MSE of the kept weights (the initial ones if no epoch improved)."""
        if self.best_epoch == 0:
            return self.initial_val_mse
        return self.val_mse[self.best_epoch - 1]

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict (for the saved file's header).

        Returns
        -------
        dict
        """
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainHistory:
        """Inverse of :meth:`to_dict`; unknown keys are ignored, missing ones default.

        Parameters
        ----------
        d : dict

        Returns
        -------
        TrainHistory
        """
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d})


class _Run:
    """One training run: the layer shapes, the scaled training and validation frames, the
    options, the history it fills, and validation early stopping (the weights of the best
    validation epoch are kept)."""

    def __init__(
        self,
        shapes: list[tuple[int, int]],
        frames: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
        opt: TrainOptions,
        hist: TrainHistory,
    ) -> None:
        self.shapes, self.opt, self.hist = shapes, opt, hist
        self.xt, self.yt, self.xv, self.yv = frames
        self.t_start = time.perf_counter()
        self.best, self.fails, self.best_epoch = np.inf, 0, 0
        self.theta: torch.Tensor | None = None

    def mse(self, theta: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> float:
        """MSE of the network ``theta`` on scaled frames ``x``, ``y``."""
        return float(torch.mean((forward(unflatten(theta, self.shapes), x) - y) ** 2))

    def keep(self, epoch: int, val: float, theta: torch.Tensor) -> bool:
        """Record the epoch's validation MSE; True when training should stop (``max_fail``)."""
        if val < self.best:
            self.best, self.fails, self.best_epoch, self.theta = val, 0, epoch, theta.clone()
        else:
            self.fails += 1
        return self.fails >= self.opt.max_fail

    def start(self, theta: torch.Tensor) -> None:
        """Score the initial weights on the validation frames (epoch 0)."""
        self.hist.initial_val_mse = self.mse(theta, self.xv, self.yv)
        self.keep(0, self.hist.initial_val_mse, theta)

    def end_of_epoch(self, epoch: int, perf: float, val: float, theta: torch.Tensor) -> str | None:
        """Record an epoch's MSEs and say why training stops now (``None``: go on):
        validation early stopping, the MSE goal, or the time limit."""
        self.hist.train_mse.append(perf)
        self.hist.val_mse.append(val)
        if self.keep(epoch, val, theta):
            return "max_fail"
        if perf <= self.opt.goal:
            return "goal"
        if time.perf_counter() - self.t_start > self.opt.time_limit:
            return "time"
        return None

    def result(self, reason: str) -> torch.Tensor:
        """Record why training stopped; the weights of the best validation epoch."""
        self.hist.stop_reason = reason
        self.hist.best_epoch = self.best_epoch
        if self.theta is None:
            raise InputError("training: no epoch, not even the initial weights, had a finite "
                             "validation MSE (non-finite frames or weights)")  # fmt: skip
        return self.theta


def _train_lm(theta: torch.Tensor, run: _Run) -> torch.Tensor:
    """Levenberg-Marquardt as MATLAB trainlm, with ``J^T J`` accumulated in chunks.

    Parameters
    ----------
    theta : (P,) tensor
        Initial flat weights (:func:`unflatten`).
    run : _Run
        The frames and options; its history is filled in place (MSEs, damping, stop
        reason, best epoch).

    Returns
    -------
    (P,) tensor
        The weights of the best validation epoch.
    """
    opt, mu = run.opt, run.opt.mu
    run.start(theta)
    perf = run.mse(theta, run.xt, run.yt)
    for epoch in range(1, opt.epochs + 1):
        JtJ, Jtr = _gauss_newton(theta, run)
        grad = 2.0 * Jtr / run.yt.numel()
        if float(torch.linalg.vector_norm(grad)) < opt.min_grad:
            return run.result("min_grad")
        theta, perf, mu, stepped = _lm_step(theta, JtJ, Jtr, mu, perf, run)
        if not stepped:
            return run.result("mu_max")
        val = run.mse(theta, run.xv, run.yv)
        run.hist.mu.append(mu)
        reason = run.end_of_epoch(epoch, perf, val, theta)
        if reason:
            return run.result(reason)
    return run.result("epochs")


def _gauss_newton(theta: torch.Tensor, run: _Run) -> tuple[torch.Tensor, torch.Tensor]:
    """``J^T J (P, P)`` and ``J^T r (P,)`` of the training residual ``r = y(x) - target``,
    accumulated over chunks of ``opt.chunk_size`` samples.

    With ``opt.jtj_float32``, ``J^T J`` comes from a float32 Jacobian and ``J^T r`` from
    float64 back-propagation (:func:`jtr`); both are returned in float64.

    Parameters
    ----------
    theta : (P,) tensor
        Flat weights.
    run : _Run
        The layer shapes, the scaled training frames and the options.

    Returns
    -------
    JtJ : (P, P) float64 tensor
    Jtr : (P,) float64 tensor
    """
    P, xt, yt, chunk = theta.numel(), run.xt, run.yt, run.opt.chunk_size
    params = unflatten(theta, run.shapes)
    Jtr = torch.zeros(P, dtype=DTYPE)
    if run.opt.jtj_float32:  # J^T J from a float32 Jacobian, J^T r by float64 backprop
        xt32 = xt.float()
        JtJ = torch.zeros(P, P, dtype=torch.float32)
        params32 = unflatten(theta.float(), run.shapes)
        for s in range(0, len(xt), chunk):
            J = jacobian(params32, xt32[s : s + chunk])[1].reshape(-1, P)
            JtJ.addmm_(J.T, J)
            Jtr += jtr(params, xt[s : s + chunk], yt[s : s + chunk])
        return JtJ.to(DTYPE), Jtr
    JtJ = torch.zeros(P, P, dtype=DTYPE)
    for s in range(0, len(xt), chunk):
        y, J = jacobian(params, xt[s : s + chunk])
        J = J.reshape(-1, P)
        JtJ.addmm_(J.T, J)
        Jtr.addmv_(J.T, (y - yt[s : s + chunk]).reshape(-1))
    return JtJ, Jtr


def _lm_step(
    theta: torch.Tensor, JtJ: torch.Tensor, Jtr: torch.Tensor, mu: float, perf: float, run: _Run
) -> tuple[torch.Tensor, float, float, bool]:
    """One trainlm epoch's step: solve ``(J^T J + mu I) dtheta = -J^T r`` and raise ``mu``
    until the step lowers the training MSE or ``mu`` passes ``opt.mu_max``.

    The damping rule and the acceptance test are those of :mod:`hallnb.kernels.lm`
    (:func:`~hallnb.kernels.lm.fixed_damping`, :func:`~hallnb.kernels.lm.accept`); the
    solve is torch's Cholesky of the one ``P x P`` system (the module docstring of
    :mod:`hallnb.kernels.lm` says why it is not the batched one).

    Parameters
    ----------
    theta : (P,) tensor
        Flat weights.
    JtJ, Jtr : (P, P) and (P,) tensors
        From :func:`_gauss_newton` at ``theta``.
    mu : float
        Damping (Levenberg's: times the identity).
    perf : float
        Training MSE at ``theta`` (scaled units).
    run : _Run
        As for :func:`_gauss_newton`.

    Returns
    -------
    theta : (P,) tensor
        The new weights (``theta`` itself if no step was taken).
    perf : float
        Their training MSE.
    mu : float
        The damping after the step.
    stepped : bool
        Whether a step was taken (False: ``mu`` passed ``opt.mu_max``).
    """
    opt = run.opt
    eye = torch.eye(theta.numel(), dtype=DTYPE)
    while mu <= opt.mu_max:
        L, info = torch.linalg.cholesky_ex(JtJ + mu * eye)
        if int(info) == 0:
            trial = theta - torch.cholesky_solve(Jtr[:, None], L)[:, 0]
            perf2 = run.mse(trial, run.xt, run.yt)
            if accept(np.asarray(perf), np.asarray(perf2)):
                return trial, perf2, float(fixed_damping(mu, True, opt.mu_dec, opt.mu_inc)), True
        mu = float(fixed_damping(mu, False, opt.mu_dec, opt.mu_inc))
    return theta, perf, mu, False


def _train_first_order(theta: torch.Tensor, run: _Run) -> torch.Tensor:
    """Adam on seeded mini-batches, or full-batch L-BFGS, with validation early stopping."""
    opt, xt, yt = run.opt, run.xt, run.yt
    gen = torch.Generator().manual_seed(opt.seed + 1)
    p = theta.clone().requires_grad_(True)
    with torch.no_grad():
        run.start(p.detach())

    def loss_on(idx: torch.Tensor | slice = slice(None)) -> torch.Tensor:
        optim.zero_grad()
        loss = torch.mean((forward(unflatten(p, run.shapes), xt[idx]) - yt[idx]) ** 2)
        loss.backward()
        return loss

    if opt.method == "adam":
        optim: torch.optim.Optimizer = torch.optim.Adam([p], lr=opt.lr)
    else:
        optim = torch.optim.LBFGS(
            [p], lr=1.0, max_iter=opt.lbfgs_iter, history_size=50, line_search_fn="strong_wolfe"
        )
    for epoch in range(1, opt.epochs + 1):
        if opt.method == "adam":
            order = torch.randperm(len(xt), generator=gen)
            for s in range(0, len(xt), opt.batch_size):
                loss_on(order[s : s + opt.batch_size])
                optim.step()
        else:
            optim.step(loss_on)  # type: ignore[arg-type]  # torch's stub: closure -> float
        with torch.no_grad():
            perf = run.mse(p, xt, yt)
            val = run.mse(p, run.xv, run.yv)
        if not np.isfinite(perf):
            run.hist.train_mse.append(perf)
            run.hist.val_mse.append(val)
            return run.result("diverged")
        reason = run.end_of_epoch(epoch, perf, val, p.detach())
        if reason:
            return run.result(reason)
    return run.result("epochs")


def options_with(options: TrainOptions | None, overrides: dict[str, Any]) -> TrainOptions:
    """``options`` (default :class:`TrainOptions`) with single fields replaced.

    Parameters
    ----------
    options : TrainOptions or None
    overrides : dict
        Field names to values.

    Returns
    -------
    TrainOptions
    """
    try:
        return dataclasses.replace(options or TrainOptions(), **overrides)
    except TypeError as exc:
        known = [f.name for f in dataclasses.fields(TrainOptions)]
        raise InputError(
            f"training options: expected some of {known}, got {sorted(overrides)}"
        ) from exc


def fit_frames(
    B_train: object, q_train: object, B_val: object, q_val: object, opt: TrainOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Checked training and validation frames of :meth:`StrainNet.fit`.

    Parameters
    ----------
    B_train, q_train : (n, 3) array_like
        Field (T) and strains (rad/m).
    B_val, q_val : (m, 3) array_like or None
        Validation frames; None: the last ``opt.val_fraction`` of the training frames.
    opt : TrainOptions

    Returns
    -------
    B_train, q_train, B_val, q_val : arrays

    Raises
    ------
    InputError
        Wrong shapes, different lengths, too few frames, or a field axis that never changes.
    """
    B_train, q_train = _frames(B_train, q_train, "train")
    if (B_val is None) != (q_val is None):
        raise InputError("B_val and q_val: expected both or neither")
    if B_val is None:
        n_val = max(1, round(opt.val_fraction * len(B_train)))
        if len(B_train) - n_val < 2:
            raise InputError(f"B_train: expected at least 3 frames, got {len(B_train)}")
        B_train, B_val = B_train[:-n_val], B_train[-n_val:]
        q_train, q_val = q_train[:-n_val], q_train[-n_val:]
    else:
        B_val, q_val = _frames(B_val, q_val, "val")
    flat = np.flatnonzero(~(B_train.min(axis=0) < B_train.max(axis=0)))
    if flat.size:
        raise InputError(
            f"B_train: field axis {'xyz'[int(flat[0])]} never changes over the "
            f"{len(B_train)} training frames (always {B_train.min(axis=0)[flat[0]]:g} T): the "
            "network cannot learn from it (a sensor axis stuck, or clipped)"
        )
    return B_train, q_train, B_val, q_val


def train(
    theta: torch.Tensor,
    shapes: list[tuple[int, int]],
    xt: torch.Tensor,
    yt: torch.Tensor,
    xv: torch.Tensor,
    yv: torch.Tensor,
    opt: TrainOptions,
    hist: TrainHistory,
) -> torch.Tensor:
    """Run the trainer of ``opt.method`` on ``opt.threads`` torch threads (restored after).

    Parameters
    ----------
    theta : (P,) tensor
        Initial flat weights.
    shapes : list of (out, in)
        Layer shapes.
    xt, yt : (n, 3) tensors
        Scaled training inputs and targets.
    xv, yv : (m, 3) tensors
        Scaled validation inputs and targets.
    opt : TrainOptions
    hist : TrainHistory
        Filled in place, ``hist.seconds`` included.

    Returns
    -------
    (P,) tensor
        The weights of the best validation epoch.
    """
    t0 = time.perf_counter()
    trainer = _train_lm if opt.method == "lm" else _train_first_order
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(int(opt.threads))
        with torch.no_grad() if opt.method == "lm" else contextlib.nullcontext():
            best = trainer(theta, _Run(shapes, (xt, yt, xv, yv), opt, hist))
    finally:
        torch.set_num_threads(threads)
    hist.seconds = time.perf_counter() - t0
    return best


def _frames(B: object, q: object, which: str) -> tuple[np.ndarray, np.ndarray]:
    """``B_<which>`` and ``q_<which>`` as ``(n, 3)`` arrays of the same length."""
    out = []
    for x, name in ((B, f"B_{which} (field, T)"), (q, f"q_{which} (strains, rad/m)")):
        arr = as_batch(x, (3,), name)
        if arr.ndim != 2:
            raise InputError(f"{name}: expected shape (n, 3), got {arr.shape}")
        out.append(arr)
    if len(out[0]) != len(out[1]):
        raise InputError(
            f"B_{which} and q_{which}: expected the same number of frames, got {len(out[0])} "
            f"and {len(out[1])}"
        )
    return out[0], out[1]
