"""The strain network evaluated with numpy, for the live path (:mod:`hallnb.shape.live`).

:class:`NumpyMLP` is one sensor's network (a tanh MLP with min-max scaling) in numpy;
:class:`NumpyMLPSet` stacks one per sensor into block-diagonal layers with the scaling
folded into the first and last, so a frame costs one small matrix product per layer and
no torch. :func:`fast_model` builds it from any model that hands over its weights; the
trained :class:`~hallnb.learn.strainnet.StrainNet` does (tests/shape/test_live.py checks both
against torch).

The strain model
----------------
Any object with ``predict(B) -> q`` works (:class:`StrainModel`): ``B`` is
``(n, n_sensors, 3)`` tesla, ``q`` is ``(n, N, 3)`` rad/m, one sensor per segment. A list
of per-sensor models each with ``predict((n, 3) T) -> (n, 3) rad/m`` is wrapped by
:class:`PerSensorModels`. Such a generic model is called once per frame (slow if it runs
torch). The fast path needs the weights, which a model hands over through a method
``numpy_weights()`` returning, per sensor, a dict (or a list of them, one per sensor):

- ``"layers"``: list of ``(W, b)``, ``W`` of shape ``(out, in)`` (torch ``Linear.weight``
  layout), ``b`` of shape ``(out,)``, input layer first: ``h = act(W @ x + b)``;
- ``"x_min"``, ``"x_max"``: ``(3,)`` input range in tesla; the network sees
  ``2 (B - x_min) / (x_max - x_min) - 1`` (MATLAB ``mapminmax`` to [-1, 1]);
- ``"y_min"``, ``"y_max"``: ``(3,)`` output range in rad/m; ``q = (y + 1) / 2 (y_max -
  y_min) + y_min``;
- ``"activation"`` (optional, default ``"tanh"``): the hidden activation; the output layer
  is linear. Any other affine scaling (mean/std) maps onto this one with
  ``min = c - s``, ``max = c + s``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch


@runtime_checkable
class StrainModel(Protocol):
    """What the estimator needs of a strain network.

    ``predict(B)`` maps fields ``B`` of shape ``(n, n_sensors, 3)`` (tesla, each sensor
    in its own frame) to strains ``(n, N, 3)`` (rad/m, (torsion, bending y, bending z)),
    sensor ``i`` giving segment ``i``. Optionally ``numpy_weights()`` (module docstring)
    enables the fast numpy path.
    """

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains from fields.

        Parameters
        ----------
        B : (n, n_sensors, 3) array
            Field of each sensor in its own frame (T).

        Returns
        -------
        (n, N, 3) array
            Strains of each segment (torsion, bending y, bending z), rad/m; segment ``i``
            from sensor ``i``.
        """
        ...


class PerSensorModels:
    """A :class:`StrainModel` from one model per sensor.

    The base of the per-sensor sets (:class:`NumpyMLPSet`,
    :class:`~hallnb.learn.strainnet.StrainNetSet`): model ``i`` sees only sensor ``i``.

    Parameters
    ----------
    nets : sequence
        ``nets[i].predict((n, 3) T) -> (n, 3) rad/m`` for sensor ``i`` (segment ``i``),
        for example one ``StrainNet`` per pair.
    """

    #: What every model must be (None: any object with ``predict``), named in errors.
    _kind: type | None = None

    def __init__(self, nets: Sequence[Any]) -> None:
        nets = list(nets)
        kind = self._kind
        ok = [isinstance(n, kind) if kind else callable(getattr(n, "predict", None)) for n in nets]
        if not nets or not all(ok):
            what = kind.__name__ if kind else "objects with predict"
            raise InputError(
                f"{type(self).__name__}: expected a non-empty list of {what}, got {nets!r}"
            )
        self.nets = nets

    @property
    def n_sensors(self) -> int:
        return len(self.nets)

    def __len__(self) -> int:
        return len(self.nets)

    def __getitem__(self, i: int) -> Any:
        return self.nets[i]

    def _each(self, method: str, B: object, axis: int) -> np.ndarray:
        """``<method>`` of each model on its sensor's field ``B (..., n_sensors, 3)``, stacked
        along ``axis``."""
        B = as_batch(B, (self.n_sensors, 3), "B (field, T)")
        return np.stack(
            [np.asarray(getattr(m, method)(B[..., i, :])) for i, m in enumerate(self.nets)],
            axis=axis,
        )

    def predict(self, B: np.ndarray) -> np.ndarray:
        """``(n, n_sensors, 3)`` T -> ``(n, n_sensors, 3)`` rad/m.

        Parameters
        ----------
        B : (n, n_sensors, 3) array
            Field of each sensor in its own frame (T); ``B[:, i]`` goes to ``nets[i]``.

        Returns
        -------
        (n, n_sensors, 3) array
            Strains of each segment (torsion, bending y, bending z), rad/m; segment ``i``
            from sensor ``i``.
        """
        return self._each("predict", B, axis=-2).astype(float, copy=False)

    def numpy_weights(self) -> list[dict]:
        """The per-sensor weight dicts, if every model provides them.

        Returns
        -------
        list of dict
            One dict per sensor in the format of the module docstring (``layers``,
            ``x_min``, ``x_max``, ``y_min``, ``y_max``, ``activation``), the models' lists
            concatenated in order. A model without ``numpy_weights`` raises
            ``AttributeError`` (:func:`fast_model` then falls back to ``predict``).
        """
        out = []
        for m in self.nets:
            w = m.numpy_weights()
            out.extend(w if isinstance(w, list) else [w])
        return out


