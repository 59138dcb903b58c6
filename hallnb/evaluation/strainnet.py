"""Notebook 04 against the simulator's truth: networks, labels and a truth-trained twin.

Evaluation code (ARCHITECTURE.md): the only readers of ``truth.npz``. On the takes of a
data folder that have a truth file:

- :func:`truth_on_samples` puts the true strains on the rows of a processed table,
  matching each row to the board sample it came from by its stamp (no clock map);
- :func:`truth_scores`: the networks and the labels themselves (the tracking) against the
  truth, and a second set of networks trained with the same rows, split and options on
  the true strains: the difference separates what the network costs from what the ground
  truth costs;
- :func:`summary_table`, :func:`rate_truth_table` and :func:`truth_results`: the tables
  and numbers notebook 04 shows and records.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from hallnb.data.folder import Rig
from hallnb.data.tables import tagged
from hallnb.errors import InputError
from hallnb.evaluation.truth import NO_TRUTH, axis_table, stacked, truth_at, truth_of
from hallnb.learn.metrics import error_rows, rate_check
from hallnb.rig.sim import Truth

#: The truth arrays that can stand for "the true strain" of a sensor sample
#: (docs/data.md): ``pcas`` is eq. (6) on each segment's true end-to-end pose, the target
#: of the PCAS model and what a perfect mocap ground truth would give (default); ``u`` is
#: the segment-mean strain (the tendon command).
TRUTH_TARGETS = {"pcas": "sensor_pcas", "u": "sensor_u"}


def truth_on_samples(t_board_s: np.ndarray, truth: Truth, target: str = "pcas") -> np.ndarray:
    """The true strains (rad/m) at the rows of board time ``t_board_s`` (n,): ``(n, N, 3)``,
    NaN for a row that matches no sample (:func:`hallnb.evaluation.truth.truth_at`);
    ``target`` is a key of :data:`TRUTH_TARGETS`."""
    if target not in TRUTH_TARGETS:
        raise InputError(f"target: expected one of {sorted(TRUTH_TARGETS)}, got {target!r}")
    t = np.asarray(t_board_s, dtype=float)
    if t.ndim != 1:
        raise InputError(f"t_board_s: expected shape (n,), got {t.shape}")
    return truth_at(truth, TRUTH_TARGETS[target], t)


@dataclass
class TruthScores:
    """:func:`truth_scores`' result.

    ``errors``: ``rig``, ``data``, ``network`` (``mocap-trained``, ``truth-trained``,
    ``none (tracking)``: the labels themselves), ``reference`` (``truth``, ``mocap``,
    and their ``(unflagged labels)`` rows), ``segment``, ``axis``, then
    :func:`hallnb.learn.metrics.error_rows`' columns (rad/m). ``q_truth``: ``(rig, data)``
    -> the true strains of a scored take's rows; ``nets``: rig -> the truth-trained
    networks.
    """

    errors: pd.DataFrame
    q_truth: dict[tuple[str, str], np.ndarray]
    nets: dict[str, Any]


def _truth_of(rig: Rig, name: str) -> Truth | None:
    take = next((t for t in rig.takes if t.name == name), None)
    return None if take is None else truth_of(take)


def _train_truth(rig: Rig, model: Any, target: str) -> tuple[Any, Any]:
    """The training rows' true strains, and networks trained on them (None without truth)."""
    from hallnb.learn.strainnet import StrainNet, StrainNetSet, train_strainnet

    parts, start = [], 0
    for name, n in model.takes:
        truth = _truth_of(rig, name)
        if truth is None:
            return None, None
        parts.append(truth_on_samples(model.t[start : start + n], truth, target))
        start += n
    q = np.concatenate(parts)
    if not np.all(np.isfinite(q)):
        raise InputError(f"{rig.name}: some training rows match no simulator sample")
    print(f"training {rig.name}'s networks on the true strains ({target}) of the same rows")
    if getattr(model.net, "earth", None) is not None:  # the same compensation as the rig's
        from hallnb.learn.earth import train_earth_chain

        net, _ = train_earth_chain(
            model.B, q, rig.manipulator, label_ok=model.label_ok, **model.options
        )
    else:
        net, _ = train_strainnet(model.B, q, train_rows=model.label_ok, **model.options)
    return q, net if not isinstance(net, StrainNet) else StrainNetSet([net])


