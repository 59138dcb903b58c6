"""Whole-take shape evaluation: frames, clocks and the truth lookup, on simulated takes."""

from __future__ import annotations

import numpy as np
import pytest

from hallnb import InputError
from hallnb.evaluation.shape import (
    MODE_LABELS,
    TABLE3_KEYS,
    evaluate_take,
    find_test_take,
    headline_results,
    marker_error_tables,
    scrub_figure,
    simulator_clock_map,
    snapshot_frames,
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
