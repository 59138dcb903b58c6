"""Whole-take shape evaluation: frames, clocks and the truth lookup, on simulated takes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hallnb import InputError
from hallnb.evaluation.shape import (
    MODE_LABELS,
    TABLE3_KEYS,
    evaluate_take,
    find_test_take,
    headline_results,
    marker_error_tables,
    one_segment_tip_table,
    position_errors,
    rig_results,
    rig_take_results,
    rod_lengths_mm,
    scrub_figure,
    shape_results,
    simulator_clock_map,
    snapshot_frames,
    table3_tables,
    takes_of,
    tip_error_table,
    tracking_errors,
    update_scrub_figure,
    with_strains,
)
from hallnb.face.report import HEADLINES
from hallnb.paper import TABLE3
from hallnb.rig.sim import load_truth, simulate
from hallnb.shape.reconstruct import table_iii


class TruthModel:
    """An oracle 'network': the simulator's eq. (6) strains of each sample, found by its
    reported counts (so a wrong row order or seq lookup shows up as a shape error)."""

    def __init__(self, take_dir) -> None:
        tr = load_truth(take_dir)
        from hallnb.rig.board.reader import read_capture

        cap = read_capture(take_dir / "serial.log")
        idx = np.searchsorted(tr.sensor_seq, cap.seq)
        self.B = np.asarray(cap.B)
        self.q = np.asarray(tr.sensor_pcas)[idx]

    def predict(self, B):
        B = np.asarray(B)
        flat = self.B.reshape(len(self.B), -1)
        rows = [int(np.flatnonzero(np.all(flat == b.ravel(), axis=1))[0]) for b in B]
        return self.q[rows]


@pytest.fixture(scope="module")
def one_take(tmp_path_factory):
    return simulate(1, "twist-circle", 24.0, 5, 0, tmp_path_factory.mktemp("t1") / "twist-circle")


@pytest.fixture(scope="module")
def three_take(tmp_path_factory):
    return simulate(3, "combined", 5.0, 6, 0, tmp_path_factory.mktemp("t3") / "combined")


def test_true_strains_give_the_true_tip(one_take):
    # (the take is too short for the clock estimate: use the simulator's clock map)
    clock = simulator_clock_map(one_take)
    ev = evaluate_take(one_take, TruthModel(one_take), name="twist-circle", clock=clock)
    assert abs(ev.clock_error_s) < 1e-3  # stamps, not the later measuring instants
    e = np.linalg.norm(ev.shape.tip - ev.true_tip, axis=1)
    # eq. (6)'s three strains cannot reach every end pose of the true strain profile:
    # up to ~1 mm of tip offset stays; a frame or sample mix-up would give tens of mm
    assert np.nanmean(e) < 1e-3 and np.nanmax(e) < 2e-3
    tab = tip_error_table(ev)
    assert tab.loc["mean", "vs truth"] < 1.0
    # the tracked tip (noise, body offsets, base calibration, clock map) is mm-close
    assert 0.01 < tab.loc["mean", "tracked vs truth"] < 3.0
    assert tab.loc["frames", "vs tracked"] <= ev.t.size
    assert tab.loc["max", "paper"] == 3.1


def test_tracked_markers_follow_the_truth_and_gaps_stay_open(three_take):
    ev = evaluate_take(
        three_take,
        TruthModel(three_take),
        name="combined",
        clock=simulator_clock_map(three_take),
        ref_s=0.1,  # the 5 s take rests for 0.15 s only
    )
    assert ev.tracked_markers.shape == ev.true_markers.shape == ev.shape.markers.shape
    trk = table_iii(tracking_errors([ev]))
    row = trk.loc[MODE_LABELS["combined"], [f"m{i} ours" for i in range(1, 6)]]
    assert np.all(row < 5.0) and np.all(row > 0.01)
    # the true strains' shape is close to the true markers (PCAS vs the true profile)
    res = marker_error_tables([ev], "truth")
    assert res["mean_mm"].max() < 3.0
    # occluded mocap frames stay NaN on the sensor samples (never bridged)
    from hallnb.data.mocap import read_motive

    mo = read_motive(three_take / "motive.csv")
    occluded = np.isnan(mo.marker_positions(ev.manipulator.markers.names)).any(-1).any(0)
    if occluded.any():
        assert np.isnan(ev.tracked_markers).any()
    fig = scrub_figure(ev, 10)
    assert len(fig.axes) == 3
    assert len(snapshot_frames(ev, 4)) >= 2
    _check_scrub_update(ev, fig)


def _scrub_state(fig):
    """Every moving part of a scrub figure: the gid-named artists' data and the title."""
    import matplotlib.pyplot as plt

    state = {}
    for a in fig.findobj(lambda a: a.get_gid() is not None):
        if hasattr(a, "get_data_3d"):
            state[a.get_gid()] = np.array(a.get_data_3d(), dtype=float)
        elif hasattr(a, "get_xydata"):
            state[a.get_gid()] = np.array(a.get_xydata(), dtype=float)
        else:
            state[a.get_gid()] = a.get_title()
    plt.close(fig)
    return state