def truth_scores(
    rigs: list[Rig],
    models: dict[str, Any],
    scored: dict[tuple[str, str], Any],
    *,
    target: str = "pcas",
) -> TruthScores:
    """The networks, the labels and truth-trained networks against the simulator's truth,
    on every scored take with a truth file; one line says so where none has one.

    Parameters
    ----------
    rigs : list of Rig
    models : dict
        Rig name -> :class:`hallnb.face.pipeline.RigModel`.
    scored : dict
        :func:`hallnb.face.steps_04.score`.
    target : {"pcas", "u"}
        The true strains (:data:`TRUTH_TARGETS`). The truth-trained twin gets the
        mocap-trained networks' options (``RigModel.options``).

    Returns
    -------
    TruthScores
    """
    q_truth: dict[tuple[str, str], np.ndarray] = {}
    nets, parts = {}, []
    for rig in rigs:
        m = models[rig.name]
        q_train, nets[rig.name] = _train_truth(rig, m, target)
        for (r, data), s in scored.items():
            if r != rig.name:
                continue
            if data == "test split":
                q = None if q_train is None else q_train[m.split.test]
            elif data in {t.name for t in rig.test}:
                truth = _truth_of(rig, data)
                q = None if truth is None else truth_on_samples(s.t, truth, target)
            else:  # the test takes pooled
                qs = [q_truth.get((r, t.name)) for t in rig.test if (r, t.name) in scored]
                q = None if any(x is None for x in qs) or not qs else np.concatenate(qs)
            if q is None:
                continue
            q_truth[r, data] = q
            rows = [("none (tracking)", {"truth": (q, s.q, s.flagged)}, True)]
            rows.append(("mocap-trained", {"truth": (q, s.q_hat, s.flagged)}, False))
            if nets[rig.name] is not None:
                q_t = nets[rig.name].predict(s.B)
                rows.append(("truth-trained", {"truth": (q, q_t, s.flagged)}, False))
                rows.append(("truth-trained", {"mocap": (s.q, q_t, s.flagged)}, True))
            for network, cases, unflagged in rows:
                df = error_rows(cases, unflagged=unflagged, per_segment=True)
                df = df.rename(columns={"case": "reference"})
                parts.append(tagged(df, rig=rig.name, data=data, network=network))
    if not parts:
        print(NO_TRUTH)
    return TruthScores(stacked(parts), q_truth, nets)


#: The rows of :func:`summary_table`: what, then the comparison (data, network, reference);
#: ``{headline}`` is the rig's headline take (:func:`hallnb.face.steps_04.headline`).
SUMMARY_ROWS = (
    ("paper's number: new experiment, vs mocap", "{headline}", "mocap-trained", "mocap"),
    ("same, vs simulator truth (the reference)", "{headline}", "mocap-trained", "truth"),
    ("truth-trained network vs truth (its own cost)", "{headline}", "truth-trained", "truth"),
    ("test split, mocap-trained, vs mocap", "test split", "mocap-trained", "mocap"),
)


