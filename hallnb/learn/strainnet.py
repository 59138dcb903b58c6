"""The strain network: measured field -> angular strains of one segment (Sec. III-A).

One small fully connected network per sensor/magnet pair maps the field at the sensor
``B = (Bx, By, Bz)`` (tesla) to the segment's strains ``q = (k1, k2, k3)`` (torsion,
bending y, bending z; rad/m), as in the paper: 3 -> 10 -> 8 -> 6 -> 3 with tanh
("tansig") hidden layers, trained on the mean squared error with MATLAB's defaults for
fitting networks:

- inputs and outputs scaled to [-1, 1] per axis with the training split's minimum and
  maximum (MATLAB ``mapminmax``), the scaling stored with the network;
- Levenberg-Marquardt (MATLAB ``trainlm``: ``mu`` starts at 1e-3, times 0.1 after a step
  that lowers the training MSE, times 10 after one that does not, stop above 1e10),
  validation early stopping after 6 epochs without a new best validation MSE, at most
  1000 epochs, the weights of the best validation epoch kept;
- a first-order alternative (Adam on mini-batches, or full-batch L-BFGS) with the same
  early stopping.

Splits follow time: the first 70% of the frames train, the next 15% validate, the last
15% test (:func:`time_ordered_split`), so no test frame sits between training frames.

Everything runs in float64 on the CPU. Training is deterministic for a given seed: the
initial weights and the mini-batch order come from a ``torch.Generator`` seeded with
``TrainOptions.seed``, never from global state. Identical weights need the same torch
build and the same number of threads (BLAS sums in a thread-dependent order).

A fitted :class:`StrainNet` saves to one ``.npz`` file of plain arrays plus a JSON
header (no pickle; read with ``allow_pickle=False``), checked by a SHA-256 over its
contents. It exports to TorchScript, to ``torch.export`` and to a C header that the
board's firmware can evaluate (docs/strainnet.md).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import time
import warnings
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from hallnb._version import __version__
from hallnb.errors import HallnbError, InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lm import accept, fixed_damping
from hallnb.learn.numpy_net import _tanh_inplace

__all__ = [
    "DEFAULT_HIDDEN",
    "FORMAT_VERSION",
    "MinMaxScaler",
    "ModelFileError",
    "StrainNet",
    "StrainNetSet",
    "TimeSplit",
    "TrainHistory",
    "TrainOptions",
    "arrays_from_table",
    "data_hash",
    "load_strainnet",
    "same_device",
    "time_ordered_split",
    "train_strainnet",
    "training_row_counts",
    "training_rows_text",
    "training_source",
]

#: Hidden layer sizes of the paper's network (Sec. III-A).
DEFAULT_HIDDEN = (10, 8, 6)

#: Version of the saved file layout; :meth:`StrainNet.load` refuses other versions.
FORMAT_VERSION = 1

_MAGIC = "hallnb-strainnet"
_MAGIC_SET = "hallnb-strainnet-set"
#: Largest model file read (bytes): a network set of tens of networks with long training
#: histories is well under a megabyte.
MAX_MODEL_FILE_BYTES = 64 << 20
#: Largest member of a model file, as declared in the zip directory and as read (bytes).
MAX_MODEL_MEMBER_BYTES = 16 << 20
#: Most members a model file may have (five arrays per network, a header, a checksum).
MAX_MODEL_MEMBERS = 1000
#: Most bytes all members together may hold uncompressed, as declared and as read.
MAX_MODEL_TOTAL_BYTES = 64 << 20
_DTYPE = torch.float64


class ModelFileError(HallnbError, ValueError):
    """A saved network file is not one, is damaged, or does not match its checksum."""


# --------------------------------------------------------------------------------------
# Scaling (MATLAB mapminmax) and splits
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MinMaxScaler:
    """Per-axis affine map of ``[xmin, xmax]`` onto ``[-1, 1]`` (MATLAB ``mapminmax``).

    ``y = (x - xmin) * gain - 1`` with ``gain = 2 / (xmax - xmin)``; an axis whose
    range is zero gets ``gain = 1`` (it is only shifted), as ``mapminmax`` does.

    Parameters
    ----------
    xmin, xmax : (k,) arrays
        Per-axis minimum and maximum of the fitted samples (their units: T for the
        field, rad/m for the strains).
    """

    xmin: np.ndarray
    xmax: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> MinMaxScaler:
        """Fit to samples.

        Parameters
        ----------
        x : (n, k) array
            Samples, one row each.

        Returns
        -------
        MinMaxScaler
            With the per-axis minimum and maximum of ``x``.
        """
        x = np.asarray(x, dtype=float)
        return cls(xmin=x.min(axis=0), xmax=x.max(axis=0))

    @property
    def gain(self) -> np.ndarray:
        """``(k,)`` factor ``2 / (xmax - xmin)`` (1 on an axis of zero range)."""
        span = self.xmax - self.xmin
        return np.where(span > 0, 2.0 / np.where(span > 0, span, 1.0), 1.0)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Scale into ``[-1, 1]`` (inside the fitted range).

        Parameters
        ----------
        x : (..., k) array
            Values in the fitted units.

        Returns
        -------
        (..., k) array
            ``(x - xmin) * gain - 1``.
        """
        return (x - self.xmin) * self.gain - 1.0

    def reverse(self, y: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`apply`.

        Parameters
        ----------
        y : (..., k) array
            Scaled values.

        Returns
        -------
        (..., k) array
            ``(y + 1) / gain + xmin``, in the fitted units.
        """
        return (y + 1.0) / self.gain + self.xmin


@dataclass(frozen=True)
class TimeSplit:
    """Index ranges of a time-ordered split: ``train`` < ``val`` < ``test`` in time.

    Parameters
    ----------
    train, val, test : slice
        Frames of each block, along the frame axis.
    n : int
        Number of frames split.
    """

    train: slice
    val: slice
    test: slice
    n: int

    def sizes(self) -> tuple[int, int, int]:
        """Number of frames of train, validation and test.

        Returns
        -------
        tuple of 3 ints
        """
        return tuple(len(range(*s.indices(self.n))) for s in (self.train, self.val, self.test))


def time_ordered_split(
    n: int, fractions: Sequence[float] = (0.7, 0.15, 0.15), gap: int = 0
) -> TimeSplit:
    """Split ``n`` time-ordered frames into consecutive train / validation / test blocks.

    Parameters
    ----------
    n : int
        Number of frames, in time order.
    fractions : three floats
        Shares of train, validation and test (normalised to sum 1). Default 70/15/15,
        the paper's 70% training and 30% validation and test (Sec. III-A).
    gap : int
        Frames dropped between blocks so that neighbours in time (strongly correlated at
        90 Hz) do not straddle a boundary. Default 0.

    Returns
    -------
    TimeSplit
        Slices into the frame axis; never shuffled, so every test frame comes after
        every training frame.
    """
    fr = np.asarray(fractions, dtype=float)
    if fr.shape != (3,) or np.any(fr < 0) or not np.isfinite(fr).all() or fr.sum() <= 0:
        raise InputError(f"fractions: expected three shares >= 0, got {list(fractions)}")
    if fr[0] <= 0 or fr[1] <= 0:
        raise InputError(f"fractions: training and validation shares must be > 0, got {fr}")
    gap = int(gap)
    if gap < 0:
        raise InputError(f"gap: expected >= 0 frames, got {gap}")
    fr = fr / fr.sum()
    usable = int(n) - 2 * gap
    n_train = round(fr[0] * usable)
    n_val = round(fr[1] * usable)
    n_test = usable - n_train - n_val
    if n_train < 2 or n_val < 1 or n_test < (1 if fr[2] > 0 else 0):
        raise InputError(f"time_ordered_split: {n} frames are too few for fractions {fr}")
    a = n_train
    b = a + gap + n_val
    return TimeSplit(slice(0, a), slice(a + gap, b), slice(b + gap, int(n)), int(n))


def data_hash(*arrays: np.ndarray) -> str:
    """SHA-256 of the float64 bytes and shapes of ``arrays`` (the training data's id).

    Parameters
    ----------
    *arrays : array_like
        Any shapes; hashed in order.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def arrays_from_table(
    table: Any,
    field_columns: Sequence[str] | Sequence[Sequence[str]],
    strain_columns: Sequence[str] | Sequence[Sequence[str]],
    time_column: str | None = None,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Take time, field and strain arrays out of a table (a pandas DataFrame).

    Parameters
    ----------
    table : pandas.DataFrame
        One row per frame.
    field_columns, strain_columns : 3 names, or one list of 3 names per segment
        Columns of ``Bx, By, Bz`` (T) and ``k1, k2, k3`` (rad/m).
    time_column : str, optional
        If given, rows are sorted by it (stable) and it is returned.

    Returns
    -------
    t : (n,) array or None
        Times, in the table's unit, if ``time_column`` is given.
    B : (n, 3) or (n, n_segments, 3) array
        Field (T).
    q : array of the shape of ``B``
        Strains (rad/m).
    """

    def groups(cols: Sequence[Any], what: str) -> list[list[str]]:
        cols = list(cols)
        if cols and all(isinstance(c, str) for c in cols):
            cols = [cols]
        out = [list(g) for g in cols]
        if not out or any(len(g) != 3 for g in out):
            raise InputError(f"{what}: expected 3 column names (or 3 per segment), got {cols}")
        return out

    fg, sg = groups(field_columns, "field_columns"), groups(strain_columns, "strain_columns")
    if len(fg) != len(sg):
        raise InputError(
            f"expected as many field groups as strain groups, got {len(fg)} and {len(sg)}"
        )
    names = [c for g in fg + sg for c in g] + ([time_column] if time_column else [])
    missing = [c for c in names if c not in table.columns]
    if missing:
        raise InputError(
            f"table: missing columns {missing}; it has {[str(c) for c in table.columns]}"
        )
    if time_column:
        table = table.sort_values(time_column, kind="stable")
    B = np.stack([table[g].to_numpy(dtype=float) for g in fg], axis=1)
    q = np.stack([table[g].to_numpy(dtype=float) for g in sg], axis=1)
    if len(fg) == 1:
        B, q = B[:, 0], q[:, 0]
    t = table[time_column].to_numpy(dtype=float) if time_column else None
    return t, B, q


# --------------------------------------------------------------------------------------
# The network as a flat parameter vector: forward pass and exact Jacobian
# --------------------------------------------------------------------------------------


def _layer_shapes(n_in: int, hidden: Sequence[int], n_out: int) -> list[tuple[int, int]]:
    sizes = [n_in, *hidden, n_out]
    return [(sizes[i + 1], sizes[i]) for i in range(len(sizes) - 1)]


def _unflatten(theta: torch.Tensor, shapes: list[tuple[int, int]]) -> list[torch.Tensor]:
    """Split the flat vector into ``[W1, b1, W2, b2, ...]`` (W row-major, out x in)."""
    out, k = [], 0
    for m, n in shapes:
        out.append(theta[k : k + m * n].view(m, n))
        k += m * n
        out.append(theta[k : k + m])
        k += m
    return out


def _forward(params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """Network output in scaled units; ``x (n, n_in)`` scaled input."""
    a = x
    n_layers = len(params) // 2
    for i in range(n_layers):
        a = torch.addmm(params[2 * i + 1], a, params[2 * i].T)
        if i < n_layers - 1:
            a = torch.tanh(a)
    return a


def _jacobian(params: list[torch.Tensor], x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Output ``(n, n_out)`` and its exact Jacobian ``(n, n_out, P)`` wrt the flat weights.

    Back-propagation of the identity: ``delta_L = I``;
    ``delta_{l-1} = (delta_l W_l) * (1 - a_{l-1}^2)``; ``dy/dW_l = delta_l a_{l-1}^T``,
    ``dy/db_l = delta_l``. Columns in the order of :func:`_unflatten`.
    """
    acts = [x]
    n_layers = len(params) // 2
    a = x
    for i in range(n_layers):
        a = torch.addmm(params[2 * i + 1], a, params[2 * i].T)
        if i < n_layers - 1:
            a = torch.tanh(a)
            acts.append(a)
    y = a
    n, n_out = y.shape
    P = sum(p.numel() for p in params)
    J = torch.empty(n, n_out, P, dtype=x.dtype)
    offsets = np.cumsum([0] + [p.numel() for p in params])
    delta = torch.eye(n_out, dtype=x.dtype).expand(n, n_out, n_out)
    for i in reversed(range(n_layers)):
        prev = acts[i]
        m, k = params[2 * i].shape
        w0, b0 = int(offsets[2 * i]), int(offsets[2 * i + 1])
        J[:, :, w0:b0].view(n, n_out, m, k).copy_(delta.unsqueeze(-1) * prev[:, None, None, :])
        J[:, :, b0 : b0 + m].copy_(delta)
        if i > 0:
            delta = (delta @ params[2 * i]) * (1.0 - prev * prev)[:, None, :]
    return y, J


def _jtr(params: list[torch.Tensor], x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``J^T r`` for ``r = y(x) - target``, flat ``(P,)``: one back-propagation of ``r``."""
    acts = [x]
    n_layers = len(params) // 2
    a = x
    for i in range(n_layers):
        a = torch.addmm(params[2 * i + 1], a, params[2 * i].T)
        if i < n_layers - 1:
            a = torch.tanh(a)
            acts.append(a)
    delta = a - target
    grads: list[torch.Tensor] = []
    for i in reversed(range(n_layers)):
        prev = acts[i]
        grads.append(delta.sum(dim=0))
        grads.append((delta.T @ prev).reshape(-1))
        if i > 0:
            delta = (delta @ params[2 * i]) * (1.0 - prev * prev)
    return torch.cat(grads[::-1])


def _init_weights(shapes: list[tuple[int, int]], gen: torch.Generator) -> torch.Tensor:
    """Glorot-uniform weights and zero biases, drawn from ``gen`` (deterministic)."""
    parts = []
    for m, n in shapes:
        lim = float(np.sqrt(6.0 / (m + n)))
        parts.append((torch.rand(m * n, generator=gen, dtype=_DTYPE) * 2 - 1) * lim)
        parts.append(torch.zeros(m, dtype=_DTYPE))
    return torch.cat(parts)


# --------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------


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


def _mse(params: list[torch.Tensor], x: torch.Tensor, y: torch.Tensor) -> float:
    return float(torch.mean((_forward(params, x) - y) ** 2))


class _EarlyStop:
    def __init__(self, max_fail: int) -> None:
        self.max_fail, self.best, self.fails, self.best_epoch = max_fail, np.inf, 0, 0
        self.theta: torch.Tensor | None = None

    def update(self, epoch: int, val: float, theta: torch.Tensor) -> bool:
        """Record the epoch; True when training should stop."""
        if val < self.best:
            self.best, self.fails, self.best_epoch, self.theta = val, 0, epoch, theta.clone()
        else:
            self.fails += 1
        return self.fails >= self.max_fail


def _train_lm(
    theta: torch.Tensor,
    shapes: list[tuple[int, int]],
    xt: torch.Tensor,
    yt: torch.Tensor,
    xv: torch.Tensor,
    yv: torch.Tensor,
    opt: TrainOptions,
    hist: TrainHistory,
) -> torch.Tensor:
    """Levenberg-Marquardt as MATLAB trainlm, with ``J^T J`` accumulated in chunks.

    Parameters
    ----------
    theta : (P,) tensor
        Initial flat weights (:func:`_unflatten`).
    shapes : list of (out, in)
        Layer shapes.
    xt, yt : (n, 3) tensors
        Scaled training inputs and targets.
    xv, yv : (m, 3) tensors
        Scaled validation inputs and targets.
    opt : TrainOptions
    hist : TrainHistory
        Filled in place (MSEs, damping, stop reason, best epoch).

    Returns
    -------
    (P,) tensor
        The weights of the best validation epoch.
    """
    t_start = time.perf_counter()
    mu = opt.mu
    stop = _EarlyStop(opt.max_fail)
    hist.initial_val_mse = _mse(_unflatten(theta, shapes), xv, yv)
    stop.update(0, hist.initial_val_mse, theta)
    perf = _mse(_unflatten(theta, shapes), xt, yt)
    for epoch in range(1, opt.epochs + 1):
        JtJ, Jtr = _gauss_newton(theta, shapes, xt, yt, opt)
        grad = 2.0 * Jtr / yt.numel()
        if float(torch.linalg.vector_norm(grad)) < opt.min_grad:
            hist.stop_reason = "min_grad"
            break
        theta, perf, mu, stepped = _lm_step(theta, JtJ, Jtr, mu, perf, shapes, xt, yt, opt)
        if not stepped:
            hist.stop_reason = "mu_max"
            break
        val = _mse(_unflatten(theta, shapes), xv, yv)
        hist.mu.append(mu)
        reason = _end_of_epoch(hist, stop, epoch, perf, val, theta, opt, t_start)
        if reason:
            hist.stop_reason = reason
            break
    else:
        hist.stop_reason = "epochs"
    hist.best_epoch = stop.best_epoch
    return stop.theta


def _gauss_newton(
    theta: torch.Tensor,
    shapes: list[tuple[int, int]],
    xt: torch.Tensor,
    yt: torch.Tensor,
    opt: TrainOptions,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``J^T J (P, P)`` and ``J^T r (P,)`` of the training residual ``r = y(x) - target``,
    accumulated over chunks of ``opt.chunk_size`` samples.

    With ``opt.jtj_float32``, ``J^T J`` comes from a float32 Jacobian and ``J^T r`` from
    float64 back-propagation (:func:`_jtr`); both are returned in float64.

    Parameters
    ----------
    theta : (P,) tensor
        Flat weights.
    shapes : list of (out, in)
        Layer shapes.
    xt, yt : (n, 3) tensors
        Scaled training inputs and targets.
    opt : TrainOptions

    Returns
    -------
    JtJ : (P, P) float64 tensor
    Jtr : (P,) float64 tensor
    """
    P = theta.numel()
    params = _unflatten(theta, shapes)
    Jtr = torch.zeros(P, dtype=_DTYPE)
    if opt.jtj_float32:  # J^T J from a float32 Jacobian, J^T r by float64 backprop
        xt32 = xt.float()
        JtJ = torch.zeros(P, P, dtype=torch.float32)
        params32 = _unflatten(theta.float(), shapes)
        for s in range(0, len(xt), opt.chunk_size):
            J = _jacobian(params32, xt32[s : s + opt.chunk_size])[1].reshape(-1, P)
            JtJ.addmm_(J.T, J)
            Jtr += _jtr(params, xt[s : s + opt.chunk_size], yt[s : s + opt.chunk_size])
        return JtJ.to(_DTYPE), Jtr
    JtJ = torch.zeros(P, P, dtype=_DTYPE)
    for s in range(0, len(xt), opt.chunk_size):
        y, J = _jacobian(params, xt[s : s + opt.chunk_size])
        J = J.reshape(-1, P)
        JtJ.addmm_(J.T, J)
        Jtr.addmv_(J.T, (y - yt[s : s + opt.chunk_size]).reshape(-1))
    return JtJ, Jtr


def _lm_step(
    theta: torch.Tensor,
    JtJ: torch.Tensor,
    Jtr: torch.Tensor,
    mu: float,
    perf: float,
    shapes: list[tuple[int, int]],
    xt: torch.Tensor,
    yt: torch.Tensor,
    opt: TrainOptions,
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
    shapes, xt, yt, opt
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
    eye = torch.eye(theta.numel(), dtype=_DTYPE)
    while mu <= opt.mu_max:
        L, info = torch.linalg.cholesky_ex(JtJ + mu * eye)
        if int(info) == 0:
            trial = theta - torch.cholesky_solve(Jtr[:, None], L)[:, 0]
            perf2 = _mse(_unflatten(trial, shapes), xt, yt)
            if accept(perf, perf2):
                return trial, perf2, float(fixed_damping(mu, True, opt.mu_dec, opt.mu_inc)), True
        mu = float(fixed_damping(mu, False, opt.mu_dec, opt.mu_inc))
    return theta, perf, mu, False


def _end_of_epoch(
    hist: TrainHistory,
    stop: _EarlyStop,
    epoch: int,
    perf: float,
    val: float,
    theta: torch.Tensor,
    opt: TrainOptions,
    t_start: float,
) -> str | None:
    """Record an epoch's MSEs and say why training stops now (``None``: go on):
    validation early stopping, the MSE goal, or the time limit."""
    hist.train_mse.append(perf)
    hist.val_mse.append(val)
    if stop.update(epoch, val, theta):
        return "max_fail"
    if perf <= opt.goal:
        return "goal"
    if time.perf_counter() - t_start > opt.time_limit:
        return "time"
    return None


def _train_first_order(theta, shapes, xt, yt, xv, yv, opt: TrainOptions, hist: TrainHistory):
    """Adam on seeded mini-batches, or full-batch L-BFGS, with validation early stopping."""
    t_start = time.perf_counter()
    gen = torch.Generator().manual_seed(opt.seed + 1)
    p = theta.clone().requires_grad_(True)
    stop = _EarlyStop(opt.max_fail)
    with torch.no_grad():
        hist.initial_val_mse = _mse(_unflatten(p, shapes), xv, yv)
        stop.update(0, hist.initial_val_mse, p.detach())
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
                idx = order[s : s + opt.batch_size]
                optim.zero_grad()
                loss = torch.mean((_forward(_unflatten(p, shapes), xt[idx]) - yt[idx]) ** 2)
                loss.backward()
                optim.step()
        else:

            def closure() -> torch.Tensor:
                optim.zero_grad()
                loss = torch.mean((_forward(_unflatten(p, shapes), xt) - yt) ** 2)
                loss.backward()
                return loss

            optim.step(closure)
        with torch.no_grad():
            perf = _mse(_unflatten(p, shapes), xt, yt)
            val = _mse(_unflatten(p, shapes), xv, yv)
        if not np.isfinite(perf):
            hist.train_mse.append(perf)
            hist.val_mse.append(val)
            hist.stop_reason = "diverged"
            break
        reason = _end_of_epoch(hist, stop, epoch, perf, val, p.detach(), opt, t_start)
        if reason:
            hist.stop_reason = reason
            break
    else:
        hist.stop_reason = "epochs"
    hist.best_epoch = stop.best_epoch
    return stop.theta


# --------------------------------------------------------------------------------------
# The network of one sensor/magnet pair
# --------------------------------------------------------------------------------------


def _plain(v: Any) -> Any:
    """Dataclasses, numpy values and tuples as JSON-ready values."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return _plain(dataclasses.asdict(v))
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return _plain(v.item())
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)  # strict JSON has no inf / nan
    return v


class _Scaled(torch.nn.Module):
    """Scaling + network + reverse scaling as a torch module (for TorchScript/export)."""

    def __init__(self, net: StrainNet) -> None:
        super().__init__()
        self.n_layers = len(net._shapes)
        for name, t in zip(("xmin", "xgain", "ymin", "ygain"), _scaling_arrays(net)):
            self.register_buffer(name, torch.as_tensor(t, dtype=_DTYPE))
        self.layers = torch.nn.ModuleList()
        params = net._params()
        for i, (m, n) in enumerate(net._shapes):
            lin = torch.nn.Linear(n, m, dtype=_DTYPE)
            with torch.no_grad():
                lin.weight.copy_(params[2 * i])
                lin.bias.copy_(params[2 * i + 1])
            self.layers.append(lin)
        self.act = torch.nn.Tanh()

    def forward(self, B: torch.Tensor) -> torch.Tensor:
        a = (B - self.xmin) * self.xgain - 1.0
        for i, lin in enumerate(self.layers):
            a = lin(a)
            if i < self.n_layers - 1:
                a = self.act(a)
        return (a + 1.0) / self.ygain + self.ymin


def _scaling_arrays(net: StrainNet) -> tuple[np.ndarray, ...]:
    return net.x_scaler.xmin, net.x_scaler.gain, net.y_scaler.xmin, net.y_scaler.gain


class StrainNet:
    """The strain network of one sensor/magnet pair: ``B (..., 3) T -> q (..., 3) rad/m``.

    Parameters
    ----------
    hidden : sequence of int
        Hidden layer sizes; default ``(10, 8, 6)`` (Sec. III-A). Activation tanh.
    layout : hallnb.physics.magnetics.Layout or dict, optional
        The pair's geometry, kept as metadata.
    sensor : hallnb.physics.mlx90393.MLX90393Settings or dict, optional
        The sensor's settings, kept as metadata.
    range_margin : float
        Share of each input axis' training range added on both sides before an input
        counts as outside the training range (:meth:`predict_with_flags`). Default 0.05.
    name : str
        A label (for example ``"segment 1"``).

    Examples
    --------
    >>> net = StrainNet().fit(B_train, q_train)          # doctest: +SKIP
    >>> q, outside = net.predict_with_flags(B_test)      # doctest: +SKIP
    """

    def __init__(
        self,
        hidden: Sequence[int] = DEFAULT_HIDDEN,
        *,
        layout: Any = None,
        sensor: Any = None,
        range_margin: float = 0.05,
        name: str = "",
    ) -> None:
        hidden = tuple(int(h) for h in hidden)
        if not hidden or any(h < 1 for h in hidden):
            raise InputError(f"hidden: expected positive layer sizes, got {hidden}")
        if not (np.isfinite(range_margin) and range_margin >= 0):
            raise InputError(f"range_margin: expected >= 0, got {range_margin!r}")
        self.hidden = hidden
        self.range_margin = float(range_margin)
        self.name = str(name)
        self.metadata: dict[str, Any] = {
            "layout": _plain(layout),
            "sensor": _plain(sensor),
        }
        self._shapes = _layer_shapes(3, hidden, 3)
        self.theta: torch.Tensor | None = None
        self.x_scaler: MinMaxScaler | None = None
        self.y_scaler: MinMaxScaler | None = None
        self.history = TrainHistory()
        self._np_params: list[np.ndarray] | None = None

    # ---- state -----------------------------------------------------------------------

    @property
    def n_params(self) -> int:
        """Number of weights and biases (203 for the paper's network)."""
        return sum(m * n + m for m, n in self._shapes)

    @property
    def is_fitted(self) -> bool:
        """Whether the network holds weights (trained or loaded)."""
        return self.theta is not None

    def _params(self) -> list[torch.Tensor]:
        self._require_fitted()
        return _unflatten(self.theta, self._shapes)

    def _require_fitted(self) -> None:
        if self.theta is None:
            raise InputError(f"StrainNet {self.name!r}: not trained yet (call fit or load)")

    def weights(self) -> list[np.ndarray]:
        """The weights in scaled units (the min-max scalings not folded in).

        Returns
        -------
        list of arrays
            ``[W1, b1, W2, b2, ...]``, float64 copies, ``W`` of shape ``(out, in)``,
            ``b`` of shape ``(out,)``.
        """
        return [p.detach().numpy().copy() for p in self._params()]

    def numpy_weights(self) -> dict[str, Any]:
        """Weights for the numpy evaluator of :mod:`hallnb.learn.numpy_net`
        (``NumpyMLP.from_weights``, the live path).

        The min-max scalings are folded into the first and last layers, so the layers act
        on the raw field (T) and give rad/m; the scaling ranges returned are the identity
        ``[-1, 1]``.

        Returns
        -------
        dict
            ``layers`` (list of ``(W (out, in), b (out,))``), ``x_min``, ``x_max``,
            ``y_min``, ``y_max`` (``(3,)`` each) and ``activation`` (``"tanh"``), the
            format of :mod:`hallnb.learn.numpy_net`.
        """
        self._require_fitted()
        p = self._np_params
        layers = [(p[i].copy(), p[i + 1].copy()) for i in range(0, len(p), 2)]
        one = np.ones(3)
        return {
            "layers": layers,
            "x_min": -one,
            "x_max": one.copy(),
            "y_min": -one.copy(),
            "y_max": one.copy(),
            "activation": "tanh",
        }

    @property
    def input_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis training minimum and maximum of the field (T), ``(3,)`` each."""
        self._require_fitted()
        return self.x_scaler.xmin.copy(), self.x_scaler.xmax.copy()

    def _set(self, theta: torch.Tensor, xs: MinMaxScaler, ys: MinMaxScaler) -> None:
        self.theta = theta.detach().to(_DTYPE).clone()
        self.x_scaler, self.y_scaler = xs, ys
        # predict() works on the raw field: the scalings are folded into the first and
        # last layers (W1 (x - xmin) g - 1 = (W1 g) x + W1 (-xmin g - 1); likewise out).
        p = [t.numpy().copy() for t in _unflatten(self.theta, self._shapes)]
        p[1] = p[1] + p[0] @ (-xs.xmin * xs.gain - 1.0)
        p[0] = p[0] * xs.gain
        p[-1] = (p[-1] + 1.0) / ys.gain + ys.xmin
        p[-2] = p[-2] / ys.gain[:, None]
        self._np_params = p

    # ---- training --------------------------------------------------------------------

    def fit(
        self,
        B_train: np.ndarray,
        q_train: np.ndarray,
        B_val: np.ndarray | None = None,
        q_val: np.ndarray | None = None,
        *,
        options: TrainOptions | None = None,
        **overrides: Any,
    ) -> StrainNet:
        """Train on time-ordered frames; return ``self``.

        Parameters
        ----------
        B_train : (n, 3)
            Field at the sensor (T), in time order.
        q_train : (n, 3)
            Strains of the segment (rad/m), same frames.
        B_val, q_val : (m, 3), optional
            Validation frames for early stopping. If omitted, the last
            ``options.val_fraction`` of the training frames (in time) are used.
        options : TrainOptions, optional
            Trainer settings; keyword ``overrides`` replace single fields
            (``fit(B, q, method="adam", epochs=200)``).

        Returns
        -------
        StrainNet
            ``self``, trained (:attr:`history` says how).

        Notes
        -----
        The scaling is fitted on the frames actually used for training. The kept
        weights are those of the epoch with the lowest validation MSE.
        """
        opt = _options(options, overrides)
        B_train, q_train, B_val, q_val = _fit_frames(B_train, q_train, B_val, q_val, opt)
        xs, ys = MinMaxScaler.fit(B_train), MinMaxScaler.fit(q_train)
        flat = np.flatnonzero(~(xs.xmin < xs.xmax))
        if flat.size:
            raise InputError(
                f"B_train: field axis {'xyz'[int(flat[0])]} never changes over the "
                f"{len(B_train)} training frames (always {xs.xmin[flat[0]]:g} T): the network "
                "cannot learn from it (a sensor axis stuck, or clipped)"
            )

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=_DTYPE)

        xt, yt = t(xs.apply(B_train)), t(ys.apply(q_train))
        xv, yv = t(xs.apply(B_val)), t(ys.apply(q_val))
        gen = torch.Generator().manual_seed(int(opt.seed))
        theta = _init_weights(self._shapes, gen)
        hist = TrainHistory(method=opt.method, n_train=len(xt), n_val=len(xv))
        best = _train(theta, self._shapes, xt, yt, xv, yv, opt, hist)
        self.history = hist
        self._set(best, xs, ys)
        self.metadata.update(
            {
                "train_data_sha256": data_hash(B_train, q_train),
                "val_data_sha256": data_hash(B_val, q_val),
                "options": _plain(opt),
                "versions": _versions(),
            }
        )
        return self

    # ---- prediction ------------------------------------------------------------------

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains from fields (float64, vectorised).

        No range check: see :meth:`predict_with_flags`.

        Parameters
        ----------
        B : (..., 3) array
            Field at the sensor (T).

        Returns
        -------
        (..., 3) array
            Strains (torsion, bending y, bending z) in rad/m.
        """
        self._require_fitted()
        B = as_batch(B, (3,), "B (field, T)")
        shape = B.shape
        x = B.reshape(-1, 3)
        out = np.empty_like(x)
        for s in range(0, len(x), _PREDICT_CHUNK):  # chunks that stay in cache
            out[s : s + _PREDICT_CHUNK] = self._predict_chunk(x[s : s + _PREDICT_CHUNK])
        return out.reshape(shape)

    def _predict_chunk(self, x: np.ndarray) -> np.ndarray:
        a = x
        p = self._np_params
        n_layers = len(p) // 2
        for i in range(n_layers):
            a = a @ p[2 * i].T
            a += p[2 * i + 1]
            if i < n_layers - 1:
                _tanh_inplace(a)
        return a

    def out_of_range(self, B: np.ndarray) -> np.ndarray:
        """Where a field lies outside the training range.

        Parameters
        ----------
        B : (..., 3) array
            Field at the sensor (T).

        Returns
        -------
        (...,) bool array
            True where some axis of ``B`` lies outside the training range widened by
            ``range_margin`` of that axis' span on each side.
        """
        self._require_fitted()
        B = as_batch(B, (3,), "B (field, T)")
        lo, hi = self.input_range
        pad = self.range_margin * (hi - lo)
        return np.any((lo - pad > B) | (hi + pad < B), axis=-1)

    def predict_with_flags(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains and out-of-range flags.

        A flagged frame's strain is an extrapolation of the network and should not be
        trusted.

        Parameters
        ----------
        B : (..., 3) array
            Field at the sensor (T).

        Returns
        -------
        q : (..., 3) array
            Strains (rad/m), :meth:`predict`.
        outside : (...,) bool array
            :meth:`out_of_range`.
        """
        return self.predict(B), self.out_of_range(B)

    def torch_module(self) -> torch.nn.Module:
        """The whole map (scaling, network, reverse scaling) as a float64 torch module.

        Returns
        -------
        torch.nn.Module
            In eval mode; ``module(B (n, 3) T) -> q (n, 3) rad/m``.
        """
        return _Scaled(self).eval()

    # ---- saving ----------------------------------------------------------------------

    def _state(self, prefix: str = "") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        self._require_fitted()
        arrays = {
            f"{prefix}theta": self.theta.numpy().copy(),
            f"{prefix}x_min": self.x_scaler.xmin,
            f"{prefix}x_max": self.x_scaler.xmax,
            f"{prefix}y_min": self.y_scaler.xmin,
            f"{prefix}y_max": self.y_scaler.xmax,
        }
        header = {
            "name": self.name,
            "hidden": list(self.hidden),
            "n_in": 3,
            "n_out": 3,
            "activation": "tanh",
            "range_margin": self.range_margin,
            "metadata": _plain(self.metadata),
            "history": _plain(self.history.to_dict()),
        }
        return arrays, header

    @classmethod
    def _from_state(
        cls, arrays: dict[str, np.ndarray], header: dict[str, Any], prefix: str, src: str
    ) -> StrainNet:
        try:
            net = cls(header["hidden"], range_margin=header["range_margin"], name=header["name"])
            net.metadata = dict(header["metadata"])
            net.history = TrainHistory.from_dict(header["history"])
            theta = arrays[f"{prefix}theta"]
            xs = MinMaxScaler(arrays[f"{prefix}x_min"], arrays[f"{prefix}x_max"])
            ys = MinMaxScaler(arrays[f"{prefix}y_min"], arrays[f"{prefix}y_max"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelFileError(f"{src}: incomplete network description ({exc})") from exc
        if theta.shape != (net.n_params,) or any(
            a.shape != (3,) for a in (xs.xmin, xs.xmax, ys.xmin, ys.xmax)
        ):
            shapes = {
                k: arrays[f"{prefix}{k}"].shape
                for k in ("theta", "x_min", "x_max", "y_min", "y_max")
            }
            raise ModelFileError(
                f"{src}: expected {net.n_params} weights ({prefix}theta) for "
                f"hidden={net.hidden} and (3,) scaling arrays, got shapes {shapes}"
            )
        bad = np.flatnonzero(~(xs.xmin < xs.xmax))
        if bad.size:
            raise ModelFileError(
                f"{src}: {prefix}x_min and {prefix}x_max: expected the training range of "
                f"the field, x_min < x_max on every axis, got x_min {xs.xmin.tolist()} and "
                f"x_max {xs.xmax.tolist()} (axis {'xyz'[int(bad[0])]})"
            )
        if np.any(ys.xmin > ys.xmax):
            raise ModelFileError(
                f"{src}: {prefix}y_min and {prefix}y_max: expected the training range of the "
                f"strains, y_min <= y_max, got {ys.xmin.tolist()} and {ys.xmax.tolist()}"
            )
        net._set(torch.as_tensor(theta, dtype=_DTYPE), xs, ys)
        return net

    def save(self, path: str | Path) -> Path:
        """Write weights, scaling, metadata and training history to one ``.npz`` file.

        Raises :class:`~hallnb.errors.InputError` (naming the file and the array) and
        writes nothing when a weight or a scaling bound is NaN or infinite.

        Parameters
        ----------
        path : str or Path
            The file to write (``.npz``).

        Returns
        -------
        Path
            ``path``.
        """
        arrays, header = self._state()
        return _write(path, _MAGIC, arrays, header)

    @classmethod
    def load(cls, path: str | Path) -> StrainNet:
        """Read a file written by :meth:`save`; checks format, version and SHA-256.

        Any damaged, truncated, foreign or non-finite file raises :class:`ModelFileError`
        naming it.

        Parameters
        ----------
        path : str or Path
            A file written by :meth:`save`.

        Returns
        -------
        StrainNet
        """
        arrays, header = _read(path, _MAGIC)
        return cls._from_state(arrays, header.get("net"), "", str(path))

    # ---- export ----------------------------------------------------------------------

    def export_torchscript(self, path: str | Path) -> Path:
        """Save the whole map as TorchScript (``torch.jit.load(path)(B) -> q``, float64).

        torch marks TorchScript as deprecated; :meth:`export_program` is its successor.

        Parameters
        ----------
        path : str or Path
            The file to write.

        Returns
        -------
        Path
        """
        path = Path(path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.jit.script(self.torch_module()).save(str(path))
        return path

    def export_program(self, path: str | Path) -> Path:
        """Save the map with ``torch.export`` (``torch.export.load(path).module()(B)``),
        with a dynamic batch axis.

        Parameters
        ----------
        path : str or Path
            The file to write (``.pt2``).

        Returns
        -------
        Path
        """
        path = Path(path)
        ep = torch.export.export(
            self.torch_module(),
            (torch.zeros(2, 3, dtype=_DTYPE),),
            dynamic_shapes=({0: torch.export.Dim("frames")},),
        )
        torch.export.save(ep, str(path))
        return path

    def c_header(self, prefix: str = "strainnet") -> str:
        """C source of the weights and scaling as ``static const float`` arrays plus
        ``void <prefix>_eval(const float B[3], float q[3])`` (B in tesla, q in rad/m).

        Parameters
        ----------
        prefix : str
            Prefix of the C names (and the include guard).

        Returns
        -------
        str
            The header's text.
        """
        return _c_header([self], [prefix], guard=prefix)

    def write_c_header(self, path: str | Path, prefix: str = "strainnet") -> Path:
        """Write :meth:`c_header` to a file.

        Parameters
        ----------
        path : str or Path
            The file to write (``.h``).
        prefix : str
            Prefix of the C names.

        Returns
        -------
        Path
        """
        path = Path(path)
        path.write_text(self.c_header(prefix))
        return path


#: Rows per chunk in :meth:`StrainNet.predict`.
_PREDICT_CHUNK = 4096


def _options(options: TrainOptions | None, overrides: dict[str, Any]) -> TrainOptions:
    """``options`` (default :class:`TrainOptions`) with single fields replaced."""
    try:
        return dataclasses.replace(options or TrainOptions(), **overrides)
    except TypeError as exc:
        known = [f.name for f in dataclasses.fields(TrainOptions)]
        raise InputError(
            f"training options: expected some of {known}, got {sorted(overrides)}"
        ) from exc


def _fit_frames(
    B_train: object, q_train: object, B_val: object, q_val: object, opt: TrainOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Checked training and validation frames ``(n, 3)`` (T, rad/m) of
    :meth:`StrainNet.fit`; without validation frames, the last ``opt.val_fraction`` of
    the training frames."""
    B_train = _frames(B_train, "B_train (field, T)")
    q_train = _frames(q_train, "q_train (strains, rad/m)")
    _same_length(B_train, q_train, "B_train", "q_train")
    if (B_val is None) != (q_val is None):
        raise InputError("B_val and q_val: expected both or neither")
    if B_val is None:
        n_val = max(1, round(opt.val_fraction * len(B_train)))
        if len(B_train) - n_val < 2:
            raise InputError(f"B_train: expected at least 3 frames, got {len(B_train)}")
        B_train, B_val = B_train[:-n_val], B_train[-n_val:]
        q_train, q_val = q_train[:-n_val], q_train[-n_val:]
    else:
        B_val = _frames(B_val, "B_val (field, T)")
        q_val = _frames(q_val, "q_val (strains, rad/m)")
        _same_length(B_val, q_val, "B_val", "q_val")
    return B_train, q_train, B_val, q_val


def _train(
    theta: torch.Tensor,
    shapes: list[tuple[int, int]],
    xt: torch.Tensor,
    yt: torch.Tensor,
    xv: torch.Tensor,
    yv: torch.Tensor,
    opt: TrainOptions,
    hist: TrainHistory,
) -> torch.Tensor:
    """Run the trainer of ``opt.method`` on ``opt.threads`` torch threads (restored after);
    returns the kept weights ``(P,)`` and records the time in ``hist.seconds``."""
    t0 = time.perf_counter()
    train = _train_lm if opt.method == "lm" else _train_first_order
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(int(opt.threads))
        with torch.no_grad() if opt.method == "lm" else contextlib.nullcontext():
            best = train(theta, shapes, xt, yt, xv, yv, opt, hist)
    finally:
        torch.set_num_threads(threads)
    hist.seconds = time.perf_counter() - t0
    return best


def _frames(x: object, name: str) -> np.ndarray:
    arr = as_batch(x, (3,), name)
    if arr.ndim != 2:
        raise InputError(f"{name}: expected shape (n, 3), got {arr.shape}")
    return arr


def _same_length(a: np.ndarray, b: np.ndarray, na: str, nb: str) -> None:
    if len(a) != len(b):
        raise InputError(
            f"{na} and {nb}: expected the same number of frames, got {len(a)} and {len(b)}"
        )


def _versions() -> dict[str, str]:
    return {"hallnb": __version__, "torch": torch.__version__, "numpy": np.__version__}


# --------------------------------------------------------------------------------------
# One network per segment
# --------------------------------------------------------------------------------------


class StrainNetSet:
    """One :class:`StrainNet` per segment: ``B (..., n_segments, 3) -> q (..., n_segments, 3)``.

    Segment ``i``'s network sees only sensor ``i`` (one sensor/magnet pair per segment,
    Sec. III-A and Sec. IV).

    Parameters
    ----------
    nets : sequence of StrainNet
        One per segment, base first.
    """

    def __init__(self, nets: Sequence[StrainNet]) -> None:
        nets = list(nets)
        if not nets or not all(isinstance(n, StrainNet) for n in nets):
            raise InputError(f"StrainNetSet: expected a non-empty list of StrainNet, got {nets!r}")
        self.nets = nets

    @classmethod
    def new(cls, n_segments: int, **kwargs: Any) -> StrainNetSet:
        """Untrained networks, one per segment.

        Parameters
        ----------
        n_segments : int
            Number of segments (networks).
        **kwargs
            Passed to :class:`StrainNet`; ``layout`` and ``sensor`` may be lists with one
            entry per segment; ``name`` defaults to ``"segment <i>"``.

        Returns
        -------
        StrainNetSet
        """
        if int(n_segments) < 1:
            raise InputError(f"n_segments: expected >= 1, got {n_segments}")
        nets = []
        for i in range(int(n_segments)):
            kw = dict(kwargs)
            for key in ("layout", "sensor"):
                if isinstance(kw.get(key), (list, tuple)):
                    kw[key] = kw[key][i]
            kw.setdefault("name", f"segment {i + 1}")
            nets.append(StrainNet(**kw))
        return cls(nets)

    def numpy_weights(self) -> list[dict[str, Any]]:
        """Weights for the numpy evaluator (:mod:`hallnb.learn.numpy_net`, the live path).

        Returns
        -------
        list of dict
            One :meth:`StrainNet.numpy_weights` dict per segment.
        """
        return [net.numpy_weights() for net in self.nets]

    @property
    def n_segments(self) -> int:
        """Number of segments (networks)."""
        return len(self.nets)

    def __len__(self) -> int:
        return len(self.nets)

    def __getitem__(self, i: int) -> StrainNet:
        return self.nets[i]

    def _check(self, x: object, name: str) -> np.ndarray:
        return as_batch(x, (self.n_segments, 3), name)

    def fit(
        self,
        B_train: np.ndarray,
        q_train: np.ndarray,
        B_val: np.ndarray | None = None,
        q_val: np.ndarray | None = None,
        *,
        options: TrainOptions | None = None,
        **overrides: Any,
    ) -> StrainNetSet:
        """Train each segment's network on its own sensor (:meth:`StrainNet.fit`).

        Parameters
        ----------
        B_train, q_train : (n, n_segments, 3) arrays
            Field (T) and strains (rad/m), in time order.
        B_val, q_val : (m, n_segments, 3) arrays, optional
            Validation frames (default: the end of the training frames).
        options, overrides
            See :meth:`StrainNet.fit`.

        Returns
        -------
        StrainNetSet
            ``self``, trained.
        """
        B_train = self._check(B_train, "B_train (field, T)")
        q_train = self._check(q_train, "q_train (strains, rad/m)")
        if B_val is not None:
            B_val = self._check(B_val, "B_val (field, T)")
        if q_val is not None:
            q_val = self._check(q_val, "q_val (strains, rad/m)")
        for i, net in enumerate(self.nets):
            net.fit(
                B_train[:, i],
                q_train[:, i],
                None if B_val is None else B_val[:, i],
                None if q_val is None else q_val[:, i],
                options=options,
                **overrides,
            )
        return self

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains of every segment from its sensor's field.

        Parameters
        ----------
        B : (..., n_segments, 3) array
            Fields (T).

        Returns
        -------
        (..., n_segments, 3) array
            Strains (rad/m).
        """
        B = self._check(B, "B (field, T)")
        return np.stack([n.predict(B[..., i, :]) for i, n in enumerate(self.nets)], axis=-2)

    def out_of_range(self, B: np.ndarray) -> np.ndarray:
        """Out-of-range flags per segment (:meth:`StrainNet.out_of_range`).

        Parameters
        ----------
        B : (..., n_segments, 3) array
            Fields (T).

        Returns
        -------
        (..., n_segments) bool array
        """
        B = self._check(B, "B (field, T)")
        return np.stack([n.out_of_range(B[..., i, :]) for i, n in enumerate(self.nets)], axis=-1)

    def predict_with_flags(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` and :meth:`out_of_range`.

        Parameters
        ----------
        B : (..., n_segments, 3) array
            Fields (T).

        Returns
        -------
        q : (..., n_segments, 3) array
            Strains (rad/m).
        outside : (..., n_segments) bool array
        """
        return self.predict(B), self.out_of_range(B)

    def save(self, path: str | Path) -> Path:
        """All networks in one ``.npz`` file (same format as :meth:`StrainNet.save`).

        Parameters
        ----------
        path : str or Path
            The file to write.

        Returns
        -------
        Path
        """
        arrays: dict[str, np.ndarray] = {}
        headers = []
        for i, net in enumerate(self.nets):
            a, h = net._state(prefix=f"net{i}/")
            arrays.update(a)
            headers.append(h)
        return _write(path, _MAGIC_SET, arrays, {"nets": headers})

    @classmethod
    def load(cls, path: str | Path) -> StrainNetSet:
        """Read a file written by :meth:`save` (checks as :meth:`StrainNet.load`).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        StrainNetSet
        """
        arrays, header = _read(path, _MAGIC_SET)
        try:
            heads = header["net"]["nets"]
        except (KeyError, TypeError) as exc:
            raise ModelFileError(f"{path}: no list of networks in the header") from exc
        if not isinstance(heads, list) or not heads:
            raise ModelFileError(
                f"{path}: expected a non-empty list of networks in the header, got {heads!r}"
            )
        nets = cls(
            [StrainNet._from_state(arrays, h, f"net{i}/", str(path)) for i, h in enumerate(heads)]
        )
        if any("earth_chain" in n.metadata for n in nets.nets):  # hallnb.learn.earth's file
            from hallnb.learn.earth import EarthChainNetSet

            return EarthChainNetSet.from_set(nets, str(path))
        return nets

    def c_header(self, prefix: str = "strainnet") -> str:
        """One C header with ``<prefix>_seg<i>_eval`` per segment (i from 1).

        Parameters
        ----------
        prefix : str
            Prefix of the C names (and the include guard).

        Returns
        -------
        str
        """
        prefixes = [f"{prefix}_seg{i + 1}" for i in range(self.n_segments)]
        return _c_header(self.nets, prefixes, guard=prefix)

    def write_c_header(self, path: str | Path, prefix: str = "strainnet") -> Path:
        """Write :meth:`c_header` to a file.

        Parameters
        ----------
        path : str or Path
            The file to write (``.h``).
        prefix : str
            Prefix of the C names.

        Returns
        -------
        Path
        """
        path = Path(path)
        path.write_text(self.c_header(prefix))
        return path


def load_strainnet(path: str | Path) -> StrainNet | StrainNetSet:
    """Load either kind of saved file (one network or one per segment).

    Parameters
    ----------
    path : str or Path
        A file written by :meth:`StrainNet.save` or :meth:`StrainNetSet.save`.

    Returns
    -------
    StrainNet or StrainNetSet
    """
    arrays, header = _read(path, None)
    if header["magic"] == _MAGIC:
        return StrainNet._from_state(arrays, header.get("net"), "", str(path))
    return StrainNetSet.load(path)


# --------------------------------------------------------------------------------------
# File format: npz of plain arrays + a JSON header, checked by SHA-256
# --------------------------------------------------------------------------------------


def _digest(arrays: dict[str, np.ndarray], header_json: str) -> str:
    h = hashlib.sha256(header_json.encode())
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k], dtype=np.float64)
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _write(path: str | Path, magic: str, arrays: dict[str, np.ndarray], net: dict) -> Path:
    path = Path(path)
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
    for k, a in arrays.items():
        n_bad = int(a.size - np.count_nonzero(np.isfinite(a)))
        if n_bad:
            raise InputError(
                f"{path}: refusing to save array {k!r}: expected finite weights and scaling,"
                f" got {n_bad} NaN or infinite values"
            )
    header_json = json.dumps(
        {"magic": magic, "format_version": FORMAT_VERSION, "net": net}, sort_keys=True
    )
    digest = _digest(arrays, header_json)
    buf = io.BytesIO()
    np.savez(
        buf,
        __header__=np.frombuffer(header_json.encode(), dtype=np.uint8),
        __sha256__=np.frombuffer(digest.encode(), dtype=np.uint8),
        **arrays,
    )
    path.write_bytes(buf.getvalue())
    return path


def _read(path: str | Path, magic: str | None) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and the header of a file written by :func:`_write`, checked.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file.
    magic : str or None
        The kind of file expected (one network or a set); None: either.

    Returns
    -------
    arrays : dict of str to float64 array
        The weights and scalings (finite).
    header : dict
        The JSON header (``magic``, ``format_version``, ``net``).

    Raises
    ------
    ModelFileError
        Naming the file, for anything but a complete, undamaged file of this format.
    """
    path = Path(path)
    data = _load_npz(path)
    header_json, header, stored = _header(path, data, magic)
    for k, a in data.items():
        if a.dtype.kind != "f":
            raise ModelFileError(
                f"{path}: array {k!r}: expected real floating-point weights and scaling "
                f"(float64, as StrainNet.save writes), got dtype {a.dtype}"
            )
    try:
        digest = _digest(data, header_json)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: expected arrays of numbers, got {exc}") from exc
    if digest != stored:
        raise ModelFileError(
            f"{path}: checksum mismatch: the weights or header were changed after saving"
        )
    data = {k: np.asarray(v, dtype=np.float64) for k, v in data.items()}
    for k, a in data.items():
        n_bad = int(a.size - np.count_nonzero(np.isfinite(a)))
        if n_bad:
            raise ModelFileError(
                f"{path}: array {k!r} holds {n_bad} NaN or infinite values; expected finite"
                " weights and scaling"
            )
    return data, header


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` file ``path`` (no pickle); :class:`ModelFileError` if
    it is missing, unreadable, larger than the limits or not an ``.npz`` with a header
    and a checksum.

    Nothing is read beyond the limits before it is checked: the file's size
    (:data:`MAX_MODEL_FILE_BYTES`), the number of members (:data:`MAX_MODEL_MEMBERS`),
    each member's uncompressed size as the zip directory declares it and as it is read
    (:data:`MAX_MODEL_MEMBER_BYTES`, a bounded read) and all of them together
    (:data:`MAX_MODEL_TOTAL_BYTES`), and each array's size as its
    ``.npy`` header declares it against the bytes that are there."""
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file")
    try:
        size = path.stat().st_size
        if size > MAX_MODEL_FILE_BYTES:
            raise ModelFileError(
                f"{path}: {size} bytes, more than a strain-network file has (at most "
                f"{MAX_MODEL_FILE_BYTES} bytes)"
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(f"{path}: cannot read the file ({exc})") from exc
    try:
        data = _npz_members(path, raw)
    except ModelFileError:
        raise
    except Exception as exc:
        # A damaged zip or .npy header fails in many ways: zipfile raises BadZipFile,
        # NotImplementedError (an unknown compression method) or RuntimeError (the
        # encryption flag), numpy ValueError, EOFError or OSError. All of them mean the
        # same thing here.
        raise ModelFileError(
            f"{path}: not a hallnb strain-network file (expected an .npz written by"
            f" StrainNet.save): {type(exc).__name__}: {exc}"
        ) from exc
    if "__header__" not in data or "__sha256__" not in data:
        raise ModelFileError(f"{path}: not a hallnb strain-network file (no header)")
    return data


def _npz_members(path: Path, raw: bytes) -> dict[str, np.ndarray]:
    """The arrays of the zip archive ``raw``, each read with the limits of
    :func:`_load_npz`."""
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        infos = zf.infolist()
        if len(infos) > MAX_MODEL_MEMBERS:
            raise ModelFileError(
                f"{path}: {len(infos)} members, more than a strain-network file has (at "
                f"most {MAX_MODEL_MEMBERS})"
            )
        for info in infos:
            if info.file_size > MAX_MODEL_MEMBER_BYTES:
                raise ModelFileError(
                    f"{path}: member {info.filename!r} declares {info.file_size} bytes "
                    f"uncompressed, more than a strain-network file holds (at most "
                    f"{MAX_MODEL_MEMBER_BYTES}); refused before reading it"
                )
        declared = sum(info.file_size for info in infos)
        if declared > MAX_MODEL_TOTAL_BYTES:
            raise ModelFileError(
                f"{path}: its {len(infos)} members declare {declared} bytes uncompressed "
                f"together, more than a strain-network file holds (at most "
                f"{MAX_MODEL_TOTAL_BYTES}); refused before reading them"
            )
        data = {}
        total = 0
        for info in infos:
            with zf.open(info) as fh:
                blob = fh.read(MAX_MODEL_MEMBER_BYTES + 1)
            total += len(blob)
            if len(blob) > MAX_MODEL_MEMBER_BYTES or total > MAX_MODEL_TOTAL_BYTES:
                raise ModelFileError(
                    f"{path}: member {info.filename!r} holds more than "
                    f"{MAX_MODEL_MEMBER_BYTES} bytes uncompressed, or the members so far "
                    f"more than {MAX_MODEL_TOTAL_BYTES} together (its directory entry says "
                    f"{info.file_size})"
                )
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            data[name] = _npy_array(path, info.filename, blob)
    return data


def _npy_array(path: Path, member: str, blob: bytes) -> np.ndarray:
    """The array of one ``.npy`` member, its header checked against its bytes (no pickle,
    no allocation of what the header merely claims)."""
    fh = io.BytesIO(blob)
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ModelFileError(f"{path}: member {member!r}: .npy format {version} not read")
    if dtype.hasobject:
        raise ModelFileError(f"{path}: member {member!r}: expected numbers, got Python objects")
    count = 1
    for n in shape:
        count *= int(n)
    have = len(blob) - fh.tell()
    if count * dtype.itemsize != have:
        raise ModelFileError(
            f"{path}: member {member!r}: its header declares shape {shape} of {dtype} "
            f"({count * dtype.itemsize} bytes), the member holds {have}"
        )
    arr = np.frombuffer(blob, dtype=dtype, count=count, offset=fh.tell()).copy()
    return arr.reshape(shape, order="F" if fortran else "C")


def _header(path: Path, data: dict[str, np.ndarray], magic: str | None) -> tuple[str, dict, str]:
    """The JSON text, the parsed header and the stored checksum, popped from ``data``;
    checks the magic (the kind ``magic`` if given) and the format version."""
    try:
        header_json = data.pop("__header__").tobytes().decode()
        stored = data.pop("__sha256__").tobytes().decode()
        header = json.loads(header_json)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path}: unreadable header ({exc})") from exc
    except RecursionError as exc:
        raise ModelFileError(f"{path}: unreadable header (JSON nested too deep)") from exc
    if not isinstance(header, dict) or header.get("magic") not in (_MAGIC, _MAGIC_SET):
        raise ModelFileError(f"{path}: not a hallnb strain-network file (wrong magic)")
    if header.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: format version {header.get('format_version')!r}, this hallnb reads"
            f" {FORMAT_VERSION}"
        )
    if magic is not None and header["magic"] != magic:
        want = "one network (StrainNet)" if magic == _MAGIC else "a set (StrainNetSet)"
        raise ModelFileError(f"{path}: expected {want}, got {header['magic']!r}")
    return header_json, header, stored


# --------------------------------------------------------------------------------------
# C header for the firmware
# --------------------------------------------------------------------------------------


def _c_array(name: str, a: np.ndarray) -> str:
    a = np.asarray(a, dtype=np.float32)

    def num(v: float) -> str:
        if not np.isfinite(v):
            raise InputError(f"C export: {name} holds a non-finite value {v}")
        t = f"{float(v):.9g}"
        return (t if ("." in t or "e" in t) else t + ".0") + "f"  # "0f" is not C

    if a.ndim == 1:
        body = ", ".join(num(v) for v in a)
        return f"static const float {name}[{a.shape[0]}] = {{{body}}};"
    rows = ",\n    ".join("{" + ", ".join(num(v) for v in r) + "}" for r in a)
    return f"static const float {name}[{a.shape[0]}][{a.shape[1]}] = {{\n    {rows}\n}};"


def _c_net(net: StrainNet, pre: str) -> list[str]:
    """C lines of one network: its arrays ``<pre>_XMIN ... <pre>_b<k>`` and
    ``<pre>_eval``."""
    lines: list[str] = []
    p = net.weights()
    n_layers = len(p) // 2
    xmin, xgain, ymin, ygain = _scaling_arrays(net)
    md = net.metadata
    lines.append(
        f"/* {pre}: {net.name or 'network'}, layers 3-{'-'.join(map(str, net.hidden))}-3,"
        f" training data sha256 {str(md.get('train_data_sha256', ''))[:16]} */"
    )
    for nm, arr in (("XMIN", xmin), ("XGAIN", xgain), ("YMIN", ymin), ("YGAIN", ygain)):
        lines.append(_c_array(f"{pre}_{nm}", arr))
    for i in range(n_layers):
        lines.append(_c_array(f"{pre}_W{i + 1}", p[2 * i]))
        lines.append(_c_array(f"{pre}_b{i + 1}", p[2 * i + 1]))
    width = max((*net.hidden, 3))
    body = [
        f"static void {pre}_eval(const float B[3], float q[3])",
        "{",
        f"    float a[{width}], z[{width}];",
        "    int i, j;",
        f"    for (i = 0; i < 3; ++i) a[i] = (B[i] - {pre}_XMIN[i]) * {pre}_XGAIN[i] - 1.0f;",
    ]
    sizes = [3, *net.hidden, 3]
    for li in range(n_layers):
        m, n = sizes[li + 1], sizes[li]
        act = "tanhf(s)" if li < n_layers - 1 else "s"
        body += [
            f"    for (i = 0; i < {m}; ++i) {{",
            f"        float s = {pre}_b{li + 1}[i];",
            f"        for (j = 0; j < {n}; ++j) s += {pre}_W{li + 1}[i][j] * a[j];",
            f"        z[i] = {act};",
            "    }",
            f"    for (i = 0; i < {m}; ++i) a[i] = z[i];",
        ]
    body += [
        f"    for (i = 0; i < 3; ++i) q[i] = (a[i] + 1.0f) / {pre}_YGAIN[i] + {pre}_YMIN[i];",
        "}",
        "",
    ]
    lines += body
    return lines


def _c_header(nets: Sequence[StrainNet], prefixes: Sequence[str], guard: str) -> str:
    """The C header of ``nets`` (one ``<prefix>_eval`` each) inside an include guard."""
    g = "".join(c if c.isalnum() else "_" for c in guard).upper() + "_H"
    lines = [
        f"/* Strain network(s) exported by hallnb {__version__}: field (T) -> strains (rad/m).",
        " * Evaluate with <prefix>_eval(B, q); B = (Bx, By, Bz) in tesla in the sensor frame,",
        " * q = (torsion, bending y, bending z) in rad/m. float32; needs <math.h> (tanhf). */",
        f"#ifndef {g}",
        f"#define {g}",
        "#include <math.h>",
        "",
    ]
    for net, pre in zip(nets, prefixes):
        lines += _c_net(net, pre)
    lines.append(f"#endif /* {g} */")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# From a whole recording: split in time and train
# --------------------------------------------------------------------------------------


def train_strainnet(
    B: np.ndarray,
    q: np.ndarray,
    *,
    fractions: Sequence[float] = (0.7, 0.15, 0.15),
    gap: int = 0,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    options: TrainOptions | None = None,
    layout: Any = None,
    sensor: Any = None,
    train_rows: Any = None,
    **overrides: Any,
) -> tuple[StrainNet | StrainNetSet, TimeSplit]:
    """Split a recording in time and train on its first part (what notebook 04 calls).

    Parameters
    ----------
    B : (n, 3) or (n, n_segments, 3)
        Field at each sensor (T), frames in time order.
    q : same shape
        Strains (rad/m): ground truth from mocap (eq. 6 / eq. 7) or simulator truth.
    fractions, gap
        See :func:`time_ordered_split`.
    hidden, layout, sensor
        See :class:`StrainNet` (for several segments, layout and sensor may be lists).
    train_rows : (n,) bool, optional
        The frames whose labels may train: the others are left out of the training and
        validation blocks (a flagged label, ``label_ok`` false in the processed table;
        docs/strainnet.md). The split is made over all ``n`` frames, so the test block
        keeps every frame. Default: all.
    options, overrides
        See :class:`TrainOptions`.

    Returns
    -------
    net : StrainNet for ``(n, 3)`` input, StrainNetSet for ``(n, n_segments, 3)``
    split : TimeSplit
        Of all ``n`` frames: evaluate on ``B[split.test]``, ``q[split.test]``.
    """
    B = np.asarray(B, dtype=float)
    if B.ndim not in (2, 3):
        raise InputError(
            f"B (field, T): expected shape (n, 3) or (n, n_segments, 3), got {B.shape}"
        )
    split = time_ordered_split(len(B), fractions, gap)
    if B.ndim == 2:
        net: StrainNet | StrainNetSet = StrainNet(hidden, layout=layout, sensor=sensor)
    else:
        net = StrainNetSet.new(B.shape[1], hidden=hidden, layout=layout, sensor=sensor)
    q = np.asarray(q, dtype=float)
    if q.shape != B.shape:
        raise InputError(f"q (strains, rad/m): expected shape {B.shape} like B, got {q.shape}")
    tr = np.arange(split.n)[split.train]
    va = np.arange(split.n)[split.val]
    if train_rows is not None:
        rows = np.asarray(train_rows)
        if rows.shape != (len(B),) or rows.dtype != bool:
            raise InputError(
                f"train_rows: expected ({len(B)},) booleans like the frames, got "
                f"{rows.dtype} of shape {rows.shape}"
            )
        tr, va = tr[rows[tr]], va[rows[va]]
        if len(tr) < 2 or len(va) < 1:
            raise InputError(
                f"train_rows: expected at least 2 training and 1 validation frames to keep, "
                f"got {len(tr)} and {len(va)}"
            )
    net.fit(B[tr], q[tr], B[va], q[va], options=options, **overrides)
    return net, split


def training_source(take_dir: str | Path, labels: str = "mocap") -> dict[str, Any]:
    """What a network was trained on, for its metadata (``metadata["trained_on"]``).

    ``take`` is the take folder's name; ``labels`` what the targets were (``"mocap"``:
    the ground truth of the take's markers, ``"truth"``: the simulator's true strains).
    For a simulated take (its ``take.json`` says ``"source": "hallnb simulator"``)
    ``simulated`` is true and ``device_seed`` / ``segments`` / ``seed`` name the simulated
    device and take, so that a port of another device can be told apart
    (:func:`same_device`).

    Parameters
    ----------
    take_dir : str or Path
        The take's folder.
    labels : str
        What the training targets were.

    Returns
    -------
    dict
        ``take``, ``labels``, ``simulated`` and, for a simulated take, what its
        ``take.json`` says of the device.
    """
    take_dir = Path(take_dir)
    out: dict[str, Any] = {"take": take_dir.name, "labels": str(labels), "simulated": False}
    meta = take_dir / "take.json"
    try:
        info = json.loads(meta.read_text(encoding="utf-8")) if meta.is_file() else {}
    except (OSError, ValueError):
        info = {}
    if isinstance(info, dict) and info.get("source") == "hallnb simulator":
        out["simulated"] = True
        for key in ("device_seed", "segments", "seed", "program"):
            if key in info:
                out[key] = info[key]
    return out


def same_device(trained_on: dict[str, Any] | None, segments: int, device_seed: int) -> str:
    """One line saying whether a model's training take (``metadata["trained_on"]``) comes
    from the simulated device ``(segments, device_seed)`` of a ``hallsim://`` port.

    Parameters
    ----------
    trained_on : dict or None
        :func:`training_source` of the model.
    segments, device_seed : int
        The port's simulated device.

    Returns
    -------
    str
    """
    if not trained_on:
        return "the model file does not say which device it was trained on"
    if not trained_on.get("simulated"):
        return (
            f"the model was trained on the recorded take {trained_on.get('take')!r}, "
            f"this port simulates device {device_seed}: not the same device"
        )
    seg, dev = trained_on.get("segments"), trained_on.get("device_seed")
    if seg == segments and dev == device_seed:
        return (
            f"the model was trained on simulated device {dev} ({trained_on.get('take')}), "
            f"the device this port simulates"
        )
    return (
        f"the model was trained on simulated device {dev} with {seg} segment(s), this port "
        f"simulates device {device_seed} with {segments}: not the same device, expect "
        "errors well beyond the model's own"
    )


def training_row_counts(train_rows: Any, split: Any) -> dict[str, int]:
    """What the training rule leaves out of a time-ordered split.

    Parameters
    ----------
    train_rows : (n,) bool
        The rows whose label may train (``label_ok``), in the split's order.
    split : hallnb.learn.strainnet.TimeSplit
        The split of all ``n`` rows.

    Returns
    -------
    dict
        ``valid`` (n), ``trained`` (rows of the training and validation blocks that
        train), ``left_out_flagged``, ``test_block`` and ``test_block_flagged``.
    """
    rows = np.asarray(train_rows, dtype=bool)
    fit = np.r_[rows[split.train], rows[split.val]]
    test = rows[split.test]
    return {
        "valid": int(split.n),
        "trained": int(fit.sum()),
        "left_out_flagged": int((~fit).sum()),
        "test_block": int(test.size),
        "test_block_flagged": int((~test).sum()),
    }


def training_rows_text(counts: dict[str, int]) -> str:
    """One line saying how many rows :func:`training_row_counts` left out, and why.

    Parameters
    ----------
    counts : dict
        :func:`training_row_counts`.

    Returns
    -------
    str
    """
    fit = counts["trained"] + counts["left_out_flagged"]
    return (
        f"{counts['trained']} of {fit} training/validation rows train; "
        f"{counts['left_out_flagged']} of {counts['valid']} valid rows left out "
        f"(flagged labels); the test block keeps its {counts['test_block']} rows "
        f"({counts['test_block_flagged']} flagged)"
    )
