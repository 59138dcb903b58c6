"""Live proprioception: protocol v1 or v2 frames in, strains and the backbone out, per frame.

A :class:`LiveEstimator` takes the board's banner (for the counts-to-tesla scale) and a
strain model, and turns each data line (bytes, str or a parsed
:class:`~hallnb.rig.board.protocol.DataLine`) into the strains of every segment, the
backbone, the tip and the marker positions (eq. (2), (4)). Two paths give the same
numbers (tests/test_live.py checks frame by frame):

- :meth:`LiveEstimator.update`, one frame at a time: the network is evaluated with numpy
  from its weights (:class:`NumpyMLPSet`, all sensors' networks in one block-diagonal
  matrix product per layer, the min-max scaling folded into the first and last layer) and
  the rod with :class:`FrameKinematics` (closed forms on small fixed arrays, no input
  checks); no torch in the loop;
- :meth:`LiveEstimator.replay` / :meth:`LiveEstimator.estimate`, all frames of a take at
  once (vectorised line parsing, one batched network pass, one batched rod pass).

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

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from itertools import pairwise
from math import cos, sin, sqrt
from typing import Protocol, runtime_checkable

import numpy as np

from hallnb.errors import InputError, ProtocolError
from hallnb.kernels._checks import as_batch
from hallnb.kernels.manipulator import Manipulator, MarkerLayout
from hallnb.kernels.rod import Rod
from hallnb.rig.board.protocol import (
    BANNER_PREFIX,
    PROTOCOL_VERSION,
    Banner,
    DataLine,
    DataLines,
    line_spans,
    parse_data_line,
    parse_data_spans,
)

__all__ = [
    "FrameKinematics",
    "LiveBatch",
    "LiveEstimator",
    "LiveFrame",
    "NumpyMLP",
    "NumpyMLPSet",
    "PerSensorModels",
    "StrainModel",
    "fast_model",
]


# ============================================================================ models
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
            Field at each sensor (T).

        Returns
        -------
        (n, N, 3) array
            Strains of each segment (rad/m).
        """
        ...


class PerSensorModels:
    """A :class:`StrainModel` from one model per sensor.

    Parameters
    ----------
    models : sequence
        ``models[i].predict((n, 3) T) -> (n, 3) rad/m`` for sensor ``i`` (segment ``i``),
        for example one ``StrainNet`` per pair.
    """

    def __init__(self, models: Sequence[object]) -> None:
        models = list(models)
        if not models or not all(callable(getattr(m, "predict", None)) for m in models):
            raise InputError("PerSensorModels: expected a non-empty list of objects with predict")
        self.models = models

    @property
    def n_sensors(self) -> int:
        """The number of sensors (one model each)."""
        return len(self.models)

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains from fields, sensor ``i``'s model for segment ``i``.

        Parameters
        ----------
        B : (n, n_sensors, 3) array
            Field at each sensor (T).

        Returns
        -------
        (n, n_sensors, 3) array
            Strains of each segment (rad/m).
        """
        B = as_batch(B, (self.n_sensors, 3), "B (field, T)")
        return np.stack(
            [np.asarray(m.predict(B[..., i, :]), dtype=float) for i, m in enumerate(self.models)],
            axis=-2,
        )

    def numpy_weights(self) -> list[dict]:
        """The per-sensor weight dicts (module docstring), if every model provides them.

        Returns
        -------
        list of dict
            One per sensor, in order.
        """
        out = []
        for m in self.models:
            w = m.numpy_weights()
            out.extend(w if isinstance(w, list) else [w])
        return out


def _vec3(x: object, name: str) -> np.ndarray:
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
        Ws, bs = [], []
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
            Ws.append(W)
            bs.append(b)
            n_in = W.shape[0]
        if n_in != 3:
            raise InputError(f"NumpyMLP: the last layer must have 3 outputs, got {n_in}")
        self.layers = list(zip(Ws, bs))
        self.x_min, self.x_max = _vec3(x_min, "x_min (T)"), _vec3(x_max, "x_max (T)")
        self.y_min, self.y_max = _vec3(y_min, "y_min (rad/m)"), _vec3(y_max, "y_max (rad/m)")
        for lo, hi, nm in ((self.x_min, self.x_max, "x"), (self.y_min, self.y_max, "y")):
            if np.any(hi <= lo):
                raise InputError(f"NumpyMLP: expected {nm}_max > {nm}_min, got {lo} and {hi}")

    @classmethod
    def from_weights(cls, w: dict) -> NumpyMLP:
        """From a ``numpy_weights()`` dict (module docstring)."""
        if not isinstance(w, dict):
            raise InputError(f"numpy_weights: expected a dict per sensor, got {type(w).__name__}")
        missing = {"layers", "x_min", "x_max", "y_min", "y_max"} - set(w)
        if missing:
            raise InputError(f"numpy_weights: missing key(s) {sorted(missing)}")
        return cls(
            w["layers"], w["x_min"], w["x_max"], w["y_min"], w["y_max"], w.get("activation", "tanh")
        )

    def numpy_weights(self) -> dict:
        return {
            "layers": [(W.copy(), b.copy()) for W, b in self.layers],
            "x_min": self.x_min.copy(),
            "x_max": self.x_max.copy(),
            "y_min": self.y_min.copy(),
            "y_max": self.y_max.copy(),
            "activation": "tanh",
        }

    def folded(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The layers with the input and output scaling folded into the first and last."""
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
        """``(..., 3)`` T -> ``(..., 3)`` rad/m, scaling as written (no folding)."""
        x = as_batch(B, (3,), "B (field, T)")
        h = 2.0 * (x - self.x_min) / (self.x_max - self.x_min) - 1.0
        for k, (W, b) in enumerate(self.layers):
            h = h @ W.T + b
            if k < len(self.layers) - 1:
                h = np.tanh(h)
        return (h + 1.0) * 0.5 * (self.y_max - self.y_min) + self.y_min


