"""Notebook 03's tables and results (hallnb.face.steps_03) and its section against the truth
(hallnb.evaluation.groundtruth, .studies): against the per-take functions they gather,
and against hand computations on tiny tables."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from hallnb.data.clock import DRIFT_NONE
from hallnb.data.markerfit import LABEL_UNCERTAIN
from hallnb.data.plot import plot_alignment, plot_labels
from hallnb.evaluation import groundtruth as truth_03
from hallnb.evaluation import studies
from hallnb.evaluation.plot import plot_strain_error_over_take, plot_strain_truth
from hallnb.face import pipeline, steps_03
from hallnb.kernels.manipulator import DEFAULT_MARKER_LAYOUT
from hallnb.rig.sim import read_truth


def _without_truth(rigs, tmp_path):
    """The rigs with every take moved to an empty folder: their truth is gone (as a lab's
    takes) while the processed takes stay the same."""
    out = []
    for rig in rigs:
        moved = {
            t.name: dataclasses.replace(t, path=tmp_path / rig.name / t.name) for t in rig.takes
        }
        for t in moved.values():
            t.path.mkdir(parents=True)
        out.append(
            dataclasses.replace(
                rig,
                train=tuple(moved[t.name] for t in rig.train),
                test=tuple(moved[t.name] for t in rig.test),
            )
        )
    return out


def test_takes_table_rows_are_the_clock_maps_and_the_failure(sim_rigs, sim_gt, sim_out):
    table = steps_03.takes_table(sim_rigs, sim_gt, sim_out).set_index(["rig", "take"])
    assert list(table.index) == [(r.name, t.name) for r in sim_rigs for t in r.takes]
    for (rig, take), row in table.iterrows():
        res = sim_gt[rig].get(take)
        if res is None:
            continue
        c, tab = res.clock, res.table
        assert row["samples"] == res.counts["sensor_samples"] == len(tab)
        assert row["valid_samples"] == res.counts["valid_samples"] == tab["valid"].sum()
        assert row["drift_ppm"] == c.drift_ppm and row["drift_source"] == c.drift_source
        assert row["window_lag_rms_ms"] == 1e3 * c.residual_s
        assert row["first_line_motive_s"] == c.first_line_mocap_s
        assert row["correlation"] == c.correlation > 0.95
        flagged = (tab["label_status"].to_numpy() == LABEL_UNCERTAIN)[tab["valid"].to_numpy(bool)]
        assert row["flagged"] == pytest.approx(flagged.mean(), rel=1e-12)
        assert pd.isna(row["no_ground_truth"])
    # the undeformed rod turned: no ground truth, and the reason notebook 03 wrote
    why = table.loc[("one", "rotate"), "no_ground_truth"]
    assert "the field does not follow the tracked strains" in why
    assert why == pipeline.rig_outputs(sim_rigs[0], sim_out).failed("rotate").read_text().strip()
    assert pd.isna(table.loc[("one", "rotate"), "samples"])
    # 30 s takes are too short to fit the drift: none (docs/groundtruth.md)
    assert (table["drift_source"].dropna() == DRIFT_NONE).all()


def test_clock_table_is_the_clock_error_of_every_take_with_truth(sim_rigs, sim_gt, tmp_path):
    table = truth_03.clock_table(sim_rigs, sim_gt)
    have = [(r.name, t) for r in sim_rigs for t in sim_gt[r.name]]
    assert list(zip(table["rig"], table["take"])) == have  # not rotate: no ground truth
    for row in table.to_dict("records"):
        rig = next(r for r in sim_rigs if r.name == row["rig"])
        take = next(t for t in rig.takes if t.name == row["take"])
        want = truth_03.clock_error(sim_gt[rig.name][take.name].clock, read_truth(take.path))
        assert {k: row[k] for k in want} == want
    one = table.set_index(["rig", "take"]).loc[("one", "random")]
    assert one["error_max_ms"] < 5.0 and one["error_rms_ms"] <= one["error_max_ms"]
    assert truth_03.clock_table(_without_truth(sim_rigs, tmp_path), sim_gt).empty


def test_truth_comparison_table_gathers_the_takes_with_truth(sim_rigs, sim_gt, tmp_path, capsys):
    table = truth_03.truth_comparison_table(sim_rigs, sim_gt)
    keys = list(dict.fromkeys(zip(table["rig"], table["take"])))
    assert keys == [(r.name, t) for r in sim_rigs for t in sim_gt[r.name]]
    for rig in sim_rigs:
        for take in rig.takes:
            if take.name not in sim_gt[rig.name]:
                continue
            want = truth_03.truth_comparison(sim_gt[rig.name][take.name], read_truth(take.path))
            got = table[(table["rig"] == rig.name) & (table["take"] == take.name)]
            got = got.drop(columns=["rig", "take"]).reset_index(drop=True)
            pd.testing.assert_frame_equal(got[want.columns], want)
    assert len(table[(table["rig"] == "three") & (table["take"] == "cs-y")]) == 9  # 3 x 3 axes
    capsys.readouterr()
    assert truth_03.truth_comparison_table(_without_truth(sim_rigs, tmp_path), sim_gt).empty
    assert truth_03.NO_TRUTH in capsys.readouterr().out


def test_marker_residuals_and_fit_counts_only_for_marker_takes(sim_rigs, sim_gt):
    res = steps_03.marker_residual_table(sim_rigs, sim_gt)
    assert set(res["rig"]) == {"three"} and list(dict.fromkeys(res["take"])) == ["random", "cs-y"]
    names = list(sim_rigs[1].manipulator.markers.names)
    fit = sim_gt["three"]["cs-y"].fit
    got = res[res["take"] == "cs-y"].set_index("marker")
    assert list(got.index) == names
    for j, m in enumerate(names):  # by hand, mm over the fitted frames
        r = 1e3 * np.asarray(fit.residual)[:, j]
        r = r[np.isfinite(r)]
        assert got.loc[m, "frames"] == r.size > 0
        assert got.loc[m, "mean_mm"] == pytest.approx(r.mean(), rel=1e-12)
        assert got.loc[m, "rms_mm"] == pytest.approx(np.sqrt(np.mean(r**2)), rel=1e-12)
        assert got.loc[m, "p95_mm"] == pytest.approx(np.percentile(r, 95), rel=1e-12)
        assert got.loc[m, "max_mm"] == r.max()
    assert np.all(got["mean_mm"] < 2.0)  # the PCAS model fits the markers to a mm or two
    counts = steps_03.fit_counts_table(sim_gt)
    assert list(counts.index) == [("three", "random"), ("three", "cs-y")]
    want = {k: v for k, v in sim_gt["three"]["cs-y"].counts.items() if k.startswith("fit_")}
    assert want and counts.loc[("three", "cs-y")].to_dict() == want
    assert steps_03.marker_residual_table(sim_rigs[:1], sim_gt).empty


def test_error_budget_table_stacks_the_budget_of_each_marker_take_with_truth(
    sim_rigs, sim_gt, tmp_path, monkeypatch
):
    calls = []

    def budget(res, truth, take_dir, *, manipulator):  # what the table is made of
        calls.append((res, take_dir, manipulator))
        assert np.array_equal(truth["sensor_t_us"], read_truth(take_dir)["sensor_t_us"])
        return pd.DataFrame({"segment": [1, 2], "total_rms": [float(len(calls)), 0.5]})

    monkeypatch.setattr(truth_03, "error_budget", budget)
    table = truth_03.error_budget_table(sim_rigs, sim_gt)
    three = sim_rigs[1]
    assert [(r, p, m) for r, p, m in calls] == [
        (sim_gt["three"][t.name], t.path, three.manipulator) for t in three.takes
    ]  # the eq. (7) takes only: not the one-segment rig's
    assert list(table.columns) == ["rig", "take", "segment", "total_rms"]
    assert list(table["take"]) == ["random", "random", "cs-y", "cs-y"]
    assert list(table["total_rms"]) == [1.0, 0.5, 2.0, 0.5] and set(table["rig"]) == {"three"}
    calls.clear()
    assert (
        truth_03.error_budget_table(_without_truth(sim_rigs, tmp_path), sim_gt).empty and not calls
    )


def test_layout_checks_of_the_marker_rigs(sim_rigs, capsys):
    checks = steps_03.layout_checks(sim_rigs, quick=True)
    assert list(checks) == ["three"]  # the one-segment rig has no markers
    said = capsys.readouterr().out
    assert "marker layout of three: no warning" in said
    c = checks["three"]
    assert c.ok and c.results()["warnings"] == [] and c.results()["well_posed"]
    assert set(c.table["segment"]) == {1, 2, 3}
    crb = c.table.pivot(index="segment", columns="axis", values="crb_std_median_rad_per_m")
    assert (crb.to_numpy() < 1.0).all()  # the default layout: well posed, each bound < 1 rad/m


def test_figures_of_a_take_with_and_without_truth(sim_rigs, sim_gt):
    take = sim_rigs[0].train[0]
    res, truth = sim_gt["one"]["random"], read_truth(take.path)
    fig = plot_alignment(res.clock, title="one / random")
    assert [ln.get_label() for ln in fig.axes[0].lines] == ["window lags", "estimated map"]
    assert f"{res.clock.first_line_mocap_s:.4f} s" in fig.axes[0].get_title()
    fig = plot_alignment(res.clock, true_clock=truth_03.sample_time_clock_map(truth))
    assert fig.axes[0].lines[-1].get_label() == "true map"
    # the true map and the estimated one agree within the clock error (ms)
    est, true = (np.asarray(ln.get_ydata()) for ln in fig.axes[0].lines[1:])
    assert np.max(np.abs(est - true)) < truth_03.clock_error(res.clock, truth)["error_max_ms"] + 0.5
    first = plot_strain_truth(res, truth, seconds=20.0)
    cs_y = read_truth(sim_rigs[1].test[0].path)
    whole = plot_strain_error_over_take(sim_gt["three"]["cs-y"], cs_y)
    assert len(first.axes) == 3 and len(whole.axes) == 9  # segments x axes
    x = first.axes[0].lines[0].get_xdata()
    assert x.max() <= 20.0 and x.min() >= 0.0
    labels = plot_labels(sim_gt["three"]["cs-y"].table, seconds=5.0)
    assert len(labels.axes) == 9 and labels.axes[0].lines[0].get_xdata().max() <= 5.0


def test_conditioning_and_layout_summaries_by_hand():
    cond = pd.DataFrame(
        {
            "layout": ["a", "a", "b"],
            "sigma_min_median_m_per_rad_per_m": [1.0, 1.0, 2.0],
            "sigma_min_straight_m_per_rad_per_m": [0.5, 0.5, 0.0],
            "crb_std_median_rad_per_m": [0.1, 0.3, 0.2],
            "crb_std_straight_rad_per_m": [0.4, 0.2, np.inf],
            "well_posed": [True, True, False],
        }
    )
    s = studies.conditioning_summary(cond)
    assert s.loc["a"].tolist() == [1.0, 0.5, 0.3, 0.4, True]
    assert s.loc["b", "crb_straight_worst"] == np.inf and not s.loc["b", "well_posed"]
    study = pd.DataFrame(
        {
            "layout": ["a"] * 4,
            "segment": [1, 1, 2, 2],
            "total_rms": [1.0, 3.0, 2.0, 2.0],
            "model_rms": [0.0, 1.0, 0.5, 0.5],
            "noise_rms": [1.0, 1.0, 1.0, 3.0],
            "crb_median": [0.1, 0.3, 0.2, 0.2],
            "total_over": [0, 4, 1, 2],
            "clock_max_ms": [7.0, 8.0, 7.0, 8.0],
            "at_bound": [5, 6, 5, 6],
            "ill_conditioned": [1, 2, 1, 2],
        }
    )
    lay = studies.layout_summary(study)
    assert lay.loc[("a", 1)].tolist() == [2.0, 0.5, 1.0, 0.2, 4, 7.0, 5, 1]
    assert lay.loc[("a", 2), "noise_rms"] == 2.0


def test_smoothing_tables_by_hand():
    detail = pd.DataFrame(
        {
            "layout": ["x"] * 4,
            "method": ["per-frame", "smoothed", "per-frame", "smoothed"],
            "segment": [1, 1, 1, 1],
            "axis": ["k1", "k1", "k2", "k2"],
            "rms": [2.0, 1.0, 4.0, 3.0],
            "coverage": [np.nan, 0.6, np.nan, 0.7],
        }
    )
    rms = studies.smoothing_rms_table(detail)
    assert list(rms.columns) == ["per-frame", "smoothed"]
    assert rms.loc[("x", 1, "k2")].tolist() == [4.0, 3.0]
    cov = studies.smoothing_coverage_table(detail)
    assert cov.loc[("x", 1)].tolist() == [0.6, 0.7]


def _check(ok: bool):
    warnings = [] if ok else ["segment 1: torsion bound 4.7"]
    return SimpleNamespace(results=lambda: {"warnings": warnings})


def test_results_of_a_data_folder_by_hand(sim_rigs):
    checks = {"three": _check(True), "one": _check(False)}
    table = pd.DataFrame(
        {
            "rig": ["one", "one", "three"],
            "take": ["t1", "t2", "t1"],
            "samples": [10, 20, 30],
            "valid_samples": [9, 19, 29],
            "flagged": [0.0, 0.5, np.nan],
            "drift_ppm": [1.5, 1.5, -2.0],
            "process_s": [0.1, 0.2, 0.3],
            "first_line_motive_s": [1.0, 2.0, 3.0],  # not recorded
        }
    )
    failed = pd.DataFrame({"rig": ["three"], "take": ["rotate"], "no_ground_truth": ["why"]})
    table = pd.concat([table, failed], ignore_index=True)
    got = steps_03.results(sim_rigs, table, checks)
    assert got == {
        "rigs": {
            "one": {
                "source": "one: simulated takes random, rate, rotate, twist-circle",
                "t1": {"samples": 10, "valid_samples": 9, "flagged": 0.0, "drift_ppm": 1.5,
                       "process_s": 0.1},
                "t2": {"samples": 20, "valid_samples": 19, "flagged": 0.5, "drift_ppm": 1.5,
                       "process_s": 0.2},
            },
            "three": {
                "source": "three: simulated takes random, cs-y",
                "t1": {"samples": 30, "valid_samples": 29, "drift_ppm": -2.0, "process_s": 0.3},
                "rotate": {"no_ground_truth": "why"},
            },
        },
        "marker_layout_check": {
            "three": {"warnings": []},
            "one": {"warnings": ["segment 1: torsion bound 4.7"]},
        },
    }  # fmt: skip


def test_truth_results_carry_the_tables_numbers(sim_rigs, sim_gt):
    clock = truth_03.clock_table(sim_rigs, sim_gt)
    cmp = truth_03.truth_comparison_table(sim_rigs, sim_gt)
    got = truth_03.truth_results(clock, cmp)["vs_truth"]
    assert list(got) == ["one", "three"] and list(got["one"]) == list(sim_gt["one"])
    c = cmp[(cmp["rig"] == "three") & (cmp["take"] == "cs-y")]
    three = got["three"]["cs-y"]
    assert three["gt_error_rms_vs_pcas"]["ours"] == c["rms_vs_pcas"].tolist()
    assert three["gt_error_rms_vs_pcas"]["labels"][:2] == ["s1 torsion", "s1 bending_y"]
    assert three["crb_median"]["ours"] == c["crb_median"].tolist()
    row = clock[(clock["rig"] == "three") & (clock["take"] == "cs-y")].iloc[0]
    assert three["clock_error_max_ms"] == row["error_max_ms"]
    assert "crb_median" not in got["one"]["random"]  # eq. (6): no marker fit, no bound
    assert truth_03.truth_results(clock.iloc[:0], cmp.iloc[:0]) == {}


def test_study_results_carry_the_tables_numbers():
    conditioning = pd.DataFrame({"well_posed": [True]}, index=[DEFAULT_MARKER_LAYOUT])
    study = pd.DataFrame({"layout": ["a", "a", "b"], "total_rms": [1.0, 2.0, 3.0]})
    smooth_summary = pd.DataFrame(
        {
            "layout": ["a", "a"],
            "method": ["per-frame", "smoothed"],
            "over": [0.25, 0.125],
            "flagged": [np.nan, 0.05],
        }
    )
    smooth_detail = pd.DataFrame(
        {
            "layout": ["a", "a", "a"],
            "method": ["smoothed", "per-frame", "smoothed"],
            "coverage": [0.5, np.nan, 0.75],
        }
    )
    got = studies.study_results(conditioning, study, smooth_summary, smooth_detail)
    assert got["marker_layout"] == DEFAULT_MARKER_LAYOUT
    assert got["conditioning_default_well_posed"] is True
    assert got["layout_study_total_rms"] == {"a": [1.0, 2.0], "b": [3.0]}
    s = got["smoothing"]
    assert s["over_5_rad_per_m"] == {"a / per-frame": 0.25, "a / smoothed": 0.125}
    assert s["flagged"] == {"a": 0.05} and s["coverage_1_sigma"] == {"a": [0.5, 0.75]}
