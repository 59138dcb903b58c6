"""Notebook 05 on a data folder (hallnb.face.steps_05, hallnb.shape.reconstruct) and its
section against the truth (hallnb.evaluation.shape), on the shared simulated rigs: an
oracle model that predicts each sample's true strains, and the networks of notebook 04."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pandas as pd
import pytest

from hallnb import InputError
from hallnb.data.mocap import read_motive
from hallnb.errors import HallnbError
from hallnb.evaluation import shape as truth_05
from hallnb.face import pipeline, steps_05
from hallnb.face.headlines import HEADLINES
from hallnb.paper import TABLE3
from hallnb.rig.board.capture import read_capture
from hallnb.rig.sim import read_truth
from hallnb.shape.plot import scrub_figure, update_scrub_figure
from hallnb.shape.reconstruct import (
    MODE_LABELS,
    TABLE3_KEYS,
    takes_table_iii,
    tip_error_summary,
)


class TruthModel:
    """An oracle 'network': the simulator's eq. (6) strains of each sample, found by its
    field (so a wrong row order or seq lookup shows up as a shape error)."""

    def __init__(self, take_dir) -> None:
        tr = read_truth(take_dir)
        cap = read_capture(take_dir / "serial.log")
        idx = np.searchsorted(tr.sensor_seq, cap.seq)
        self.B = np.asarray(cap.B).reshape(cap.n_frames, -1)
        self.q = np.asarray(tr.sensor_pcas)[idx]

    def predict(self, B):
        B = np.asarray(B)
        rows = [int(np.flatnonzero(np.all(self.B == b.ravel(), axis=1))[0]) for b in B]
        return self.q[rows]


def _take(rig, name):
    return next(t for t in rig.takes if t.name == name)


@pytest.fixture(scope="module")
def oracle(sim_rigs, sim_gt):
    """The shared rigs' twist-circle and cs-y takes reconstructed from their true strains,
    with notebook 03's clock maps, and with their truth."""
    shapes = {}
    for rig, name in ((sim_rigs[0], "twist-circle"), (sim_rigs[1], "cs-y")):
        take = _take(rig, name)
        clock = sim_gt[rig.name][name].clock
        shapes[rig.name, name] = steps_05.reconstruct_take(take, rig, TruthModel(take.path), clock)
    return truth_05.with_truth(sim_rigs, shapes)


def test_true_strains_give_the_true_tip(oracle):
    ev = oracle["one", "twist-circle"]
    assert abs(ev.clock_error_s) < 5e-3  # notebook 03's clock map: a few ms
    e = np.linalg.norm(ev.shape.tip - ev.true_tip, axis=1)
    # eq. (6)'s three strains cannot reach every end pose of the true strain profile:
    # up to ~1 mm of tip offset stays; a frame or sample mix-up would give tens of mm
    assert np.nanmean(e) < 1e-3 and np.nanmax(e) < 2e-3
    tab = truth_05.tip_truth_table(oracle)
    assert list(tab.index) == [("one", "twist-circle", "vs truth"),
                               ("one", "twist-circle", "tracked vs truth")]  # fmt: skip
    assert tab.loc[("one", "twist-circle", "vs truth"), "mean"] == pytest.approx(
        1e3 * np.nanmean(e), rel=1e-12
    )
    # the tracked tip (noise, body offsets, base calibration, clock map) is mm-close
    assert 0.01 < tab.loc[("one", "twist-circle", "tracked vs truth"), "mean"] < 3.0
    tips = steps_05.tip_table(oracle)
    assert tips.loc[("one", "twist-circle"), "frames"] <= ev.t.size


def test_tracked_markers_follow_the_truth_and_gaps_stay_open(sim_rigs, oracle):
    ev = oracle["three", "cs-y"]
    assert ev.tracked_markers.shape == ev.true_markers.shape == ev.shape.markers.shape
    t3 = truth_05.table3_truth(oracle)
    assert list(t3) == ["three"]
    row = MODE_LABELS["cs-y"]
    cols = [f"m{i} ours" for i in range(1, 6)]
    trk = t3["three"]["tracking"].loc[row, cols]
    assert np.all(trk < 5.0) and np.all(trk > 0.01)
    # the true strains' shape is close to the true markers (PCAS vs the true profile)
    assert t3["three"]["vs_truth"].loc[row, cols].max() < 3.0
    # the oracle predicts the true strains: the floor is its reconstruction itself
    np.testing.assert_allclose(t3["three"]["true_strains"].loc[row, cols],
                               t3["three"]["vs_truth"].loc[row, cols], rtol=1e-12)  # fmt: skip
    # occluded mocap frames stay NaN on the sensor samples (never bridged)
    mo = read_motive(_take(sim_rigs[1], "cs-y").path / "motive.csv")
    occluded = np.isnan(mo.marker_positions(ev.manipulator.markers.names)).any(-1).any(0)
    assert occluded.any() == np.isnan(ev.tracked_markers).any()


