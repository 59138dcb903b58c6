"""Notebook 02's steps: what each take's ``serial.log`` holds, a recording, the Earth's field.

Wiring only (ARCHITECTURE.md): the captures are read by
:func:`hallnb.rig.board.capture.read_capture` and a port is recorded by
:func:`hallnb.rig.board.recorder.record_take`; the notebook draws what these return.
Every function runs on the rigs of any data folder (:func:`hallnb.face.pipeline.open_data`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb import paper
from hallnb.data.folder import Rig
from hallnb.face.outputs import leaf, output_root
from hallnb.rig.board.capture import Capture, read_capture

#: Samples averaged against the sensor noise in the Earth-field check: 0.5 s at 90 Hz.
EARTH_WINDOW = 45
#: The test take whose rod is turned undeformed (Sec. III-A's check).
ROTATE_TAKE = "rotate"


def read_captures(rigs: list[Rig]) -> dict[str, dict[str, Capture]]:
    """Every take's ``serial.log``, read once.

    Parameters
    ----------
    rigs : list of Rig

    Returns
    -------
    dict
        Rig name -> take name -> :class:`hallnb.rig.board.capture.Capture`.
    """
    return {r.name: {t.name: read_capture(t.path / "serial.log") for t in r.takes} for r in rigs}


def takes_table(rigs: list[Rig], captures: dict[str, dict[str, Capture]]) -> pd.DataFrame:
    """What each take's ``serial.log`` holds (the table ``02_takes``).

    Parameters
    ----------
    rigs : list of Rig
    captures : dict
        :func:`read_captures`.

    Returns
    -------
    pandas.DataFrame
        One row per take: ``rig``, ``take``, ``role``, ``source`` (simulated or recorded),
        then :func:`hallnb.rig.board.recorder.capture_summary`.
    """
    from hallnb.rig.board.recorder import capture_summary

    return pd.DataFrame(
        [
            {
                "rig": rig.name,
                "take": take.name,
                "role": take.role,
                "source": "simulated" if take.simulated else "recorded",
                **capture_summary(captures[rig.name][take.name]),
            }
            for rig in rigs
            for take in rig.takes
        ]
    )


def record(
    port: str | None, seconds: float, out_dir: str | Path | None = None, take_name: str = "recorded"
) -> Any:
    """Record ``seconds`` from ``port`` into ``OUT/recordings/<take_name>`` (replaced if
    there), drawing the field live in JupyterLab; ``None`` records nothing.

    From the simulated board (``hallsim://``) its manipulator is saved beside the log,
    for a complete take folder.

    Parameters
    ----------
    port : str or None
        A serial port or pyserial URL (``/dev/ttyACM0``, ``hallsim://...``).
    seconds : float
        Wall seconds to record.
    out_dir : str or Path, optional
        The results root.
    take_name : str
        The recording's folder name.

    Returns
    -------
    hallnb.rig.board.recorder.Recording or None
    """
    from hallnb.progress import is_interactive
    from hallnb.rig.board.protocol_hallsim import parse_url
    from hallnb.rig.board.recorder import record_take
    from hallnb.rig.plot import LiveFieldPlot
    from hallnb.rig.sim import make_device

    if port is None:
        print("no port: nothing recorded (set port to your board, e.g. /dev/ttyACM0)")
        return None
    folder = output_root(out_dir) / "recordings" / take_name
    live = LiveFieldPlot(window_s=10.0) if is_interactive() else None
    hooks = {"on_event": live.on_event, "progress": live.on_progress} if live else {}
    rec = record_take(port, seconds, folder, if_exists="replace", **hooks)
    if port.startswith("hallsim://"):
        u = parse_url(port)
        make_device(u["segments"], u["device_seed"]).manipulator.save(folder / "manipulator.json")
    cap, s = rec.capture, rec.summary
    print(
        f"{folder}: {cap.n_frames} frames of {cap.n_sensors} sensor(s) in {s.elapsed_s:.1f} s "
        f"({s.end_reason}); delivered {rec.delivered_hz:.0f} frames/s, board rate "
        f"{rec.frame_rate_hz:.2f} Hz\n{cap.banner.format()}"
    )
    return rec


def sample_counts(rigs: list[Rig], captures: dict[str, dict[str, Capture]]) -> dict[str, Any]:
    """The sensor frames of each rig's training takes beside the paper's sample counts.

    The paper reports 28,450 aligned samples for one segment (5 min) and 150,054 for three
    (25 min; :data:`hallnb.paper.DATA`). The first rig of each kind gives the headline
    ``one_segment.samples`` / ``three_segments.samples``.

    Parameters
    ----------
    rigs : list of Rig
    captures : dict
        :func:`read_captures`.

    Returns
    -------
    dict
        ``one_segment`` / ``three_segments`` -> ``{"samples": {"ours", "paper", "unit",
        "source"}, "train_seconds"}`` for the rigs of that kind.
    """
    out: dict[str, Any] = {}
    for rig in rigs:
        n = rig.manipulator.n_segments
        key = {1: "one_segment", 3: "three_segments"}.get(n)
        if key is None or key in out:
            continue
        caps = [captures[rig.name][t.name] for t in rig.train]
        out[key] = {
            "samples": leaf(
                sum(c.n_frames for c in caps), paper.DATA[n].samples, "", rig.source(rig.train)
            ),
            "train_seconds": sum(float(np.ptp(c.t_board_s)) for c in caps if c.n_frames > 1),
        }
    return out


@dataclass(frozen=True)
class EarthFieldCheck:
    """The paper's Earth-field check (Sec. III-A) on the rigs with a ``rotate`` take.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per (rig, sensor): ``orientation_uT`` (the largest change of the field,
        averaged over :data:`EARTH_WINDOW` samples, from its value at rest while the
        undeformed rod is turned), ``deformation_mean_uT`` (the mean change over the
        rig's training takes from the same rest value) and ``ratio_percent``.
    headline : dict or None
        The results entry ``earth_field_measured`` of the rig with the most segments:
        the mean over its sensors beside the paper's (:data:`hallnb.paper.EARTH_FIELD`).
    missing : list of str
        The rigs without a ``rotate`` take.
    """

    table: pd.DataFrame
    headline: dict[str, Any] | None
    missing: list[str]

    @property
    def results(self) -> dict[str, Any]:
        """``earth_field_measured`` to record, or why it is not (``not_recorded``)."""
        if self.headline is not None:
            return {"earth_field_measured": self.headline}
        why = f"no test take named rotate (the undeformed rod turned) in {self.missing}"
        return {"not_recorded": {"earth_field_measured": why}}


def earth_field_check(
    rigs: list[Rig], captures: dict[str, dict[str, Capture]], window: int = EARTH_WINDOW
) -> EarthFieldCheck:
    """The Earth-field check of every rig whose test takes hold a ``rotate`` take.

    Per sensor: the largest distance of the field (a moving mean over ``window``
    samples) from its value at rest over the ``rotate`` take (orientation alone), and the
    mean distance over the training takes from the same rest value (deformation;
    :func:`hallnb.rig.plot.earth_field_check`).

    Parameters
    ----------
    rigs : list of Rig
    captures : dict
        :func:`read_captures`.
    window : int
        Samples averaged against the sensor noise (45: 0.5 s at 90 Hz).

    Returns
    -------
    EarthFieldCheck
    """
    from hallnb.rig.plot import earth_field_check as check

    rows, heads, missing = [], {}, []
    for rig in rigs:
        if ROTATE_TAKE not in {t.name for t in rig.test}:
            missing.append(rig.name)
            continue
        b_train = np.concatenate([captures[rig.name][t.name].B for t in rig.train])
        turned, deformed = check(captures[rig.name][ROTATE_TAKE].B, b_train, window=window)
        for i, (o, d) in enumerate(zip(turned, deformed)):
            rows.append(
                {
                    "rig": rig.name,
                    "sensor": i + 1,
                    "orientation_uT": o * 1e6,
                    "deformation_mean_uT": d * 1e6,
                    "ratio_percent": 100 * o / d,
                }
            )
        heads[rig.manipulator.n_segments] = (rig, turned, deformed)
    headline = None
    if heads:
        rig, turned, deformed = heads[max(heads)]
        src = rig.source(tuple(t for t in rig.takes if t.role == "train" or t.name == ROTATE_TAKE))
        headline = {
            "orientation": leaf(
                turned.mean() * 1e6,
                paper.EARTH_FIELD.orientation_uT,
                "uT",
                f"{src}; mean over sensors of the largest change",
            ),
            "deformation": leaf(
                deformed.mean() * 1e6,
                paper.EARTH_FIELD.deformation_uT,
                "uT",
                f"{src}; mean change over the training takes",
            ),
        }
    return EarthFieldCheck(pd.DataFrame(rows), headline, missing)
