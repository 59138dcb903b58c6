"""Notebook 02 on a data folder (hallnb.face.steps_02) and its section against the truth
(hallnb.evaluation.acquisition): against hand computations, loops and closed forms."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from hallnb import paper
from hallnb.data.folder import find_rigs
from hallnb.errors import InputError
from hallnb.evaluation import acquisition as truth_02
from hallnb.face import steps_02
from hallnb.rig.board.capture import read_capture
from hallnb.rig.sim import make_device, read_truth
from tests.rigs import make_rig

FAULTS = "garbage:48,corrupt:0.03,drop:0.03,diag:0.02,error:0.02"


@pytest.fixture(scope="module")
def captures(sim_rigs):
    return steps_02.read_captures(sim_rigs)


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    """A recorded rig (no take.json, no truth) whose test take's stream has faults."""
    data = tmp_path_factory.mktemp("faulty") / "data"
    takes = {"a": ("train", "train", 6.0, 1), "b": ("test", "twist-circle", 6.0, 2)}
    make_rig(data, "rig", 1, takes, faults={"b": FAULTS})
    rigs = find_rigs(data)
    return rigs, steps_02.read_captures(rigs)


def test_takes_table_says_what_each_log_holds(sim_rigs, captures):
    table = steps_02.takes_table(sim_rigs, captures).set_index(["rig", "take"])
    assert list(table.index) == [(r.name, t.name) for r in sim_rigs for t in r.takes]
    for rig in sim_rigs:
        for take in rig.takes:
            c = read_capture(take.path / "serial.log")
            row = table.loc[(rig.name, take.name)]
            assert row["role"] == take.role and row["source"] == "simulated"
            assert row["sensors"] == rig.manipulator.n_segments == c.n_sensors
            assert row["frames"] == c.n_frames
            assert row["board_s"] == c.t_board_s.max() - c.t_board_s.min()
            assert row["rate_hz"] == pytest.approx((c.n_frames - 1) / row["board_s"], rel=1e-12)
            assert row["rate_hz"] == pytest.approx(90.0, rel=0.01) and row["banner_rate_hz"] == 90
            assert row["lost_frames"] == c.counters.seq_missing
            assert row["dropped_lines"] == c.counters.dropped_lines
    random = table.loc[("one", "random")]
    assert random["frames"] > 29 * 90  # 30 s at 90 Hz, the capture starts before the mocap


def test_takes_table_counts_what_the_reader_dropped(faulty):
    rigs, caps = faulty
    table = steps_02.takes_table(rigs, caps).set_index("take")
    assert list(table["source"]) == ["recorded", "recorded"]  # no take.json
    k = caps["rig"]["b"].counters
    row = table.loc["b"]
    for col, key in [
        ("lost_frames", "seq_missing"),
        ("dropped_lines", "dropped_lines"),
        ("bad_checksum", "bad_checksum"),
        ("malformed", "malformed"),
        ("diagnostics", "diagnostics"),
        ("error_frames", "error_frames"),
        ("resets", "resets"),
    ]:
        assert row[col] == getattr(k, key), col
    assert row["bad_checksum"] + row["malformed"] > 0 and row["diagnostics"] > 0
    assert row["lost_frames"] > 0 and row["error_frames"] > 0
    clean = table.loc["a"]
    assert clean["dropped_lines"] == clean["lost_frames"] == clean["diagnostics"] == 0


def test_sample_counts_are_the_training_takes_frames(sim_rigs, captures):
    got = steps_02.sample_counts(sim_rigs, captures)
    assert list(got) == ["one_segment", "three_segments"]
    for rig, key, n in ((sim_rigs[0], "one_segment", 1), (sim_rigs[1], "three_segments", 3)):
        c = captures[rig.name]["random"]
        s = got[key]["samples"]
        assert s["ours"] == c.n_frames and s["paper"] == paper.DATA[n].samples
        assert s["source"] == f"{rig.name}: simulated takes random"
        assert got[key]["train_seconds"] == pytest.approx(np.ptp(c.t_board_s), rel=1e-12)
    assert paper.DATA[1].samples == 28_450 and paper.DATA[3].samples == 150_054


