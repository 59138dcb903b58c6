"""Live proprioception: protocol v1 or v2 frames in, strains and the backbone out, per frame.

A :class:`LiveEstimator` takes the board's banner (for the counts-to-tesla scale) and a
strain model, and turns each data line (bytes, str or a parsed
:class:`~hallnb.rig.board.lines.DataLine`) into the strains of every segment, the
backbone, the tip and the marker positions (eq. (2), (4)). Two paths give the same
numbers (tests/shape/test_live.py checks frame by frame):

- :meth:`LiveEstimator.update`, one frame at a time: the network is evaluated with numpy
  from its weights (:class:`~hallnb.learn.numpy_net.NumpyMLPSet`, all sensors' networks
  in one block-diagonal matrix product per layer, the min-max scaling folded into the
  first and last layer) and the rod with :class:`~hallnb.kernels.lanes.FrameKinematics`
  (closed forms on small fixed arrays, no input checks); no torch in the loop;
- :meth:`LiveEstimator.replay` / :meth:`LiveEstimator.estimate`, all frames of a take at
  once (vectorised line parsing, one batched network pass, one batched rod pass).

A model that removes the Earth's field along the chain
(:class:`hallnb.learn.earth.EarthChainNetSet`, also what
:func:`~hallnb.learn.strainnet.read_strainnet` gives for its file) is applied the same
way in both paths: segment by segment from the base, each network reading its field
without the Earth's part that the chain below turns; per frame through its
:meth:`~hallnb.learn.earth.EarthChainNetSet.frame_estimator` (numpy networks, rotations
on Python floats), in a batch through its ``predict``.

The strain model
----------------
Any object with ``predict(B (n, n_sensors, 3) T) -> q (n, N, 3) rad/m`` works
(:class:`hallnb.learn.numpy_net.StrainModel`); the fast path needs its weights
(``numpy_weights()``, described in :mod:`hallnb.learn.numpy_net`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import cast

import numpy as np

from hallnb.errors import InputError, ProtocolError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lanes import FrameKinematics
from hallnb.kernels.manipulator import Manipulator, MarkerLayout
from hallnb.kernels.rod import Rod
from hallnb.learn.earth import EarthChainNetSet
from hallnb.learn.numpy_net import PerSensorModels, StrainModel, fast_model
from hallnb.rig.board.banner import BANNER_PREFIX, Banner
from hallnb.rig.board.checksums import PROTOCOL_VERSION
from hallnb.rig.board.lines import DataLine, parse_data_line
from hallnb.rig.board.spans import DataLines, line_spans, parse_data_spans
from hallnb.shape.reconstruct import _rod_and_markers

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


class LiveEstimator:
    """Strains, backbone, tip and markers from protocol frames (v1 or v2), frame by frame.

    Parameters
    ----------
    model : StrainModel
        ``predict((n, S, 3) T) -> (n, N, 3) rad/m``; with ``numpy_weights()`` (or a
        :class:`NumpyMLPSet`, :class:`NumpyMLP` or list of them) the fast numpy path is
        used, for an :class:`~hallnb.learn.earth.EarthChainNetSet` its frame estimator
        (the Earth's field of the chain removed), otherwise ``predict`` is called per
        frame.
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
        Not a Manipulator or Rod, no ``predict``, ``n_points`` below 2, not one
        network per segment, or an Earth-compensated model of other segment lengths.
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
        rod, markers = _rod_and_markers(manipulator, markers, "manipulator")
        if not callable(getattr(model, "predict", None)) and not isinstance(model, (list, tuple)):
            raise InputError(
                f"model: expected a strain model with predict(B) (StrainModel), got "
                f"{type(model).__name__}"
            )
        if int(n_points) < 2:
            raise InputError(f"n_points: expected an integer >= 2, got {n_points}")
        self.rod = rod
        self.markers = markers
        self.chain = model.frame_estimator() if isinstance(model, EarthChainNetSet) else None
        if isinstance(model, EarthChainNetSet) and (
            model.n_segments != rod.n_segments or not np.allclose(model.lengths, rod.lengths)
        ):
            raise InputError(
                f"model: its Earth compensation is for segments of {model.lengths.tolist()} m, "
                f"the rod has {list(rod.lengths)} m"
            )
        self.fast = None if self.chain is not None else fast_model(model)
        if isinstance(model, (list, tuple)):
            model = self.fast if self.fast is not None else PerSensorModels(model)
        self.model = cast(StrainModel, model)  # it has predict (checked above)
        if self.fast is not None and self.fast.n_sensors != rod.n_segments:
            raise InputError(
                f"model: {self.fast.n_sensors} sensor network(s) for a rod of "
                f"{rod.n_segments} segments; expected one per segment"
            )
        self.s = np.linspace(0.0, rod.total_length, int(n_points))
        self._n_bb = self.s.size
        # all points at once for one frame; the backbone and the markers apart for a
        # batch (each already in segment order)
        s_all, p_all = self.s, None
        if markers is not None:
            s_all = np.concatenate([self.s, markers.s_array])
            p_all = np.concatenate([np.zeros((self._n_bb, 3)), markers.p_array])
        self.kinematics = FrameKinematics(rod, s_all, p_all)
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
        self.banner = self._checked_banner(banner)
        self._sens = np.asarray(self.banner.settings.sensitivity, dtype=float)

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
        if self.chain is not None:
            q = self.chain.predict_frame(B)
        elif self.fast is not None:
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
        frame = item if isinstance(item, DataLine) else self._parse_item(item)
        if frame is None:
            return None
        banner = self._need_banner()
        if frame.counts.shape != (banner.n_sensors, 3):
            self._bad(
                ProtocolError(
                    f"data line: expected counts of shape ({banner.n_sensors}, 3), got "
                    f"{frame.counts.shape}"
                )
            )
            return None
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
            self._bad(ProtocolError(f"line: not a data line, got {bytes(item[:20])!r}"))
            return None
        try:
            banner = self._need_banner()
            return parse_data_line(bytes(item), banner.n_sensors, banner.version)
        except ProtocolError as exc:
            self._bad(exc)
            return None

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
        markers = pts[nb:] if self.markers is not None else None
        return LiveFrame(seq, t_us, B, q, backbone=pts[:nb], tip=pts[nb - 1], markers=markers)

    def _bad(self, exc: ProtocolError) -> None:
        self.n_bad += 1
        if not self.skip_bad:
            raise exc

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
        q = self._predict_generic(B) if self.fast is None else self.fast.predict(B)
        backbone = self._kin_backbone.positions(q)
        markers = None if self._kin_markers is None else self._kin_markers.positions(q)
        seq = np.arange(T) if seq is None else np.asarray(seq)
        t_us = np.zeros(T, dtype=np.int64) if t_us is None else np.asarray(t_us)
        tip = backbone[:, -1]
        return LiveBatch(seq, t_us, B, q, backbone, tip, markers, n_bad=int(n_bad))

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
                banners.append(self._checked_banner(line))
                banner_at.append(int(j))
        return banners, np.asarray(banner_at)


def _parse_blocks(
    arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_sensors: int, version: np.ndarray
) -> DataLines:
    """:func:`~hallnb.rig.board.spans.parse_data_spans` in blocks of :data:`_BLOCK`
    lines (for the cache), joined."""
    parts = [
        parse_data_spans(
            arr, starts[a : a + _BLOCK], ends[a : a + _BLOCK], n_sensors, version[a : a + _BLOCK]
        )
        for a in range(0, max(starts.size, 1), _BLOCK)
    ]
    return DataLines(*(np.concatenate([p[i] for p in parts]) for i in range(5)))


# ============================================================================ a live stream
@dataclass(frozen=True)
class LiveState:
    """What a :class:`LiveStream` has estimated so far (a snapshot, SI units).

    Parameters
    ----------
    n_frames : int
        Frames estimated (every frame read without an ERROR bit).
    n_read : int
        Frames read from the port (ERROR frames included).
    seq, t_board_s : int, float
        The latest frame's sequence counter and board time (s, unwrapped).
    t_arrival : float
        Wall-clock time (``time.time()``, s) when the latest frame's bytes were read.
    q : (N, 3) array or None
        The latest frame's strains (rad/m); None before the first frame.
    backbone : (P, 3) array or None
        The latest frame's centreline (m).
    start : int
        Index (in estimated frames) of the first history row below.
    history_t : (k,) array
        Board time (s) of the estimated frames from ``start`` on.
    history_q : (k, N, 3) array
        Their strains (rad/m).
    running : bool
        Whether the stream still reads.
    error : str or None
        Why it stopped, if it failed.
    dropped_lines : int
        Lines the reader dropped (bad check, malformed...).
    """

    n_frames: int
    n_read: int
    seq: int
    t_board_s: float
    t_arrival: float
    q: np.ndarray | None
    backbone: np.ndarray | None
    start: int
    history_t: np.ndarray
    history_q: np.ndarray
    running: bool
    error: str | None
    dropped_lines: int


class LiveStream:
    """A board read in a background thread, every frame through a :class:`LiveEstimator`.

    The thread estimates each frame as it arrives (none is skipped, whatever a display
    does) and keeps the latest estimate and the strains of the last ``history`` frames; a
    display takes :meth:`snapshot` at its own pace, from any thread.

    Parameters
    ----------
    port : str
        Device path or pyserial URL (``hallsim://``...).
    estimator : LiveEstimator
        Its banner is set from the board's.
    baudrate : int, optional
        The port's baud rate (default the driver's).
    history : int
        Frames of strain history kept (default 1800: 20 s at 90 Hz).
    banner_timeout : float
        Seconds to wait for the banner.

    Examples
    --------
    >>> stream = LiveStream("hallsim://?segments=3", LiveEstimator(model, manipulator))
    >>> state = stream.run(3.0)             # read 3 s, then stop
    >>> stream.start(); ...; stream.snapshot(); stream.stop()
    """

    def __init__(
        self,
        port: str,
        estimator: LiveEstimator,
        *,
        baudrate: int | None = None,
        history: int = 1800,
        banner_timeout: float = 5.0,
    ) -> None:
        if int(history) < 1:
            raise InputError(f"history: expected frames >= 1, got {history}")
        self.port = port
        self.estimator = estimator
        self.baudrate = baudrate
        self.banner_timeout = float(banner_timeout)
        self._cap = int(history)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        self._t: list[float] = []
        self._q: list[np.ndarray] = []
        self._offset = 0
        self._n = 0
        self._read = 0
        self._last: LiveFrame | None = None
        self._arrival = float("nan")
        self._t_board = float("nan")
        self._error: str | None = None
        self._dropped = 0

    @property
    def running(self) -> bool:
        """Whether the reading thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Open the port and start reading in the background (no-op while running)."""
        if self.running:
            return
        with self._lock:
            self._reset_state()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="hallnb-live", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop reading and close the port.

        Parameters
        ----------
        timeout : float
            Seconds to wait for the reading thread to end.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def run(self, seconds: float) -> LiveState:
        """Read for ``seconds`` (after the banner), stop, and return the whole state.

        Parameters
        ----------
        seconds : float
            How long to read (s).

        Returns
        -------
        LiveState
            With the history of every estimated frame (up to ``history``).
        """
        self.start()
        t0 = time.monotonic()
        while self.running and self._n == 0 and time.monotonic() - t0 < self.banner_timeout + 1:
            time.sleep(0.01)
        t1 = time.monotonic()
        while self.running and time.monotonic() - t1 < seconds:
            time.sleep(0.02)
        self.stop()
        return self.snapshot(0)

    def _loop(self) -> None:
        from hallnb.rig.board.driver import DEFAULT_BAUD, Disconnected, Driver
        from hallnb.rig.board.reader import BannerEvent, Frame

        est = self.estimator
        baud = DEFAULT_BAUD if self.baudrate is None else int(self.baudrate)
        try:
            with Driver(self.port, baud, banner_timeout=self.banner_timeout) as drv:
                est.set_banner(drv.open())
                nb = est._n_bb
                while not self._stop.is_set():
                    evs = drv.poll()
                    now = time.time()
                    for ev in evs:
                        if isinstance(ev, Frame):
                            self._read += 1
                            if ev.error:
                                continue
                            q, pts = est.estimate_frame(np.asarray(ev.B, dtype=float))
                            with self._lock:
                                self._q.append(q)
                                self._t.append(ev.t_board_s)
                                self._n += 1
                                self._last = LiveFrame(
                                    ev.seq, ev.t_us, ev.B, q, pts[:nb], pts[nb - 1], None
                                )
                                self._arrival = now
                                self._t_board = ev.t_board_s
                                if len(self._q) > 2 * self._cap:
                                    del self._q[: self._cap], self._t[: self._cap]
                                    self._offset += self._cap
                        elif isinstance(ev, BannerEvent):
                            est.set_banner(ev.banner)
                        elif isinstance(ev, Disconnected):
                            self._error = f"the port failed: {ev.reason}"
                            return
                    self._dropped = drv.counters.dropped_lines
                    if not evs:
                        time.sleep(0.002)
        except Exception as exc:  # shown by snapshot(); the thread must not die silently
            self._error = f"{type(exc).__name__}: {exc}"

    def snapshot(self, since: int = 0) -> LiveState:
        """The latest estimate and the strain history from frame ``since`` on.

        Parameters
        ----------
        since : int
            Index (in estimated frames, from the start) of the first history row wanted;
            rows older than the kept history are gone.

        Returns
        -------
        LiveState
        """
        with self._lock:
            a = max(int(since) - self._offset, 0, len(self._q) - self._cap)
            last = self._last
            n_seg = self.estimator.rod.n_segments
            hq = np.array(self._q[a:]).reshape(-1, n_seg, 3)
            ht = np.array(self._t[a:], dtype=float)
            return LiveState(
                n_frames=self._n,
                n_read=self._read,
                seq=-1 if last is None else int(last.seq),
                t_board_s=self._t_board,
                t_arrival=self._arrival,
                q=None if last is None else last.q,
                backbone=None if last is None else last.backbone,
                start=self._offset + a,
                history_t=ht,
                history_q=hq,
                running=self.running,
                error=self._error,
                dropped_lines=self._dropped,
            )
