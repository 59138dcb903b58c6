"""Live proprioception: protocol v1 or v2 frames in, strains and the backbone out, per frame.

A :class:`LiveEstimator` takes the board's banner (for the counts-to-tesla scale) and a
strain model, and turns each data line (bytes, str or a parsed
:class:`~hallnb.rig.board.protocol.DataLine`) into the strains of every segment, the
backbone, the tip and the marker positions (eq. (2), (4)). Two paths give the same
numbers (tests/shape/test_live.py checks frame by frame):

- :meth:`LiveEstimator.update`, one frame at a time: the network is evaluated with numpy
  from its weights (:class:`~hallnb.learn.numpy_net.NumpyMLPSet`, all sensors' networks
  in one block-diagonal matrix product per layer, the min-max scaling folded into the
  first and last layer) and the rod with :class:`~hallnb.kernels.lanes.FrameKinematics`
  (closed forms on small fixed arrays, no input checks); no torch in the loop;
- :meth:`LiveEstimator.replay` / :meth:`LiveEstimator.estimate`, all frames of a take at
  once (vectorised line parsing, one batched network pass, one batched rod pass).

The strain model
----------------
Any object with ``predict(B (n, n_sensors, 3) T) -> q (n, N, 3) rad/m`` works
(:class:`hallnb.learn.numpy_net.StrainModel`); the fast path needs its weights
(``numpy_weights()``, described in :mod:`hallnb.learn.numpy_net`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from hallnb.errors import InputError, ProtocolError
from hallnb.kernels._checks import as_batch
from hallnb.kernels.lanes import FrameKinematics
from hallnb.kernels.manipulator import Manipulator, MarkerLayout
from hallnb.kernels.rod import Rod
from hallnb.learn.numpy_net import PerSensorModels, fast_model
from hallnb.rig.board.protocol import (
    BANNER_PREFIX,
    PROTOCOL_VERSION,
    PROTOCOL_VERSIONS,
    Banner,
    DataLine,
    parse_data_line,
)

__all__ = [
    "LiveBatch",
    "LiveEstimator",
    "LiveFrame",
    "parse_data_lines",
]


# ============================================================================ batch parsing
_HEX = np.full(256, -1, dtype=np.int64)
for _i, _ch in enumerate(b"0123456789ABCDEF"):
    _HEX[_ch] = _i
for _i, _ch in enumerate(b"abcdef"):
    _HEX[_ch] = 10 + _i


_DEC = np.full(256, -1, dtype=np.int64)
_DEC[48:58] = np.arange(10)
_P10 = 10 ** np.arange(19, dtype=np.int64)
_P16 = 16 ** np.arange(16, dtype=np.int64)


def _crc16_table() -> np.ndarray:
    """CRC-16/CCITT-FALSE (poly 0x1021) of each byte value, for the byte-wise update."""
    crc = np.arange(256, dtype=np.int64) << 8
    for _ in range(8):
        crc = np.where(crc & 0x8000, (crc << 1) ^ 0x1021, crc << 1) & 0xFFFF
    return crc


_CRC16 = _crc16_table()


def _crc16_spans(arr: np.ndarray, ps: np.ndarray, pe: np.ndarray) -> np.ndarray:
    """CRC-16/CCITT-FALSE of each span ``arr[ps[j]:pe[j]]`` (empty spans give 0xFFFF)."""
    n = np.maximum(pe - ps, 0)
    crc = np.full(ps.shape, 0xFFFF, dtype=np.int64)
    if arr.size == 0:
        return crc
    for j in range(int(n.max(initial=0))):  # over byte positions, all lines at once
        live = j < n
        byte = np.take(arr, np.minimum(ps + j, arr.size - 1)).astype(np.int64)
        nxt = ((crc << 8) & 0xFFFF) ^ _CRC16[(crc >> 8) ^ byte]
        crc = np.where(live, nxt, crc)
    return crc


def _xor_spans(arr: np.ndarray, ps: np.ndarray, pe: np.ndarray) -> np.ndarray:
    """XOR of each span ``arr[ps[j]:pe[j]]``."""
    # pairs of reduceat bounds, every other result
    bounds = np.column_stack([ps, pe]).ravel()
    if np.all(np.diff(bounds) >= 0) and np.all(pe > ps) and pe[-1] < arr.size:
        return np.bitwise_xor.reduceat(arr, bounds)[::2].astype(np.int64)
    # overlapping or empty spans: only from malformed input; do it line by line
    return np.array(
        [np.bitwise_xor.reduce(arr[i:j]) if j > i else 0 for i, j in zip(ps, pe)], np.int64
    )


def _parse_spans(
    arr: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    n_sensors: int,
    version: int | np.ndarray = PROTOCOL_VERSION,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised parse of the data lines ``arr[starts[j]:ends[j]]`` (CRLF removed).

    Same checks as :func:`~hallnb.rig.board.protocol.parse_data_line`: ``$`` first, ``*``
    and the check last (``*HHHH``, the CRC-16, in protocol v2; ``*HH``, the XOR-8, in v1;
    ``version`` per line or for all), ``2 + 4 n`` fields, decimal numbers (counts may be
    negative, ``seq`` and ``t_us`` uint32), status as two hex digits. Returns ``seq, t_us,
    status, counts`` of the intact lines and the ``ok`` mask over all lines.
    """
    F = 2 + 4 * n_sensors
    size = arr.size
    if starts.size == 0 or size == 0:
        empty = np.zeros(0, dtype=np.int64)
        ok = np.zeros(starts.size, dtype=bool)
        return empty, empty, empty.reshape(0, n_sensors), empty.reshape(0, n_sensors, 3), ok
    starts = np.asarray(starts, dtype=np.int64)
    ends = np.asarray(ends, dtype=np.int64)
    v2 = np.broadcast_to(np.asarray(version) == 2, starts.shape)
    k = np.where(v2, 4, 2)  # hex digits of the check
    ok = (ends - starts) > 2 + k
    ok &= np.take(arr, np.minimum(starts, size - 1)) == 36  # "$"
    ok &= np.take(arr, np.clip(ends - 1 - k, 0, size - 1)) == 42  # "*"
    ps, pe = starts + 1, np.clip(ends - 1 - k, starts + 1, size - 1)
    want = np.zeros(starts.shape, dtype=np.int64)
    for d in range(4):  # the check's hex digits, from the last
        h = _HEX[np.take(arr, np.clip(ends - 1 - d, 0, size - 1))]
        ok &= (h >= 0) | (d >= k)
        want += np.where(d < k, np.maximum(h, 0) << (4 * d), 0)
    got = np.zeros(starts.shape, dtype=np.int64)
    if np.any(v2 & ok):
        i = np.flatnonzero(v2 & ok)
        got[i] = _crc16_spans(arr, ps[i], pe[i])
    if np.any(~v2 & ok):
        i = np.flatnonzero(~v2 & ok)
        got[i] = _xor_spans(arr, ps[i], pe[i])
    ok &= got == want
    commas = np.flatnonzero(arr == 44)
    first_comma = np.searchsorted(commas, ps)
    ok &= (np.searchsorted(commas, pe) - first_comma) == F - 1
    g = np.flatnonzero(ok)
    ng = g.size
    empty = np.zeros(0, dtype=np.int64)
    if ng == 0:
        return empty, empty, empty.reshape(0, n_sensors), empty.reshape(0, n_sensors, 3), ok
    cpos = commas[first_comma[g][:, None] + np.arange(F - 1)]  # (ng, F - 1)
    fstart = np.concatenate([ps[g][:, None], cpos + 1], axis=1)  # (ng, F)
    fend = np.concatenate([cpos, pe[g][:, None]], axis=1)
    col = np.arange(F)
    hex_col = (col >= 2) & ((col - 2) % 4 == 0)
    # decimal fields: read back from each field's end, digit j weighted by 10^j
    W = 11  # uint32 has 10 digits
    de = fend[:, ~hex_col]  # (ng, F_dec)
    dl = de - fstart[:, ~hex_col]
    signed = col[~hex_col] >= 2
    bad = ((dl == 0) | (dl > W)).any(axis=1)
    val_dec = np.zeros(de.shape, dtype=np.int64)
    neg = np.zeros(de.shape, dtype=bool)
    wrong = np.zeros(de.shape, dtype=bool)
    for jj in range(min(W, int(dl.max()))):  # over digit positions only
        c = np.take(arr, np.maximum(de - 1 - jj, 0))
        inside = jj < dl
        d = c - np.uint8(48)  # wraps for bytes below "0"
        isdig = (d <= 9) & inside
        val_dec += np.where(isdig, d, 0).astype(np.int64) * int(10**jj)
        m = inside & (dl == jj + 1) & (c == 45)  # a leading "-"
        neg |= m
        wrong |= inside & ~isdig & ~m
    bad |= wrong.any(axis=1) | (neg & ((dl == 1) | ~signed)).any(axis=1)
    val_dec = np.where(neg, -val_dec, val_dec)
    # status fields: two hex digits
    hs, he = fstart[:, hex_col], fend[:, hex_col]
    h1 = _HEX[np.take(arr, hs)]
    h0 = _HEX[np.take(arr, np.minimum(hs + 1, size - 1))]
    bad |= ((he - hs != 2) | (h1 < 0) | (h0 < 0)).any(axis=1)
    bad |= (val_dec[:, 0] >= 1 << 32) | (val_dec[:, 1] >= 1 << 32)
    ok[g[bad]] = False
    keep = ~bad
    val_dec = val_dec[keep]
    seq, t_us = val_dec[:, 0], val_dec[:, 1]
    counts = val_dec[:, 2:].reshape(-1, n_sensors, 3)
    status = (h1 * 16 + h0)[keep]
    return seq, t_us, status, counts, ok


