"""Notebook 04's steps: train the strain networks, score them, save the figures and tables.

Each function is one step of ``notebooks/04_strain_network.ipynb`` (Sec. III-A of the
paper; docs/strainnet.md): it wires the stages (:mod:`hallnb.face.pipeline` for the simulated
manipulators, :mod:`hallnb.face.rigdata` for a user's rigs), the scores of
:mod:`hallnb.evaluation.strainnet` and the figures of :mod:`hallnb.learn._plot`, and writes
what the notebook writes (:func:`hallnb.face.outputs.save_table`, ``save_figure``) under the
same names. The notebook records the results and shows the tables.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from hallnb.errors import InputError
from hallnb.evaluation.strainnet import (
    CASES,
    HEADLINE_PROGRAMS,
    RESULT_KEYS,
    DeviceRun,
    earth_field_table,
    error_numbers,
    evaluate_device,
    evaluate_rate_take,
    evaluate_rig_model,
    headline_comparison,
    pooled_take_errors,
    rig_headline,
    summary_table,
)
from hallnb.face import pipeline, rigdata
from hallnb.face.outputs import output_root, save_figure, save_table

__all__ = [
    "Settings",
    "ensure_takes",
    "rig_strain_networks",
    "save_earth_field",
    "save_error_tables",
    "save_paper_comparisons",
    "save_strain_rate",
    "save_summary",
    "save_timeseries",
    "save_training_curves",
    "settings",
    "settings_text",
    "train_devices",
    "training_text",
]


@dataclass(frozen=True)
class Settings:
    """The notebook's parameters, resolved.

    Attributes
    ----------
    segments : tuple of int
        The simulated manipulators (1 and/or 3).
    epochs : dict
        Segments (1 and 3) -> most Levenberg-Marquardt epochs per network.
    time_limit_s : float
        Safety net per network (s).
    programs : dict
        Segments (1 and 3) -> the test programs.
    quick, seed, truth_target
        As the notebook's parameters.
    """

    segments: tuple[int, ...]
    epochs: dict[int, int]
    time_limit_s: float
    programs: dict[int, list[str]]
    quick: bool
    seed: int
    truth_target: str

    def rig_epochs(self, segments: int) -> int:
        """The epochs for a rig of ``segments`` segments (one segment's for another number).

        Parameters
        ----------
        segments : int

        Returns
        -------
        int
        """
        return self.epochs[segments] if segments in (1, 3) else self.epochs[1]

    def results(self) -> dict[str, Any]:
        """The ``settings`` entry of the recorded results.

        Returns
        -------
        dict
            ``quick``, ``seed``, ``epochs`` and ``test_programs`` (keyed by the segments
            run, as strings), ``time_limit_s`` (s), ``truth_target``.
        """
        return {
            "quick": self.quick,
            "seed": self.seed,
            "epochs": {str(n): self.epochs[n] for n in self.segments},
            "time_limit_s": self.time_limit_s,
            "truth_target": self.truth_target,
            "test_programs": {str(n): self.programs[n] for n in self.segments},
        }


def settings(
    *,
    seed: int = 0,
    quick: bool = True,
    segments: Any = (1, 3),
    epochs: int | None = None,
    time_limit_s: float | None = None,
    test_programs: list[str] | None = None,
    truth_target: str = "pcas",
) -> Settings:
    """The notebook's parameters resolved against the pipeline's defaults.

    Parameters
    ----------
    seed : int
        Root of every random generator.
    quick : bool
        Small sizes.
    segments : int or sequence of int
        The manipulators, 1 and/or 3.
    epochs : int, optional
        Most epochs per network; None: :func:`hallnb.face.pipeline.training_budget`.
    time_limit_s : float, optional
        Safety net per network (s); None: :data:`hallnb.face.pipeline.TRAIN_TIME_LIMIT_S`.
    test_programs : list of str, optional
        The three-segment test programs; None: ``cs-y`` quick, the five of Table III full.
    truth_target : {"pcas", "u"}
        The true strain (:data:`hallnb.evaluation.strainnet.TRUTH_TARGETS`).

    Returns
    -------
    Settings
    """
    segs = [int(segments)] if isinstance(segments, (int, float)) else [int(s) for s in segments]
    budget = {n: pipeline.training_budget(n, quick) for n in (1, 3)}
    return Settings(
        segments=tuple(segs),
        epochs={n: int(epochs or budget[n]["epochs"]) for n in (1, 3)},
        time_limit_s=float(time_limit_s or pipeline.TRAIN_TIME_LIMIT_S),
        programs={
            1: list(pipeline.TEST_PROGRAMS[1]),
            3: list(test_programs or (["cs-y"] if quick else pipeline.TEST_PROGRAMS[3])),
        },
        quick=quick,
        seed=seed,
        truth_target=truth_target,
    )


def settings_text(s: Settings) -> str:
    """Two lines: the manipulators and the training budget, then the sizes and programs.

    Parameters
    ----------
    s : Settings

    Returns
    -------
    str
    """
    return (
        f"segments {list(s.segments)}; LM, at most {[s.epochs[n] for n in s.segments]} epochs"
        f" per network (validation early stopping; safety time limit {s.time_limit_s:g} s)\n"
        f"{ {n: pipeline.sizes(n, s.quick) for n in s.segments} }"
        f" { {n: s.programs[n] for n in s.segments} }"
    )


def ensure_takes(
    s: Settings, *, data_dir: str | Path | None = None, out_dir: str | Path | None = None
) -> None:
    """The training and test takes of every manipulator and their processed tables, made
    where missing (:func:`hallnb.face.pipeline.ensure_sim_rig`).

    Parameters
    ----------
    s : Settings
    data_dir, out_dir : str or Path, optional
        The data root (:func:`hallnb.face.pipeline.data_root`).
    """
    for n in s.segments:
        pipeline.ensure_sim_rig(
            n, s.programs[n], seed=s.seed, quick=s.quick, data_dir=data_dir, out_dir=out_dir
        )


def training_text(run: DeviceRun, time_limit_s: float) -> str:
    """What the training of one manipulator did: rows, split, and each network's epochs.

    Parameters
    ----------
    run : hallnb.evaluation.strainnet.DeviceRun
    time_limit_s : float
        The safety time limit (s): a network it stopped gets a warning.

    Returns
    -------
    str
        One line per manipulator, one on the rows left out, one per network.
    """
    lines = [
        f"{CASES[run.segments]}: {len(run.train.t)} valid training rows of {run.train.name};"
        f" split {run.split.sizes()}; networks at {run.model_path}"
    ]
    flags = "" if run.train.label_flagged is not None else " (the table flags no labels)"
    lines.append(f"  {pipeline.training_rows_text(run.training_rows)}{flags}")
    for i, net in enumerate(run.net.nets):
        h = net.history
        lines.append(
            f"  segment {i + 1}: {h.epochs} epochs in {h.seconds:.1f} s, best validation MSE"
            f" {h.best_val_mse:.2e} (epoch {h.best_epoch}), stop: {h.stop_reason}"
        )
        if h.stop_reason == "time":
            lines.append(
                f"  WARNING: the {time_limit_s:g} s safety time limit stopped this network"
                " before its epochs or early stopping did: its numbers depend on this"
                " machine's speed"
            )
    return "\n".join(lines)


def train_devices(
    s: Settings, *, data_dir: str | Path | None = None, out_dir: str | Path | None = None
) -> dict[int, DeviceRun]:
    """Train every manipulator's networks (:func:`hallnb.face.pipeline.prepare_rig_model`)
    and print :func:`training_text` of each.

    Parameters
    ----------
    s : Settings
    data_dir, out_dir : str or Path, optional
        The data root.

    Returns
    -------
    dict
        Segments -> :class:`hallnb.evaluation.strainnet.DeviceRun`.
    """
    runs = {}
    for n in s.segments:
        runs[n] = pipeline.prepare_rig_model(
            n,
            seed=s.seed,
            quick=s.quick,
            data_dir=data_dir,
            out_dir=out_dir,
            test_programs=s.programs[n],
            target=s.truth_target,
            epochs=s.epochs[n],
            time_limit=s.time_limit_s,
        )
        print(training_text(runs[n], s.time_limit_s))
    return runs


def save_training_curves(runs: dict[int, DeviceRun], out_dir: str | Path | None = None) -> Any:
    """``figures/04_training_curve_<N>seg.png``: the training curve of each network.

    Parameters
    ----------
    runs : dict
        :func:`train_devices`.
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    matplotlib.figure.Figure
        The last manipulator's figure.
    """
    from hallnb.learn._plot import plot_training_curve

    fig = None
    for n, r in runs.items():
        labels = [f"segment {i + 1}" for i in range(n)]
        fig = plot_training_curve([net.history for net in r.net.nets], labels=labels)
        fig.suptitle(f"{CASES[n]}: training curve (mocap ground truth)")
        save_figure(fig, f"04_training_curve_{n}seg", out_dir)
    return fig


def save_error_tables(
    runs: dict[int, DeviceRun], out_dir: str | Path | None = None
) -> dict[int, pd.DataFrame]:
    """``tables/04_strain_errors_<N>seg``: :func:`hallnb.evaluation.strainnet.evaluate_device`
    of each manipulator.

    Parameters
    ----------
    runs : dict
        :func:`train_devices`.
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    dict
        Segments -> the error table (rad/m).
    """
    errors = {n: evaluate_device(r) for n, r in runs.items()}
    for n, df in errors.items():
        save_table(df, f"04_strain_errors_{n}seg", out_dir)
    return errors


def save_paper_comparisons(
    errors: dict[int, pd.DataFrame], out_dir: str | Path | None = None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``tables/04_vs_paper_<N>seg``: each manipulator's headline beside the paper's
    (:func:`hallnb.evaluation.strainnet.headline_comparison`).

    Parameters
    ----------
    errors : dict
        :func:`save_error_tables`.
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    vs_paper : pandas.DataFrame
        The saved tables, one above the other, indexed by (case, axis) (rad/m).
    head : pandas.DataFrame
        The headline comparisons with their robust figures and ``label_flagged``, likewise.
    """
    tables, heads = {}, {}
    for n, df in errors.items():
        table, head = headline_comparison(df, n)
        save_table(table, f"04_vs_paper_{n}seg", out_dir)
        case = f"{CASES[n]}, new experiment {HEADLINE_PROGRAMS[n]}"
        tables[case], heads[case] = table, head.drop(columns="n")
    return pd.concat(tables, names=["case"]), pd.concat(heads, names=["case"])


def save_timeseries(runs: dict[int, DeviceRun], out_dir: str | Path | None = None) -> list[Any]:
    """The strain time series of every new experiment (Fig. 6 and Fig. 8 style) and the
    error histogram of the headline program.

    Writes ``figures/04_timeseries_<N>seg_<program>.png`` (tracking against network),
    ``..._truth.png`` (the simulator's truth against the network, simulated takes) and
    ``figures/04_error_histogram_<N>seg.png`` (:data:`hallnb.evaluation.strainnet.
    HEADLINE_PROGRAMS`).

    Parameters
    ----------
    runs : dict
        :func:`train_devices`.
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    list of matplotlib.figure.Figure
        The tracking time series and the histograms, in the order written.
    """
    from hallnb.learn._plot import plot_error_histogram, plot_strain_timeseries

    shown = []
    for n, r in runs.items():
        for prog, d in r.tests.items():
            q_hat = r.net.predict(d.B)
            t0 = d.t - d.t[0]
            fig = plot_strain_timeseries(
                t0, d.q, q_hat, title=f"{CASES[n]}, {prog}: tracking vs network"
            )
            save_figure(fig, f"04_timeseries_{n}seg_{prog}", out_dir)
            shown.append(fig)
            if d.q_truth is not None:
                fig = plot_strain_timeseries(
                    t0,
                    d.q_truth,
                    q_hat,
                    labels=("simulator truth", "network"),
                    title=f"{CASES[n]}, {prog}: truth vs network",
                )
                save_figure(fig, f"04_timeseries_{n}seg_{prog}_truth", out_dir)
            if prog == HEADLINE_PROGRAMS[n]:
                fig = plot_error_histogram(d.q, q_hat)
                fig.suptitle(f"{CASES[n]}, {prog}: network minus tracking")
                save_figure(fig, f"04_error_histogram_{n}seg", out_dir)
                shown.append(fig)
    return shown


def save_strain_rate(
    runs: dict[int, DeviceRun],
    s: Settings,
    *,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
) -> tuple[pd.DataFrame, Any]:
    """The strain-rate check (Fig. 7) on the ``rate`` take, made where missing.

    The one-segment manipulator's networks (the first one run without it) on the ``rate``
    program (:func:`hallnb.evaluation.strainnet.evaluate_rate_take`); writes
    ``tables/04_strain_rate`` and ``figures/04_strain_rate.png``.

    Parameters
    ----------
    runs : dict
        :func:`train_devices`.
    s : Settings
    data_dir, out_dir : str or Path, optional
        The data root and the results root.

    Returns
    -------
    table : pandas.DataFrame
        :func:`hallnb.evaluation.strainnet.rate_check` (rad/m, s).
    figure : matplotlib.figure.Figure
    """
    from hallnb.learn._plot import plot_rate_check

    n = 1 if 1 in runs else s.segments[0]
    take = pipeline.ensure_sim_take(
        n,
        "rate",
        seed=pipeline.take_seed(s.seed, "rate"),
        data_dir=data_dir,
        out_dir=out_dir,
        progress=False,
    )
    table = pipeline.ensure_processed(take, data_dir=data_dir, out_dir=out_dir)
    rate_table = evaluate_rate_take(runs[n], take, table, s.truth_target)
    save_table(rate_table, "04_strain_rate", out_dir)
    fig = plot_rate_check(rate_table, title=f"{CASES[n]}, rate take")
    save_figure(fig, "04_strain_rate", out_dir)
    return rate_table, fig


def save_earth_field(
    runs: dict[int, DeviceRun],
    s: Settings,
    *,
    data_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
) -> pd.DataFrame:
    """``tables/04_earth_field``: the Earth's field against deformation (Sec. III-A).

    Each manipulator's ``rotate`` take (made where missing) against its training take
    (:func:`hallnb.evaluation.strainnet.earth_field_table`).

    Parameters
    ----------
    runs : dict
        :func:`train_devices`.
    s : Settings
    data_dir, out_dir : str or Path, optional
        The data root and the results root.

    Returns
    -------
    pandas.DataFrame
        ``segments``, ``what``, ``sensor``, ``max_uT``, ``mean_uT``, ``ptp_max_uT`` (uT).
    """
    rotate = {
        n: pipeline.ensure_sim_take(
            n,
            "rotate",
            seed=pipeline.take_seed(s.seed, "rotate"),
            data_dir=data_dir,
            out_dir=out_dir,
            progress=False,
        )
        for n in runs
    }
    earth = earth_field_table(rotate, {n: r.train.B for n, r in runs.items()})
    save_table(earth, "04_earth_field", out_dir)
    return earth


def save_summary(
    errors: dict[int, pd.DataFrame],
    runs: dict[int, DeviceRun],
    out_dir: str | Path | None = None,
) -> pd.DataFrame:
    """``tables/04_summary``: :func:`hallnb.evaluation.strainnet.summary_table`.

    Parameters
    ----------
    errors : dict
        :func:`save_error_tables`.
    runs : dict
        :func:`train_devices`.
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    pandas.DataFrame
    """
    summary = summary_table(errors, runs)
    save_table(summary, "04_summary", out_dir)
    return summary


# --------------------------------------------------------------------- your rigs


def _rig_result(n_seg: int, model: Any, err: pd.DataFrame, ood: dict) -> dict:
    return {
        "segments": n_seg,
        "samples_train": len(model.B),
        "training_rows": model.training_rows,
        "model_path": str(model.path),
        "test_out_of_range_fraction": ood,
        "strain_errors": {d: error_numbers(g) for d, g in err.groupby("data", sort=False)},
    }


def rig_strain_networks(
    data_dir: str | Path, s: Settings, *, out_dir: str | Path | None = None
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Notebook 04 on a user's rigs: train each rig's networks and score them.

    Per rig (:func:`hallnb.face.rigdata.find_rigs`, refused with every problem of
    :func:`hallnb.face.rigdata.check_rigs`): its processed tables
    (:func:`hallnb.face.rigdata.rig_tables`, notebook 03's, made if missing), one network
    per sensor trained on its training takes (:func:`hallnb.face.rigdata.train_rig`, saved
    under the results root) and its errors on the test split and on each test take
    (:func:`hallnb.evaluation.strainnet.evaluate_rig_model`). The headline of each kind
    (one segment, three segments) is the first rig of that kind with test takes, its test
    takes pooled. Nothing is simulated and nothing is written under ``data_dir``.

    Parameters
    ----------
    data_dir : str or Path
        The data folder (docs/data.md).
    s : Settings
        The seed, the epochs (:meth:`Settings.rig_epochs`) and the time limit.
    out_dir : str or Path, optional
        The results root.

    Returns
    -------
    errors : pandas.DataFrame
        ``rig``, ``data`` (``test split``, ``test take: <name>``, and their ``(unflagged
        labels)`` rows), then :func:`hallnb.evaluation.strainnet.error_rows`' columns.
    results : dict
        The results to record: ``source``, ``rigs`` (per rig: segments, rows, model path,
        out-of-range fractions, the errors of each ``data``) and, per kind, the headline
        (:func:`hallnb.evaluation.strainnet.rig_headline` with the ``rig``).
    """
    from hallnb.learn.strainnet import load_strainnet

    root = output_root(out_dir)
    rigs = rigdata.find_rigs(data_dir)
    problems = rigdata.check_rigs(rigs)
    if problems:
        raise InputError(f"{data_dir}: " + "\n".join(problems))
    rig_results, rig_errors = {}, []
    for rig in rigs:
        tables = rigdata.rig_tables(rig, root)
        n_seg = rigdata.rig_segments(tables, rig)
        model = rigdata.train_rig(
            rig, tables, root, seed=s.seed, epochs=s.rig_epochs(n_seg), time_limit=s.time_limit_s
        )
        print(
            f"{rig.name}: {len(model.B)} valid training rows, split {model.split.sizes()},"
            f" {model.path}\n  {pipeline.training_rows_text(model.training_rows)}"
        )
        err, ood = evaluate_rig_model(model, {t.name: tables[t.name] for t in rig.test})
        err.insert(0, "rig", rig.name)
        rig_errors.append(err)
        rig_results[rig.name] = _rig_result(n_seg, model, err, ood)
    results: dict[str, Any] = {"source": f"your takes in {data_dir}", "rigs": rig_results}
    for n_seg, key in RESULT_KEYS.items():
        rig = next((r for r in rigs if rig_results[r.name]["segments"] == n_seg and r.test), None)
        if rig is None:
            continue
        o = rigdata.rig_outputs(root, rig)
        tables = [pd.read_parquet(o.processed / f"{t.name}.parquet") for t in rig.test]
        errors = pooled_take_errors(load_strainnet(o.model), tables)
        ood = rig_results[rig.name]["test_out_of_range_fraction"]
        results[key] = {"rig": rig.name, **rig_headline(errors, CASES[n_seg], ood)}
    return pd.concat(rig_errors, ignore_index=True), results
