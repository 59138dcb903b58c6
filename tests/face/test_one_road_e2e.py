"""``hallnb reproduce --data`` on a small simulated rig in the data-folder layout, read-only."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from hallnb.face.cli import main
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.sim import load_truth
from hallnb.shape.reconstruct import reconstruct
from tests.rigs import make_read_only, make_rig, make_writable, snapshot


@pytest.mark.slow
def test_reproduce_on_a_read_only_rig_folder_gives_its_own_numbers_and_files(tmp_path, capsys):
    data, truth_dir, out = tmp_path / "data", tmp_path / "truth", tmp_path / "out"
    make_rig(
        data,
        "one",
        1,
        {
            "train-a": ("train", "train", 40.0, 0),
            "twist-circle": ("test", "twist-circle", 20.0, 101),
        },
        truth_dir,
    )
    make_rig(
        data,
        "three",
        3,
        {"train-a": ("train", "train", 40.0, 0), "cs-y": ("test", "cs-y", 20.0, 101)},
        truth_dir,
    )
    before = snapshot(data)
    make_read_only(data)
    try:
        rc = main(
            [
                *("reproduce", "--quick", "--no-progress", "--data", str(data), "--out", str(out)),
                *("--only", "02", "03", "04", "05", "06", "-p", "epochs=8"),
            ]
        )
    finally:
        make_writable(data)
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert snapshot(data) == before
    # no simulator output in OUT: no simulated take folders, no truth, no sim-named file
    assert not list(out.rglob("truth.npz")) and not list(out.rglob("take.json"))
    assert not [p for p in out.rglob("*") if p.name.startswith("sim-")]
    assert not list(out.rglob("serial.summary.json"))  # the simulated board was not recorded
    assert "06_calibrated_inversion: runs on the simulator only" in printed
    tables = out / "tables"
    for take in ("train-a", "twist-circle"):
        gt = pd.read_csv(tables / "groundtruth" / "one" / f"{take}.csv")
        clock = json.loads((tables / "clock" / "one" / f"{take}.json").read_text())
        tr = load_truth(truth_dir / "one" / f"{take}.npz")
        # the clock map against the simulator's (board stamp -> mocap time of the sample)
        k = np.searchsorted(tr["sensor_seq"], gt["seq"].to_numpy())
        assert np.all(tr["sensor_seq"][k] == gt["seq"].to_numpy())
        assert np.all(tr["sensor_t_us"][k] % 2**32 == gt["t_us"].to_numpy())
        clock_err = gt["t_mocap_s"].to_numpy() - tr["sensor_t_meas"][k]
        assert abs(np.median(clock_err)) < 0.005, clock["offset_s"]  # 5 ms
        ok = (gt["status"] == "ok").to_numpy()
        assert ok.mean() > 0.8
        q_gt = gt[["q1_k1", "q1_k2", "q1_k3"]].to_numpy()[ok]
        q_true = tr["sensor_pcas"][k][ok, 0]
        rms = np.sqrt(np.mean((q_gt - q_true) ** 2, axis=0))
        assert np.all(rms < 1.5), rms  # rad/m, ground truth against the truth
    pr = pd.read_csv(tables / "predictions" / "one" / "twist-circle.csv")
    tr = load_truth(truth_dir / "one" / "twist-circle.npz")
    k = np.searchsorted(tr["sensor_seq"], pr["seq"].to_numpy())
    q_true = tr["sensor_pcas"][k][:, 0]
    mae = np.mean(np.abs(pr[["q1_k1", "q1_k2", "q1_k3"]].to_numpy() - q_true), axis=0)
    assert np.all(mae < 3.0), mae  # rad/m, a short training take and a few epochs
    # the predicted tip against the tip of the true strains (eq. 2 and 4, the rod's frame)
    man = Manipulator.load(data / "one" / "manipulator.json")
    tip_true = reconstruct(man, tr["sensor_pcas"][k]).tip
    err_mm = 1e3 * np.linalg.norm(pr[["tip_x", "tip_y", "tip_z"]].to_numpy() - tip_true, axis=1)
    assert np.mean(err_mm) < 5.0, np.mean(err_mm)
    # the three-segment rig: eq. (7) ground truth and predictions against the truth
    for take in ("train-a", "cs-y"):
        gt = pd.read_csv(tables / "groundtruth" / "three" / f"{take}.csv")
        tr = load_truth(truth_dir / "three" / f"{take}.npz")
        k = np.searchsorted(tr["sensor_seq"], gt["seq"].to_numpy())
        assert np.all(tr["sensor_seq"][k] == gt["seq"].to_numpy())
        clock_err = gt["t_mocap_s"].to_numpy() - tr["sensor_t_meas"][k]
        assert abs(np.median(clock_err)) < 0.01  # 10 ms on a 20-40 s take
        ok = (gt["status"] == "ok").to_numpy()
        assert ok.mean() > 0.8
        cols = [f"q{i}_k{a}" for i in (1, 2, 3) for a in (1, 2, 3)]
        q_gt = gt[cols].to_numpy()[ok].reshape(-1, 3, 3)
        med = np.median(np.abs(q_gt - tr["sensor_pcas"][k][ok]), axis=0)
        assert np.all(med < 2.0), med  # rad/m per segment and axis (PCAS model error)
    pr = pd.read_csv(tables / "predictions" / "three" / "cs-y.csv")
    tr = load_truth(truth_dir / "three" / "cs-y.npz")
    k = np.searchsorted(tr["sensor_seq"], pr["seq"].to_numpy())
    cols = [f"q{i}_k{a}" for i in (1, 2, 3) for a in (1, 2, 3)]
    mae = np.mean(np.abs(pr[cols].to_numpy().reshape(-1, 3, 3) - tr["sensor_pcas"][k]), axis=0)
    assert np.all(mae < 4.0), mae
    r03 = json.loads((tables / "results_03_ground_truth.json").read_text())
    assert r03["marker_layout_check"]["three"]["warnings"] == []  # the default layout
    # the report's numbers are the rig's, and say so
    r05 = json.loads((tables / "results_05_shape_reconstruction.json").read_text())
    assert r05["source"] == f"your takes in {data.resolve()}"
    assert list(r05["rigs"]["one"]["takes"]) == ["twist-circle"]
    r04 = json.loads((tables / "results_04_strain_network.json").read_text())
    assert r04["rigs"]["one"]["test_out_of_range_fraction"]["twist-circle"] < 0.9
    report = (out / "report.md").read_text()
    assert f"your takes in {data.resolve()}" in report