def _tanh_batch(x: np.ndarray) -> np.ndarray:
    """``tanh`` as ``1 - 2 / (1 + exp(2x))``, in place: about twice as fast as ``np.tanh``
    on large arrays here, equal to it within 3e-16 (the clip keeps ``exp`` finite)."""
    np.minimum(x, 40.0, out=x)
    np.multiply(x, 2.0, out=x)
    np.exp(x, out=x)
    x += 1.0
    np.divide(-2.0, x, out=x)
    x += 1.0
    return x


def _block_diag(blocks: Sequence[np.ndarray]) -> np.ndarray:
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        out[r : r + b.shape[0], c : c + b.shape[1]] = b
        r += b.shape[0]
        c += b.shape[1]
    return out


class NumpyMLPSet:
    """One :class:`NumpyMLP` per sensor as a :class:`StrainModel`, with a per-frame fast path.

    All networks must have the same number of layers (widths may differ). Layer ``k`` of
    every network becomes one block-diagonal matrix, so a frame costs one small matrix
    product and one ``tanh`` per layer.
    """

    def __init__(self, nets: Sequence[NumpyMLP]) -> None:
        nets = list(nets)
        if not nets or not all(isinstance(n, NumpyMLP) for n in nets):
            raise InputError("NumpyMLPSet: expected a non-empty list of NumpyMLP")
        depth = {len(n.layers) for n in nets}
        if len(depth) != 1:
            raise InputError(f"NumpyMLPSet: all networks need the same depth, got {sorted(depth)}")
        self.nets = nets
        folded = [n.folded() for n in nets]
        self._W = [_block_diag([f[k][0] for f in folded]) for k in range(depth.pop())]
        self._b = [np.concatenate([f[k][1] for f in folded]) for k in range(len(self._W))]
        self._WT = [np.ascontiguousarray(W.T) for W in self._W]
        self._last = len(self._W) - 1

    @property
    def n_sensors(self) -> int:
        return len(self.nets)

    def numpy_weights(self) -> list[dict]:
        return [n.numpy_weights() for n in self.nets]

    def predict(self, B: object) -> np.ndarray:
        """``(n, n_sensors, 3)`` T -> ``(n, n_sensors, 3)`` rad/m (batch path)."""
        B = as_batch(B, (self.n_sensors, 3), "B (field, T)")
        h = B.reshape(-1, 3 * self.n_sensors)
        for k in range(self._last):
            h = _tanh_batch(h @ self._WT[k] + self._b[k])
        return (h @ self._WT[-1] + self._b[-1]).reshape(B.shape)

    def predict_frame(self, B: np.ndarray) -> np.ndarray:
        """One frame, ``(n_sensors, 3)`` T -> ``(n_sensors, 3)`` rad/m; no input checks."""
        h = B.reshape(-1)
        W, b = self._W, self._b
        for k in range(self._last):
            h = np.tanh(W[k] @ h + b[k])
        return (W[-1] @ h + b[-1]).reshape(-1, 3)


