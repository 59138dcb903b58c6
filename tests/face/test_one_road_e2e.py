"""``hallnb reproduce --data`` on a data folder from outside the project (docs/data.md).

The folder holds a one-segment and a three-segment rig as a lab would record them: each
simulated with a device seed, marker layout, clock drift and body offsets of its own (not
the simulator's defaults), then the truth and ``take.json`` moved out and the folder made
read-only. Notebooks 02-05 run on it at their quick sizes; the truth kept aside scores
what they wrote. These runs take minutes: they are marked slow.
"""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pandas as pd
import pytest

from hallnb.face.cli import main
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.sim import read_truth
from hallnb.shape.reconstruct import reconstruct
from tests.face.test_reproduce import figure_groups
from tests.rigs import make_read_only, make_rig, make_writable, snapshot

pytestmark = pytest.mark.slow

#: The rigs: name -> (segments, takes, device). The rotate take turns the undeformed rod:
#: notebook 02 checks the Earth's field on it; notebook 03 warns that it leaves the rigid
#: bodies' offsets undetermined and gives it no ground truth (its field does not follow
#: the tracked strains), so notebooks 04 and 05 leave it out.
RIGS = {
    "lab-one": (
        1,
        {
            "train-a": ("train", "train", 30.0, 3),
            "twist-circle": ("test", "twist-circle", 20.0, 4),
            "rate": ("test", "rate", 20.0, 5),
            "rotate": ("test", "rotate", 15.0, 6),
        },
        {"device_seed": 7, "clock_drift_ppm": 80.0, "body_pivot_max": 6e-3,
         "tip_body_turn_max": float(np.deg2rad(15.0))},
    ),
    "lab-three": (
        3,
        {"train-a": ("train", "train", 30.0, 3), "cs-y": ("test", "cs-y", 15.0, 4)},
        {"device_seed": 11, "marker_layout": "spread", "clock_drift_ppm": -60.0,
         "body_pivot_max": 6e-3, "base_body_turn_max": float(np.deg2rad(15.0))},
    ),
}  # fmt: skip


@pytest.fixture(scope="module")
def outside(tmp_path_factory):
    """The read-only data folder and the truth kept aside (``<truth>/<rig>/<take>.npz``)."""
    base = tmp_path_factory.mktemp("outside")
    data, truth = base / "data", base / "truth"
    for name, (segments, takes, device) in RIGS.items():
        make_rig(data, name, segments, takes, truth, **device)
    before = snapshot(data)
    make_read_only(data)
    yield data, truth, before
    make_writable(data)


def _run(argv, capsys):
    rc = main(["reproduce", "--quick", "--no-progress", *argv])
    printed = capsys.readouterr()
    assert rc == 0, printed.out[-3000:] + printed.err[-3000:]
    return printed.out


@pytest.fixture(scope="module")
def run(outside, tmp_path_factory):
    """Notebooks 02-05 on the folder (5 epochs): ``(out, printed)``."""
    data, _, _ = outside
    out = tmp_path_factory.mktemp("run") / "out"
    buf = io.StringIO()  # module scope: no capsys
    with contextlib.redirect_stdout(buf):
        rc = main(
            [
                *("reproduce", "--quick", "--no-progress", "--data", str(data), "--out", str(out)),
                *("--only", "02", "03", "04", "05", "-p", "epochs=5"),
            ]
        )
    assert rc == 0, buf.getvalue()[-5000:]
    return out, buf.getvalue()


