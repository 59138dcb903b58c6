"""Notebook 02's tables and results against hand computations on two short simulated takes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from hallnb import paper
from hallnb.evaluation import acquisition as ea
from hallnb.rig.board.reader import read_capture
from hallnb.rig.board.recorder import counters_table as rig_counters_table
from hallnb.rig.sim import load_truth, simulate


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """A one-segment training take and a rotate take of the same device (8 s each)."""
    root = tmp_path_factory.mktemp("takes")
    train = simulate(1, "train", 8.0, 2, 0, root / "train")
    rotate = simulate(1, "rotate", 8.0, 1, 0, root / "rotate")
    return {"train": train, "rotate": rotate}


def test_takes_table_says_what_each_log_holds(takes):
    table = ea.takes_table({"1seg train": takes["train"], "1seg rotate": takes["rotate"]})
    assert list(table.index) == ["1seg train", "1seg rotate"]
    c = read_capture(takes["train"] / "serial.log")
    row = table.loc["1seg train"]
    assert row["folder"] == "train" and row["sensors"] == 1
    assert row["frames"] == c.n_frames > 600  # 8 s at 90 Hz
    assert row["board_s"] == c.t_board_s.max() - c.t_board_s.min()
    assert row["lost_frames"] == c.counters.seq_missing
    assert row["dropped_lines"] == c.counters.dropped_lines
    meta = json.loads((takes["train"] / "take.json").read_text())
    assert row["mocap_frames"] == meta["mocap_frames"] == 800  # 8 s at 100 Hz
    assert ea.takes_table({}).empty


def test_takes_results_from_a_hand_table():
    summary = pd.DataFrame(
        {"frames": [10, 20], "lost_frames": [1, 0], "dropped_lines": [2, 3]},
        index=pd.Index(["a", "b"], name="take"),
    )
    assert ea.takes_results(summary) == {
        "a": {"frames": 10, "seq_missing": 1, "dropped_lines": 2},
        "b": {"frames": 20, "seq_missing": 0, "dropped_lines": 3},
    }
    assert ea.takes_results(pd.DataFrame()) == {}
    assert ea.recording_results(None, "hallsim://", 3.0) == {}


def test_counters_table_puts_the_takes_side_by_side(takes):
    got = ea.counters_table(None, "recorded", {"t": takes["train"], "r": takes["rotate"]})
    want = rig_counters_table(
        {
            "t": read_capture(takes["train"] / "serial.log").counters,
            "r": read_capture(takes["rotate"] / "serial.log").counters,
        }
    )
    pd.testing.assert_frame_equal(got, want)
    assert list(ea.counters_table(None).columns) == ["what"]


def test_sample_counts_are_the_training_takes_frames(takes):
    got = ea.sample_counts({1: takes["train"]}, quick=True)
    assert list(got) == ["one_segment"]
    s = got["one_segment"]["samples"]
    assert s["ours"] == read_capture(takes["train"] / "serial.log").n_frames
    assert s["paper"] == paper.DATA[1].samples == 28_450
    assert s["note"] == "sensor frames in a 8 s training take at 90 Hz (quick)"
    assert got["one_segment"]["mocap_frames"] == 800
    assert got["one_segment"]["train_seconds"] == 8.0


def test_earth_field_check_against_a_loop(takes):
    check = ea.earth_field_check({1: takes["train"]}, {1: takes["rotate"]})
    B_rot = read_capture(takes["rotate"] / "serial.log").B
    B_train = read_capture(takes["train"] / "serial.log").B
    w = ea.EARTH_WINDOW
    rest = B_rot[:w].mean(0)
    moving = [B_rot[i : i + w].mean(0) for i in range(len(B_rot) - w + 1)]
    turned = max(np.linalg.norm(m[0] - rest[0]) for m in moving)
    deformed = np.mean([np.linalg.norm(b[0] - rest[0]) for b in B_train])
    e = load_truth(takes["rotate"])["sensor_B_earth"][:, 0]
    earth = max(np.linalg.norm(x - e[0]) for x in e)
    table = check.table
    assert list(table.index) == [(1, 1)]
    row = table.loc[(1, 1)]
    assert row["orientation_uT"] == pytest.approx(1e6 * turned, rel=1e-9)
    assert row["deformation_mean_uT"] == pytest.approx(1e6 * deformed, rel=1e-9)
    assert row["orientation_truth_uT"] == pytest.approx(1e6 * earth, rel=1e-12)
    assert row["ratio_percent"] == pytest.approx(100 * turned / deformed, rel=1e-9)
    assert 10 < row["orientation_uT"] < 100 < row["deformation_mean_uT"]  # the paper's point
    head = check.headline
    assert head["orientation"]["ours"] == pytest.approx(1e6 * turned, rel=1e-9)
    assert head["orientation"]["paper"] == paper.EARTH_FIELD.orientation_uT
    assert head["deformation"]["ours"] == pytest.approx(1e6 * deformed, rel=1e-9)
    assert head["deformation"]["note"].startswith("1 segment(s)")
    empty = ea.earth_field_check({}, {})
    assert empty.headline is None and empty.table.empty


def test_samples_text_names_each_rig():
    entry = {"samples": {"ours": 5, "paper": 7, "note": "n"}}
    text = ea.samples_text({"three_segments": entry, "one_segment": entry, "x": 1})
    assert text.splitlines() == [
        "one_segment: 5 samples (paper 7): n",
        "three_segments: 5 samples (paper 7): n",
    ]
