"""The one road: a data folder's rigs through ground truth, networks and shapes
(hallnb.data.folder, hallnb.face.pipeline, hallnb.rig.sim.folder; docs/data.md)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from hallnb.data.folder import check_rigs, find_rigs
from hallnb.errors import InputError
from hallnb.face import pipeline, steps_04, steps_05
from hallnb.face.reproduce import reproduce
from hallnb.face.reproduce.plan import check_out_dir
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.sim.folder import TEST_PROGRAMS, take_seconds, take_seed, write_data_folder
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
        take_json=True,  # simulated takes whose truth is kept aside
    )
    return data, truth


def test_find_rigs_reads_the_layout_and_a_take_manipulator_overrides_the_rig(one_rig, tmp_path):
    data = shutil.copytree(one_rig[0], tmp_path / "data")
    rig = find_rigs(data)[0]
    assert rig.name == "one" and rig.manipulator_path == data / "one" / "manipulator.json"
    assert [t.name for t in rig.train] == ["train-a"]
    assert [(t.name, t.role) for t in rig.test] == [("twist-circle", "test")]
    assert all(t.manipulator_path == rig.manipulator_path for t in rig.takes)
    assert rig.manipulator.n_segments == 1 and rig.simulated  # their take.json says so
    assert rig.source() == "one: simulated takes train-a, twist-circle"
    (data / "one" / "test" / "twist-circle" / "take.json").unlink()  # as a lab's take
    assert find_rigs(data)[0].source() == "one: mixed takes train-a, twist-circle"
    own = data / "one" / "test" / "twist-circle" / "manipulator.json"
    own.write_text((data / "one" / "manipulator.json").read_text())
    assert find_rigs(data)[0].test[0].manipulator_path == own
    assert find_rigs(data / "one")[0].name == "one"  # one rig folder as DIR
    take = find_rigs(data / "one" / "test" / "twist-circle")[0]  # one take folder as DIR
    assert [t.name for t in take.train] == ["twist-circle"] and take.test == ()
    (data / "one" / "test" / ".ipynb_checkpoints").mkdir()  # ignored: holds no take
    assert check_rigs(find_rigs(data)) == []


def test_a_folder_of_take_folders_without_train_and_test_is_refused_saying_what_to_do(
    one_rig, tmp_path
):
    data = tmp_path / "takes"
    shutil.copytree(one_rig[0] / "one" / "train" / "train-a", data / "train-a")
    with pytest.raises(InputError, match=r"train-a: take folders without train/ or test/.*<rig>/"):
        find_rigs(data)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no rig folder in it"):
        find_rigs(tmp_path / "empty")
    with pytest.raises(InputError, match="not a directory"):
        find_rigs(tmp_path / "nope")


def test_check_rigs_names_every_problem_at_once(one_rig, tmp_path):
    data = shutil.copytree(one_rig[0], tmp_path / "data")
    rig = data / "one"
    (rig / "test" / "twist-circle" / "motive.csv").unlink()
    shutil.copytree(rig / "train" / "train-a", rig / "test" / "renamed")
    d = Manipulator.load(rig / "manipulator.json").to_dict()
    d["tip_body"] = "Tipp"
    (rig / "test" / "renamed" / "manipulator.json").write_text(json.dumps(d))
    shutil.copytree(rig / "train" / "train-a", rig / "test" / ".twist")  # hidden, with files
    (rig / "train" / "train-a" / "motive.csv").write_text("")  # a header that does not read
    (data / "other" / "test" / "x").mkdir(parents=True)
    text = "\n".join(check_rigs(find_rigs(data)))
    assert f"{rig / 'test' / 'twist-circle'}: no motive.csv" in text
    assert f"{rig / 'test' / 'renamed' / 'motive.csv'}: expected the rigid body 'Tipp'" in text
    assert f"{rig / 'test' / '.twist'}: a hidden take folder" in text
    assert f"{rig / 'train' / 'train-a' / 'motive.csv'}" in text  # its error, not the first only
    assert f"{data / 'other' / 'train'}: no training take" in text
    assert f"{data / 'other' / 'test' / 'x'}: no manipulator.json, neither in it nor in" in text


def test_a_rig_or_take_name_that_is_not_utf8_is_named_printably(one_rig, tmp_path):
    import os

    data = tmp_path / "data"
    rig = data / os.fsdecode(b"rig\xff")  # a byte no UTF-8 name holds
    shutil.copytree(one_rig[0] / "one", rig)
    shutil.copytree(one_rig[0] / "one", data / "fine")
    (data / "fine" / "test" / "twist-circle").rename(data / "fine" / "test" / os.fsdecode(b"t\xfe"))
    problems = check_rigs(find_rigs(data))
    assert sorted(problems) == [
        f"{data}/fine/test/t\\xfe: the folder's name is not valid UTF-8 (it names the output "
        "files and tables); rename it",
        f"{data}/rig\\xff: the folder's name is not valid UTF-8 (it names the output files "
        "and tables); rename it",
    ]
    for p in problems:
        p.encode("utf-8")  # printable on any terminal
    with pytest.raises(InputError, match=r"2 problem\(s\), nothing was run:\n"):
        reproduce(data_dir=data, out=tmp_path / "out", write_report=False, log=lambda m: None)


def test_check_rigs_names_a_marker_missing_from_the_csv(tmp_path):
    rig = make_rig(tmp_path / "data", "three", 3, {"t": ("train", "train", 5.0, 0)})
    d = json.loads((rig / "manipulator.json").read_text())
    d["markers"]["names"][2] = "Rod:M9"
    (rig / "manipulator.json").write_text(json.dumps(d))
    problems = check_rigs(find_rigs(tmp_path / "data"))
    want = f"{rig / 'train' / 't' / 'motive.csv'}: expected the markers ['Rod:M9']"
    assert any(p.startswith(want) for p in problems), problems


def test_the_simulated_data_folder_is_in_the_documented_layout_and_reused(tmp_path):
    root = write_data_folder(tmp_path / "sim", segments=(1,), progress=False)
    rig = find_rigs(root)[0]
    assert rig.name == "one-segment" and rig.simulated and check_rigs([rig]) == []
    assert [t.name for t in rig.train] == ["random"]
    assert sorted(t.name for t in rig.test) == sorted(TEST_PROGRAMS[1])
    meta = json.loads((rig.test[0].path / "take.json").read_text())
    assert meta["seed"] == take_seed(0, meta["program"])
    assert meta["seconds"] == take_seconds(meta["program"], 1, True)
    assert all((t.path / "truth.npz").is_file() for t in rig.takes)
    assert rig.manipulator.magnet_layout is not None  # the nominal design, for notebook 06
    before = snapshot(root)
    write_data_folder(tmp_path / "sim", segments=(1,), progress=False)  # nothing to redo
    assert snapshot(root) == before
    # the take seeds of the earlier per-take pipeline: train 1000 s, tests offsets 101..
    assert take_seed(2, "train") == 2000 and take_seed(0, "combined") == 105
    assert take_seed(0, "twist-circle") == 101 and take_seed(0, "rotate") == 202


@pytest.mark.slow
def test_the_steps_write_under_out_and_nothing_under_a_read_only_data_folder(one_rig, tmp_path):
    data = shutil.copytree(one_rig[0], tmp_path / "data")
    before = snapshot(data)
    make_read_only(data)
    out = tmp_path / "out"
    try:
        rigs = pipeline.open_data(data, out)
        gt = pipeline.ground_truth(rigs, out)
        models = steps_04.train(rigs, out, epochs=5)
        shapes = steps_05.reconstruct(rigs, out)
    finally:
        make_writable(data)
    assert snapshot(data) == before
    rig = rigs[0]
    o = pipeline.rig_outputs(rig, out)
    for take in ("train-a", "twist-circle"):
        g = pd.read_csv(o.groundtruth / f"{take}.csv")
        assert list(g.columns) == [
            "seq", "t_us", "t_mocap_s", "q1_k1", "q1_k2", "q1_k3",
            "q1_k1_sd", "q1_k2_sd", "q1_k3_sd", "label", "status",
        ]  # fmt: skip
        assert set(g["label"]) <= {"ok", "uncertain", "bridged", "none"}
        assert (g["status"] == "ok").mean() > 0.8 and g["t_us"].max() < 2**32
        clock = json.loads((o.clock / f"{take}.json").read_text())
        assert clock["format"] == "hallnb-clock 1" and clock["take"] == take
        first = clock["offset_s"] + (1 + clock["drift_ppm"] * 1e-6) * clock["first_line_board_s"]
        assert g["t_mocap_s"].iloc[0] == pytest.approx(first, abs=1e-6)
        assert gt["one"][take].counts["valid_samples"] == (g["status"] == "ok").sum()
    pr = pd.read_csv(o.predictions / "twist-circle.csv")
    assert list(pr.columns) == [
        "seq", "t_us", "t_mocap_s", "q1_k1", "q1_k2", "q1_k3", "tip_x", "tip_y", "tip_z"
    ]  # fmt: skip
    ev = shapes["one", "twist-circle"]
    assert np.allclose(pr[["tip_x", "tip_y", "tip_z"]].to_numpy(), ev.shape.tip)
    assert o.model.is_file() and models["one"].path == o.model
    meta = models["one"].net.nets[0].metadata["trained_on"]
    assert meta["rig"] == "one" and meta["takes"] == ["train-a"] and meta["labels"] == "mocap"
    assert meta["source"] == "one: simulated takes train-a" and meta["device_seed"] == 0
    tips = steps_05.tip_table(shapes)
    assert list(tips.index) == [("one", "twist-circle")] and 0 < tips["mean"].iloc[0] < 5


@pytest.mark.slow
def test_a_take_without_ground_truth_is_left_out_with_its_reason(tmp_path):
    """A rotate take (the undeformed rod turned) has no strain signal to align the clocks
    with: notebook 03 says why it has no ground truth and the rest goes on."""
    rig = make_rig(
        tmp_path / "data",
        "one",
        1,
        {"train-a": ("train", "train", 30.0, 0), "rotate": ("test", "rotate", 20.0, 202)},
    )
    rigs = find_rigs(rig)
    done = pipeline.process_rig(rigs[0], tmp_path / "out")
    assert set(done) == {"train-a"}
    why = pipeline.rig_outputs(rigs[0], tmp_path / "out").failed("rotate").read_text()
    assert "field does not follow the tracked strains" in why
    tables = pipeline.rig_tables(rigs[0], tmp_path / "out")  # current: nothing redone
    assert set(tables) == {"train-a"}


def test_out_inside_the_data_folder_or_a_linked_take_or_holding_it_is_refused(one_rig, tmp_path):
    data = shutil.copytree(one_rig[0], tmp_path / "data")
    elsewhere = shutil.move(data / "one" / "test" / "twist-circle", tmp_path / "elsewhere")
    (data / "one" / "test" / "twist-circle").symlink_to(elsewhere)
    for bad in (
        data,
        data / "one" / "results",
        data.parent,
        data / "one" / "test" / "twist-circle" / "out2",  # through the link
        tmp_path / "elsewhere" / "out2",  # the linked take itself
    ):
        with pytest.raises(InputError, match="--out"):
            reproduce(data_dir=data, out=bad, write_report=False, log=lambda m: None)
    (tmp_path / "a-file").write_text("x")
    for bad in (tmp_path / "a-file", tmp_path / "a-file" / "sub"):
        with pytest.raises(InputError, match=r"--out .*: expected a folder, but .* is a file"):
            reproduce(data_dir=data, out=bad, write_report=False, log=lambda m: None)
        # without --data too, before the paper's rigs are simulated
        said: list[str] = []
        with pytest.raises(InputError, match=r"--out .*: expected a folder, but .* is a file"):
            reproduce(out=bad, quick=True, write_report=False, log=said.append)
        assert not any("simulat" in m for m in said), said
    assert (tmp_path / "a-file").read_text() == "x"
    assert check_out_dir(data, tmp_path / "res") == (tmp_path / "res").resolve()
    assert not (tmp_path / "elsewhere" / "out2").exists()
    # one file of a take linked in from a folder that --out would hold
    take = data / "one" / "train" / "train-a"
    (tmp_path / "res" / "kept").mkdir(parents=True)
    moved = shutil.move(take / "motive.csv", tmp_path / "res" / "kept" / "motive.csv")
    (take / "motive.csv").symlink_to(moved)
    with pytest.raises(InputError, match=r"--out .*motive\.csv is a link into it"):
        check_out_dir(data, tmp_path / "res")
    assert check_out_dir(data, tmp_path / "res" / "other") == (tmp_path / "res" / "other").resolve()
    # a whole take linked in from a folder that --out would hold
    (take / "motive.csv").unlink()
    shutil.move(moved, take / "motive.csv")
    shutil.move(take, tmp_path / "res" / "kept" / "train-a")
    take.symlink_to(tmp_path / "res" / "kept" / "train-a")
    with pytest.raises(InputError, match=r"--out .*train-a is a link into it"):
        check_out_dir(data, tmp_path / "res")


def test_reproduce_with_data_reports_problems_before_any_notebook_runs(one_rig, tmp_path):
    data = shutil.copytree(one_rig[0], tmp_path / "data")
    (data / "one" / "test" / "twist-circle" / "motive.csv").unlink()
    (data / "one" / "train" / "train-a" / "motive.csv").write_text("")
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"2 problem\(s\), nothing was run:\n") as exc:
        reproduce(data_dir=data, out=out, write_report=False, log=lambda m: None)
    assert "no motive.csv" in str(exc.value) and "train-a" in str(exc.value)
    assert not out.exists()
