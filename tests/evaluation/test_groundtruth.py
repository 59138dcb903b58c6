"""Notebook 03's tables and results: against the per-take functions they gather, and
against hand computations on tiny tables."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from hallnb.data.takes import process_rig_takes
from hallnb.evaluation import groundtruth as ge
from hallnb.kernels.manipulator import DEFAULT_MARKER_LAYOUT, Manipulator
from hallnb.rig.sim import load_truth, simulate


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """A simulated one-segment and three-segment take, and a copy of the first without its
    truth (as a real rig's take), processed."""
    root = tmp_path_factory.mktemp("gt")
    one = simulate(1, "train", 12.0, 3, 0, root / "one")
    three = simulate(3, "train", 8.0, 4, 0, root / "three")
    real = root / "real"
    shutil.copytree(one, real)
    (real / "truth.npz").unlink()
    done = {**process_rig_takes([one, real], root / "p"), **process_rig_takes([three], root / "p")}
    return {
        name: ge.GroundTruthTake(name, n, prog, root / name, done[name])
        for name, n, prog in [("one", 1, "train"), ("three", 3, "train"), ("real", 1, "take")]
    }


def test_alignment_table_rows_are_the_clock_maps(takes):
    table = ge.alignment_table(takes)
    assert list(table["take"]) == ["one", "three", "real"]
    for _, row in table.iterrows():
        take = takes[row["take"]]
        c = take.result.clock
        assert row["segments"] == take.segments and row["program"] == take.program
        assert row["seconds"] == take.result.counts["mocap_frames"] / 100
        assert row["drift_ppm"] == 1e6 * c.drift
        assert row["window_lag_rms_ms"] == 1e3 * c.residual_s
        assert row["first_line_motive_s"] == c.first_line_mocap_s
    err = ge.clock_error(takes["one"].result.clock, load_truth(takes["one"].folder))
    assert table.loc[0, "error_max_ms"] == err["error_max_ms"] < 5.0
    assert table.loc[0, "drift_true_ppm"] == err["drift_true_ppm"]
    assert np.isnan(table.loc[2, "error_max_ms"])  # no truth: no error


def test_truth_comparison_table_gathers_the_simulated_takes(takes):
    table = ge.truth_comparison_table(takes)
    assert list(dict.fromkeys(table["take"])) == ["one", "three"]  # not the one without truth
    for name in ("one", "three"):
        want = ge.truth_comparison(takes[name].result, load_truth(takes[name].folder))
        got = table[table["take"] == name].drop(columns="take").reset_index(drop=True)
        pd.testing.assert_frame_equal(got[want.columns], want)
    assert len(table[table["take"] == "three"]) == 9  # 3 segments x 3 axes
    assert ge.truth_comparison_table({"real": takes["real"]}).empty


def test_marker_residuals_and_fit_counts_only_for_marker_takes(takes):
    res = ge.marker_residual_table(takes)
    assert set(res["take"]) == {"three"}
    names = list(Manipulator.load(takes["three"].folder / "manipulator.json").markers.names)
    want = ge.marker_residuals(takes["three"].result.fit, names)
    pd.testing.assert_frame_equal(res.drop(columns="take"), want)
    counts = ge.fit_counts_table(takes)
    assert list(counts.index) == ["three"]
    fit = {k: v for k, v in takes["three"].result.counts.items() if k.startswith("fit_")}
    assert fit and counts.loc["three"].to_dict() == fit
    assert ge.marker_residual_table({"one": takes["one"]}).empty


def test_error_budget_table_is_the_budget_of_the_marker_take(takes):
    table = ge.error_budget_table(takes)
    assert set(table["take"]) == {"three"}
    t = takes["three"]
    want = ge.error_budget(t.result, load_truth(t.folder), t.folder)
    pd.testing.assert_frame_equal(table.drop(columns="take"), want)


def test_figures_of_a_take_with_and_without_truth(takes):
    assert ge.strain_figures(takes["real"]) is None
    first, whole = ge.strain_figures(takes["one"])
    assert len(first.axes) == 3 and len(whole.axes) == 3  # one segment, three axes
    fig = ge.alignment_figure(takes["real"])
    assert [ln.get_label() for ln in fig.axes[0].lines] == ["window lags", "estimated map"]
    fig = ge.alignment_figure(takes["one"])
    assert fig.axes[0].lines[-1].get_label() == "true map"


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
    s = ge.conditioning_summary(cond)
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
    lay = ge.layout_summary(study)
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
    rms = ge.smoothing_rms_table(detail)
    assert list(rms.columns) == ["per-frame", "smoothed"]
    assert rms.loc[("x", 1, "k2")].tolist() == [4.0, 3.0]
    cov = ge.smoothing_coverage_table(detail)
    assert cov.loc[("x", 1)].tolist() == [0.6, 0.7]


def _check(ok: bool, crb: list[float]):
    table = pd.DataFrame(
        {"segment": [1, 1, 1], "axis": ["k1", "k2", "k3"], "crb_std_median_rad_per_m": crb}
    )
    warnings = [] if ok else ["segment 1: torsion bound 4.7"]
    return SimpleNamespace(table=table, results=lambda: {"warnings": warnings})


def test_crb_table_and_rig_results_by_hand():
    checks = {"rig-a": _check(True, [0.1, 0.2, 0.3]), "rig-b": _check(False, [1.0, 2.0, 4.7])}
    crb = ge.crb_table(checks)
    assert crb.loc[("rig-b", 1)].tolist() == [1.0, 2.0, 4.7]
    assert ge.crb_table({}).empty
    rig_table = pd.DataFrame(
        {
            "rig": ["rig-a", "rig-a", "rig-b"],
            "take": ["t1", "t2", "t1"],
            "samples": [10, 20, 30],
            "valid_samples": [9, 19, 29],
            "drift_ppm": [1.5, 1.5, -2.0],
            "process_s": [0.1, 0.2, 0.3],
        }
    )
    got = ge.rig_results(rig_table, checks, "/data/rigs")
    assert got == {
        "source": "your takes in /data/rigs",
        "rigs": {
            "rig-a": {
                "t1": {"samples": 10, "valid_samples": 9, "drift_ppm": 1.5},
                "t2": {"samples": 20, "valid_samples": 19, "drift_ppm": 1.5},
            },
            "rig-b": {"t1": {"samples": 30, "valid_samples": 29, "drift_ppm": -2.0}},
        },
        "marker_layout_check": {
            "rig-a": {"warnings": []},
            "rig-b": {"warnings": ["segment 1: torsion bound 4.7"]},
        },
    }


def test_ground_truth_results_carry_the_tables_numbers(takes):
    alignment = ge.alignment_table(takes)
    truth_cmp = ge.truth_comparison_table(takes)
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
    checks = {"three": _check(True, [0.1, 0.2, 0.3])}
    got = ge.ground_truth_results(
        takes, alignment, truth_cmp, conditioning, study, smooth_summary, smooth_detail, checks
    )
    one = got["one_segment"]
    assert list(one) == ["train", "take"]  # the real take under its program
    assert np.isnan(one["take"]["clock_error_max_ms"])  # the column is there, without a value
    assert "gt_error_rms_vs_pcas" not in one["take"]
    three = got["three_segments"]["train"]
    c = truth_cmp[truth_cmp["take"] == "three"]
    assert three["gt_error_rms_vs_pcas"]["ours"] == c["rms_vs_pcas"].tolist()
    assert three["gt_error_rms_vs_pcas"]["labels"][:2] == ["s1 torsion", "s1 bending_y"]
    assert three["crb_median"]["ours"] == c["crb_median"].tolist()
    assert three["clock_error_max_ms"] == alignment.loc[1, "error_max_ms"]
    assert three["samples"] == takes["three"].result.counts["sensor_samples"]
    assert np.isnan(got["one_segment"]["train"]["crb_median"]["ours"]).all()  # eq. (6): no bound
    assert got["marker_layout"] == DEFAULT_MARKER_LAYOUT
    assert got["conditioning_default_well_posed"] is True
    assert got["layout_study_total_rms"] == {"a": [1.0, 2.0], "b": [3.0]}
    assert got["smoothing"]["over_5_rad_per_m"] == {"a / per-frame": 0.25, "a / smoothed": 0.125}
    assert got["smoothing"]["flagged"] == {"a": 0.05}
    assert got["smoothing"]["coverage_1_sigma"] == {"a": [0.5, 0.75]}
    assert got["marker_layout_check"] == {"three": {"warnings": []}}