def test_earth_field_check_against_a_loop(sim_rigs, captures):
    check = steps_02.earth_field_check(sim_rigs, captures)
    assert check.missing == ["three"]  # no rotate take there
    B_rot = captures["one"]["rotate"].B
    B_train = captures["one"]["random"].B
    w = steps_02.EARTH_WINDOW
    rest = B_rot[:w].mean(0)
    moving = [B_rot[i : i + w].mean(0) for i in range(len(B_rot) - w + 1)]
    turned = max(np.linalg.norm(m[0] - rest[0]) for m in moving)
    deformed = np.mean([np.linalg.norm(b[0] - rest[0]) for b in B_train])
    table = check.table
    assert list(zip(table["rig"], table["sensor"])) == [("one", 1)]
    row = table.iloc[0]
    assert row["orientation_uT"] == pytest.approx(1e6 * turned, rel=1e-9)
    assert row["deformation_mean_uT"] == pytest.approx(1e6 * deformed, rel=1e-9)
    assert row["ratio_percent"] == pytest.approx(100 * turned / deformed, rel=1e-9)
    assert 10 < row["orientation_uT"] < 100 < row["deformation_mean_uT"]  # the paper's point
    head = check.headline
    assert head["orientation"]["ours"] == pytest.approx(1e6 * turned, rel=1e-9)
    assert head["orientation"]["paper"] == paper.EARTH_FIELD.orientation_uT
    assert head["deformation"]["ours"] == pytest.approx(1e6 * deformed, rel=1e-9)
    assert head["deformation"]["source"].startswith("one: simulated takes random, rotate")
    empty = steps_02.earth_field_check(sim_rigs[1:], captures)
    assert empty.headline is None and empty.table.empty and empty.missing == ["three"]


def test_earth_field_truth_is_the_simulators_earth_part(sim_rigs, captures, capsys):
    table, res = truth_02.earth_field_truth(sim_rigs, captures)
    rot = sim_rigs[0].test[[t.name for t in sim_rigs[0].test].index("rotate")]
    e = read_truth(rot.path)["sensor_B_earth"][:, 0]
    rest = e[:45].mean(0)
    earth = max(np.linalg.norm(x - rest) for x in e)
    b = captures["one"]["random"].B[:, 0]
    rest_d = b[:45].mean(0)
    deformed = np.mean([np.linalg.norm(x - rest_d) for x in b])
    assert list(table["rig"].unique()) == ["one"]
    t = table.set_index(["what", "sensor"])
    assert t.loc[("orientation", 1), "max_uT"] == pytest.approx(1e6 * earth, rel=1e-12)
    assert t.loc[("deformation", 1), "mean_uT"] == pytest.approx(1e6 * deformed, rel=1e-9)
    r = res["earth_field_truth"]
    assert r["orientation"]["ours"] == pytest.approx(1e6 * earth, rel=1e-12)
    assert r["ratio"] == pytest.approx(earth / deformed, rel=1e-9)
    assert r["source"] == "one: simulated takes rotate (its truth) and random"
    # the measured check (noise averaged over 0.5 s) sees about the truth's Earth part
    measured = steps_02.earth_field_check(sim_rigs, captures).table.iloc[0]["orientation_uT"]
    assert measured == pytest.approx(1e6 * earth, abs=8.0)
    # a rig without truth (or without a rotate take): one line, nothing else
    capsys.readouterr()
    none, res_none = truth_02.earth_field_truth(sim_rigs[1:], captures)
    assert none.empty and res_none == {}
    assert "only the simulator knows the Earth's part" in capsys.readouterr().out