def test_the_scrub_figure_moves_in_place_to_what_a_fresh_one_shows(oracle):
    ev = oracle["three", "cs-y"]
    fig = scrub_figure(ev, 10)
    assert len(fig.axes) == 3
    assert len(ev.snapshot_frames(4)) >= 2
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
    import matplotlib.pyplot as plt

    other, _ = plt.subplots()
    with pytest.raises(InputError, match="expected a figure of scrub_figure"):
        update_scrub_figure(other, ev, 3)
    plt.close(other)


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


def test_headlines_have_the_report_keys(sim_rigs, oracle):
    tips, t3 = steps_05.tip_table(oracle), takes_table_iii(oracle)
    res = steps_05.results(sim_rigs, tips, t3)
    keys = {h.key for h in HEADLINES}
    got = {f"one_segment.{k}" for k in res["one_segment"]}
    got |= {f"table3.{k}" for k in res["table3"]}
    got |= {f"three_segments.{k}" for k in res["three_segments"]}
    assert got <= keys
    assert list(res["table3"]) == ["c_s_bending_y"]
    c = res["table3"]["c_s_bending_y"]
    assert c["paper"] == list(TABLE3[MODE_LABELS["cs-y"]])
    assert c["source"] == "three: simulated takes cs-y"
    assert c["ours"] == pytest.approx(
        [t3["three"]["mean"].loc[MODE_LABELS["cs-y"], f"m{i} ours"] for i in range(1, 6)]
    )
    assert res["three_segments"]["marker_error_max"]["ours"] == pytest.approx(max(c["ours"]))
    pct = res["three_segments"]["marker_error_max_percent_of_length"]["ours"]
    assert pct == pytest.approx(100 * max(c["ours"]) / 240.0)
    one = res["one_segment"]
    assert one["tip_error_mean"]["ours"] == tips.loc[("one", "twist-circle"), "mean"]
    assert one["tip_error_max_percent_of_length"]["ours"] == pytest.approx(
        100 * tips.loc[("one", "twist-circle"), "max"] / 50.0
    )
    assert set(TABLE3_KEYS) == set(TABLE3)


def test_a_take_named_like_a_results_key_takes_the_papers_row(oracle):
    ev = oracle["three", "cs-y"]
    t3 = takes_table_iii({("lab", "c_s_bending_yz"): ev, ("lab", "my-take"): ev})
    mean = t3["lab"]["mean"]
    cols = [f"m{i} ours" for i in range(1, 6)]
    np.testing.assert_array_equal(mean.loc[MODE_LABELS["cs-yz"], cols], mean.loc["my-take", cols])
    assert list(mean.index[:5]) == list(TABLE3) and "my-take" in mean.index
    assert MODE_LABELS["c_s_bending_yz"] == MODE_LABELS["cs-yz"]


def test_bad_take_folder_and_a_model_of_another_rig(sim_rigs, sim_gt, oracle, tmp_path):
    rig = sim_rigs[0]
    take = _take(rig, "twist-circle")
    clock = sim_gt["one"]["twist-circle"].clock
    empty = dataclasses.replace(take, path=tmp_path)
    with pytest.raises(HallnbError, match=r"serial\.log: no such file"):
        steps_05.reconstruct_take(empty, rig, TruthModel(take.path), clock)

    class TwoAxes(TruthModel):
        def predict(self, B):
            return super().predict(B)[:, :, :2]

    with pytest.raises(InputError, match=r"model: expected strains of shape \(\d+, 1, 3\)"):
        steps_05.reconstruct_take(take, rig, TwoAxes(take.path), clock)


def test_tables_pick_the_takes_by_their_rod(oracle):
    one = {k: v for k, v in oracle.items() if k[0] == "one"}
    three = {k: v for k, v in oracle.items() if k[0] == "three"}
    assert list(steps_05.tip_table(oracle).index) == [("one", "twist-circle")]
    assert steps_05.tip_table(three).empty and takes_table_iii(one) == {}
    assert list(takes_table_iii(oracle)) == ["three"]
    assert truth_05.tip_truth_table(three).empty and truth_05.table3_truth(one) == {}