def test_the_data_folder_is_left_as_it_was_and_nothing_is_simulated(outside, run):
    data, _, before = outside
    out, printed = run
    assert snapshot(data) == before
    # no simulator output in OUT: no simulated data folder, no truth, no recording
    assert not (out / "data" / "simulated").exists() and "simulating" not in printed
    assert not list(out.rglob("truth.npz")) and not list(out.rglob("take.json"))
    assert not (out / "recordings").exists() and not list(out.rglob("serial.summary.json"))
    manifest = json.loads((out / "run.json").read_text())
    assert [r["notebook"] for r in manifest["runs"]] == [
        "02_acquisition", "03_ground_truth", "04_strain_network", "05_shape_reconstruction"
    ]  # fmt: skip
    assert manifest["runs"][0]["parameters"]["port"] is None  # port=None reached 02
    assert manifest["rigs"] == [
        {"name": "lab-one", "segments": 1, "simulated": False},
        {"name": "lab-three", "segments": 3, "simulated": False},
    ]
    r02 = json.loads((out / "tables" / "results_02_acquisition.json").read_text())
    assert "recording" not in r02 and "earth_field_truth" not in r02
    earth = r02["earth_field_measured"]  # the rotate take: orientation alone, measured
    assert earth["orientation"]["source"].startswith("lab-one: recorded takes train-a, rotate")
    assert 5 < earth["orientation"]["ours"] < 100 < earth["deformation"]["ours"]  # uT
    r03 = json.loads((out / "tables" / "results_03_ground_truth.json").read_text())
    assert "field does not follow" in r03["rigs"]["lab-one"]["rotate"]["no_ground_truth"]
    # the truth sections say in one line that there is nothing to score
    for stem in ("03_ground_truth", "04_strain_network", "05_shape_reconstruction"):
        cells = json.loads((out / "executed" / f"{stem}.ipynb").read_text())["cells"]
        text = "".join("".join(o.get("text", "")) for c in cells for o in c.get("outputs", []))
        assert "no take has a truth file" in text, stem


def _figures(rig, takes):
    tests = [t for t, (role, *_) in takes.items() if role == "test" and t != "rotate"]
    names = [f"02_fields_{rig}_{t}" for t in takes]
    with_gt = [t for t in takes if t != "rotate"]
    names += [f"03_{k}_{rig}_{t}" for t in with_gt for k in ("alignment", "labels")]
    names += [f"04_training_curve_{rig}", f"04_error_histogram_{rig}"]
    names += [f"04_timeseries_{rig}_{t}" for t in tests]
    names += [f"05_{k}_{rig}_{t}" for t in tests for k in ("snapshots", "errors")]
    return names


def test_each_rig_has_the_figures_of_each_notebook_in_the_report_under_its_name(run):
    out, _ = run
    figs, groups = figure_groups((out / "report.md").read_text())
    for rig, (_, takes, _) in RIGS.items():
        want = _figures(rig, takes)
        for name in want:
            assert (out / "figures" / f"{name}.png").is_file(), name
            assert f"![{name}](figures/{name}.png)" in figs, name
        assert set(want) <= set(groups[f"rig {rig}"]), rig
    assert "04_strain_rate_lab-one" in groups["rig lab-one"]  # its rate take
    assert not [n for g in groups.values() for n in g if n.startswith(("03", "04", "05"))
                and n.endswith("_rotate")]  # no ground truth  # fmt: skip
    assert not [p for p in (out / "figures").iterdir() if "truth" in p.name]  # no truth
    assert "05_animation_lab-three_cs-y" in groups["rig lab-three"]


def test_every_notebooks_warnings_are_in_the_report(run):
    out, _ = run
    manifest = json.loads((out / "run.json").read_text())
    report = (out / "report.md").read_text()
    warned = [r for r in manifest["runs"] if r["warnings"]]
    assert "03_ground_truth" in [r["notebook"] for r in warned]  # the rotate take's offsets
    section = report[report.index("## Warnings") :]
    for r in warned:
        assert f"### {r['notebook']} (seed 0)" in section
        for w in r["warnings"]:
            assert f"- {' '.join(w.split()).replace('|', '/')[:397]}" in section
    assert any("rotate/motive.csv" in w and "poorly determined" in w
               for r in warned for w in r["warnings"])  # fmt: skip