def summary_table(
    rigs: list[Rig], labels: pd.DataFrame, truth: TruthScores, headlines: dict[str, str]
) -> pd.DataFrame:
    """Notebook 04's summary: the main comparisons of every rig in one table.

    Parameters
    ----------
    rigs : list of Rig
    labels : pandas.DataFrame
        :func:`hallnb.face.steps_04.score`'s errors (network mocap-trained, vs mocap).
    truth : TruthScores
    headlines : dict
        Rig name -> its headline ``data`` (:func:`hallnb.face.steps_04.headline`).

    Returns
    -------
    pandas.DataFrame
        One row per rig and :data:`SUMMARY_ROWS` entry there is: ``rig``, ``what``,
        ``mean <axis>``, ``max <axis>``, ``p99 <axis>`` (rad/m, pooled over segments)
        and ``label_flagged``.
    """
    both = pd.concat([labels.assign(network="mocap-trained"), truth.errors], ignore_index=True)
    both = both[both.segment == "all"]
    rows = []
    for rig in rigs:
        for what, data, network, reference in SUMMARY_ROWS:
            p = both[
                (both.rig == rig.name)
                & (both.data == data.format(headline=headlines[rig.name]))
                & (both.network == network)
                & (both.reference == reference)
            ].set_index("axis")
            if len(p):
                rows.append(
                    {
                        "rig": rig.name,
                        "what": what,
                        **{f"mean {a}": v for a, v in p.mean_abs.items()},
                        **{f"max {a}": v for a, v in p.max_abs.items()},
                        **{f"p99 {a}": v for a, v in p.p99_abs.items()},
                        "label_flagged": float(p.label_flagged.iloc[0]),
                    }
                )
    return pd.DataFrame(rows)


def rate_truth_table(rigs: list[Rig], scored: dict, truth: TruthScores) -> pd.DataFrame:
    """The strain-rate check (Fig. 7) of a ``rate`` take with a truth file, blocks found on
    the truth: network vs tracking, network vs truth, tracking vs truth and truth-trained
    vs truth (:func:`hallnb.learn.metrics.rate_check`).

    Parameters
    ----------
    rigs : list of Rig
    scored : dict
        :func:`hallnb.face.steps_04.score`.
    truth : TruthScores

    Returns
    -------
    pandas.DataFrame
        ``rig`` then :func:`hallnb.learn.metrics.rate_check`'s columns; empty without one.
    """
    parts = []
    for rig in rigs:
        s, q = scored.get((rig.name, "rate")), truth.q_truth.get((rig.name, "rate"))
        if s is None or q is None:
            continue
        comparisons = {
            "network vs tracking": (s.q_hat, s.q),
            "network vs truth": (s.q_hat, q),
            "tracking vs truth": (s.q, q),
        }
        if truth.nets.get(rig.name) is not None:
            comparisons["truth-trained vs truth"] = (truth.nets[rig.name].predict(s.B), q)
        parts.append(tagged(rate_check(s.t, q, comparisons), rig=rig.name))
    return stacked(parts)


def truth_results(truth: TruthScores, rate: pd.DataFrame) -> dict[str, Any]:
    """What notebook 04 records against the truth.

    Parameters
    ----------
    truth : TruthScores
    rate : pandas.DataFrame
        :func:`rate_truth_table`.

    Returns
    -------
    dict
        ``vs_truth`` -> rig -> data -> ``<network>_vs_<reference>`` (and per segment) ->
        mean and max per axis (rad/m); ``strain_rate`` -> comparison -> ``period_s``,
        ``mean_abs`` and ``peak_ratio``, slowest block first. ``{}`` without truth.
    """
    out: dict[str, Any] = {}
    if len(truth.errors):
        keys = ["rig", "data", "network", "reference", "segment"]
        for (rig, data, net, ref, seg), g in truth.errors.groupby(keys, sort=False):
            tag = f"{net.split()[0]}_vs_{ref.replace(' (unflagged labels)', '_unflagged')}"
            tag += "" if seg == "all" else f".segment_{seg}"
            out.setdefault(rig, {}).setdefault(data, {})[tag] = {
                "mean": g.mean_abs.tolist(),
                "max": g.max_abs.tolist(),
                "unit": "rad/m",
            }
    res: dict[str, Any] = {"vs_truth": out} if out else {}
    for name, g in rate.groupby("compared") if len(rate) else ():
        g = g.sort_values("period_s", ascending=False)
        res.setdefault("strain_rate", {})[name.replace(" ", "_")] = {
            "period_s": g.period_s.round(3).tolist(),
            "mean_abs": g.mean_abs.tolist(),
            "peak_ratio": g.peak_ratio.tolist(),
            "unit": "rad/m",
        }
    return res


def _quadratic(x: np.ndarray) -> np.ndarray:
    """1, x and every product of two columns of ``x`` (n, m)."""
    i, j = np.triu_indices(x.shape[1])
    return np.column_stack([np.ones(len(x)), x, x[:, i] * x[:, j]])