def test_tip_table_rows_are_the_tip_error_of_each_take(sim_shapes):
    tab = steps_05.tip_table(sim_shapes)
    assert list(tab.index) == [("one", "rate"), ("one", "twist-circle")]
    for key in tab.index:
        ev = sim_shapes[key]
        want = tip_error_summary(ev.shape.tip, ev.tracked_tip, 0.05)["ours"]
        pd.testing.assert_series_equal(tab.loc[key], want, check_names=False)
        e = np.linalg.norm(ev.shape.tip - ev.tracked_tip, axis=1) * 1e3
        assert tab.loc[key, "mean"] == pytest.approx(np.nanmean(e), rel=1e-12)
        assert tab.loc[key, "frames"] == np.isfinite(e).sum()
    # a 30 s training take and 8 epochs: a mm or two (the paper: < 1 mm, max 3.1 mm)
    assert 0.1 < tab.loc[("one", "twist-circle"), "mean"] < 3.0


def test_table3_cells_are_mean_euclidean_marker_errors(sim_rigs, sim_shapes):
    t3 = takes_table_iii(sim_shapes)["three"]
    truth = truth_05.table3_truth(truth_05.with_truth(sim_rigs, sim_shapes))["three"]
    ev = truth_05.with_truth(sim_rigs, sim_shapes)["three", "cs-y"]
    row = MODE_LABELS["cs-y"]
    cols = [f"m{i} ours" for i in range(1, 6)]
    # the cells by hand: mean over the frames of the Euclidean distance, mm
    np.testing.assert_allclose(t3["mean"].loc[row, cols].to_numpy(float),
                               _mean_marker_error_mm(ev.shape.markers, ev.tracked_markers),
                               rtol=1e-12)  # fmt: skip
    np.testing.assert_allclose(truth["vs_truth"].loc[row, cols].to_numpy(float),
                               _mean_marker_error_mm(ev.shape.markers, ev.true_markers),
                               rtol=1e-12)  # fmt: skip
    tracked = np.where(np.isfinite(ev.tracked_markers), ev.true_markers, np.nan)
    np.testing.assert_allclose(truth["tracking"].loc[row, cols].to_numpy(float),
                               _mean_marker_error_mm(ev.tracked_markers, tracked),
                               rtol=1e-12)  # fmt: skip
    # the floor: the true strains' shape against the true markers, a few mm (the PCAS
    # model), below the network's where the markers move most
    floor, net = truth["true_strains"].loc[row, cols], truth["vs_truth"].loc[row, cols]
    assert (floor < 3.0).all() and (floor.iloc[2:] < net.iloc[2:]).all()
    assert (t3["rmse"].loc[row, cols] >= t3["mean"].loc[row, cols]).all()
    assert (t3["max"].loc[row, cols] >= t3["rmse"].loc[row, cols]).all()
    assert t3["summary"].loc["largest mean marker error", "ours"] == pytest.approx(
        t3["mean"].loc[row, cols].max()
    )
    # the markers near the clamp move least: their error grows towards the tip (Table III)
    assert t3["mean"].loc[row, "m1 ours"] < t3["mean"].loc[row, "m5 ours"] < 20.0


def _mean_marker_error_mm(pred, ref):
    """Per marker, the mean over the frames where both are finite of |pred - ref|, mm."""
    d = np.sqrt(((pred - ref) ** 2).sum(axis=-1)) * 1e3
    return np.array([d[np.isfinite(d[:, j]), j].mean() for j in range(d.shape[1])])


def test_position_errors_are_distances_to_the_tracked_points(sim_shapes):
    ev = sim_shapes["three", "cs-y"]
    err, names = ev.position_errors()
    assert names == ["m1", "m2", "m3", "m4", "m5"]
    k = int(np.flatnonzero(np.isfinite(err).all(axis=1))[0])
    want = [np.linalg.norm(ev.shape.markers[k, j] - ev.tracked_markers[k, j]) for j in range(5)]
    np.testing.assert_allclose(err[k], want, rtol=1e-12)
    ev = sim_shapes["one", "twist-circle"]
    err, names = ev.position_errors()
    assert names == ["tip"] and err.shape == (ev.t.size, 1)
    np.testing.assert_allclose(
        err[:, 0], np.linalg.norm(ev.shape.tip - ev.tracked_tip, axis=1), rtol=1e-12
    )
    assert ev.points().shape == (ev.t.size, 1, 3) and ev.points("truth") is None
    with pytest.raises(InputError, match="against"):
        ev.points("mocap")