def test_the_rigs_numbers_against_the_truth_kept_aside(outside, run):
    data, truth_dir, _ = outside
    out, _ = run
    tables = out / "tables"
    for take in ("train-a", "twist-circle"):
        gt = pd.read_csv(tables / "groundtruth" / "lab-one" / f"{take}.csv")
        tr = read_truth(truth_dir / "lab-one" / f"{take}.npz")
        # the clock map against the simulator's (board stamp -> mocap time of the sample)
        k = np.searchsorted(tr["sensor_seq"], gt["seq"].to_numpy())
        assert np.all(tr["sensor_seq"][k] == gt["seq"].to_numpy())
        assert np.all(tr["sensor_t_us"][k] % 2**32 == gt["t_us"].to_numpy())
        clock_err = gt["t_mocap_s"].to_numpy() - tr["sensor_t_meas"][k]
        assert abs(np.median(clock_err)) < 0.005  # 5 ms
        ok = (gt["status"] == "ok").to_numpy()
        assert ok.mean() > 0.8
        q_gt = gt[["q1_k1", "q1_k2", "q1_k3"]].to_numpy()[ok]
        rms = np.sqrt(np.mean((q_gt - tr["sensor_pcas"][k][ok, 0]) ** 2, axis=0))
        assert np.all(rms < 1.5), rms  # rad/m, ground truth against the truth
    pr = pd.read_csv(tables / "predictions" / "lab-one" / "twist-circle.csv")
    tr = read_truth(truth_dir / "lab-one" / "twist-circle.npz")
    k = np.searchsorted(tr["sensor_seq"], pr["seq"].to_numpy())
    q_true = tr["sensor_pcas"][k][:, 0]
    mae = np.mean(np.abs(pr[["q1_k1", "q1_k2", "q1_k3"]].to_numpy() - q_true), axis=0)
    assert np.all(mae < 3.0), mae  # rad/m, a short training take and a few epochs
    # the predicted tip against the tip of the true strains (eq. 2 and 4, the rod's frame)
    man = Manipulator.load(data / "lab-one" / "manipulator.json")
    tip_true = reconstruct(man, tr["sensor_pcas"][k]).tip
    err_mm = 1e3 * np.linalg.norm(pr[["tip_x", "tip_y", "tip_z"]].to_numpy() - tip_true, axis=1)
    assert np.mean(err_mm) < 5.0, np.mean(err_mm)
    # the three-segment rig (the spread markers): eq. (7) against the truth
    cols = [f"q{i}_k{a}" for i in (1, 2, 3) for a in (1, 2, 3)]
    for take in ("train-a", "cs-y"):
        gt = pd.read_csv(tables / "groundtruth" / "lab-three" / f"{take}.csv")
        tr = read_truth(truth_dir / "lab-three" / f"{take}.npz")
        k = np.searchsorted(tr["sensor_seq"], gt["seq"].to_numpy())
        assert np.all(tr["sensor_seq"][k] == gt["seq"].to_numpy())
        clock_err = gt["t_mocap_s"].to_numpy() - tr["sensor_t_meas"][k]
        assert abs(np.median(clock_err)) < 0.01  # 10 ms on a 15-30 s take
        ok = (gt["status"] == "ok").to_numpy()
        assert ok.mean() > 0.8
        q_gt = gt[cols].to_numpy()[ok].reshape(-1, 3, 3)
        med = np.median(np.abs(q_gt - tr["sensor_pcas"][k][ok]), axis=0)
        assert np.all(med < 2.0), med  # rad/m per segment and axis (PCAS model error)
    pr = pd.read_csv(tables / "predictions" / "lab-three" / "cs-y.csv")
    tr = read_truth(truth_dir / "lab-three" / "cs-y.npz")
    k = np.searchsorted(tr["sensor_seq"], pr["seq"].to_numpy())
    mae = np.mean(np.abs(pr[cols].to_numpy().reshape(-1, 3, 3) - tr["sensor_pcas"][k]), axis=0)
    assert np.all(mae < 4.0), mae
    # the report's numbers are the rigs', and say which takes they came from
    report = (out / "report.md").read_text()
    assert "| one segment: mean tip error |" in report
    assert "| mm | 05_shape_reconstruction | lab-one: recorded takes twist-circle |" in report
    assert "lab-three: recorded takes cs-y |" in report
    assert f"- data: {data.resolve()} (lab-one: 1 segment(s), recorded; lab-three: " in report
    r04 = json.loads((tables / "results_04_strain_network.json").read_text())
    assert r04["rigs"]["lab-one"]["out_of_range_fraction"]["twist-circle"] < 0.9
    assert r04["one_segment"]["strain_error_max"]["source"] == (
        "lab-one: recorded takes twist-circle"
    )


def test_with_only_a_one_segment_rig_the_three_segment_rows_are_left_out(outside, tmp_path, capsys):
    data, _, _ = outside
    out = tmp_path / "out"
    _run(["--data", str(data / "lab-one"), "--out", str(out), "--only", "02"], capsys)
    report = (out / "report.md").read_text()
    assert report.count("rig in this run's data") == 1
    assert "No three-segment rig in this run's data: its rows of the paper are left out." in report
    rows = [ln for ln in report.splitlines() if ln.startswith("| ")]
    assert not [r for r in rows if r.startswith(("| three segments", "| Table III"))]
    assert "| one segment: samples in the take |  | 28450 |" in report
    assert "| 02_acquisition | lab-one: recorded takes train-a |" in report