def _r2(y: np.ndarray, X: np.ndarray) -> float:
    ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
    w, *_ = np.linalg.lstsq(X[ok], y[ok], rcond=None)
    return float(1.0 - np.var(y[ok] - X[ok] @ w) / np.var(y[ok]))


def regression_shares(err: np.ndarray, q_true: np.ndarray) -> pd.DataFrame:
    """How much of each segment's strain error the true strains explain: R^2 of a
    quadratic regression on the strains of the segments below (``below``) and on the
    segment's own (``own``). A sensor turned by the segments below it sees the Earth's
    field turn with them (docs/strainnet.md): an error the strains below explain.

    Parameters
    ----------
    err : (n, N, 3) array
        Predicted minus true strains (rad/m).
    q_true : (n, N, 3) array
        The true strains (rad/m).

    Returns
    -------
    pandas.DataFrame
        One row per segment and axis: ``segment``, ``axis``, ``own``, ``below`` (NaN for
        segment 1).
    """
    from hallnb.kernels.rod import STRAIN_AXIS_LABELS

    n, N = err.shape[:2]
    own = [[_r2(err[:, i, k], _quadratic(q_true[:, i])) for k in range(3)] for i in range(N)]
    below = np.full((N, 3), np.nan)  # segment 1 has none below
    for i in range(1, N):
        x = _quadratic(q_true[:, :i].reshape(n, -1))
        below[i] = [_r2(err[:, i, k], x) for k in range(3)]
    return axis_table(N, STRAIN_AXIS_LABELS, own=own, below=below)


def earth_chain_truth(
    scored: dict, paper_nets: dict[str, Any], truth: TruthScores
) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """The rigs' networks with the Earth's field of the chain removed, and the paper's
    networks without, against the simulator's truth, per segment; and the share of each
    one's errors the strains explain (:func:`regression_shares`, on the test split of the
    training takes, where the segments move independently).

    Parameters
    ----------
    scored : dict
        :func:`hallnb.face.steps_04.score`.
    paper_nets : dict
        Rig name -> the paper's networks (:func:`hallnb.face.steps_04.earth_chain`).
    truth : TruthScores
        :func:`truth_scores`.

    Returns
    -------
    errors : pandas.DataFrame
        ``rig``, ``data``, ``networks`` (``chain``, ``paper``), ``segment``, ``axis``,
        then :func:`hallnb.learn.metrics.error_rows`' columns against the truth (rad/m).
    shares : pandas.DataFrame
        ``rig``, ``networks``, then :func:`regression_shares`' columns.
    results : dict
        ``earth_chain_vs_truth`` -> rig -> data -> networks -> segment -> mean error
        per axis, and ``regression_R2``; ``{}`` without a truth or a multi-segment rig.
    """
    parts, shares, res = [], [], {}
    for (rig, data), q in truth.q_truth.items():
        if rig not in paper_nets:
            continue
        sc = scored[rig, data]
        for name, q_hat in (("chain", sc.q_hat), ("paper", paper_nets[rig].predict(sc.B))):
            df = error_rows({"truth": (q, q_hat, sc.flagged)}, unflagged=False, per_segment=True)
            df = tagged(df.drop(columns="case"), rig=rig, data=data, networks=name)
            parts.append(df)
            item = res.setdefault(rig, {}).setdefault(data, {})
            item[name] = {
                f"segment_{seg}": g.mean_abs.tolist()
                for seg, g in df[df.segment != "all"].groupby("segment")
            }
            if data == "test split":
                sh = regression_shares(q_hat - q, q)
                shares.append(tagged(sh, rig=rig, networks=name))
                res[rig].setdefault("regression_R2", {})[name] = {
                    f"{r.segment}.{r.axis}": {"own": r.own, "below": r.below}
                    for r in sh.itertuples()
                }
    if not parts:
        return pd.DataFrame(), pd.DataFrame(), {}
    return stacked(parts), stacked(shares), {"earth_chain_vs_truth": res}
