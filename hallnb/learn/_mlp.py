"""The strain network's multilayer perceptron as a flat parameter vector, and its scaling.

A tanh network ``n_in -> hidden... -> n_out`` with a linear output layer, its weights one
flat float64 vector ``theta`` (``[W1, b1, W2, b2, ...]``, ``W`` row-major, out x in): the
forward pass, the exact Jacobian of the outputs with respect to ``theta`` and ``J^T r``
(both by back-propagation), Glorot initial weights, and the per-axis min-max scaling of
inputs and outputs onto ``[-1, 1]`` (MATLAB ``mapminmax``) with its folding into the
first and last layers (Sec. III-A).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

DTYPE = torch.float64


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


def layer_shapes(n_in: int, hidden: Sequence[int], n_out: int) -> list[tuple[int, int]]:
    """``(out, in)`` of each layer.

    Parameters
    ----------
    n_in, n_out : int
        Input and output sizes.
    hidden : sequence of int
        Hidden layer sizes.

    Returns
    -------
    list of (int, int)
    """
    sizes = [n_in, *hidden, n_out]
    return [(sizes[i + 1], sizes[i]) for i in range(len(sizes) - 1)]


def unflatten(theta: torch.Tensor, shapes: list[tuple[int, int]]) -> list[torch.Tensor]:
    """Split the flat vector into ``[W1, b1, W2, b2, ...]`` (W row-major, out x in).

    Parameters
    ----------
    theta : (P,) tensor
        Flat weights.
    shapes : list of (out, in)
        :func:`layer_shapes`.

    Returns
    -------
    list of tensors
        Views into ``theta``.
    """
    out, k = [], 0
    for m, n in shapes:
        out.append(theta[k : k + m * n].view(m, n))
        k += m * n
        out.append(theta[k : k + m])
        k += m
    return out


def forward(params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """Network output in scaled units.

    Parameters
    ----------
    params : list of tensors
        :func:`unflatten`.
    x : (n, n_in) tensor
        Scaled input.

    Returns
    -------
    (n, n_out) tensor
    """
    return _activations(params, x)[-1]


def _activations(params: list[torch.Tensor], x: torch.Tensor) -> list[torch.Tensor]:
    """The input, every hidden layer's tanh output and the network's output, in order."""
    acts = [x]
    n_layers = len(params) // 2
    for i in range(n_layers):
        a = torch.addmm(params[2 * i + 1], acts[-1], params[2 * i].T)
        acts.append(torch.tanh(a) if i < n_layers - 1 else a)
    return acts


def jacobian(params: list[torch.Tensor], x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Output ``(n, n_out)`` and its exact Jacobian ``(n, n_out, P)`` wrt the flat weights.

    Back-propagation of the identity: ``delta_L = I``;
    ``delta_{l-1} = (delta_l W_l) * (1 - a_{l-1}^2)``; ``dy/dW_l = delta_l a_{l-1}^T``,
    ``dy/db_l = delta_l``. Columns in the order of :func:`unflatten`.

    Parameters
    ----------
    params : list of tensors
        :func:`unflatten`.
    x : (n, n_in) tensor
        Scaled input.

    Returns
    -------
    y : (n, n_out) tensor
    J : (n, n_out, P) tensor
    """
    acts = _activations(params, x)
    n_layers = len(params) // 2
    y = acts[-1]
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


def jtr(params: list[torch.Tensor], x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``J^T r`` for ``r = y(x) - target``: one back-propagation of ``r``.

    Parameters
    ----------
    params : list of tensors
        :func:`unflatten`.
    x : (n, n_in) tensor
        Scaled input.
    target : (n, n_out) tensor
        Scaled targets.

    Returns
    -------
    (P,) tensor
    """
    acts = _activations(params, x)
    n_layers = len(params) // 2
    delta = acts[-1] - target
    grads: list[torch.Tensor] = []
    for i in reversed(range(n_layers)):
        prev = acts[i]
        grads.append(delta.sum(dim=0))
        grads.append((delta.T @ prev).reshape(-1))
        if i > 0:
            delta = (delta @ params[2 * i]) * (1.0 - prev * prev)
    return torch.cat(grads[::-1])


def init_weights(shapes: list[tuple[int, int]], gen: torch.Generator) -> torch.Tensor:
    """Glorot-uniform weights and zero biases, drawn from ``gen`` (deterministic).

    Parameters
    ----------
    shapes : list of (out, in)
        :func:`layer_shapes`.
    gen : torch.Generator
        Seeded generator.

    Returns
    -------
    (P,) float64 tensor
    """
    parts = []
    for m, n in shapes:
        lim = float(np.sqrt(6.0 / (m + n)))
        parts.append((torch.rand(m * n, generator=gen, dtype=DTYPE) * 2 - 1) * lim)
        parts.append(torch.zeros(m, dtype=DTYPE))
    return torch.cat(parts)


def fold_scaling(
    theta: torch.Tensor, shapes: list[tuple[int, int]], xs: MinMaxScaler, ys: MinMaxScaler
) -> list[np.ndarray]:
    """``[W1, b1, ...]`` acting on the raw input and giving raw outputs: the scalings
    folded into the first and last layers (``W1 ((x - xmin) g - 1) = (W1 g) x +
    W1 (-xmin g - 1)``; likewise at the output).

    Parameters
    ----------
    theta : (P,) tensor
        Flat weights (scaled units).
    shapes : list of (out, in)
        :func:`layer_shapes`.
    xs, ys : MinMaxScaler
        Input and output scaling.

    Returns
    -------
    list of float64 arrays
    """
    p = [t.numpy().copy() for t in unflatten(theta, shapes)]
    p[1] = p[1] + p[0] @ (-xs.xmin * xs.gain - 1.0)
    p[0] = p[0] * xs.gain
    p[-1] = (p[-1] + 1.0) / ys.gain + ys.xmin
    p[-2] = p[-2] / ys.gain[:, None]
    return p
