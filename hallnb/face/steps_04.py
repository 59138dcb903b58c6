"""Notebook 04's steps: train each rig's strain networks and score them against the labels.

Wiring only (ARCHITECTURE.md): the networks are trained by
:func:`hallnb.face.pipeline.train_rig` on notebook 03's tables and scored with
:func:`hallnb.learn.metrics.error_rows`; the notebook draws what these return. Every
function runs on the rigs of any data folder; the scores against the simulator's truth
are :mod:`hallnb.evaluation.strainnet`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hallnb import paper
from hallnb.data.folder import Rig
from hallnb.data.tables import tagged
from hallnb.face import pipeline
from hallnb.face.outputs import leaf
from hallnb.learn.metrics import UNFLAGGED, compare_with_paper, error_rows, rate_check

#: The paper's name of each manipulator (the keys of :data:`hallnb.paper.STRAIN_ERRORS`).
CASES = {1: "one segment", 3: "three segments"}
#: The results key of each manipulator's headline.
RESULT_KEYS = {1: "one_segment", 3: "three_segments"}
#: The paper's "new experiment" of each manipulator, where a rig has a test take of that
#: name: one segment, twist both ways then circumferential bending (Fig. 6); three
#: segments, C and S bending about y (Fig. 8; or a take named by its results key,
#: ``c_s_bending_y``, :data:`hallnb.shape.reconstruct.MODE_LABELS`). Otherwise its test
#: takes pooled.
HEADLINE_TAKES = {1: ("twist-circle",), 3: ("cs-y", "c_s_bending_y")}
#: The ``data`` of a rig's test takes pooled.
ALL_TEST = "all test takes"


def train(
    rigs: list[Rig],
    out_dir: str | Path | None = None,
    *,
    seed: int = 0,
    quick: bool = True,
    epochs: int | None = None,
    time_limit_s: float | None = None,
) -> dict[str, pipeline.RigModel]:
    """One network per sensor for every rig (:func:`hallnb.face.pipeline.train_rig` on
    notebook 03's tables, made where missing); prints what each training did.

    Parameters
    ----------
    rigs : list of Rig
    out_dir : str or Path, optional
        The results root.
    seed : int
        Initial weights.
    quick : bool
        The quick training budget (:func:`hallnb.face.pipeline.training_budget`).
    epochs : int, optional
        Most epochs per network; None: the budget.
    time_limit_s : float, optional
        Safety net per network (s); None: :data:`hallnb.face.pipeline.TRAIN_TIME_LIMIT_S`.

    Returns
    -------
    dict
        Rig name -> :class:`hallnb.face.pipeline.RigModel`.
    """
    models = {}
    for rig in rigs:
        models[rig.name] = pipeline.train_rig(
            rig,
            pipeline.rig_tables(rig, out_dir),
            out_dir,
            seed=seed,
            quick=quick,
            epochs=epochs,
            time_limit=time_limit_s or pipeline.TRAIN_TIME_LIMIT_S,
        )
        print(models[rig.name].text())
    return models


@dataclass(frozen=True)
class Scored:
    """The valid rows of one take (or of the training takes' test split) with the
    networks' predictions.

    ``t`` (n,) board time (s); ``B`` (n, S, 3) field (T); ``q`` (n, N, 3) the labels of
    notebook 03 (rad/m); ``q_hat`` (n, N, 3) the networks' strains; ``flagged`` (n,) the
    rows whose label is flagged; ``q_sd`` (n, N, 3) the labels' standard deviations.
    """

    rig: str
    take: str
    t: np.ndarray
    B: np.ndarray
    q: np.ndarray
    q_hat: np.ndarray
    flagged: np.ndarray
    q_sd: np.ndarray


def _pooled(parts: list[Scored], rig: str) -> Scored:
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts])

    return Scored(rig, ALL_TEST, *(cat(k) for k in ("t", "B", "q", "q_hat", "flagged", "q_sd")))


def score(
    models: dict[str, pipeline.RigModel], out_dir: str | Path | None = None
) -> tuple[dict[tuple[str, str], Scored], pd.DataFrame]:
    """Every rig's networks on its test split and on each of its test takes with ground
    truth, against notebook 03's labels.

    Parameters
    ----------
    models : dict
        :func:`train`.
    out_dir : str or Path, optional
        The results root (notebook 03's tables).

    Returns
    -------
    scored : dict
        ``(rig, data)`` -> :class:`Scored`; ``data`` is ``"test split"`` (the last 15 % of
        the training takes), each test take's name, and :data:`ALL_TEST` (the test takes
        pooled) where a rig has several.
    errors : pandas.DataFrame
        ``rig``, ``data``, ``reference`` (``mocap``: the labels; ``mocap (unflagged
        labels)``: without the flagged ones), ``segment`` (``all``: pooled as the paper
        does, then each segment), ``axis``, then :func:`hallnb.learn.metrics.error_rows`'
        columns (rad/m).
    """
    from hallnb.data.tables import table_arrays

    scored: dict[tuple[str, str], Scored] = {}
    for name, m in models.items():
        te = m.split.test
        sd = np.full_like(m.q[te], np.nan)
        scored[name, "test split"] = Scored(
            name, "test split", m.t[te], m.B[te], m.q[te], m.net.predict(m.B[te]),
            m.label_flagged[te], sd,
        )  # fmt: skip
        tables = pipeline.rig_tables(m.rig, out_dir)
        tests = []
        for take in m.rig.test:
            if take.name not in tables:
                continue
            d = table_arrays(tables[take.name])
            s = Scored(name, take.name, d.t, d.B, d.q, m.net.predict(d.B), d.label_flagged, d.q_sd)
            scored[name, take.name] = s
            tests.append(s)
        if len(tests) > 1:
            scored[name, ALL_TEST] = _pooled(tests, name)
    parts = [
        tagged(error_rows({"mocap": (s.q, s.q_hat, s.flagged)}, per_segment=True), rig=r, data=d)
        for (r, d), s in scored.items()
    ]
    return scored, pd.concat(parts, ignore_index=True).rename(columns={"case": "reference"})


def headline_take(rig: Rig, have: set[str]) -> str:
    """Which of a rig's scored ``data`` gives the paper's number (:data:`HEADLINE_TAKES`,
    else its test takes pooled, else its test split).

    Parameters
    ----------
    rig : Rig
    have : set of str
        The rig's ``data`` of :func:`score`.

    Returns
    -------
    str
    """
    order = [*HEADLINE_TAKES.get(rig.manipulator.n_segments, ()), ALL_TEST, *sorted(have)]
    return next((d for d in order if d in have and d != "test split"), "test split")


def headline(rig: Rig, errors: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    """The paper's number of a rig: its "new experiment" against the labels, pooled over
    segments (:data:`HEADLINE_TAKES`, else its test takes pooled).

    Parameters
    ----------
    rig : Rig
    errors : pandas.DataFrame
        :func:`score`'s.

    Returns
    -------
    data : str
        Which take (or :data:`ALL_TEST`).
    rows : pandas.DataFrame
        Index ``axis``; :func:`hallnb.learn.metrics.error_rows`' columns (rad/m).
    """
    data = headline_take(rig, set(errors.loc[errors.rig == rig.name, "data"]))
    sel = errors[
        (errors.rig == rig.name)
        & (errors.data == data)
        & (errors.reference == "mocap")
        & (errors.segment == "all")
    ]
    return data, sel.set_index("axis")


#: The statistics :func:`error_numbers` records: the columns ``<name>_abs`` and ``rmse``.
_NUMBERS = ("max", "mean", "median", "p95", "p99", "rmse")


def error_numbers(rows: pd.DataFrame) -> dict[str, Any]:
    """The recorded numbers of one comparison: three rows (torsion, bending y, bending z).

    Parameters
    ----------
    rows : pandas.DataFrame
        Of :func:`hallnb.learn.metrics.error_rows`.

    Returns
    -------
    dict
        ``max``, ``mean``, ``median``, ``p95``, ``p99``, ``rmse`` (lists of 3, rad/m),
        ``unit``, and ``label_flagged`` where the flags are known.
    """
    out = {k: rows[f"{k}_abs" if k != "rmse" else k].tolist() for k in _NUMBERS}
    out["unit"] = "rad/m"
    flagged = float(rows.label_flagged.iloc[0])
    if np.isfinite(flagged):
        out["label_flagged"] = flagged
    return out


def results(
    rigs: list[Rig], models: dict[str, pipeline.RigModel], scored: dict, errors: pd.DataFrame
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The headline beside the paper's and what notebook 04 records of any data folder.

    The first rig of each kind (one segment, three segments) gives the paper's headline
    (:func:`headline`), with where it came from.

    Parameters
    ----------
    rigs : list of Rig
    models : dict
        :func:`train`.
    scored, errors
        :func:`score`.

    Returns
    -------
    vs_paper : pandas.DataFrame
        Index ``(rig, axis)``: :func:`hallnb.learn.metrics.compare_with_paper` of each
        headline (rad/m).
    results : dict
        ``one_segment`` / ``three_segments``: ``strain_error_max`` and
        ``strain_error_mean`` beside the paper's with their ``source``, and the per-segment
        means; ``rigs`` -> rig -> its rows and per ``data`` and reference the
        :func:`error_numbers`, each segment's under ``segment_<i>``, and the share of each
        take's fields outside the training range.
    """
    tables, out = {}, {"rigs": {}}
    for rig in rigs:
        m = models[rig.name]
        sel = errors[errors.rig == rig.name]
        entry: dict[str, Any] = {
            "source": rig.source(),
            "samples_train": len(m.B),
            "training_rows": m.training_rows,
            "model_path": str(m.path),
            "out_of_range_fraction": {
                d: float(m.net.out_of_range(s.B).any(axis=-1).mean())
                for (r, d), s in scored.items()
                if r == rig.name
            },
        }
        for (data, ref, seg), g in sel.groupby(["data", "reference", "segment"], sort=False):
            tag = ref.replace(UNFLAGGED, "_unflagged") + ("" if seg == "all" else f".segment_{seg}")
            entry.setdefault(data, {})[tag] = error_numbers(g)
        out["rigs"][rig.name] = entry
        n = rig.manipulator.n_segments
        if n not in CASES or RESULT_KEYS[n] in out:
            continue
        data, head = headline(rig, errors)
        tables[rig.name] = compare_with_paper(head, CASES[n])
        src = rig.source(tuple(t for t in rig.test if data in (t.name, ALL_TEST)))
        p = paper.STRAIN_ERRORS[CASES[n]]
        per_seg = sel[(sel.data == data) & (sel.reference == "mocap") & (sel.segment != "all")]
        out[RESULT_KEYS[n]] = {
            "strain_error_max": leaf(head.max_abs.tolist(), list(p.max_abs), "rad/m", src),
            "strain_error_mean": leaf(head.mean_abs.tolist(), list(p.mean_abs), "rad/m", src),
            "strain_error_mean_per_segment": {
                f"segment_{s}": g.mean_abs.tolist() for s, g in per_seg.groupby("segment")
            },
            "new_experiment": data,
        }  # fmt: skip
    vs_paper = pd.concat(tables, names=["rig"]) if tables else pd.DataFrame()
    return vs_paper, out


def rate_table(rigs: list[Rig], scored: dict) -> pd.DataFrame:
    """The strain-rate check (Fig. 7) of every rig with a test take named ``rate``: the
    error of the network against the labels per speed of its motion blocks
    (:func:`hallnb.learn.metrics.rate_check`; blocks found on the labels' bending y of
    segment 1).

    Parameters
    ----------
    rigs : list of Rig
    scored : dict
        :func:`score`.

    Returns
    -------
    pandas.DataFrame
        ``rig`` then :func:`hallnb.learn.metrics.rate_check`'s columns; empty without a
        ``rate`` take.
    """
    parts = []
    for rig in rigs:
        if (s := scored.get((rig.name, "rate"))) is not None:
            df = rate_check(s.t, s.q, {"network vs tracking": (s.q_hat, s.q)})
            parts.append(tagged(df, rig=rig.name))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def earth_chain(
    rigs: list[Rig],
    models: dict[str, pipeline.RigModel],
    scored: dict[tuple[str, str], Scored],
    out_dir: str | Path | None = None,
) -> tuple[pd.DataFrame, dict[str, Any], dict[str, Any]]:
    """The Earth's field along the chain: every multi-segment rig's networks (which remove
    what the segments below turn, :func:`hallnb.learn.earth.train_earth_chain`) beside
    the paper's networks trained on the same rows with the same options, per segment.

    Parameters
    ----------
    rigs : list of Rig
    models : dict
        :func:`train`.
    scored : dict
        :func:`score`.
    out_dir : str or Path, optional
        The results root (notebook 03's tables).

    Returns
    -------
    errors : pandas.DataFrame
        ``rig``, ``data``, ``networks`` (``chain``: the pipeline's; ``paper``: without the
        compensation), ``segment``, ``axis``, then :func:`hallnb.learn.metrics.error_rows`'
        columns against the labels (rad/m); empty without a multi-segment rig.
    paper_nets : dict
        Rig name -> the paper's networks (for the truth section).
    results : dict
        ``earth_chain`` -> rig -> the fitted ``E`` (uT, base frame) and per ``data`` and
        networks the mean error per segment (rad/m).
    """
    parts, paper_nets, res = [], {}, {}
    for rig in rigs:
        m = models[rig.name]
        if rig.manipulator.n_segments < 2 or getattr(m.net, "earth", None) is None:
            continue
        opts = {k: v for k, v in m.options.items() if k not in ("seed", "epochs", "time_limit")}
        print(f"{rig.name}: the paper's networks, without the compensation, for comparison")
        paper_nets[rig.name] = pipeline.train_rig(
            rig, pipeline.rig_tables(rig, out_dir), out_dir, seed=m.options["seed"],
            epochs=m.options["epochs"], time_limit=m.options["time_limit"], earth=False,
            save=False, **opts,
        ).net  # fmt: skip
        entry: dict[str, Any] = {"E_uT": (1e6 * np.asarray(m.net.earth)).tolist()}
        for (r, data), sc in scored.items():
            if r != rig.name:
                continue
            for name, q_hat in (("chain", sc.q_hat), ("paper", paper_nets[rig.name].predict(sc.B))):
                df = error_rows({"mocap": (sc.q, q_hat, sc.flagged)}, unflagged=False,
                                per_segment=True).drop(columns="case")  # fmt: skip
                df = tagged(df, rig=rig.name, data=data, networks=name)
                parts.append(df)
                entry.setdefault(data, {})[name] = {
                    f"segment_{seg}": g.mean_abs.tolist()
                    for seg, g in df[df.segment != "all"].groupby("segment")
                }
        res[rig.name] = entry
    errors = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    out: dict[str, Any] = {"earth_chain": res} if res else {}
    first = next((r for r in rigs if r.name in res and r.manipulator.n_segments == 3), None)
    if first is not None:  # the paper's networks on the headline, for the report
        data = headline_take(first, {d for r, d in scored if r == first.name})
        sel = errors[(errors.rig == first.name) & (errors.data == data)]
        pooled = sel[(sel.networks == "paper") & (sel.segment == "all")]
        p = paper.STRAIN_ERRORS["three segments"]
        src = first.source(tuple(t for t in first.test if data in (t.name, ALL_TEST)))
        out["three_segments_paper_networks"] = {
            "strain_error_mean": leaf(pooled.mean_abs.tolist(), list(p.mean_abs), "rad/m", src),
            "strain_error_mean_per_segment": res[first.name][data]["paper"],
        }  # fmt: skip
    return errors, paper_nets, out