def test_the_predictions_csv_is_the_reconstruction(sim_rigs, sim_out, sim_shapes):
    o = pipeline.rig_outputs(sim_rigs[1], sim_out)
    pr = pd.read_csv(o.predictions / "cs-y.csv")
    ev = sim_shapes["three", "cs-y"]
    np.testing.assert_array_equal(pr["seq"], ev.seq)
    cols = [f"q{i}_k{k}" for i in (1, 2, 3) for k in (1, 2, 3)]
    np.testing.assert_allclose(pr[cols].to_numpy(), ev.q_pred.reshape(len(ev.t), 9), rtol=1e-12)
    np.testing.assert_allclose(pr[["tip_x", "tip_y", "tip_z"]], ev.shape.tip, rtol=1e-12)
    np.testing.assert_allclose(pr["t_mocap_s"], ev.clock.to_mocap(ev.t), rtol=1e-15)
    assert sorted(p.name for p in o.predictions.iterdir()) == ["cs-y.csv"]
    assert not (pipeline.rig_outputs(sim_rigs[0], sim_out).predictions / "rotate.csv").exists()


def test_recorded_results_of_the_run(sim_rigs, sim_shapes):
    shapes = truth_05.with_truth(sim_rigs, sim_shapes)
    tips = truth_05.tip_truth_table(shapes)
    t3 = truth_05.table3_truth(shapes)
    res = truth_05.truth_results(shapes, tips, t3)
    row = MODE_LABELS["cs-y"]
    assert res["vs_truth"]["three"][row]["markers_mean"] == pytest.approx(
        [t3["three"]["vs_truth"].loc[row, f"m{i} ours"] for i in range(1, 6)]
    )
    assert (
        res["vs_truth"]["one"]["twist-circle"]["tip_error"]["mean"]
        == tips.loc[("one", "twist-circle", "vs truth"), "mean"]
    )
    assert res["clock_error_ms"] == {
        f"{r}/{t}": pytest.approx(1e3 * ev.clock_error_s) for (r, t), ev in shapes.items()
    }
    assert all(abs(v) < 10.0 for v in res["clock_error_ms"].values())
    assert truth_05.truth_results({}, pd.DataFrame(), {}) == {}


def test_with_truth_of_a_recorded_take_says_so(sim_rigs, sim_shapes, tmp_path, capsys):
    moved = []
    for rig in sim_rigs:
        takes = {t.name: dataclasses.replace(t, path=tmp_path / rig.name / t.name)
                 for t in rig.takes}  # fmt: skip
        for t in rig.takes:
            shutil.copytree(t.path, takes[t.name].path, ignore=shutil.ignore_patterns("truth.npz"))
        moved.append(dataclasses.replace(rig, train=tuple(takes[t.name] for t in rig.train),
                                         test=tuple(takes[t.name] for t in rig.test)))  # fmt: skip
    capsys.readouterr()
    assert truth_05.with_truth(moved, sim_shapes) == {}
    assert "no take has a truth file" in capsys.readouterr().out
    # a take whose serial.log has samples its truth does not hold is refused
    first = dataclasses.replace(sim_shapes["one", "twist-circle"], name="x")
    bad = {("one", "twist-circle"): dataclasses.replace(first, t=first.t + 1e3)}
    with pytest.raises(InputError, match=r"does not hold every sample of serial\.log"):
        truth_05.with_truth(sim_rigs, bad)


def test_results_weigh_the_tip_error_of_the_test_takes_by_frames(sim_rigs):
    tips = pd.DataFrame(
        {"mean": [1.0, 4.0], "max": [2.0, 6.0], "frames": [10.0, 20.0]},
        index=pd.MultiIndex.from_tuples(
            [("one", "rate"), ("one", "rotate")], names=["rig", "take"]
        ),
    )
    res = steps_05.results(sim_rigs, tips, {})
    one = res["one_segment"]
    assert one["tip_error_mean"]["ours"] == pytest.approx((10 * 1.0 + 20 * 4.0) / 30)
    assert one["tip_error_max"]["ours"] == 6.0
    assert one["tip_error_mean"]["source"] == "one: simulated takes rate, rotate"
    assert res["rigs"]["one"] == {"rate": tips.loc["one"].loc["rate"].to_dict(),
                                  "rotate": tips.loc["one"].loc["rotate"].to_dict()}  # fmt: skip
    assert "table3" not in res and "three_segments" not in res
    assert steps_05.results(sim_rigs, pd.DataFrame(), {}) == {"rigs": {}}