def test_earth_field_summary_closed_form():
    # a 48 uT field turned by 90 deg about z: |dB| peaks at sqrt(2) * 48 uT
    b0 = np.array([48e-6, 0.0, 0.0])
    ang = np.concatenate([np.zeros(45), np.linspace(0, np.pi / 2, 200)])
    B = Rotation.from_rotvec(np.outer(ang, [0, 0, 1])).apply(b0)[:, None, :]
    # deformation: the field moves by exactly 1.5 mT in y on every sample after the rest
    Bd = np.zeros((145, 1, 3))
    Bd[45:, 0, 1] = 1.5e-3
    Bd[100, 0, 2] = np.nan  # a sample that did not read is left out
    df = truth_02.earth_field_summary(B, Bd).set_index("what")
    assert df.loc["orientation", "max_uT"] == pytest.approx(np.sqrt(2) * 48, rel=1e-9)
    assert df.loc["orientation", "mean_uT"] == pytest.approx(
        1e6 * np.mean(2 * 48e-6 * np.sin(ang / 2)), rel=1e-9
    )
    assert df.loc["deformation", "mean_uT"] == pytest.approx(1500 * 99 / 144, rel=1e-9)
    assert df.loc["deformation", "max_uT"] == pytest.approx(1500, rel=1e-9)
    with pytest.raises(InputError, match="orientation"):
        truth_02.earth_field_summary(B[:, 0], Bd)
    with pytest.raises(InputError, match=r"deformation field: expected shape .* got \(1, 1, 3\)"):
        truth_02.earth_field_summary(B, Bd[:1])


def test_record_without_a_port_records_nothing_and_with_hallsim_a_take_folder(tmp_path, capsys):
    assert steps_02.record(None, 1.0, tmp_path) is None
    assert "no port: nothing recorded" in capsys.readouterr().out
    assert not (tmp_path / "recordings").exists()
    port = "hallsim://?segments=1&seed=2&device_seed=3&program=twist-circle&seconds=5&speed=0"
    rec = steps_02.record(port, 0.5, tmp_path, "mine")
    folder = tmp_path / "recordings" / "mine"
    said = capsys.readouterr().out
    assert f"{folder}: {rec.capture.n_frames} frames of 1 sensor(s)" in said
    assert rec.capture.n_frames > 45 and rec.summary.end_reason == "duration"
    # a complete take folder: the simulated board's rig beside the log
    rigs = find_rigs(folder)
    assert rigs[0].manipulator == make_device(1, 3).manipulator
    assert np.array_equal(read_capture(folder / "serial.log").counts, rec.capture.counts)
    again = steps_02.record(port, 0.2, tmp_path, "mine")  # replaced, not appended
    assert again.capture.counters.resets == 0


def test_earth_field_truth_takes_the_largest_orientation_and_the_mean_deformation(tmp_path):
    """Of the rig with the most segments: the largest Earth-part change over its sensors
    and the mean over its sensors of the mean measured change."""
    from types import SimpleNamespace

    from tests.rigs import table_rig

    n = 100
    earth = np.zeros((n, 3, 3))  # the Earth's part: sensor s turns by s + 1 times 10 uT
    for s in range(3):
        earth[60:, s, 0] = 10e-6 * (s + 1)
    deform = np.zeros((n, 3, 3))
    deform[45:, :, 1] = np.array([1.0, 2.0, 3.0]) * 1e-3  # 1, 2, 3 mT after the rest
    tab = pd.DataFrame({"t": np.arange(n) / 90.0})
    rigs = []
    for name, segments in (("one", 1), ("three", 3)):
        rig, _ = table_rig(tmp_path, {"a": ("train", tab), "rotate": ("test", tab)},
                           segments=segments, name=name)  # fmt: skip
        np.savez(rig.test[0].path / "truth.npz", sensor_B_earth=earth[:, :segments])
        rigs.append(rig)
    captures = {"one": {"a": SimpleNamespace(B=10 * deform[:, :1])},
                "three": {"a": SimpleNamespace(B=deform)}}  # fmt: skip
    table, res = truth_02.earth_field_truth(rigs, captures)
    r = res["earth_field_truth"]
    assert r["orientation"]["ours"] == pytest.approx(30.0, rel=1e-12)  # the largest: sensor 3
    assert r["deformation"]["ours"] == pytest.approx(1e3 * 2.0 * (n - 45) / n, rel=1e-12)
    assert r["ratio"] == pytest.approx(r["orientation"]["ours"] / r["deformation"]["ours"])
    assert r["orientation"]["paper"] == paper.EARTH_FIELD.orientation_uT
    assert r["source"] == "three: simulated takes rotate (its truth) and a"  # it has a truth
    assert list(table["rig"]) == ["one"] * 2 + ["three"] * 6  # every rig, each sensor
    one = table[table.rig == "one"].set_index("what")
    assert one.loc["orientation", "max_uT"] == pytest.approx(10.0, rel=1e-12)
