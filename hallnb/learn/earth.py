"""The Earth's field along the chain: strain networks that see it turn with the rod.

A sensor measures its magnet's field plus the Earth's, turned into the sensor's frame
(SPEC section 3). With the base clamped, the Earth's field ``E`` is a constant vector in
the rod's base frame, and sensor ``i`` (at arc length ``X_i`` into segment ``i``) reads

    B_i = f_i(q_i) + R_s,i(q)^T E,    R_s,i = R_b,i exp(X_i q_i^),
    R_b,i = exp(L_1 q_1^) ... exp(L_i-1 q_i-1^)

(PCAS, eq. (2) and (4); the sensor's small mounting rotation is left out, about 1 uT).
Split the Earth's term in two:

    R_s,i^T E = exp(X_i q_i^)^T E  +  exp(X_i q_i^)^T (R_b,i^T - I) E.

The first part depends on the segment's own strains only, as the magnet's field does,
and the paper's per-sensor network (Sec. III-A) learns it with the rest. The second,
``dE_i`` (:func:`earth_change`), is what the segments below turn: the network of a
sensor on segment 2 or 3 cannot see it, and its error follows the pose of the chain
(docs/strainnet.md, "The Earth's field along the chain").

:class:`EarthChainNetSet` removes it. It estimates the segments in order from the base:
segment ``i``'s network reads ``B_i - dE_i(q_hat)``, with the chain ``R_b,i`` from the
estimates of segments ``1 .. i-1`` and its own rotation ``exp(X_i q_i^)`` from a
fixed-point iteration on its own estimate (``n_iter`` passes). On segment 1, and on a
one-segment rod, ``R_b = I`` and ``dE = 0``: it is the paper's network, unchanged.

``E`` is fitted on the training take (:func:`estimate_earth_field`) from the measured
fields and the ground-truth strains; :func:`train_earth_chain` does all of it, and the
fitted ``E`` travels in the model file (:meth:`EarthChainNetSet.save`; header metadata
``earth_chain``). Files without it load as the plain networks they are
(:func:`hallnb.learn.strainnet.read_strainnet`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from math import sin, sqrt
from pathlib import Path
from typing import Any, cast

import numpy as np

from hallnb.errors import HallnbWarning, InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.manipulator import Manipulator
from hallnb.learn._model_file import ModelFileError
from hallnb.learn._split import TimeSplit, frame_rows, time_ordered_split
from hallnb.learn._training import TrainOptions
from hallnb.learn.earth_field import (
    EarthFit,
    _geometry,
    earth_change,
    estimate_earth_field,
    sensor_arcs,
)
from hallnb.learn.numpy_net import _vec3, forward_frame
from hallnb.learn.strainnet import DEFAULT_HIDDEN, StrainNet, StrainNetSet, train_strainnet

#: Version of the ``earth_chain`` metadata in a model file (:meth:`EarthChainNetSet.save`).
EARTH_CHAIN_FORMAT = 1

#: Fixed-point passes on a segment's own rotation (:class:`EarthChainNetSet`). Each pass
#: shrinks the error of the own-rotation term by about the ratio of the Earth's and the
#: magnet's sensitivity to the strains (under 0.25 on the simulated rig): three passes
#: leave under 0.01 rad/m at the 99th percentile there (docs/strainnet.md).
DEFAULT_N_ITER = 3

#: Largest plausible magnitude of the fitted ``E`` (T). The geomagnetic field at the
#: Earth's surface is 22-67 uT (strongest near the south magnetic pole); a fit beyond
#: 70 uT has taken up label errors of a short or poorly labelled training take, not
#: the Earth's field, and compensating with it makes the distal networks worse than
#: the paper's (docs/strainnet.md). :func:`train_earth_chain` then trains the paper's.
EARTH_FIELD_MAX_T = 70e-6


# =========================================================================== estimator
def _rot(x: float, q: np.ndarray) -> tuple[float, ...]:
    """``exp(hat(x q))`` for a scalar ``x`` and ``q (3,)``, on Python floats, row-major
    (Rodrigues, half-angle form)."""
    a, b, c = (x * v for v in q.tolist())
    t = sqrt(a * a + b * b + c * c)
    if t < 1e-8:
        s, k = 1.0 - t * t / 6.0, 0.5 - t * t / 24.0
    else:
        h = 0.5 * t
        sh = sin(h) / h
        s, k = sin(t) / t, 0.5 * sh * sh  # sin t / t, (1 - cos t) / t^2
    aa, bb, cc, ab, ac, bc = a * a, b * b, c * c, a * b, a * c, b * c
    return (
        1.0 - k * (bb + cc),
        k * ab - s * c,
        k * ac + s * b,
        k * ab + s * c,
        1.0 - k * (aa + cc),
        k * bc - s * a,
        k * ac - s * b,
        k * bc + s * a,
        1.0 - k * (aa + bb),
    )


def _mul(A: tuple[float, ...], B: tuple[float, ...]) -> tuple[float, ...]:
    """Product of two row-major 3 x 3 matrices on floats."""
    return tuple(
        A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c]
        for r in range(3)
        for c in range(3)
    )


def _tmul(R: tuple[float, ...], v: tuple[float, ...]) -> tuple[float, float, float]:
    """``R^T v`` for a row-major 3 x 3 ``R`` on floats."""
    return (
        R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
        R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
        R[2] * v[0] + R[5] * v[1] + R[8] * v[2],
    )


class EarthChainFrame:
    """One frame at a time: :meth:`EarthChainNetSet.predict` for the live path.

    The networks run on their folded weights with numpy (no torch), the rotations on
    Python floats; the same algorithm and order as the batch, equal to rounding
    (tests/learn/test_earth.py). Use one instance per thread.

    Parameters
    ----------
    model : EarthChainNetSet
        The trained estimator.
    """

    def __init__(self, model: EarthChainNetSet) -> None:
        self._layers = [
            [(np.ascontiguousarray(W), np.asarray(b)) for W, b in n.numpy_weights()["layers"]]
            for n in model.nets
        ]
        self._E = tuple(float(v) for v in model.earth)
        self._L = tuple(float(v) for v in model.lengths)
        self._X = tuple(float(v) for v in model.sensor_arcs)
        self._n_iter = int(model.n_iter)
        self._N = len(self._layers)
        self._zero = not any(self._E)

    def predict_frame(self, B: np.ndarray) -> np.ndarray:
        """Strains of one frame; no input checks (the hot path).

        Parameters
        ----------
        B : (N, 3) float array
            Field of each sensor in its own frame (T).

        Returns
        -------
        (N, 3) array
            Strains of each segment (rad/m).
        """
        out = np.empty((self._N, 3))
        Rb = None
        for i in range(self._N):
            Bi = B[i]
            qi = forward_frame(self._layers[i], Bi)
            if Rb is not None and not self._zero:
                v = tuple(a - e for a, e in zip(_tmul(Rb, self._E), self._E))  # (R_b^T - I) E
                for _ in range(self._n_iter):
                    d = np.array(_tmul(_rot(self._X[i], qi), v))
                    qi = forward_frame(self._layers[i], Bi - d)
            out[i] = qi
            if i < self._N - 1:
                Ri = _rot(self._L[i], qi)
                Rb = Ri if Rb is None else _mul(Rb, Ri)
        return out


class EarthChainNetSet(StrainNetSet):
    """The per-sensor networks with the Earth's field of the chain removed.

    A :class:`~hallnb.learn.strainnet.StrainNetSet` (one 3-10-8-6-3 network per sensor,
    Sec. III-A) whose network ``i`` reads ``B_i - dE_i``, the field without the part of
    the Earth's field that the segments below turn (module docstring,
    :func:`earth_change`). Segments are estimated in order from the base; segment 1's
    network (and a one-segment rod's) is the paper's, unchanged.

    Parameters
    ----------
    nets : sequence of StrainNet
        One per segment, base first, trained on compensated fields
        (:func:`train_earth_chain`).
    earth : (3,) array
        The Earth's field in the rod's base frame (T).
    lengths : sequence of float
        Segment lengths (m).
    sensor_arcs : (N,) array
        Arc length of each sensor in its segment (m), :func:`sensor_arcs`.
    n_iter : int
        Fixed-point passes on each segment's own rotation (>= 0; 0 leaves it at the
        network's reading of the uncompensated field).
    fit : EarthFit or dict, optional
        How ``earth`` was found (kept in the file's metadata).
    """

    def __init__(
        self,
        nets: Sequence[StrainNet],
        earth: object,
        lengths: object,
        sensor_arcs: object,
        n_iter: int = DEFAULT_N_ITER,
        fit: EarthFit | dict | None = None,
    ) -> None:
        super().__init__(nets)
        L, X = _geometry(lengths, sensor_arcs)
        if L.size != self.n_segments:
            raise InputError(f"lengths: expected one per network ({self.n_segments}), got {L.size}")
        if int(n_iter) < 0:
            raise InputError(f"n_iter: expected >= 0, got {n_iter}")
        self.earth = _vec3(earth, "earth (T, base frame)").copy()
        self.lengths = L
        self.sensor_arcs = X
        self.n_iter = int(n_iter)
        self.fit_info = fit.to_dict() if isinstance(fit, EarthFit) else dict(fit or {})
        # the networks read compensated fields: they carry that with them, so that any
        # set saved from them loads back compensated
        meta = self.chain_metadata()
        for net in self.nets:
            net.metadata["earth_chain"] = meta

    # ------------------------------------------------------------------ prediction
    def predict_compensated(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains and the fields the networks read.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured field of every sensor in its own frame (T).

        Returns
        -------
        q : (..., N, 3) array
            Strains (rad/m).
        B_read : (..., N, 3) array
            ``B - dE(q)`` (T): the fields after the last pass (segment 1: ``B``).
        """
        B = self._check(B, "B (field, T)")
        shape = B.shape
        B = B.reshape(-1, self.n_segments, 3)
        q = np.empty_like(B)
        Bc = B.copy()
        E = self.earth
        Rb = None
        for i, net in enumerate(self.nets):
            Bi = B[:, i]
            qi = net.predict(Bi)
            if Rb is not None and np.any(E != 0):
                v = np.einsum("nji,j->ni", Rb, E) - E  # (R_b^T - I) E
                for _ in range(self.n_iter):
                    d = np.einsum("nji,nj->ni", exp_so3(self.sensor_arcs[i] * qi), v)
                    Bc[:, i] = Bi - d
                    qi = net.predict(Bc[:, i])
            q[:, i] = qi
            if i < self.n_segments - 1:
                Ri = exp_so3(self.lengths[i] * qi)
                Rb = Ri if Rb is None else Rb @ Ri
        return q.reshape(shape), Bc.reshape(shape)

    def predict(self, B: np.ndarray) -> np.ndarray:
        """Strains of every segment, estimated from the base to the tip.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured field of every sensor in its own frame (T).

        Returns
        -------
        (..., N, 3) array
            Strains (rad/m).
        """
        return self.predict_compensated(B)[0]

    def out_of_range(self, B: np.ndarray) -> np.ndarray:
        """Out-of-range flags of the fields the networks read.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured fields (T).

        Returns
        -------
        (..., N) bool array
            :meth:`StrainNet.out_of_range` of each network on ``B - dE``.
        """
        return self.predict_with_flags(B)[1]

    def predict_with_flags(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` and :meth:`out_of_range` in one pass.

        Parameters
        ----------
        B : (..., N, 3) array
            Measured fields (T).

        Returns
        -------
        q : (..., N, 3) array
            Strains (rad/m).
        outside : (..., N) bool array
        """
        q, Bc = self.predict_compensated(B)
        return q, super().out_of_range(Bc)

    def frame_estimator(self) -> EarthChainFrame:
        """The one-frame evaluator of the live path (:class:`EarthChainFrame`).

        Returns
        -------
        EarthChainFrame
        """
        return EarthChainFrame(self)

    def numpy_weights(self) -> list[dict[str, Any]]:
        """Not available: the networks alone would ignore the compensation.

        Returns
        -------
        list of dict
            Never; use :meth:`frame_estimator` for the fast path, or ``self.nets[i]``
            for one network's weights.

        Raises
        ------
        NotImplementedError
            Always (:func:`hallnb.learn.numpy_net.fast_model` then takes ``predict``).
        """
        raise NotImplementedError(
            "EarthChainNetSet: the per-sensor weights alone ignore the Earth compensation; "
            "use frame_estimator()"
        )

    def c_header(self, prefix: str = "strainnet") -> str:
        """Not available: the C header holds the networks only, not the compensation.

        Parameters
        ----------
        prefix : str
            Unused.

        Returns
        -------
        str
            Never.

        Raises
        ------
        InputError
            Always: export ``StrainNetSet(model.nets)`` and remove ``dE`` on the board.
        """
        raise InputError(
            "EarthChainNetSet: the C header would hold the networks without the Earth "
            "compensation; export StrainNetSet(model.nets) and remove dE before each call"
        )

    # ------------------------------------------------------------------ files
    def chain_metadata(self) -> dict[str, Any]:
        """What :meth:`save` writes into every network's metadata as ``earth_chain``.

        Returns
        -------
        dict
            ``format`` (:data:`EARTH_CHAIN_FORMAT`), ``earth_T`` (3 numbers, base frame),
            ``lengths_m``, ``sensor_arcs_m`` (N each), ``n_iter``, ``fit``
            (:meth:`EarthFit.to_dict`, or what was given).
        """
        return {
            "format": EARTH_CHAIN_FORMAT,
            "earth_T": [float(v) for v in self.earth],
            "lengths_m": [float(v) for v in self.lengths],
            "sensor_arcs_m": [float(v) for v in self.sensor_arcs],
            "n_iter": self.n_iter,
            "fit": self.fit_info,
        }

    def save(self, path: str | Path) -> Path:
        """The networks and the compensation in one model file.

        The format is :meth:`StrainNetSet.save`'s; every network's metadata holds
        ``earth_chain`` (:meth:`chain_metadata`, set when the estimator is made), and
        :func:`~hallnb.learn.strainnet.read_strainnet` gives this class back.

        Parameters
        ----------
        path : str or Path
            The file to write (``.npz``).

        Returns
        -------
        Path
        """
        meta = self.chain_metadata()  # n_iter may have been changed since
        for net in self.nets:
            net.metadata["earth_chain"] = meta
        return super().save(path)

    @classmethod
    def from_set(cls, nets: StrainNetSet, source: str = "model") -> EarthChainNetSet:
        """The estimator described by a loaded set's ``earth_chain`` metadata.

        Parameters
        ----------
        nets : StrainNetSet
            Networks loaded from a file written by :meth:`save`.
        source : str
            Named in errors (the file).

        Returns
        -------
        EarthChainNetSet

        Raises
        ------
        ModelFileError
            When the metadata is missing, differs between networks, or does not
            describe a valid compensation.
        """
        metas = [n.metadata.get("earth_chain") for n in nets.nets]
        m = metas[0]
        if not isinstance(m, dict) or any(x != m for x in metas):
            raise ModelFileError(
                f"{source}: expected the same earth_chain metadata in every network"
            )
        if m.get("format") != EARTH_CHAIN_FORMAT:
            raise ModelFileError(
                f"{source}: earth_chain format {m.get('format')!r}, this hallnb reads "
                f"{EARTH_CHAIN_FORMAT}"
            )
        try:
            n_iter = m["n_iter"]
            if not isinstance(n_iter, int) or isinstance(n_iter, bool):
                raise InputError(f"n_iter: expected an integer, got {n_iter!r}")
            return cls(
                nets.nets,
                np.asarray(m["earth_T"], dtype=float),
                m["lengths_m"],
                np.asarray(m["sensor_arcs_m"], dtype=float),
                n_iter,
                m.get("fit") if isinstance(m.get("fit"), dict) else None,
            )
        except (KeyError, TypeError, ValueError) as exc:  # InputError is a ValueError
            raise ModelFileError(f"{source}: invalid earth_chain metadata ({exc})") from exc

    @classmethod
    def load(cls, path: str | Path) -> EarthChainNetSet:
        """Read a file written by :meth:`save` (checks as :meth:`StrainNetSet.load`).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        EarthChainNetSet

        Raises
        ------
        ModelFileError
            For a damaged file, or one without the compensation (a plain set: load it
            with :func:`~hallnb.learn.strainnet.read_strainnet`).
        """
        nets = StrainNetSet.load(path)
        if isinstance(nets, EarthChainNetSet):
            return nets
        raise ModelFileError(
            f"{path}: plain strain networks without the Earth compensation (no earth_chain "
            "metadata); load them with read_strainnet"
        )


# =========================================================================== training
def train_earth_chain(
    B: object,
    q: object,
    manipulator: Manipulator,
    *,
    label_ok: object | None = None,
    earth: object | None = None,
    degree: int = 3,
    n_iter: int = DEFAULT_N_ITER,
    fractions: Sequence[float] = (0.7, 0.15, 0.15),
    gap: int = 0,
    hidden: Sequence[int] = DEFAULT_HIDDEN,
    options: TrainOptions | None = None,
    layout: Any = None,
    sensor: Any = None,
    fallback: bool = True,
    **overrides: Any,
) -> tuple[EarthChainNetSet | StrainNetSet, TimeSplit]:
    """Train the per-sensor networks with the Earth's field of the chain removed.

    1. ``E`` from the training block (the first ``fractions[0]`` of the frames, the
       rows with ``label_ok``): :func:`estimate_earth_field`, unless ``earth`` is given
       (for example from an orientation-only take);
    2. the training fields compensated with the ground-truth strains,
       ``B - dE(q)`` (:func:`earth_change`);
    3. one network per sensor on them, as :func:`~hallnb.learn.strainnet.train_strainnet`
       (same split, rows, options and seed as the paper's networks).

    With one segment nothing is compensated (``dE = 0``, ``E`` not fitted) and the
    networks are those :func:`~hallnb.learn.strainnet.train_strainnet` trains. A
    fitted ``E`` stronger than :data:`EARTH_FIELD_MAX_T` is no Earth's field (the fit
    took up label errors): a :class:`~hallnb.errors.HallnbWarning` names it and, with
    ``fallback``, the paper's networks are trained instead.

    Parameters
    ----------
    B : (n, N, 3) array
        Measured field of every sensor (T), frames in time order (a processed table's
        ``B``).
    q : (n, N, 3) array
        Ground-truth strains (rad/m), the table's ``q``.
    manipulator : Manipulator
        The rig (segment lengths, sensor arc lengths; :func:`sensor_arcs`).
    label_ok : (n,) bool array, optional
        The rows whose label may train (the table's ``label_ok``); default all.
    earth : (3,) array, optional
        The Earth's field in the base frame (T), instead of fitting it.
    degree : int
        Degree of :func:`estimate_earth_field`'s polynomials.
    n_iter : int
        Own-rotation passes at prediction (:class:`EarthChainNetSet`).
    fractions, gap
        The time-ordered split (:func:`~hallnb.learn.time_ordered_split`).
    hidden, options, layout, sensor, **overrides
        As :func:`~hallnb.learn.strainnet.train_strainnet` (``epochs``, ``seed``, ...).
    fallback : bool
        Train the paper's networks where the fitted ``E`` is implausible.

    Returns
    -------
    model : EarthChainNetSet or StrainNetSet
        ``model.predict(B (m, N, 3)) -> q (m, N, 3)``; ``model.earth`` is ``E``,
        ``model.fit_info`` how it was found. The plain
        :class:`~hallnb.learn.strainnet.StrainNetSet` where ``fallback`` applied.
    split : TimeSplit
        Of all ``n`` frames, as :func:`~hallnb.learn.strainnet.train_strainnet`'s.
    """
    arcs = sensor_arcs(manipulator)
    lengths = np.asarray(manipulator.lengths, dtype=float)
    N = lengths.size
    B = as_batch(B, (N, 3), "B (field, T)")
    q = as_batch(q, (N, 3), "q (strains, rad/m)")
    if B.ndim != 3 or q.shape != B.shape:
        raise InputError(
            f"B, q: expected shapes (n, {N}, 3) and the same, got {B.shape} and {q.shape}"
        )
    n = len(B)
    split = time_ordered_split(n, fractions, gap)
    ok = np.ones(n, bool) if label_ok is None else frame_rows(label_ok, n, "label_ok")
    nan3 = np.full(3, np.nan)
    if N == 1:
        fit = EarthFit(np.zeros(3), nan3, np.nan, np.nan, 0, 0, "one segment")
    elif earth is not None:
        fit = EarthFit(_vec3(earth, "earth (T, base frame)"), nan3, np.nan, np.nan, 0, 0, "given")
    else:
        rows = np.zeros(n, bool)
        rows[split.train] = True
        fit = estimate_earth_field(B, q, lengths, arcs, rows=rows & ok, degree=degree)
    strength = float(np.linalg.norm(fit.earth))
    train = dict(fractions=fractions, gap=gap, hidden=hidden, options=options, layout=layout)
    train.update(sensor=sensor, train_rows=None if label_ok is None else ok, **overrides)
    if fit.source == "fit" and strength > EARTH_FIELD_MAX_T:
        warnings.warn(
            f"the Earth's field fitted on the training rows, E = "
            f"({', '.join(f'{1e6 * v:.1f}' for v in fit.earth)}) uT ({1e6 * strength:.0f} uT), "
            f"is stronger than any on the Earth's surface (at most "
            f"{1e6 * EARTH_FIELD_MAX_T:.0f} uT): most likely it took up label errors of the "
            "training take; "
            + (
                "the networks are the paper's, without the chain's compensation"
                if fallback
                else "compensating with it anyway"
            ),
            HallnbWarning,
            stacklevel=2,
        )
        if fallback:
            plain_nets, split = train_strainnet(B, q, **train)
            return cast(StrainNetSet, plain_nets), split  # (n, N, 3) frames: a set
    Bc = B if N == 1 else B - earth_change(q, fit.earth, lengths, arcs)
    nets, split = train_strainnet(Bc, q, **train)
    nets = cast(StrainNetSet, nets)  # (n, N, 3) frames: a set
    model = EarthChainNetSet(nets.nets, fit.earth, lengths, arcs, n_iter, fit)
    return model, split