def _line_spans(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The buffer as uint8 and each line's start and end (``\\n`` and a ``\\r`` removed)."""
    arr = np.frombuffer(data, dtype=np.uint8)
    nl = np.flatnonzero(arr == 10)
    starts = np.concatenate([[0], nl + 1])
    ends = np.concatenate([nl, [arr.size]])
    cr = (ends > starts) & (arr[np.maximum(ends - 1, 0)] == 13) if arr.size else ends > starts
    return arr, starts, ends - cr


def parse_data_lines(
    lines: Sequence[bytes], n_sensors: int, version: int = PROTOCOL_VERSION
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Parse many data lines at once (the batch twin of ``parse_data_line``).

    Parameters
    ----------
    lines : sequence of bytes
        Data lines (CRLF optional), without other newlines inside.
    n_sensors : int
        Sensors per line (from the banner).
    version : int
        Protocol version of the lines (the banner's): 2 (CRC-16) or 1 (XOR-8).

    Returns
    -------
    seq, t_us : (T,) int64
    status : (T, n_sensors) int64
    counts : (T, n_sensors, 3) int64
    ok : (len(lines),) bool
        Which input lines were intact (``$``, ``*CC``, checksum, field count, numbers);
        the other arrays hold the intact lines only, in order.
    """
    lines = [bytes(ln).rstrip(b"\r\n") for ln in lines]
    if any(b"\n" in ln for ln in lines):
        raise InputError("parse_data_lines: a line holds a newline; pass one line per item")
    if version not in PROTOCOL_VERSIONS or isinstance(version, bool):
        raise InputError(f"parse_data_lines: version: expected 1 or 2, got {version!r}")
    arr, starts, ends = _line_spans(b"\n".join(lines))
    if not lines:
        starts = ends = np.zeros(0, dtype=np.int64)
    return _parse_spans(arr, starts, ends, int(n_sensors), int(version))


# ============================================================================ estimator
#: Lines per block when parsing a recorded take (bounds the temporary arrays).
_BLOCK = 16384


@dataclass(frozen=True)
class LiveFrame:
    """The estimate for one data line (base frame, SI units).

    ``B`` (S, 3) T; ``q`` (N, 3) rad/m; ``backbone`` (P, 3) m (base to tip); ``tip``
    (3,) m; ``markers`` (M, 3) m or ``None``.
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
    """The estimates for a whole take: the fields of :class:`LiveFrame` with a leading
    frame axis ``T`` (``seq``, ``t_us`` ``(T,)``); ``n_bad`` counts dropped lines."""

    seq: np.ndarray
    t_us: np.ndarray
    B: np.ndarray
    q: np.ndarray
    backbone: np.ndarray
    tip: np.ndarray
    markers: np.ndarray | None
    n_bad: int = 0


class LiveEstimator:
    """Strains, backbone, tip and markers from protocol frames (v1 or v2), frame by frame.

    Parameters
    ----------
    model : StrainModel
        ``predict((n, S, 3) T) -> (n, N, 3) rad/m``; with ``numpy_weights()`` (or a
        :class:`~hallnb.learn.numpy_net.NumpyMLPSet`,
        :class:`~hallnb.learn.numpy_net.NumpyMLP` or list of them) the fast numpy path is
        used, otherwise ``predict`` is called per frame.
    manipulator : Manipulator or Rod
        The rod (one sensor per segment); a Manipulator's markers are estimated too.
    banner : Banner, str or bytes, optional
        The board's banner; needed before the first data line, and replaced by any
        banner line passed to :meth:`update`.
    n_points : int
        Backbone points, evenly spaced from base (first) to tip (last).
    skip_bad : bool
        If true, a malformed line counts in :attr:`n_bad` and :meth:`update` returns
        ``None``; if false (default) it raises :class:`~hallnb.errors.ProtocolError`.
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
        if isinstance(manipulator, Manipulator):
            rod = manipulator.rod
            markers = markers if markers is not None else manipulator.markers
        elif isinstance(manipulator, Rod):
            rod = manipulator
        else:
            raise InputError(
                f"manipulator: expected a Manipulator or a Rod, got {type(manipulator).__name__}"
            )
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
        s_all = self.s if markers is None else np.concatenate([self.s, markers.s_array])
        p_all = None
        if markers is not None:
            p_all = np.concatenate([np.zeros((self._n_bb, 3)), markers.p_array])
        self.kinematics = FrameKinematics(rod, s_all, p_all)  # one frame: all points at once
        # the batch path: backbone and markers apart, each already in segment order
        self._kin_backbone = FrameKinematics(rod, self.s)
        self._kin_markers = (
            None if markers is None else FrameKinematics(rod, markers.s_array, markers.p_array)
        )
        self.n_bad = 0
        self.n_frames = 0
        self.skip_bad = bool(skip_bad)
        self.banner: Banner | None = None
        if banner is not None:
            self.set_banner(banner)

    # ------------------------------------------------------------------ setup
    def set_banner(self, banner: Banner | str | bytes) -> None:
        """Use this banner's sensor count and counts-to-tesla scale from now on."""
        if not isinstance(banner, Banner):
            banner = Banner.parse(banner)
        if banner.n_sensors != self.rod.n_segments:
            raise ProtocolError(
                f"banner: {banner.n_sensors} sensors, but the rod has {self.rod.n_segments} "
                "segments; expected one sensor per segment"
            )
        self.banner = banner
        self._sens = np.asarray(banner.settings.sensitivity, dtype=float)

    def _need_banner(self) -> Banner:
        if self.banner is None:
            raise ProtocolError("data line before any banner: pass banner= or a banner line first")
        return self.banner

    # ------------------------------------------------------------------ one frame
    def estimate_frame(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strains ``(N, 3)`` and all point positions ``(P + M, 3)`` for fields ``(S, 3)`` T.

        The hot path: no input checks.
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

        Banner lines set the scale and return ``None``; diagnostics (``!``) and empty
        lines return ``None``; a data line returns its :class:`LiveFrame`.
        """
        if isinstance(item, DataLine):
            frame = item
        else:
            if isinstance(item, str):
                item = item.encode("ascii", errors="replace")
            if not isinstance(item, (bytes, bytearray)):
                raise InputError(
                    f"update: expected bytes, str or DataLine, got {type(item).__name__}"
                )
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
                frame = parse_data_line(bytes(item), banner.n_sensors, banner.version)
            except ProtocolError as exc:
                return self._bad(exc)
        banner = self._need_banner()
        if frame.counts.shape != (banner.n_sensors, 3):
            return self._bad(
                ProtocolError(
                    f"data line: expected counts of shape ({banner.n_sensors}, 3), got "
                    f"{frame.counts.shape}"
                )
            )
        return self.frame_from_counts(frame.seq, frame.t_us, frame.counts)

    def frame_from_counts(self, seq: int, t_us: int, counts: np.ndarray) -> LiveFrame:
        """The :class:`LiveFrame` of one frame's counts ``(S, 3)`` (after the parse)."""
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
        """All frames at once: fields ``(T, S, 3)`` T -> :class:`LiveBatch`."""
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
        """A recorded take (``serial.log`` bytes or its lines) at once: the batch path.

        Banner lines set the scale for the data lines after them; diagnostics, empty
        lines and garbage (before the first banner, for example) are skipped; malformed
        data lines are dropped and counted in ``n_bad`` (never raised).
        """
        if not isinstance(data, (bytes, bytearray)):
            data = b"\n".join(bytes(ln).rstrip(b"\r\n") for ln in data)
        arr, starts, ends = _line_spans(bytes(data))
        first = arr[np.minimum(starts, max(arr.size - 1, 0))] if arr.size else starts * 0
        nonempty = ends > starts
        is_data = nonempty & (first == 36)
        prefix = BANNER_PREFIX.encode()
        banners: list[Banner | None] = [self.banner]
        banner_at = [-1]
        for j in np.flatnonzero(nonempty & (first == ord(prefix[:1]))):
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
        rows = np.flatnonzero(is_data)
        run = np.searchsorted(np.asarray(banner_at), rows, side="right") - 1
        if banners[0] is None and np.any(run == 0):
            raise ProtocolError("data lines before any banner: pass banner= to the estimator")
        S = self.rod.n_segments
        versions = np.array([PROTOCOL_VERSION if b is None else b.version for b in banners])
        ver = versions[run]
        parts = [
            _parse_spans(
                arr,
                starts[rows[a : a + _BLOCK]],
                ends[rows[a : a + _BLOCK]],
                S,
                ver[a : a + _BLOCK],
            )
            for a in range(0, max(rows.size, 1), _BLOCK)  # blocks of lines, for the cache
        ]
        seq, t_us, counts, ok = (np.concatenate([p[i] for p in parts]) for i in (0, 1, 3, 4))
        sens = np.array(
            [np.zeros(3) if b is None else np.asarray(b.settings.sensitivity) for b in banners]
        )
        B = counts * sens[run[ok]][:, None, :]
        return self.estimate(B, seq, t_us, int((~ok).sum()))