def fast_model(model: object) -> NumpyMLPSet | None:
    """The numpy fast path for ``model``, or ``None`` if it has no weights to give.

    Accepts a :class:`NumpyMLPSet`, a :class:`NumpyMLP` (one sensor), a list of models,
    or any object whose ``numpy_weights()`` returns a dict or a list of dicts.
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


# ============================================================================ kinematics
def _segment_chain(q: Sequence[tuple], lengths: Sequence[float], sin, cos, sqrt) -> list[tuple]:
    """Base frame of every PCAS segment, eq. (2) and (4), component by component.

    ``q[i]`` is ``(k1, k2, k3)`` of segment ``i`` as floats (one frame) or as equal-shape
    arrays (a batch, frames last); ``sin``, ``cos``, ``sqrt`` come from :mod:`math` or
    numpy to match. Returns per segment ``(k, u, Rb, m1, m2, pb)``: ``|q|``, ``q / |q|``,
    the base rotation (9 components, row-major), ``Rb (q x e1)``, ``Rb (u u1 - e1)`` and
    the base origin. The rotation's first column ``Rb e1`` is ``Rb[0], Rb[3], Rb[6]``.

    Written out so that one frame costs no numpy calls and a batch costs a fixed number
    of operations on contiguous arrays, whatever its size.
    """
    tiny = FrameKinematics._TINY
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    out = []
    last = len(q) - 1
    for i, (a, b, c) in enumerate(q):
        k = sqrt(a * a + b * b + c * c)
        inv = 1.0 / (k + tiny)
        ux, uy, uz = a * inv, b * inv, c * inv
        m1 = (r01 * c - r02 * b, r11 * c - r12 * b, r21 * c - r22 * b)  # Rb (q x e1)
        v0, v1, v2 = ux * ux - 1.0, uy * ux, uz * ux  # u (u . e1) - e1
        m2 = (
            r00 * v0 + r01 * v1 + r02 * v2,
            r10 * v0 + r11 * v1 + r12 * v2,
            r20 * v0 + r21 * v1 + r22 * v2,
        )
        out.append(
            (k, (ux, uy, uz), (r00, r01, r02, r10, r11, r12, r20, r21, r22), m1, m2, (px, py, pz))
        )
        if i == last:
            break
        Li = lengths[i]
        t = k * Li + tiny
        h = 0.5 * t
        sh = sin(h) / h
        ch = cos(h)
        cA = 0.5 * Li * Li * sh * sh  # (1 - cos t) / k^2
        cB = Li * (1.0 - sh * ch)  # L (1 - sin t / t)
        px = px + Li * r00 + cA * m1[0] + cB * m2[0]
        py = py + Li * r10 + cA * m1[1] + cB * m2[1]
        pz = pz + Li * r20 + cA * m1[2] + cB * m2[2]
        # R_seg = I + sin t [u]x + (1 - cos t) [u]x^2, [u]x^2 = u u^T - |u|^2 I
        st = 2.0 * t * 0.5 * sh * ch  # sin t = 2 sin(t/2) cos(t/2)
        oc = 0.5 * t * t * sh * sh  # 1 - cos t = 2 sin^2(t/2)
        uu = ux * ux + uy * uy + uz * uz
        s00 = 1.0 + oc * (ux * ux - uu)
        s11 = 1.0 + oc * (uy * uy - uu)
        s22 = 1.0 + oc * (uz * uz - uu)
        oxy, oxz, oyz = oc * ux * uy, oc * ux * uz, oc * uy * uz
        sx, sy, sz = st * ux, st * uy, st * uz
        s01, s10 = oxy - sz, oxy + sz
        s02, s20 = oxz + sy, oxz - sy
        s12, s21 = oyz - sx, oyz + sx
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
            r00 * s00 + r01 * s10 + r02 * s20,
            r00 * s01 + r01 * s11 + r02 * s21,
            r00 * s02 + r01 * s12 + r02 * s22,
            r10 * s00 + r11 * s10 + r12 * s20,
            r10 * s01 + r11 * s11 + r12 * s21,
            r10 * s02 + r11 * s12 + r12 * s22,
            r20 * s00 + r21 * s10 + r22 * s20,
            r20 * s01 + r21 * s11 + r22 * s21,
            r20 * s02 + r21 * s12 + r22 * s22,
        )
    return out


class FrameKinematics:
    """Positions of fixed points of a PCAS rod, specialised for speed: eq. (2), (4).

    The points (arc lengths ``s``, offsets ``p_local`` in their cross-sections) are fixed
    at construction; :meth:`positions` (a batch) and :meth:`positions_frame` (one frame)
    then map strains to positions with the exponential of the PCAS twist
    ``X [q; 1, 0, 0]`` written out. With ``k = |q|``, ``u = q / k``, ``t = X k``,
    ``sinc x = sin x / x``:

    - ``R(X) = I + sin t [u]x + (1 - cos t) [u]x^2`` (Rodrigues),
    - ``r(X) = X e1 + (X^2 / 2) sinc^2(t / 2) (q x e1) + X (1 - sinc t) (u (u . e1) - e1)``,

    forms without cancellation as ``t -> 0``, so no series branch is needed; chained
    over segments by eq. (4) (:func:`_segment_chain`). A point on segment ``i`` is then
    ``pb_i + X Rb_i e1 + c1 Rb_i (q x e1) + c2 Rb_i (u u1 - e1)``. No input checks:
    callers check once (:class:`LiveEstimator`). Agrees with :meth:`hallnb.kernels.rod.Rod.points`
    to rounding (tests/test_live.py).
    """

    _TINY = 1e-300

    def __init__(self, rod: Rod, s: object, p_local: object | None = None) -> None:
        idx, X = rod.segment_of(s)
        self.rod = rod
        self.s = np.asarray(s, dtype=float).reshape(-1)
        self._idx = idx
        self._X = X
        self._X2h = 0.5 * X * X
        self._Lt = tuple(float(v) for v in rod.lengths)
        self._N = rod.n_segments
        # the batch path works on the points sorted by segment, so each is a slice
        self._perm = np.argsort(idx, kind="stable")
        self._inv = np.argsort(self._perm) if np.any(np.diff(self._perm) != 1) else None
        bounds = np.searchsorted(idx[self._perm], np.arange(self._N + 1))
        self._seg = [slice(int(a), int(b)) for a, b in pairwise(bounds)]
        self._Xs = X[self._perm]
        self._ap: list[tuple[float, float] | None] = []
        for sl in self._seg:  # arithmetic runs (a backbone): (X_0, dX), else None
            Xs = self._Xs[sl]
            dX = (Xs[-1] - Xs[0]) / (Xs.size - 1) if Xs.size > 2 else 0.0
            even = Xs.size > 2 and dX > 0 and np.allclose(np.diff(Xs), dX, rtol=1e-9, atol=0)
            self._ap.append((float(Xs[0]), float(dX)) if even else None)
        self._X2hs = 0.5 * self._Xs**2
        self._off = np.zeros(0, dtype=np.intp)
        self._p = np.zeros((0, 3))
        if p_local is not None:
            p = as_batch(p_local, (3,), "p_local (m)")
            if p.shape != (idx.size, 3):
                raise InputError(f"p_local (m): expected shape ({idx.size}, 3), got {p.shape}")
            self._off = np.flatnonzero(np.any(p != 0.0, axis=1))
            self._p = p[self._off]
        self._off_idx = idx[self._off]
        self._off_X = X[self._off]
        # one-frame path: the fixed part of G (coefficient X and the origin one-hot)
        P, N = idx.size, self._N
        self._Xh = 0.5 * X
        self._G = np.zeros((P, 4 * N))
        self._g_rows = np.arange(P)
        self._G[self._g_rows, 3 * idx] = X
        self._G[self._g_rows, 3 * N + idx] = 1.0
        self._g_c1 = 3 * idx + 1
        self._g_c2 = 3 * idx + 2
        self._off_list_frame = [
            (int(m), int(j), float(x), tuple(float(v) for v in pm))
            for m, j, x, pm in zip(self._off, self._off_idx, self._off_X, self._p)
        ]
        where = np.argsort(self._perm)  # original index -> sorted position
        self._off_list = [
            (int(where[m]), int(j), float(x), tuple(float(v) for v in pm))
            for m, j, x, pm in zip(self._off, self._off_idx, self._off_X, self._p)
        ]

    @property
    def n_points(self) -> int:
        return self._idx.size

    # ------------------------------------------------------------------ a batch
    def positions(self, q: np.ndarray) -> np.ndarray:
        """Point positions ``(..., P, 3)`` (m) for strains ``q`` ``(..., N, 3)`` rad/m.

        Frames are put last internally, so every operation runs over contiguous arrays
        of all frames at once.
        """
        q = np.asarray(q, dtype=float)
        lead = q.shape[:-2]
        qT = q.reshape(-1, self._N, 3).transpose(1, 2, 0)  # (N, 3, T)
        comps = [tuple(np.ascontiguousarray(qT[i, j]) for j in range(3)) for i in range(self._N)]
        chain = _segment_chain(comps, self._Lt, np.sin, np.cos, np.sqrt)
        T = qT.shape[-1]
        out = np.empty((3, self.n_points, T))
        tmp = np.empty((max(sl.stop - sl.start for sl in self._seg), T))
        for i, (k, _u, Rb, m1, m2, pb) in enumerate(chain):
            sel = self._seg[i]
            n = sel.stop - sel.start
            if n == 0:
                continue
            X = self._Xs[sel][:, None]  # (p, 1)
            # in place: large temporaries cost more than the arithmetic here
            hp = np.multiply(0.5 * k, X)  # (p, T)
            hp += self._TINY
            ap = self._ap[i]
            if ap is not None:
                # evenly spaced points: sin and cos by rotation, z_j = z_0 w^j, |w| = 1
                z = np.empty((n, T), dtype=complex)
                np.exp(1j * (0.5 * k * ap[0] + self._TINY), out=z[0])
                w = np.exp(1j * (0.5 * k * ap[1]))
                for j in range(1, n):  # over points of the segment, not frames
                    np.multiply(z[j - 1], w, out=z[j])
                c1 = np.divide(z.imag, hp)  # sinc(t/2)
                c2 = np.multiply(z.real, c1, out=hp)
            else:
                c1 = np.sin(hp)
                c1 /= hp  # sinc(t/2)
                c2 = np.cos(hp, out=hp)
                c2 *= c1
            np.subtract(1.0, c2, out=c2)
            c2 *= X  # X (1 - sinc t)
            c1 *= c1
            c1 *= self._X2hs[sel][:, None]  # X^2/2 sinc^2(t/2)
            t_ = tmp[:n]
            m0 = (Rb[0], Rb[3], Rb[6])
            for a in range(3):
                o = out[a, sel]
                np.multiply(X, m0[a], out=o)
                o += pb[a]
                np.multiply(c1, m1[a], out=t_)
                o += t_
                np.multiply(c2, m2[a], out=t_)
                o += t_
        for m, j, x, (p0, p1, p2) in self._off_list:  # offset points (markers)
            k, (ux, uy, uz), R, *_ = chain[j]
            t = k * x
            st, oc = np.sin(t), 1.0 - np.cos(t)
            w0, w1, w2 = uy * p2 - uz * p1, uz * p0 - ux * p2, ux * p1 - uy * p0  # u x p
            up = ux * p0 + uy * p1 + uz * p2
            d0 = st * w0 + oc * (ux * up - p0) + p0  # R(X) p
            d1 = st * w1 + oc * (uy * up - p1) + p1
            d2 = st * w2 + oc * (uz * up - p2) + p2
            out[0, m] += R[0] * d0 + R[1] * d1 + R[2] * d2
            out[1, m] += R[3] * d0 + R[4] * d1 + R[5] * d2
            out[2, m] += R[6] * d0 + R[7] * d1 + R[8] * d2
        if self._inv is not None:
            out = out[:, self._inv]
        return out.transpose(2, 1, 0).reshape(*lead, self.n_points, 3)

    # ------------------------------------------------------------------ one frame
    def positions_frame(self, q: np.ndarray) -> np.ndarray:
        """:meth:`positions` for one frame ``(N, 3) -> (P, 3)``, the hot path.

        The segment chain and the marker offsets run on Python floats (numpy's per-call
        cost dominates arrays this small); it reuses an internal buffer, so use one
        instance per thread; the rod's part of all points is one product
        ``G @ H``: row ``p`` of ``G`` holds the point's coefficients ``(X, c1, c2)`` in
        its segment's block and a 1 in its segment's origin column; ``H`` stacks every
        segment's ``[Rb e1, Rb (q x e1), Rb (u u1 - e1)]^T`` and base origin.
        """
        chain = _segment_chain(q.tolist(), self._Lt, sin, cos, sqrt)
        H = np.array(
            [col for c in chain for col in ((c[2][0], c[2][3], c[2][6]), c[3], c[4])]
            + [c[5] for c in chain]
        )  # (4N, 3)
        hp = np.array([c[0] for c in chain])[self._idx] * self._Xh
        hp += self._TINY
        shp = np.sin(hp)
        shp /= hp  # sinc(t/2)
        G = self._G
        G[self._g_rows, self._g_c1] = self._X2h * shp * shp
        G[self._g_rows, self._g_c2] = self._X - self._X * shp * np.cos(hp)
        out = G @ H
        if self._off_list_frame:
            add = []
            for _m, j, x, (p0, p1, p2) in self._off_list_frame:
                k, (ux, uy, uz), R, *_ = chain[j]
                t = k * x
                st, oc = sin(t), 1.0 - cos(t)
                up = ux * p0 + uy * p1 + uz * p2
                d0 = p0 + st * (uy * p2 - uz * p1) + oc * (ux * up - p0)  # R(X) p
                d1 = p1 + st * (uz * p0 - ux * p2) + oc * (uy * up - p1)
                d2 = p2 + st * (ux * p1 - uy * p0) + oc * (uz * up - p2)
                add.append(
                    (
                        R[0] * d0 + R[1] * d1 + R[2] * d2,
                        R[3] * d0 + R[4] * d1 + R[5] * d2,
                        R[6] * d0 + R[7] * d1 + R[8] * d2,
                    )
                )
            out[self._off] += add
        return out


# ============================================================================ estimator
#: Lines per block when parsing a recorded take (bounds the temporary arrays).
_BLOCK = 16384


@dataclass(frozen=True)
class LiveFrame:
    """The estimate for one data line (base frame, SI units).

    Parameters
    ----------
    seq, t_us : int
        The line's sequence counter and board time (us), as sent.
    B : (S, 3) array
        Field at each sensor (T), in its own frame.
    q : (N, 3) array
        Strains of each segment (rad/m): torsion, bending y, bending z.
    backbone : (P, 3) array
        Centreline points (m), base first, tip last.
    tip : (3,) array
        Tip position (m).
    markers : (M, 3) array or None
        Marker positions (m), eq. (7), or None without a marker layout.
    """

    seq: int
    t_us: int
    B: np.ndarray
    q: np.ndarray
    backbone: np.ndarray
    tip: np.ndarray
    markers: np.ndarray | None


@dataclass(frozen=True)
class LiveBatch:
    """The estimates for a whole take: :class:`LiveFrame`'s fields over ``T`` frames.

    Parameters
    ----------
    seq, t_us : (T,) int arrays
        Sequence counter and board time (us) of each frame.
    B : (T, S, 3) array
        Fields (T).
    q : (T, N, 3) array
        Strains (rad/m).
    backbone : (T, P, 3) array
        Centreline points (m), base first.
    tip : (T, 3) array
        Tip positions (m).
    markers : (T, M, 3) array or None
        Marker positions (m), or None without a marker layout.
    n_bad : int
        Data lines dropped (malformed, bad check, wrong sensor count).
    """

    seq: np.ndarray
    t_us: np.ndarray
    B: np.ndarray
    q: np.ndarray
    backbone: np.ndarray
    tip: np.ndarray
    markers: np.ndarray | None
    n_bad: int = 0


def _rod_and_markers(
    manipulator: Manipulator | Rod, markers: MarkerLayout | None
) -> tuple[Rod, MarkerLayout | None]:
    """The rod and the marker layout (``markers``, else the Manipulator's) to estimate."""
    if isinstance(manipulator, Manipulator):
        return manipulator.rod, markers if markers is not None else manipulator.markers
    if isinstance(manipulator, Rod):
        return manipulator, markers
    raise InputError(
        f"manipulator: expected a Manipulator or a Rod, got {type(manipulator).__name__}"
    )


class LiveEstimator:
    """Strains, backbone, tip and markers from protocol frames (v1 or v2), frame by frame.

    Parameters
    ----------
    model : StrainModel
        ``predict((n, S, 3) T) -> (n, N, 3) rad/m``; with ``numpy_weights()`` (or a
        :class:`NumpyMLPSet`, :class:`NumpyMLP` or list of them) the fast numpy path is
        used, otherwise ``predict`` is called per frame.
    manipulator : Manipulator or Rod
        The rod (one sensor per segment); a Manipulator's markers are estimated too.
    banner : Banner, str or bytes, optional
        The board's banner; needed before the first data line, and replaced by any
        banner line passed to :meth:`update`.
    n_points : int
        Backbone points, evenly spaced from base (first) to tip (last), >= 2.
    markers : MarkerLayout, optional
        The markers to estimate; overrides the Manipulator's.
    skip_bad : bool
        If true, a malformed line counts in :attr:`n_bad` and :meth:`update` returns
        ``None``; if false (default) it raises :class:`~hallnb.errors.ProtocolError`.

    Raises
    ------
    InputError
        Not a Manipulator or Rod, no ``predict``, ``n_points`` below 2, or not one
        network per segment.
    ProtocolError
        The banner does not parse, or has not one sensor per segment.
    """

    def __init__(
        self,
        model: object,
        manipulator: Manipulator | Rod,
        banner: Banner | str | bytes | None = None,
        n_points: int = 50,
        markers: MarkerLayout | None = None,
        skip_bad: bool = False,
    ) -> None:
        rod, markers = _rod_and_markers(manipulator, markers)
        if not callable(getattr(model, "predict", None)) and not isinstance(model, (list, tuple)):
            raise InputError(
                f"model: expected a strain model with predict(B) (StrainModel), got "
                f"{type(model).__name__}"
            )
        if int(n_points) < 2:
            raise InputError(f"n_points: expected an integer >= 2, got {n_points}")
        self.rod = rod
        self.markers = markers
        self.fast = fast_model(model)
        if isinstance(model, (list, tuple)):
            model = self.fast if self.fast is not None else PerSensorModels(model)
        self.model = model
        if self.fast is not None and self.fast.n_sensors != rod.n_segments:
            raise InputError(
                f"model: {self.fast.n_sensors} sensor network(s) for a rod of "
                f"{rod.n_segments} segments; expected one per segment"
            )
        self.s = np.linspace(0.0, rod.total_length, int(n_points))
        self._n_bb = self.s.size
        self._setup_kinematics(rod, markers)
        self.n_bad = 0
        self.n_frames = 0
        self.skip_bad = bool(skip_bad)
        self.banner: Banner | None = None
        if banner is not None:
            self.set_banner(banner)

    def _setup_kinematics(self, rod: Rod, markers: MarkerLayout | None) -> None:
        """The rod's kinematics for the fixed points: all at once for one frame, the
        backbone and the markers apart for a batch (each already in segment order)."""
        s_all = self.s if markers is None else np.concatenate([self.s, markers.s_array])
        p_all = None
        if markers is not None:
            p_all = np.concatenate([np.zeros((self._n_bb, 3)), markers.p_array])
        self.kinematics = FrameKinematics(rod, s_all, p_all)
        self._kin_backbone = FrameKinematics(rod, self.s)
        self._kin_markers = (
            None if markers is None else FrameKinematics(rod, markers.s_array, markers.p_array)
        )

    # ------------------------------------------------------------------ setup
    def set_banner(self, banner: Banner | str | bytes) -> None:
        """Use this banner's sensor count, protocol version and counts-to-tesla scale.

        Parameters
        ----------
        banner : Banner, str or bytes
            The banner, or its line.

        Raises
        ------
        ProtocolError
            The line does not parse, or the banner has not one sensor per segment.
        """
        banner = self._checked_banner(banner)
        self.banner = banner
        self._sens = np.asarray(banner.settings.sensitivity, dtype=float)

    def _checked_banner(self, banner: Banner | str | bytes) -> Banner:
        if not isinstance(banner, Banner):
            banner = Banner.parse(banner)
        if banner.n_sensors != self.rod.n_segments:
            raise ProtocolError(
                f"banner: {banner.n_sensors} sensors, but the rod has {self.rod.n_segments} "
                "segments; expected one sensor per segment"
            )
        return banner

    def _need_banner(self) -> Banner:
        if self.banner is None:
            raise ProtocolError("data line before any banner: pass banner= or a banner line first")
        return self.banner

    # ------------------------------------------------------------------ one frame
    def estimate_frame(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains and all point positions of one frame; the hot path, no input checks.

        Parameters
        ----------
        B : (S, 3) array
            Field at each sensor (T).

        Returns
        -------
        q : (N, 3) array
            Strains (rad/m).
        points : (P + M, 3) array
            Backbone points then markers (m).
        """
        if self.fast is not None:
            q = self.fast.predict_frame(B)
        else:
            q = self._predict_generic(B[None])[0]
        return q, self.kinematics.positions_frame(q)

    def _predict_generic(self, B: np.ndarray) -> np.ndarray:
        q = np.asarray(self.model.predict(B), dtype=float)
        want = (B.shape[0], self.rod.n_segments, 3)
        if q.shape != want:
            raise InputError(
                f"model.predict: expected strains of shape {want} (rad/m) for fields of shape "
                f"{B.shape}, got {q.shape}"
            )
        return q

    def update(self, item: bytes | str | DataLine) -> LiveFrame | None:
        """Process one line or parsed frame.

        Parameters
        ----------
        item : bytes, str or DataLine
            A line of the stream (line end optional) or a parsed data line.

        Returns
        -------
        LiveFrame or None
            The frame's estimate for a data line; None for a banner line (which sets the
            scale), a diagnostic (``!``), an empty line, or a bad line with ``skip_bad``.

        Raises
        ------
        ProtocolError
            A bad line (without ``skip_bad``), or a data line before any banner.
        """
        if isinstance(item, DataLine):
            frame = item
        else:
            frame = self._parse_item(item)
            if frame is None:
                return None
        banner = self._need_banner()
        if frame.counts.shape != (banner.n_sensors, 3):
            return self._bad(
                ProtocolError(
                    f"data line: expected counts of shape ({banner.n_sensors}, 3), got "
                    f"{frame.counts.shape}"
                )
            )
        return self.frame_from_counts(frame.seq, frame.t_us, frame.counts)

    def _parse_item(self, item: bytes | str) -> DataLine | None:
        """A line as a :class:`DataLine`, or None (a banner, diagnostic, empty or bad line)."""
        if isinstance(item, str):
            item = item.encode("ascii", errors="replace")
        if not isinstance(item, (bytes, bytearray)):
            raise InputError(f"update: expected bytes, str or DataLine, got {type(item).__name__}")
        head = item.lstrip()[:1]
        if head != b"$":
            if item.startswith(BANNER_PREFIX.encode()):
                self.set_banner(bytes(item))
                return None
            if head in (b"!", b""):
                return None
            return self._bad(ProtocolError(f"line: not a data line, got {bytes(item[:20])!r}"))
        try:
            banner = self._need_banner()
            return parse_data_line(bytes(item), banner.n_sensors, banner.version)
        except ProtocolError as exc:
            return self._bad(exc)

    def frame_from_counts(self, seq: int, t_us: int, counts: np.ndarray) -> LiveFrame:
        """The estimate of one frame from its counts (after the parse).

        Parameters
        ----------
        seq, t_us : int
            The frame's sequence counter and board time (us).
        counts : (S, 3) int array
            Counts of each sensor, scaled to tesla by the banner in force.

        Returns
        -------
        LiveFrame
        """
        B = counts * self._sens
        q, pts = self.estimate_frame(B)
        self.n_frames += 1
        nb = self._n_bb
        return LiveFrame(
            seq=seq,
            t_us=t_us,
            B=B,
            q=q,
            backbone=pts[:nb],
            tip=pts[nb - 1],
            markers=pts[nb:] if self.markers is not None else None,
        )

    def _bad(self, exc: ProtocolError) -> None:
        self.n_bad += 1
        if not self.skip_bad:
            raise exc
        return None

    # ------------------------------------------------------------------ batch
    def estimate(
        self, B: object, seq: object | None = None, t_us: object | None = None, n_bad: int = 0
    ) -> LiveBatch:
        """All frames at once: one network pass, one rod pass.

        Parameters
        ----------
        B : (T, S, 3) array
            Fields (T).
        seq, t_us : (T,) int arrays, optional
            Sequence counter and board time (us) of each frame (default ``0 .. T-1`` and
            zeros).
        n_bad : int
            Dropped lines, passed through to the result.

        Returns
        -------
        LiveBatch
        """
        B = as_batch(B, (self.rod.n_segments, 3), "B (field, T)")
        if B.ndim != 3:
            raise InputError(f"B (field, T): expected shape (T, S, 3), got {B.shape}")
        T = B.shape[0]
        if self.fast is not None:
            q = self.fast.predict(B)
        else:
            q = self._predict_generic(B)
        backbone = self._kin_backbone.positions(q)
        markers = None if self._kin_markers is None else self._kin_markers.positions(q)
        seq = np.arange(T) if seq is None else np.asarray(seq)
        t_us = np.zeros(T, dtype=np.int64) if t_us is None else np.asarray(t_us)
        return LiveBatch(
            seq=seq,
            t_us=t_us,
            B=B,
            q=q,
            backbone=backbone,
            tip=backbone[:, -1],
            markers=markers,
            n_bad=int(n_bad),
        )

    def replay(self, data: bytes | Iterable[bytes]) -> LiveBatch:
        """A recorded take at once: the batch path.

        Banner lines set the scale for the data lines after them; diagnostics, empty
        lines and garbage (before the first banner, for example) are skipped; malformed
        data lines are dropped and counted in ``n_bad`` (never raised).

        Parameters
        ----------
        data : bytes or iterable of bytes
            ``serial.log`` bytes, or its lines.

        Returns
        -------
        LiveBatch
            The intact data lines' estimates, in order.

        Raises
        ------
        ProtocolError
            A banner that does not parse or has not one sensor per segment, or data lines
            before any banner when the estimator has none.
        """
        if not isinstance(data, (bytes, bytearray)):
            data = b"\n".join(bytes(ln).rstrip(b"\r\n") for ln in data)
        arr, starts, ends = line_spans(bytes(data))
        first = arr[np.minimum(starts, max(arr.size - 1, 0))] if arr.size else starts * 0
        nonempty = ends > starts
        banners, banner_at = self._replay_banners(data, starts, ends, nonempty & (first == 35))
        rows = np.flatnonzero(nonempty & (first == 36))  # "$"
        run = np.searchsorted(banner_at, rows, side="right") - 1
        if banners[0] is None and np.any(run == 0):
            raise ProtocolError("data lines before any banner: pass banner= to the estimator")
        versions = np.array([PROTOCOL_VERSION if b is None else b.version for b in banners])
        parsed = _parse_blocks(arr, starts[rows], ends[rows], self.rod.n_segments, versions[run])
        sens = np.array(
            [np.zeros(3) if b is None else np.asarray(b.settings.sensitivity) for b in banners]
        )
        B = parsed.counts * sens[run[parsed.ok]][:, None, :]
        return self.estimate(B, parsed.seq, parsed.t_us, int((~parsed.ok).sum()))

    def _replay_banners(
        self, data: bytes, starts: np.ndarray, ends: np.ndarray, maybe: np.ndarray
    ) -> tuple[list[Banner | None], np.ndarray]:
        """The banners in force: the estimator's (or None) from line -1, then each banner
        line's (of the lines ``maybe`` starting ``#``) from its line index on."""
        prefix = BANNER_PREFIX.encode()
        banners: list[Banner | None] = [self.banner]
        banner_at = [-1]
        for j in np.flatnonzero(maybe):
            line = bytes(data[starts[j] : ends[j]])
            if line.startswith(prefix):
                b = Banner.parse(line)
                if b.n_sensors != self.rod.n_segments:
                    raise ProtocolError(
                        f"banner: {b.n_sensors} sensors, but the rod has "
                        f"{self.rod.n_segments} segments"
                    )
                banners.append(b)
                banner_at.append(int(j))
        return banners, np.asarray(banner_at)


def _parse_blocks(
    arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_sensors: int, version: np.ndarray
) -> DataLines:
    """:func:`~hallnb.rig.board.protocol.parse_data_spans` in blocks of :data:`_BLOCK`
    lines (for the cache), joined."""
    parts = [
        parse_data_spans(
            arr, starts[a : a + _BLOCK], ends[a : a + _BLOCK], n_sensors, version[a : a + _BLOCK]
        )
        for a in range(0, max(starts.size, 1), _BLOCK)
    ]
    return DataLines(*(np.concatenate([p[i] for p in parts]) for i in range(5)))