def _check_scrub_update(ev, fig):
    """Scrubbing moves the figure in place to what a fresh figure of that frame shows."""
    import matplotlib.pyplot as plt

    before = _scrub_state(scrub_figure(ev, 10))
    bb = ev.shape.backbone
    k = int(np.argmax(np.abs(bb - bb[10]).reshape(len(bb), -1).max(axis=1)))  # most bent
    assert update_scrub_figure(fig, ev, k) is fig
    moved = _scrub_state(fig)
    fresh = _scrub_state(scrub_figure(ev, k))
    assert set(moved) == set(fresh) >= {
        "scrub-rod", "scrub-markers", "scrub-tracked", "scrub-cursor-B", "scrub-B0"
    }  # fmt: skip
    for gid, want in fresh.items():
        if isinstance(want, str):
            assert moved[gid] == want != before[gid]
        else:
            np.testing.assert_array_equal(moved[gid], want, err_msg=gid)
    assert not np.allclose(moved["scrub-rod"], before["scrub-rod"])
    other, _ = plt.subplots()
    with pytest.raises(InputError, match="expected a figure of scrub_figure"):
        update_scrub_figure(other, ev, 3)
    plt.close(other)


def test_headlines_have_the_report_keys(three_take, one_take):
    ev3 = evaluate_take(
        three_take,
        TruthModel(three_take),
        name="combined",
        clock=simulator_clock_map(three_take),
        ref_s=0.1,  # the 5 s take rests for 0.15 s only
    )
    ev1 = evaluate_take(one_take, TruthModel(one_take), name="twist-circle")
    t3 = table_iii(marker_error_tables([ev3]))
    res = headline_results(tip_error_table(ev1), t3)
    keys = {h.key for h in HEADLINES}
    got = {"one_segment.tip_error_mean", "one_segment.tip_error_max"}
    got |= {f"table3.{k}" for k in res["table3"]} | {"three_segments.marker_error_max"}
    assert got <= keys
    assert list(res["table3"]) == ["combined_bending_torsion"]
    c = res["table3"]["combined_bending_torsion"]
    assert c["paper"] == list(TABLE3[MODE_LABELS["combined"]])
    assert c["ours"] == pytest.approx(
        [t3.loc[MODE_LABELS["combined"], f"m{i} ours"] for i in range(1, 6)]
    )
    assert res["three_segments"]["marker_error_max"]["ours"] == pytest.approx(max(c["ours"]))
    assert set(TABLE3_KEYS) == set(TABLE3)


def test_bad_take_folder(tmp_path):
    with pytest.raises(InputError, match="not a take folder"):
        evaluate_take(tmp_path, TruthModel)


def test_recorded_takes_are_found_by_program_name(one_take, three_take):
    assert find_test_take(one_take.parent, 1, "twist-circle") == one_take
    assert find_test_take(three_take.parent.parent, 3, "combined") == three_take
    assert find_test_take(three_take.parent, 3, "cs-y") is None
    assert find_test_take(None, 3, "combined") is None


def test_with_strains_checks_the_shape(one_take):
    ev = evaluate_take(one_take, TruthModel(one_take), clock=simulator_clock_map(one_take))
    same = with_strains(ev, ev.q_pred, name="again")
    np.testing.assert_allclose(same.shape.tip, ev.shape.tip, rtol=0, atol=1e-15)
    np.testing.assert_allclose(same.shape.backbone, ev.shape.backbone, rtol=0, atol=1e-15)
    assert same.name == "again" and same.true_tip is ev.true_tip
    with pytest.raises(InputError, match="q: expected shape"):
        with_strains(ev, ev.q_true[:, :, :2])


