"""The strain network: measured field -> angular strains of one segment (Sec. III-A).

One small fully connected network per sensor/magnet pair maps the field at the sensor
``B = (Bx, By, Bz)`` (tesla) to the segment's strains ``q = (k1, k2, k3)`` (torsion,
bending y, bending z; rad/m), as in the paper: 3 -> 10 -> 8 -> 6 -> 3 with tanh
("tansig") hidden layers, trained on the mean squared error with MATLAB's defaults for
fitting networks: inputs and outputs scaled to [-1, 1] per axis with the training
split's minimum and maximum (MATLAB ``mapminmax``, :mod:`hallnb.learn._mlp`), the
scaling stored with the network; Levenberg-Marquardt with validation early stopping
(MATLAB ``trainlm``) or a first-order alternative (:mod:`hallnb.learn._training`).

Splits follow time (:func:`~hallnb.learn._split.time_ordered_split`): the first 70% of
the frames train, the next 15% validate, the last 15% test.

Everything runs in float64 on the CPU. Training is deterministic for a given seed: the
initial weights and the mini-batch order come from a ``torch.Generator`` seeded with
``TrainOptions.seed``, never from global state. Identical weights need the same torch
build and the same number of threads (BLAS sums in a thread-dependent order).

This module holds :class:`StrainNet` (one pair), :class:`StrainNetSet` (one per
segment, delegating to its networks) and :func:`train_strainnet`. A fitted network
saves to one ``.npz`` file (:mod:`hallnb.learn._model_file`) and exports to
TorchScript, ``torch.export`` and a C header for the board (:mod:`hallnb.learn._export`,
docs/strainnet.md).
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.learn import _export
from hallnb.learn._mlp import (
    DTYPE,
    MinMaxScaler,
    fold_scaling,
    init_weights,
    layer_shapes,
    unflatten,
)
from hallnb.learn._model_file import (
    MAGIC,
    MAGIC_SET,
    NET_ARRAYS,
    ModelFileError,
    check_net_arrays,
    plain,
    read,
    write,
)
from hallnb.learn._provenance import data_hash, versions
from hallnb.learn._split import TimeSplit, frame_rows, time_ordered_split
from hallnb.learn._training import TrainHistory, TrainOptions, fit_frames, options_with, train
from hallnb.learn.numpy_net import PerSensorModels, forward_rows

#: Hidden layer sizes of the paper's network (Sec. III-A).
DEFAULT_HIDDEN = (10, 8, 6)

#: Rows per chunk in :meth:`StrainNet.predict`.
_PREDICT_CHUNK = 4096


class _StrainMap(ABC):
    """What one network and a set share: strains with flags, and the C header file."""

    @abstractmethod
    def predict(self, B: np.ndarray) -> np.ndarray: ...

    @abstractmethod
    def out_of_range(self, B: np.ndarray) -> np.ndarray: ...

    @abstractmethod
    def c_header(self, prefix: str = "strainnet") -> str: ...

    def predict_with_flags(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains and out-of-range flags.

        A flagged frame's strain is an extrapolation of the network and should not be
        trusted.

        Parameters
        ----------
        B : (..., 3) or (..., n_segments, 3) array
            Field at the sensor(s) (T).

        Returns
        -------
        q : array of the shape of ``B``
            Strains (rad/m), :meth:`predict`.
        outside : bool array of ``B``'s shape without its last axis
            :meth:`out_of_range`.
        """
        return self.predict(B), self.out_of_range(B)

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