#: The keys of a ``numpy_weights()`` dict besides the optional ``"activation"``.
_WEIGHT_KEYS = ("layers", "x_min", "x_max", "y_min", "y_max")


def _vec3(x: object, name: str) -> np.ndarray:
    """``x`` as a float array of shape ``(3,)``; :class:`~hallnb.errors.InputError` naming
    ``name`` otherwise."""
    arr = as_batch(x, (3,), name)
    if arr.shape != (3,):
        raise InputError(f"{name}: expected shape (3,), got {arr.shape}")
    return arr


class NumpyMLP:
    """A tanh MLP with min-max scaling, evaluated with numpy: ``(n, 3)`` T -> ``(n, 3)`` rad/m.

    Parameters
    ----------
    layers : list of (W, b)
        ``W`` ``(out, in)``, ``b`` ``(out,)``, input layer first (3 inputs, 3 outputs;
        the paper's net is 3-10-8-6-3).
    x_min, x_max : (3,) arrays
        Input range (T), mapped to [-1, 1].
    y_min, y_max : (3,) arrays
        Output range (rad/m), the network's [-1, 1] mapped back to it.
    activation : {"tanh"}
        Hidden activation; the last layer is linear.
    """

    def __init__(
        self,
        layers: Sequence[tuple[object, object]],
        x_min: object,
        x_max: object,
        y_min: object,
        y_max: object,
        activation: str = "tanh",
    ) -> None:
        if activation != "tanh":
            raise InputError(f"NumpyMLP: activation must be 'tanh', got {activation!r}")
        if len(layers) < 1:
            raise InputError("NumpyMLP: expected at least one (W, b) layer, got none")
        self.layers = []
        n_in = 3
        for k, layer in enumerate(layers):
            try:
                W, b = layer
            except (TypeError, ValueError) as exc:
                raise InputError(f"NumpyMLP layer {k}: expected a pair (W, b)") from exc
            W = as_batch(W, (None, None), f"NumpyMLP layer {k} W")
            b = as_batch(b, (None,), f"NumpyMLP layer {k} b")
            if W.ndim != 2 or W.shape[1] != n_in or b.shape != (W.shape[0],):
                raise InputError(
                    f"NumpyMLP layer {k}: expected W of shape (out, {n_in}) and b of shape "
                    f"(out,), got W {W.shape} and b {b.shape}"
                )
            self.layers.append((W, b))
            n_in = W.shape[0]
        if n_in != 3:
            raise InputError(f"NumpyMLP: the last layer must have 3 outputs, got {n_in}")
        self.x_min, self.x_max = _vec3(x_min, "x_min (T)"), _vec3(x_max, "x_max (T)")
        self.y_min, self.y_max = _vec3(y_min, "y_min (rad/m)"), _vec3(y_max, "y_max (rad/m)")
        for lo, hi, nm in ((self.x_min, self.x_max, "x"), (self.y_min, self.y_max, "y")):
            if np.any(hi <= lo):
                raise InputError(f"NumpyMLP: expected {nm}_max > {nm}_min, got {lo} and {hi}")

    @classmethod
    def from_weights(cls, w: dict) -> NumpyMLP:
        """From a ``numpy_weights()`` dict (module docstring).

        Parameters
        ----------
        w : dict
            ``layers`` (list of ``(W (out, in), b (out,))``, input layer first), ``x_min``,
            ``x_max`` (``(3,)``, T), ``y_min``, ``y_max`` (``(3,)``, rad/m) and optionally
            ``activation`` (default ``"tanh"``).

        Returns
        -------
        NumpyMLP
            The network; :class:`~hallnb.errors.InputError` if a key is missing or a shape
            is wrong.
        """
        if not isinstance(w, dict):
            raise InputError(f"numpy_weights: expected a dict per sensor, got {type(w).__name__}")
        missing = set(_WEIGHT_KEYS) - set(w)
        if missing:
            raise InputError(f"numpy_weights: missing key(s) {sorted(missing)}")
        return cls(**{k: w[k] for k in _WEIGHT_KEYS}, activation=w.get("activation", "tanh"))

    def numpy_weights(self) -> dict:
        """The weights and scalings, as :meth:`from_weights` takes them.

        Returns
        -------
        dict
            ``layers`` (list of ``(W (out, in), b (out,))``, input layer first), ``x_min``,
            ``x_max`` (``(3,)``, T), ``y_min``, ``y_max`` (``(3,)``, rad/m) and
            ``activation`` (``"tanh"``); copies, the scalings not folded in.
        """
        w = {k: getattr(self, k).copy() for k in _WEIGHT_KEYS[1:]}
        return {"layers": [(W.copy(), b.copy()) for W, b in self.layers], **w, "activation": "tanh"}

    def folded(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The layers with the input and output scaling folded into the first and last.

        With ``a = 2 / (x_max - x_min)``, ``c = -2 x_min / (x_max - x_min) - 1``,
        ``d = (y_max - y_min) / 2`` and ``e = y_min + d``, the first layer becomes
        ``(W_0 diag(a), W_0 c + b_0)`` and the last ``(diag(d) W_L, d b_L + e)``.

        Returns
        -------
        list of (W, b)
            Copies, ``W`` of shape ``(out, in)``, ``b`` of shape ``(out,)``, input layer
            first; the first acts on the raw field (T), the last gives strains (rad/m).
        """
        a = 2.0 / (self.x_max - self.x_min)
        c = -2.0 * self.x_min / (self.x_max - self.x_min) - 1.0
        d = 0.5 * (self.y_max - self.y_min)
        e = self.y_min + d
        layers = [(W.copy(), b.copy()) for W, b in self.layers]
        W0, b0 = layers[0]
        layers[0] = (W0 * a, W0 @ c + b0)
        WL, bL = layers[-1]
        layers[-1] = (d[:, None] * WL, d * bL + e)
        return layers

    def predict(self, B: object) -> np.ndarray:
        """``(..., 3)`` T -> ``(..., 3)`` rad/m, scaling as written (no folding).

        Parameters
        ----------
        B : (..., 3) array_like
            Field of the sensor in its own frame (T).

        Returns
        -------
        (..., 3) array
            Strains of its segment (torsion, bending y, bending z), rad/m.
        """
        x = as_batch(B, (3,), "B (field, T)")
        h = 2.0 * (x - self.x_min) / (self.x_max - self.x_min) - 1.0
        for k, (W, b) in enumerate(self.layers):
            h = h @ W.T + b
            if k < len(self.layers) - 1:
                h = np.tanh(h)
        return (h + 1.0) * 0.5 * (self.y_max - self.y_min) + self.y_min


def _tanh_inplace(a: np.ndarray) -> np.ndarray:
    """``a <- tanh(a)``, in place, as ``1 - 2 / (1 + exp(2a))``.

    numpy's float64 ``exp`` is vectorised and its ``tanh`` is not (2-3x faster on large
    arrays; error below 4e-16). Where ``exp`` overflows to inf the result is exactly 1,
    as tanh is in float64.

    Parameters
    ----------
    a : float64 array, any shape
        Pre-activations; overwritten.

    Returns
    -------
    array
        ``a`` itself, now ``tanh`` of its old values.
    """
    a *= 2.0
    with np.errstate(over="ignore"):
        np.exp(a, out=a)
    a += 1.0
    np.divide(2.0, a, out=a)
    np.subtract(1.0, a, out=a)
    return a


def _block_diag(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """Block-diagonal matrix of ``blocks`` ``[(m_i, n_i)]``: ``(sum m_i, sum n_i)``."""
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        out[r : r + b.shape[0], c : c + b.shape[1]] = b
        r += b.shape[0]
        c += b.shape[1]
    return out


def forward_rows(layers: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """A folded tanh network on rows: ``x (n, in)`` -> ``(n, out)``.

    Parameters
    ----------
    layers : sequence of (W^T, b)
        Each layer's transposed weights ``(in, out)`` and bias ``(out,)``, input first;
        tanh (:func:`_tanh_inplace`) after every layer but the last.
    x : (n, in) array
        Inputs, one row each.

    Returns
    -------
    (n, out) array
    """
    for WT, b in layers[:-1]:
        x = _tanh_inplace(x @ WT + b)
    WT, b = layers[-1]
    return x @ WT + b


def forward_frame(layers: Sequence[tuple[np.ndarray, np.ndarray]], h: np.ndarray) -> np.ndarray:
    """A folded tanh network on one input vector (the per-frame hot path, ``np.tanh``).

    Parameters
    ----------
    layers : sequence of (W, b)
        Each layer's weights ``(out, in)`` and bias ``(out,)``, input first.
    h : (in,) array
        The input.

    Returns
    -------
    (out,) array
    """
    for W, b in layers[:-1]:
        h = np.tanh(W @ h + b)
    W, b = layers[-1]
    return W @ h + b


class NumpyMLPSet(PerSensorModels):
    """One :class:`NumpyMLP` per sensor as a :class:`StrainModel`, with a per-frame fast path.

    All networks must have the same number of layers (widths may differ). Layer ``k`` of
    every network becomes one block-diagonal matrix, so a frame costs one small matrix
    product and one ``tanh`` per layer.

    Parameters
    ----------
    nets : sequence of NumpyMLP
        One per sensor, in sensor order.
    """

    _kind = NumpyMLP

    def __init__(self, nets: Sequence[NumpyMLP]) -> None:
        super().__init__(nets)
        depth = {len(n.layers) for n in self.nets}
        if len(depth) != 1:
            raise InputError(f"NumpyMLPSet: all networks need the same depth, got {sorted(depth)}")
        folded = [n.folded() for n in self.nets]
        self._layers = [
            (_block_diag([f[k][0] for f in folded]), np.concatenate([f[k][1] for f in folded]))
            for k in range(depth.pop())
        ]
        self._layers_T = [(np.ascontiguousarray(W.T), b) for W, b in self._layers]

    def predict(self, B: object) -> np.ndarray:
        """``(n, n_sensors, 3)`` T -> ``(n, n_sensors, 3)`` rad/m (batch path).

        Parameters
        ----------
        B : (..., n_sensors, 3) array_like
            Field of each sensor in its own frame (T).

        Returns
        -------
        (..., n_sensors, 3) array
            Strains of each segment (torsion, bending y, bending z), rad/m; segment ``i``
            from sensor ``i``.
        """
        B = as_batch(B, (self.n_sensors, 3), "B (field, T)")
        return forward_rows(self._layers_T, B.reshape(-1, 3 * self.n_sensors)).reshape(B.shape)

    def predict_frame(self, B: np.ndarray) -> np.ndarray:
        """One frame, ``(n_sensors, 3)`` T -> ``(n_sensors, 3)`` rad/m; no input checks.

        Parameters
        ----------
        B : (n_sensors, 3) float array
            Field of each sensor in its own frame (T), one frame; not checked.

        Returns
        -------
        (n_sensors, 3) array
            Strains of each segment (torsion, bending y, bending z), rad/m.
        """
        return forward_frame(self._layers, B.reshape(-1)).reshape(-1, 3)


def fast_model(model: object) -> NumpyMLPSet | None:
    """The numpy fast path for ``model``, or ``None`` if it has no weights to give.

    Accepts a :class:`NumpyMLPSet`, a :class:`NumpyMLP` (one sensor), a list of models,
    or any object whose ``numpy_weights()`` returns a dict or a list of dicts.

    Parameters
    ----------
    model : object
        A :class:`StrainModel`, a list or tuple of them (one or more sensors each, in
        sensor order), or a :class:`NumpyMLP` / :class:`NumpyMLPSet`.

    Returns
    -------
    NumpyMLPSet or None
        ``model`` itself if it is one; otherwise a set built from its weights, one
        network per sensor. None where ``model`` (or one of a list) has no
        ``numpy_weights`` or it raises ``AttributeError`` / ``NotImplementedError``.
    """
    if isinstance(model, NumpyMLPSet):
        return model
    if isinstance(model, NumpyMLP):
        return NumpyMLPSet([model])
    if isinstance(model, (list, tuple)):
        nets = []
        for m in model:
            fm = fast_model(m)
            if fm is None:
                return None
            nets.extend(fm.nets)
        return NumpyMLPSet(nets)
    get = getattr(model, "numpy_weights", None)
    if not callable(get):
        return None
    try:
        w = get()
    except (AttributeError, NotImplementedError):
        return None
    ws = w if isinstance(w, list) else [w]
    return NumpyMLPSet([NumpyMLP.from_weights(d) for d in ws])