def test_length_units_reach_evaluate_take(three_take, tmp_path):
    import shutil

    from hallnb.errors import MocapFormatError

    copy = tmp_path / "combined"
    shutil.copytree(three_take, copy)
    raw = (copy / "motive.csv").read_bytes()
    first, rest = raw.split(b"\r\n", 1)
    first = first.replace(b"Length Units,Millimeters,", b"")
    (copy / "motive.csv").write_bytes(first + b"\r\n" + rest)
    kw = {"name": "combined", "clock": simulator_clock_map(three_take), "ref_s": 0.1}
    with pytest.raises(MocapFormatError, match="length_units="):
        evaluate_take(copy, TruthModel(three_take), **kw)
    ev = evaluate_take(copy, TruthModel(three_take), length_units="Millimeters", **kw)
    ref = evaluate_take(three_take, TruthModel(three_take), **kw)
    assert np.array_equal(ev.tracked_markers, ref.tracked_markers, equal_nan=True)
    assert np.nanmax(np.abs(ev.tracked_markers)) > 0.01  # metres, not kilometres or microns


# ----------------------------------------------------------------------------- notebook 05
@pytest.fixture(scope="module")
def evals(one_take, three_take):
    """Both takes as notebook 05 keys them, ``(segments, program)``."""
    ev1 = evaluate_take(
        one_take, TruthModel(one_take), name="twist-circle", clock=simulator_clock_map(one_take)
    )
    ev3 = evaluate_take(
        three_take,
        TruthModel(three_take),
        name="combined",
        clock=simulator_clock_map(three_take),
        ref_s=0.1,  # the 5 s take rests for 0.15 s only
    )
    return {(1, "twist-circle"): ev1, (3, "combined"): ev3}


def _mean_marker_error_mm(pred, ref):
    """Per marker, the mean over the frames where both are finite of |pred - ref|, mm."""
    d = np.sqrt(((pred - ref) ** 2).sum(axis=-1)) * 1e3
    return np.array([d[np.isfinite(d[:, j]), j].mean() for j in range(d.shape[1])])


def test_takes_are_picked_by_their_rod(evals):
    assert takes_of(evals, 1) == [evals[(1, "twist-circle")]]
    assert takes_of(evals, 3) == [evals[(3, "combined")]]
    assert takes_of(evals, 2) == []
    assert one_segment_tip_table({k: v for k, v in evals.items() if k[0] == 3}) is None
    assert table3_tables({k: v for k, v in evals.items() if k[0] == 1}) is None


def test_tip_table_of_the_run_is_that_of_its_one_segment_take(evals):
    tab = one_segment_tip_table(evals)
    ev = evals[(1, "twist-circle")]
    pd.testing.assert_frame_equal(tab, tip_error_table(ev))
    e = np.linalg.norm(ev.shape.tip - ev.tracked_tip, axis=1) * 1e3
    assert tab.loc["mean", "vs tracked"] == pytest.approx(np.nanmean(e), rel=1e-12)


def test_table3_cells_are_mean_euclidean_marker_errors(evals):
    t3 = table3_tables(evals)
    ev = evals[(3, "combined")]
    row = MODE_LABELS["combined"]
    cols = [f"m{i} ours" for i in range(1, 6)]
    assert t3.simulated
    # the cells by hand: mean over the frames of the Euclidean distance, mm
    np.testing.assert_allclose(
        t3.mean.loc[row, cols].to_numpy(float),
        _mean_marker_error_mm(ev.shape.markers, ev.tracked_markers),
        rtol=1e-12,
    )
    np.testing.assert_allclose(
        t3.vs_truth.loc[row, cols].to_numpy(float),
        _mean_marker_error_mm(ev.shape.markers, ev.true_markers),
        rtol=1e-12,
    )
    tracked = np.where(np.isfinite(ev.tracked_markers), ev.true_markers, np.nan)
    np.testing.assert_allclose(
        t3.tracking.loc[row, cols].to_numpy(float),
        _mean_marker_error_mm(ev.tracked_markers, tracked),
        rtol=1e-12,
    )
    # the oracle model predicts the true strains: the floor is the reconstruction itself
    np.testing.assert_allclose(t3.true_strains.loc[row, cols], t3.vs_truth.loc[row, cols])
    assert (t3.rmse.loc[row, cols] >= t3.mean.loc[row, cols]).all()
    assert (t3.max.loc[row, cols] >= t3.rmse.loc[row, cols]).all()
    assert t3.summary.loc["largest mean marker error", "ours"] == pytest.approx(
        t3.mean.loc[row, cols].max()
    )
    assert t3.summary.loc["largest mean marker error", "ours vs truth"] == pytest.approx(
        t3.vs_truth.loc[row, cols].max()
    )