class StrainNet(_StrainMap):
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
        self.metadata: dict[str, Any] = {"layout": plain(layout), "sensor": plain(sensor)}
        self._shapes = layer_shapes(3, hidden, 3)
        self.theta: torch.Tensor | None = None
        self.x_scaler: MinMaxScaler | None = None
        self.y_scaler: MinMaxScaler | None = None
        self.history = TrainHistory()
        self._np_params: list[np.ndarray] | None = None

    @property
    def n_params(self) -> int:
        """Number of weights and biases (203 for the paper's network)."""
        return sum(m * n + m for m, n in self._shapes)

    def _params(self) -> list[torch.Tensor]:
        return unflatten(self._fitted()[0], self._shapes)

    def _fitted(self) -> tuple[torch.Tensor, MinMaxScaler, MinMaxScaler, list[np.ndarray]]:
        """The weights ``(P,)``, the two scalings and the folded layers of :meth:`predict`
        (``[W1, b1, ...]`` on the raw field, T, giving rad/m); InputError before
        :meth:`fit` or :meth:`load`."""
        t, xs, ys, p = self.theta, self.x_scaler, self.y_scaler, self._np_params
        if t is None or xs is None or ys is None or p is None:
            raise InputError(f"StrainNet {self.name!r}: not trained yet (call fit or load)")
        return t, xs, ys, p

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
        p = self._fitted()[3]
        layers = [(p[i].copy(), p[i + 1].copy()) for i in range(0, len(p), 2)]
        one = np.ones(3)
        return dict(
            layers=layers, x_min=-one, x_max=one, y_min=-one, y_max=one.copy(), activation="tanh"
        )

    @property
    def input_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis training minimum and maximum of the field (T), ``(3,)`` each."""
        xs = self._fitted()[1]
        return xs.xmin.copy(), xs.xmax.copy()

    def _set(self, theta: torch.Tensor, xs: MinMaxScaler, ys: MinMaxScaler) -> None:
        self.theta = theta.detach().to(DTYPE).clone()
        self.x_scaler, self.y_scaler = xs, ys
        self._np_params = fold_scaling(self.theta, self._shapes, xs, ys)  # predict's layers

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
        opt = options_with(options, overrides)
        B_train, q_train, B_val, q_val = fit_frames(B_train, q_train, B_val, q_val, opt)
        xs, ys = MinMaxScaler.fit(B_train), MinMaxScaler.fit(q_train)

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=DTYPE)

        xt, yt = t(xs.apply(B_train)), t(ys.apply(q_train))
        xv, yv = t(xs.apply(B_val)), t(ys.apply(q_val))
        gen = torch.Generator().manual_seed(int(opt.seed))
        theta = init_weights(self._shapes, gen)
        hist = TrainHistory(method=opt.method, n_train=len(xt), n_val=len(xv))
        best = train(theta, self._shapes, xt, yt, xv, yv, opt, hist)
        self.history = hist
        self._set(best, xs, ys)
        self.metadata.update(
            {
                "train_data_sha256": data_hash(B_train, q_train),
                "val_data_sha256": data_hash(B_val, q_val),
                "options": plain(opt),
                "versions": versions(),
            }
        )
        return self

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
        p = self._fitted()[3]
        B = as_batch(B, (3,), "B (field, T)")
        shape = B.shape
        x = B.reshape(-1, 3)
        layers = [(p[i].T, p[i + 1]) for i in range(0, len(p), 2)]
        out = np.empty_like(x)
        for s in range(0, len(x), _PREDICT_CHUNK):  # chunks that stay in cache
            out[s : s + _PREDICT_CHUNK] = forward_rows(layers, x[s : s + _PREDICT_CHUNK])
        return out.reshape(shape)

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
        B = as_batch(B, (3,), "B (field, T)")
        lo, hi = self.input_range
        pad = self.range_margin * (hi - lo)
        return np.any((lo - pad > B) | (hi + pad < B), axis=-1)

    def torch_module(self) -> torch.nn.Module:
        """The whole map (scaling, network, reverse scaling) as a float64 torch module.

        Returns
        -------
        torch.nn.Module
            In eval mode; ``module(B (n, 3) T) -> q (n, 3) rad/m``.
        """
        return _export._Scaled(self).eval()

    def _state(self, prefix: str = "") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        theta, xs, ys, _ = self._fitted()
        values = (theta.numpy().copy(), xs.xmin, xs.xmax, ys.xmin, ys.xmax)
        arrays = {f"{prefix}{k}": v for k, v in zip(NET_ARRAYS, values)}
        header = {
            "name": self.name,
            "hidden": list(self.hidden),
            "n_in": 3,
            "n_out": 3,
            "activation": "tanh",
            "range_margin": self.range_margin,
            "metadata": plain(self.metadata),
            "history": plain(self.history.to_dict()),
        }
        return arrays, header

    @classmethod
    def _from_state(
        cls, arrays: dict[str, np.ndarray], header: Any, prefix: str, src: str
    ) -> StrainNet:
        try:
            net = cls(header["hidden"], range_margin=header["range_margin"], name=header["name"])
            net.metadata = dict(header["metadata"])
            net.history = TrainHistory.from_dict(header["history"])
            theta, x0, x1, y0, y1 = (arrays[f"{prefix}{k}"] for k in NET_ARRAYS)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelFileError(f"{src}: incomplete network description ({exc})") from exc
        check_net_arrays(arrays, prefix, src, net.n_params, net.hidden)
        net._set(torch.as_tensor(theta, dtype=DTYPE), MinMaxScaler(x0, x1), MinMaxScaler(y0, y1))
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
        return write(path, MAGIC, arrays, header)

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
        return _load(path, MAGIC)  # type: ignore[return-value]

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
        frames = torch.export.Dim("frames")
        example = (torch.zeros(2, 3, dtype=DTYPE),)
        ep = torch.export.export(self.torch_module(), example, dynamic_shapes=({0: frames},))
        torch.export.save(ep, str(path))
        return Path(path)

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
        return _export.c_header([self], [prefix], guard=prefix)


class StrainNetSet(PerSensorModels, _StrainMap):
    """One :class:`StrainNet` per segment: ``B (..., n_segments, 3) -> q (..., n_segments, 3)``.

    Segment ``i``'s network sees only sensor ``i`` (one sensor/magnet pair per segment,
    Sec. III-A and Sec. IV).

    Parameters
    ----------
    nets : sequence of StrainNet
        One per segment, base first.
    """

    _kind = StrainNet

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

    @property
    def n_segments(self) -> int:
        """Number of segments (networks)."""
        return len(self.nets)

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
        Bt = self._check(B_train, "B_train (field, T)")
        qt = self._check(q_train, "q_train (strains, rad/m)")
        Bv = None if B_val is None else self._check(B_val, "B_val (field, T)")
        qv = None if q_val is None else self._check(q_val, "q_val (strains, rad/m)")
        for i, net in enumerate(self.nets):
            Bi, qi = (None if x is None else x[:, i] for x in (Bv, qv))
            net.fit(Bt[:, i], qt[:, i], Bi, qi, options=options, **overrides)
        return self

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
        return self._each("out_of_range", B, axis=-1)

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
        return write(path, MAGIC_SET, arrays, {"nets": headers})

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
        return _load(path, MAGIC_SET)  # type: ignore[return-value]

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
        return _export.c_header(self.nets, prefixes, guard=prefix)


def read_strainnet(path: str | Path) -> StrainNet | StrainNetSet:
    """Load either kind of saved file (one network or one per segment).

    Parameters
    ----------
    path : str or Path
        A file written by :meth:`StrainNet.save` or :meth:`StrainNetSet.save`.

    Returns
    -------
    StrainNet or StrainNetSet
    """
    return _load(path, None)


def _load(path: str | Path, magic: str | None) -> StrainNet | StrainNetSet:
    """The model of a file of kind ``magic`` (:data:`MAGIC`, :data:`MAGIC_SET`, None:
    either); a set whose networks carry ``earth_chain`` metadata comes back as
    :class:`~hallnb.learn.earth.EarthChainNetSet`."""
    arrays, header = read(path, magic)
    if header["magic"] == MAGIC:
        return StrainNet._from_state(arrays, header.get("net"), "", str(path))
    try:
        heads = header["net"]["nets"]
    except (KeyError, TypeError) as exc:
        raise ModelFileError(f"{path}: no list of networks in the header") from exc
    if not isinstance(heads, list) or not heads:
        raise ModelFileError(
            f"{path}: expected a non-empty list of networks in the header, got {heads!r}"
        )
    nets = StrainNetSet(
        [StrainNet._from_state(arrays, h, f"net{i}/", str(path)) for i, h in enumerate(heads)]
    )
    if any("earth_chain" in n.metadata for n in nets.nets):  # hallnb.learn.earth's file
        from hallnb.learn.earth import EarthChainNetSet

        return EarthChainNetSet.from_set(nets, str(path))
    return nets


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
        rows = frame_rows(train_rows, len(B), "train_rows")
        tr, va = tr[rows[tr]], va[rows[va]]
        if len(tr) < 2 or len(va) < 1:
            raise InputError(
                f"train_rows: expected at least 2 training and 1 validation frames to keep, "
                f"got {len(tr)} and {len(va)}"
            )
    net.fit(B[tr], q[tr], B[va], q[va], options=options, **overrides)
    return net, split
