"""Notebook 02 against the simulator's truth: the Earth's part of the field alone.

Evaluation code (ARCHITECTURE.md): the only readers of ``truth.npz``. A ``rotate`` take
turns the undeformed rod; its truth holds the Earth's part of each sensor's field
(``sensor_B_earth``), which the measured field mixes with noise and the magnet's field.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from hallnb import paper
from hallnb.data.folder import Rig
from hallnb.errors import InputError
from hallnb.evaluation.truth import truth_of


def earth_field_summary(B_rotate: Any, B_deform: Any, *, rest_samples: int = 45) -> pd.DataFrame:
    """Field change from orientation alone against the change from deformation (uT).

    The paper (Sec. III-A) saw about 37 uT from orientation alone and, "on average",
    about 1500 uT from deformation.

    Parameters
    ----------
    B_rotate : (n, S, 3)
        Field while the whole rod turns with no deformation (T), e.g. the simulator's
        ``sensor_B_earth`` of a ``rotate`` take (the Earth's part alone).
    B_deform : (m, S, 3)
        Measured field over a take with deformation (T), e.g. the training take.
    rest_samples : int
        The reference of each take is the mean of its first ``rest_samples`` samples
        (the straight rod at rest; 0.5 s at 90 Hz).

    Returns
    -------
    pandas.DataFrame
        One row per (what, sensor): ``max_uT`` and ``mean_uT`` of ``|B - B_rest|`` (uT).
        The ``orientation`` rows' ``max`` and the ``deformation`` rows' ``mean`` are the
        paper's two numbers.
    """
    rows = []
    for what, B in (("orientation", B_rotate), ("deformation", B_deform)):
        B = np.asarray(B, dtype=float)
        if B.ndim != 3 or B.shape[-1] != 3 or len(B) < 2:
            raise InputError(f"{what} field: expected shape (n, S, 3) with n >= 2, got {B.shape}")
        B = B[np.all(np.isfinite(B), axis=(1, 2))]
        d = np.linalg.norm(B - B[: max(1, int(rest_samples))].mean(axis=0), axis=-1) * 1e6
        for s in range(B.shape[1]):
            rows.append(
                {"what": what, "sensor": s + 1, "max_uT": d[:, s].max(), "mean_uT": d[:, s].mean()}
            )
    return pd.DataFrame(rows)


def earth_field_truth(rigs: list[Rig], captures: dict) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The Earth's part alone of every ``rotate`` take with a truth file, against the
    measured change over the rig's training takes (:func:`earth_field_summary`).

    Parameters
    ----------
    rigs : list of Rig
    captures : dict
        Rig name -> take name -> capture (:func:`hallnb.face.steps_02.read_captures`).

    Returns
    -------
    table : pandas.DataFrame
        ``rig``, then :func:`earth_field_summary`'s columns; empty where no ``rotate``
        take has a truth file (then one line says so).
    results : dict
        ``earth_field_truth`` of the rig with the most segments: ``orientation`` (the
        largest change of the Earth's part over its sensors) and ``deformation`` (the
        mean over sensors of the mean change), beside the paper's, and their ``ratio``;
        ``{}`` without a truth file.
    """
    parts, heads = [], {}
    for rig in rigs:
        rot = next((t for t in rig.test if t.name == "rotate"), None)
        truth = None if rot is None else truth_of(rot)
        if truth is None:
            continue
        b_train = np.concatenate([captures[rig.name][t.name].B for t in rig.train])
        df = earth_field_summary(truth["sensor_B_earth"], b_train)
        df.insert(0, "rig", rig.name)
        parts.append(df)
        heads[rig.manipulator.n_segments] = (rig, df.set_index(["what", "sensor"]))
    if not parts:
        print("no rotate take with a truth file: only the simulator knows the Earth's part")
        return pd.DataFrame(), {}
    rig, e = heads[max(heads)]
    o = float(e.loc["orientation", "max_uT"].max())
    d = float(e.loc["deformation", "mean_uT"].mean())
    src = (
        f"{rig.name}: simulated takes rotate (its truth) and {', '.join(t.name for t in rig.train)}"
    )
    return pd.concat(parts, ignore_index=True), {
        "earth_field_truth": {
            "orientation": {"ours": o, "paper": paper.EARTH_FIELD.orientation_uT, "unit": "uT"},
            "deformation": {"ours": d, "paper": paper.EARTH_FIELD.deformation_uT, "unit": "uT"},
            "ratio": o / d,
            "source": src,
        }
    }