def test_position_errors_are_distances_to_the_tracked_points(evals):
    ev = evals[(3, "combined")]
    err, names = position_errors(ev)
    assert names == ["m1", "m2", "m3", "m4", "m5"]
    k = int(np.flatnonzero(np.isfinite(err).all(axis=1))[0])
    want = [np.linalg.norm(ev.shape.markers[k, j] - ev.tracked_markers[k, j]) for j in range(5)]
    np.testing.assert_allclose(err[k], want, rtol=1e-12)
    ev = evals[(1, "twist-circle")]
    err, names = position_errors(ev)
    assert names == ["tip"] and err.shape == (ev.t.size, 1)
    np.testing.assert_allclose(
        err[:, 0], np.linalg.norm(ev.shape.tip - ev.tracked_tip, axis=1), rtol=1e-12
    )


def test_recorded_results_of_the_run(evals):
    tip, t3 = one_segment_tip_table(evals), table3_tables(evals)
    assert rod_lengths_mm(evals) == {
        1: pytest.approx(1e3 * sum(evals[(1, "twist-circle")].manipulator.lengths)),
        3: pytest.approx(1e3 * sum(evals[(3, "combined")].manipulator.lengths)),
    }
    res = shape_results(evals, tip, t3)
    head = headline_results(tip, t3.mean, rod_lengths_mm(evals))
    assert list(res)[: len(head)] == list(head)
    assert all(res[k] == head[k] for k in head)
    row = MODE_LABELS["combined"]
    assert res["table3_vs_truth"]["combined_bending_torsion"]["ours"] == pytest.approx(
        [t3.vs_truth.loc[row, f"m{i} ours"] for i in range(1, 6)]
    )
    assert res["one_segment_vs_truth"]["tip_error_mean"]["ours"] == tip.loc["mean", "vs truth"]
    assert res["three_segments_vs_truth"]["marker_error_max"]["ours"] == pytest.approx(
        t3.vs_truth.loc[row, [f"m{i} ours" for i in range(1, 6)]].max()
    )
    assert res["clock_error_ms"] == {
        "1seg_twist-circle": pytest.approx(1e3 * evals[(1, "twist-circle")].clock_error_s),
        "3seg_combined": pytest.approx(1e3 * evals[(3, "combined")].clock_error_s),
    }


def test_rig_results_weigh_the_tip_error_by_tracked_samples():
    shapes = pd.DataFrame(
        {
            "rig": ["a", "a", "b", "c"],
            "take": ["t1", "t2", "t3", "t4"],
            "segments": [1, 1, 1, 3],
            "samples": [10, 30, 5, 7],
            "tracked": [10, 20, 5, 7],
            "tip_mean_mm": [1.0, 4.0, 100.0, np.nan],
            "tip_max_mm": [2.0, 6.0, 200.0, np.nan],
        }
    )
    errs = pd.DataFrame(
        {
            "take": ["t1", "t1", "t1", "t2", "t2", "t2"],
            "axis": ["torsion", "bending_y", "bending_z"] * 2,
            "mean_abs": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            "max_abs": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        }
    )
    per_rig = rig_take_results(shapes[shapes.rig == "a"], errs)
    assert per_rig["takes"]["t2"] == {
        "segments": 1, "samples": 30, "tracked": 20, "tip_mean_mm": 4.0, "tip_max_mm": 6.0
    }  # fmt: skip
    assert per_rig["strain_errors"]["t2"] == {
        "mean": [0.4, 0.5, 0.6], "max": [4.0, 5.0, 6.0], "unit": "rad/m"
    }  # fmt: skip
    res = rig_results(shapes, {"a": per_rig}, "your takes in /x")
    assert res["source"] == "your takes in /x" and list(res["rigs"]) == ["a"]
    one = res["one_segment"]
    assert one["rig"] == "a"  # the first one-segment rig only
    assert one["tip_error_mean"]["ours"] == pytest.approx((10 * 1.0 + 20 * 4.0) / 30)
    assert one["tip_error_max"]["ours"] == 6.0
    assert "one_segment" not in rig_results(shapes[shapes.rig == "c"], {}, "s")
    assert rig_results(pd.DataFrame(), {}, "s") == {"source": "s", "rigs": {}}
