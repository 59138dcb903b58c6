"""What the takes of notebook 02 hold: frames, reader counters, and the Earth-field check.

Evaluation code, not a stage: :func:`earth_field_check` reads the simulator's truth
(``sensor_B_earth`` of the ``rotate`` take, :func:`hallnb.rig.sim.load_truth`) beside the
captures; everything else reads only what a real rig writes (``serial.log``, ``take.json``).

- :func:`takes_table`: per take, sensors, frames, board seconds, lost frames and dropped
  lines of its ``serial.log``, and the mocap frames of its ``take.json``;
- :func:`counters_table`: the reader counters of the recording and of the takes side by side;
- :func:`sample_counts`: the sensor frames of each training take against the paper's
  sample counts (Sec. III);
- :func:`earth_field_check`: the field change from orientation alone against the change from
  deformation (Sec. III-B: about 37 against 1500 uT), per sensor, with the simulator's Earth
  part for comparison;
- :func:`recording_results`, :func:`takes_results`: the results entries of the recording and
  of the takes;
- :func:`plot_recording`, :func:`plot_train_fields`: figures, from
  :mod:`hallnb.evaluation._plot`.

Units: SI inside (T, s); the table columns say when they are in uT.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb import paper
from hallnb.evaluation._plot import plot_recording, plot_train_fields
from hallnb.rig._plot import earth_field_check as _field_change
from hallnb.rig.board.reader import read_capture
from hallnb.rig.board.recorder import Recording
from hallnb.rig.board.recorder import counters_table as _counters_table

__all__ = [
    "EARTH_WINDOW",
    "EarthFieldCheck",
    "counters_table",
    "earth_field_check",
    "plot_recording",
    "plot_train_fields",
    "recording_results",
    "sample_counts",
    "samples_text",
    "take_meta",
    "takes_results",
    "takes_table",
]

#: Samples averaged against the sensor noise in the Earth-field check: 0.5 s at 90 Hz.
EARTH_WINDOW = 45


def take_meta(folder: str | Path) -> dict[str, Any]:
    """The ``take.json`` of a take folder (the simulator writes it; a real take has none).

    Parameters
    ----------
    folder : str or Path
        A take folder.

    Returns
    -------
    dict
        Its contents (``seconds``, ``mocap_frames``, ...), or ``{}`` without a ``take.json``.
    """
    path = Path(folder) / "take.json"
    return json.loads(path.read_text()) if path.exists() else {}


def takes_table(takes: Mapping[str, str | Path]) -> pd.DataFrame:
    """What each take's ``serial.log`` holds (the table ``02_takes``).

    Parameters
    ----------
    takes : mapping of str to path
        Take name -> take folder (with a ``serial.log``).

    Returns
    -------
    pandas.DataFrame
        Index ``take``; columns ``folder`` (the folder's name), ``sensors``, ``frames``,
        ``board_s`` (the board time spanned, s), ``lost_frames`` (sequence numbers
        missing), ``dropped_lines`` (all reasons) and ``mocap_frames`` (from ``take.json``;
        ``None`` without one). An empty DataFrame without takes.
    """
    rows = []
    for name, folder in takes.items():
        folder = Path(folder)
        c = read_capture(folder / "serial.log")
        rows.append(
            {
                "take": name,
                "folder": folder.name,
                "sensors": c.n_sensors,
                "frames": c.n_frames,
                "board_s": float(np.ptp(c.t_board_s)) if c.n_frames else 0.0,
                "lost_frames": c.counters.seq_missing,
                "dropped_lines": c.counters.dropped_lines,
                "mocap_frames": take_meta(folder).get("mocap_frames"),
            }
        )
    return pd.DataFrame(rows).set_index("take") if rows else pd.DataFrame()


def counters_table(
    recording: Recording | None,
    take_name: str = "recorded",
    takes: Mapping[str, str | Path] | None = None,
) -> pd.DataFrame:
    """The reader counters (docs/protocol.md) of a recording and of takes, side by side.

    Parameters
    ----------
    recording : Recording, optional
        What :func:`hallnb.rig.board.recorder.record_take` returned; its column is
        ``"<take_name> (this recording)"``. ``None``: no such column.
    take_name : str
        The recording's folder name.
    takes : mapping of str to path, optional
        Take name -> take folder; one column per take, from its ``serial.log`` read back.

    Returns
    -------
    pandas.DataFrame
        :func:`hallnb.rig.board.recorder.counters_table`: index ``counter``, one int column
        per recording or take, and ``what``.
    """
    counters = {}
    if recording is not None:
        counters[f"{take_name} (this recording)"] = recording.capture.counters
    for name, folder in (takes or {}).items():
        counters[name] = read_capture(Path(folder) / "serial.log").counters
    return _counters_table(counters)


def sample_counts(train: Mapping[int, str | Path], *, quick: bool) -> dict[str, Any]:
    """The sensor frames of each training take against the paper's sample counts.

    The paper reports 28,450 aligned samples for one segment (5 min) and 150,054 for three
    (25 min; :data:`hallnb.paper.DATA`); a simulated take gives one sensor frame per board
    sample at 90 Hz.

    Parameters
    ----------
    train : mapping of int to path
        Segments (1 or 3) -> training take folder (``serial.log`` and ``take.json``).
    quick : bool
        The takes have the quick lengths (said in the note).

    Returns
    -------
    dict
        ``"one_segment"`` / ``"three_segments"`` -> ``{"samples": {"ours", "paper", "unit",
        "note"}, "mocap_frames", "train_seconds"}``, in the order of ``train``.
    """
    out = {}
    for n, folder in train.items():
        folder = Path(folder)
        meta = json.loads((folder / "take.json").read_text())
        out["one_segment" if n == 1 else "three_segments"] = {
            "samples": {
                "ours": read_capture(folder / "serial.log").n_frames,
                "paper": paper.DATA[n].samples,
                "unit": "",
                "note": f"sensor frames in a {meta['seconds']:g} s training take at 90 Hz"
                + (" (quick)" if quick else ""),
            },
            "mocap_frames": meta["mocap_frames"],
            "train_seconds": meta["seconds"],
        }
    return out


@dataclass(frozen=True)
class EarthFieldCheck:
    """The Earth-field check of one or more simulated rigs (Sec. III-B).

    Attributes
    ----------
    orientation : dict of int to (n_sensors,) array
        Segments -> per sensor, the largest change (T) of the field, averaged over
        :data:`EARTH_WINDOW` samples, from its value at rest while the undeformed rod is
        turned (the ``rotate`` program).
    orientation_truth : dict of int to (n_sensors,) array
        The same for the simulator's Earth part alone (``sensor_B_earth``, unaveraged), T.
    deformation : dict of int to (n_sensors,) array
        Per sensor, the mean change (T) of the field over the training take from the same
        rest value.
    """

    orientation: dict[int, np.ndarray] = field(default_factory=dict)
    orientation_truth: dict[int, np.ndarray] = field(default_factory=dict)
    deformation: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def table(self) -> pd.DataFrame:
        """The table ``02_earth_field``: index ``(segments, sensor)`` (sensors from 1);
        ``orientation_uT``, ``orientation_truth_uT``, ``deformation_mean_uT`` and
        ``ratio_percent`` (orientation over deformation). Empty without rigs."""
        rows = []
        for n, turned in self.orientation.items():
            truth, deformed = self.orientation_truth[n], self.deformation[n]
            for i in range(n):
                rows.append(
                    {
                        "segments": n,
                        "sensor": i + 1,
                        "orientation_uT": turned[i] * 1e6,
                        "orientation_truth_uT": truth[i] * 1e6,
                        "deformation_mean_uT": deformed[i] * 1e6,
                        "ratio_percent": 100 * turned[i] / deformed[i],
                    }
                )
        if not rows:
            return pd.DataFrame()
        return pd.DataFrame(rows).set_index(["segments", "sensor"])

    @property
    def headline(self) -> dict[str, Any] | None:
        """The results entry ``earth_field_measured`` of the largest rig checked: the mean
        over its sensors of the orientation and deformation changes (uT) beside the
        paper's (:data:`hallnb.paper.EARTH_FIELD`); ``None`` without rigs."""
        if not self.orientation:
            return None
        n = max(self.orientation)
        return {
            "orientation": {
                "ours": self.orientation[n].mean() * 1e6,
                "paper": paper.EARTH_FIELD.orientation_uT,
                "unit": "uT",
                "note": f"{n} segment(s), mean over sensors of the max change",
            },
            "deformation": {
                "ours": self.deformation[n].mean() * 1e6,
                "paper": paper.EARTH_FIELD.deformation_uT,
                "unit": "uT",
                "note": f"{n} segment(s), mean change over the training take",
            },
        }


def earth_field_check(
    train: Mapping[int, str | Path],
    rotate: Mapping[int, str | Path],
    *,
    window: int = EARTH_WINDOW,
) -> EarthFieldCheck:
    """The paper's Earth-field check (Sec. III-B) on simulated takes, per rig and sensor.

    Per sensor: the largest distance of the field (a moving mean over ``window`` samples)
    from its value at rest over the ``rotate`` take (orientation alone), and the mean
    distance over the training take from the same rest value (deformation;
    :func:`hallnb.rig._plot.earth_field_check`); beside them the largest change of the
    Earth's part alone from the rotate take's truth.

    Parameters
    ----------
    train : mapping of int to path
        Segments -> training take folder.
    rotate : mapping of int to path
        Segments -> ``rotate`` take folder of the same device (with its ``truth.npz``).
    window : int
        Samples averaged against the sensor noise (45: 0.5 s at 90 Hz).

    Returns
    -------
    EarthFieldCheck
        Per rig of ``rotate`` (T).
    """
    from hallnb.rig.sim import load_truth

    turned, truth, deformed = {}, {}, {}
    for n, rot in rotate.items():
        b_rot = read_capture(Path(rot) / "serial.log").B
        b_train = read_capture(Path(train[n]) / "serial.log").B
        turned[n], deformed[n] = _field_change(b_rot, b_train, window=window)
        e = load_truth(rot)["sensor_B_earth"]
        truth[n] = np.linalg.norm(e - e[0], axis=-1).max(0)
    return EarthFieldCheck(turned, truth, deformed)


def recording_results(
    recording: Recording | None, port: str, seconds: float
) -> dict[str, dict[str, Any]]:
    """The results entry ``recording``: what was read from the port and how.

    Parameters
    ----------
    recording : Recording, optional
        What :func:`hallnb.rig.board.recorder.record_take` returned; ``None``: no entry.
    port : str
        The port or URL recorded from.
    seconds : float
        The wall seconds asked for (s).

    Returns
    -------
    dict
        ``{"recording": {...}}`` (frames, delivered and board rates in Hz, the reader's
        counters, the recorder's stalls and end reason), or ``{}``.
    """
    if recording is None:
        return {}
    rc, s = recording.capture.counters, recording.summary
    return {
        "recording": {
            "port": port,
            "seconds": seconds,
            "frames": recording.capture.n_frames,
            "delivered_frames_per_s": recording.delivered_hz,
            "board_rate_hz": recording.frame_rate_hz,
            "dropped_lines": rc.dropped_lines,
            "bad_checksum": rc.bad_checksum,
            "malformed": rc.malformed,
            "seq_missing": rc.seq_missing,
            "diagnostics": rc.diagnostics,
            "stalls": s.stalls,
            "end_reason": s.end_reason,
        }
    }


def takes_results(summary: pd.DataFrame) -> dict[str, dict[str, int]]:
    """The results entry ``takes``: frames, lost frames and dropped lines per take.

    Parameters
    ----------
    summary : pandas.DataFrame
        :func:`takes_table` (possibly empty).

    Returns
    -------
    dict
        Take name -> ``{"frames", "seq_missing", "dropped_lines"}``.
    """
    return {
        name: {
            "frames": int(r["frames"]),
            "seq_missing": int(r["lost_frames"]),
            "dropped_lines": int(r["dropped_lines"]),
        }
        for name, r in (summary.iterrows() if len(summary) else [])
    }


def samples_text(results: Mapping[str, Any]) -> str:
    """One line per rig of :func:`sample_counts` in ``results``: ours against the paper's."""
    lines = []
    for key in ("one_segment", "three_segments"):
        if key in results:
            v = results[key]["samples"]
            lines.append(f"{key}: {v['ours']} samples (paper {v['paper']}): {v['note']}")
    return "\n".join(lines)
