"""The data folder of rigs and takes (hallnb.face.rigdata, docs/data.md)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from hallnb.errors import InputError
from hallnb.face import rigdata as R
from hallnb.face.reproduce import reproduce
from hallnb.kernels.manipulator import Manipulator
from tests.rigs import make_read_only, make_rig, make_writable, snapshot


@pytest.fixture(scope="module")
def one_rig(tmp_path_factory):
    """A one-segment rig: a 30 s training take and a 20 s test take (truth kept aside)."""
    base = tmp_path_factory.mktemp("rigs")
    data, truth = base / "data", base / "truth"
    make_rig(
        data,
        "one",
        1,
        {
            "train-a": ("train", "train", 30.0, 0),
            "twist-circle": ("test", "twist-circle", 20.0, 101),
        },
        truth,
    )
    return data, truth


def copy_rig(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_find_rigs_reads_the_layout_and_a_take_manipulator_overrides_the_rig(one_rig, tmp_path):
    data = copy_rig(one_rig[0], tmp_path / "data")
    rigs = R.find_rigs(data)
    assert [r.name for r in rigs] == ["one"]
    rig = rigs[0]
    assert rig.manipulator_path == data / "one" / "manipulator.json"
    assert [t.name for t in rig.train] == ["train-a"] and [t.name for t in rig.test] == [
        "twist-circle"
    ]
    assert all(t.manipulator_path == rig.manipulator_path for t in rig.takes)
    own = data / "one" / "test" / "twist-circle" / "manipulator.json"
    own.write_text((data / "one" / "manipulator.json").read_text())
    assert R.find_rigs(data)[0].test[0].manipulator_path == own
    # one rig folder, or one take folder of the older layout, as DIR
    assert R.find_rigs(data / "one")[0].name == "one"
    take = R.find_rigs(data / "one" / "test" / "twist-circle")[0]
    assert [t.name for t in take.train] == ["twist-circle"] and take.test == ()
    assert R.check_rigs(R.find_rigs(data)) == []


def test_a_folder_of_take_folders_without_train_and_test_is_refused_saying_what_to_do(
    one_rig, tmp_path
):
    data = tmp_path / "takes"
    copy_rig(one_rig[0] / "one" / "train" / "train-a", data / "train-a")
    with pytest.raises(InputError, match=r"train-a: take folders without train/ or test/.*<rig>/"):
        R.find_rigs(data)
    with pytest.raises(InputError, match="no rig folder in it"):
        R.find_rigs(_empty(tmp_path))
    with pytest.raises(InputError, match="not a directory"):
        R.find_rigs(tmp_path / "nope")


def _empty(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    return d


def test_check_rigs_names_the_folder_and_file_of_each_missing_piece(one_rig, tmp_path):
    data = copy_rig(one_rig[0], tmp_path / "data")
    rig = data / "one"
    (rig / "test" / "twist-circle" / "motive.csv").unlink()
    copy_rig(rig / "train" / "train-a", rig / "test" / "renamed")
    man = Manipulator.load(rig / "manipulator.json")
    d = man.to_dict()
    d["tip_body"] = "Tipp"
    (rig / "test" / "renamed" / "manipulator.json").write_text(json.dumps(d))
    other = data / "other"
    (other / "test" / "x").mkdir(parents=True)
    problems = R.check_rigs(R.find_rigs(data))
    text = "\n".join(problems)
    assert f"{rig / 'test' / 'twist-circle'}: no motive.csv" in text
    assert f"{rig / 'test' / 'renamed' / 'motive.csv'}: expected the rigid body 'Tipp'" in text
    assert f"{other / 'train'}: no training take" in text
    assert f"{other / 'test' / 'x'}: no manipulator.json, neither in it nor in {other}" in text


def test_check_rigs_names_a_marker_missing_from_the_csv(tmp_path):
    data = tmp_path / "data"
    rig = make_rig(data, "three", 3, {"t": ("train", "train", 5.0, 0)})
    d = json.loads((rig / "manipulator.json").read_text())
    d["markers"]["names"][2] = "Rod:M9"
    (rig / "manipulator.json").write_text(json.dumps(d))
    problems = R.check_rigs(R.find_rigs(data))
    assert any(
        p.startswith(f"{rig / 'train' / 't' / 'motive.csv'}: expected the markers ['Rod:M9']")
        for p in problems
    ), problems


def test_reproduce_with_data_reports_problems_before_any_notebook_runs(one_rig, tmp_path):
    data = copy_rig(one_rig[0], tmp_path / "data")
    (data / "one" / "test" / "twist-circle" / "motive.csv").unlink()
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"1 problem\(s\), nothing was run:\n.*no motive.csv"):
        reproduce(data_dir=data, out=out, write_report=False, log=lambda m: None)
    assert not out.exists()


def test_out_inside_the_data_folder_or_holding_it_is_refused(one_rig, tmp_path):
    data = one_rig[0]
    for bad in (data, data / "one" / "results", data.parent):
        with pytest.raises(InputError, match="--out"):
            reproduce(data_dir=data, out=bad, write_report=False, log=lambda m: None)
    assert R.check_out_dir(data, tmp_path / "res") == (tmp_path / "res").resolve()


def test_the_steps_write_their_files_under_out_and_nothing_under_a_read_only_data_folder(
    one_rig, tmp_path
):
    data = copy_rig(one_rig[0], tmp_path / "data")
    before = snapshot(data)
    make_read_only(data)
    try:
        rig = R.find_rigs(data)[0]
        out = tmp_path / "out"
        done = R.process_rig(rig, out)
        model = R.train_rig(rig, done, out, epochs=5, time_limit=60.0)
        evals = R.predict_rig(rig, model.net, out)
    finally:
        make_writable(data)
    assert snapshot(data) == before
    o = R.rig_outputs(out, rig)
    for take in ("train-a", "twist-circle"):
        gt = pd.read_csv(o.groundtruth / f"{take}.csv")
        assert list(gt.columns) == [
            "seq", "t_us", "t_mocap_s", "q1_k1", "q1_k2", "q1_k3",
            "q1_k1_sd", "q1_k2_sd", "q1_k3_sd", "label", "status",
        ]  # fmt: skip
        assert set(gt["label"]) <= {"ok", "uncertain", "bridged", "none"}
        assert set(gt["status"]) <= set(R.STATUS) and (gt["status"] == "ok").mean() > 0.8
        assert gt["t_us"].max() < 2**32
        clock = json.loads((o.clock / f"{take}.json").read_text())
        assert clock["format"] == "hallnb-clock 1" and clock["take"] == take
        first = clock["offset_s"] + (1 + clock["drift_ppm"] * 1e-6) * clock["first_line_board_s"]
        assert gt["t_mocap_s"].iloc[0] == pytest.approx(first, abs=1e-6)
    pr = pd.read_csv(o.predictions / "twist-circle.csv")
    assert list(pr.columns) == [
        "seq",
        "t_us",
        "t_mocap_s",
        "q1_k1",
        "q1_k2",
        "q1_k3",
        "tip_x",
        "tip_y",
        "tip_z",
    ]
    ev = evals["twist-circle"]
    assert np.allclose(pr[["tip_x", "tip_y", "tip_z"]].to_numpy(), ev.shape.tip)
    assert o.model.is_file()
    rows = R.shape_rows(rig, evals)
    assert list(rows["take"]) == ["twist-circle"] and rows["tip_mean_mm"].iloc[0] > 0
    errs = R.strain_errors_from_files(rig, out)
    assert set(errs["take"]) == {"twist-circle"} and (errs["n"] > 100).all()
