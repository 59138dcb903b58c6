"""Where a strain network comes from: the id of its training data, the versions that
trained it, and the take and (simulated) device it was trained on."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hallnb import __version__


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


def versions() -> dict[str, str]:
    """The versions that train a network.

    Returns
    -------
    dict
        ``hallnb``, ``torch`` and ``numpy`` version strings.
    """
    return {"hallnb": __version__, "torch": torch.__version__, "numpy": np.__version__}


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
