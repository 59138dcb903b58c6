"""Notebook 06 on a small simulated rig: the steps on its labels, the scores against its
truth, and the notebook itself on a data folder without truth or without a magnet layout."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from hallnb.data.folder import find_rigs
from hallnb.evaluation import inversion as truth_06
from hallnb.evaluation.truth import truth_rows
from hallnb.face import steps_06
from hallnb.kernels.manipulator import Manipulator
from hallnb.learn import calibrate_rig
from hallnb.learn.estimators import ALL_TAKES
from hallnb.rig.sim import make_device, read_truth, simulate
from tests.rigs import snapshot

TAKES = {"random": ("train", "train", 30.0, 0), "twist-circle": ("test", "twist-circle", 12.0, 101)}
TINY = dict(fractions=(0.3, 1.0), max_frames=150, test_stride=4)


def write_rig(root, truth: bool = True, magnets: bool = True):
    """The one-segment rig of device 0 as a data folder (docs/data.md): ``root/one/``."""
    rig = root / "one"
    for take, (role, program, seconds, seed) in TAKES.items():
        folder = simulate(1, program, seconds, seed, 0, rig / role / take)
        shutil.move(folder / "manipulator.json", rig / "manipulator.json")
        if not truth:
            (folder / "truth.npz").unlink()
    if not magnets:
        man = Manipulator.load(rig / "manipulator.json")
        replace(man, magnet_layout=None).save(rig / "manipulator.json")
    return root


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Notebook 06's steps on the rig, at tiny sizes, with its truth."""
    root = tmp_path_factory.mktemp("inv")
    rigs = find_rigs(write_rig(root / "data"))
    out = root / "out"
    data = steps_06.load(rigs, out, **TINY)
    cals = steps_06.calibrate(data, calib_seconds=10.0)
    inversions = steps_06.invert(data, cals)
    curves = steps_06.learning_curves(data, seed=0, net_epochs=2)
    truth = truth_06.with_truth(data)
    return dict(data=data, cals=cals, inversions=inversions, curves=curves, truth=truth)


def test_with_truth_puts_the_simulators_truth_on_the_rows_used(run):
    d, tr = run["data"]["one"], run["truth"]["one"]
    take = d.rig.path / "train" / "random"
    truth = read_truth(take)
    idx = truth_rows(truth, d.t_board)
    assert np.all(idx >= 0) and len(idx) == len(d.B)
    np.testing.assert_array_equal(tr.q_train, truth.sensor_pcas[idx])
    # the rows' fields are the captured ones: the noise-free field is within a few uT
    t_test = d.tests["twist-circle"].t
    truth_t = read_truth(d.rig.path / "test" / "twist-circle")
    np.testing.assert_array_equal(
        tr.B_true["twist-circle"], truth_t.sensor_B_true[truth_rows(truth_t, t_test)]
    )
    assert np.abs(tr.B_true["twist-circle"] - d.tests["twist-circle"].B).max() < 20e-6
    # the true fabrication of truth.npz is the simulated device's
    assert tr.layouts == make_device(1, 0).layouts


def test_calibration_finds_the_true_fabrication_from_a_short_take(run):
    """10 s of the labels and of the true strains: both fits move h, d and J towards the
    device's true values (the tilt absorbs the unfitted magnet rotation)."""
    ct = truth_06.calibration_vs_truth(run["data"], run["cals"], run["truth"])
    tab = ct.tables["one"].loc[1]
    nominal_error = (tab["nominal"] - tab["true"]).abs()
    for p, tol in (("h", 0.1), ("d", 0.1), ("polarization", 0.03)):
        assert abs(tab.loc[p, "error (truth-calibrated)"]) < tol, tab
        assert abs(tab.loc[p, "error"]) < tol, tab
    assert abs(tab.loc["h", "error (truth-calibrated)"]) < nominal_error["h"]
    # the truth-calibrated column is calibrate_rig with the true strains, same options
    d, c = run["data"]["one"], run["cals"]["one"]
    again = calibrate_rig(d.rig.manipulator, d.B, run["truth"]["one"].q_train, **c.options)
    assert again[0].values() == ct.calibrations["one"][0].values()
    assert c.options["duration"] == 10.0 and abs(c.calibrations[0].n_frames - 10 * 90) <= 1


def test_stated_sigma_covers_the_noise_alone_on_a_simulated_take(run):
    ct = truth_06.calibration_vs_truth(run["data"], run["cals"], run["truth"])
    cov, twins = truth_06.coverage_vs_truth(
        run["data"], run["inversions"], run["cals"], ct, run["truth"]
    )
    assert set(twins) == {("one", "twist-circle")} and twins["one", "twist-circle"][0].q.shape[
        1:
    ] == (1, 3)
    levels = ["rig", "take", "calibration", "reference"]

    def rows(*key):
        return cov.xs(key, level=levels[: len(key)])

    for label in ("mocap-calibrated", "truth-calibrated"):
        within = rows("one", "twist-circle", label, "noise only")["within_1sigma"]
        assert np.all((within > 0.6) & (within < 0.76)), within
        z = rows("one", "twist-circle", label, "noise only")["rms_z"]
        np.testing.assert_allclose(z, 1.0, atol=0.15)
        # the model and calibration errors are not in the stated sigma
        truth = rows("one", "twist-circle", label, "simulator truth")["within_1sigma"]
        assert np.all(truth < 0.5), truth
    # the mocap-calibrated rows against the labels are the lab's own coverage table
    lab = steps_06.coverage(run["inversions"])
    np.testing.assert_allclose(
        rows("one", "twist-circle", "mocap-calibrated", "mocap")["within_1sigma"],
        lab.xs(("one", "twist-circle", "mocap"), level=[0, 1, 2])["within_1sigma"],
    )


def test_learning_curve_diagnostics_and_recorded_results(run):
    data, curves, truth = run["data"], run["curves"], run["truth"]
    full = truth_06.learning_curves_with_truth(data, curves, truth)["one"]
    keys = set(full.predictions)
    assert {e for e, _ in keys} == set(truth_06.ESTIMATOR_KEYS)
    assert {f for e, f in keys if e == "inversion (truth)"} == {1.0}  # truth_fractions of TINY
    assert {f for e, f in keys if e == "network (truth)"} == {0.3, 1.0}
    refs = truth_06.references(data, {"one": full}, truth)
    errors = steps_06.curve_table(data, {"one": full}, refs)
    shape = steps_06.shape_errors(data, {"one": full}, refs)
    ct = truth_06.calibration_vs_truth(data, run["cals"], truth)
    cov, _ = truth_06.coverage_vs_truth(data, run["inversions"], run["cals"], ct, truth)
    res = truth_06.truth_results(ct, cov, errors, shape)["vs_truth"]["one"]
    assert set(res) >= {"calibration_error", "coverage_1sigma", "tip_error_mean_mm"}
    assert "inversion_on_true_strains" in res and "network" in res
    got = res["network_on_true_strains"]["mocap"]["twist-circle"]["1"]["strain_error_mean"]["ours"]
    row = errors[(errors.estimator == "network (truth)") & (errors.reference == "mocap")
                 & (errors["take"] == "twist-circle") & (errors.fraction == 1.0)
                 & (errors.segment == "all")]  # fmt: skip
    assert got == row.mean_abs.tolist()
    assert list(res["network"]) == ["truth"]  # the labels' rows are the lab's, recorded there
    # learnt from the true strains, the inversion is close to them on the test take
    assert (
        max(res["inversion_on_true_strains"]["truth"][ALL_TAKES]["1"]["strain_error_mean"]["ours"])
        < 0.5
    )
    gt = truth_06.ground_truth_errors(data, truth)
    assert set(gt.index.get_level_values("take")) == {"random", "twist-circle"}
    assert gt.loc[("one", "random"), "n"].iloc[0] == len(data["one"].B)
    # the labels of a one-segment rig are close to the truth, with a small bias
    assert np.all(gt["mean_abs"] < 1.0) and np.all(gt["bias"].abs() < gt["mean_abs"])


def test_the_lab_results_name_their_source_and_paper(run):
    data, curves = run["data"], run["curves"]
    errors = steps_06.curve_table(data, curves)
    shape = steps_06.shape_errors(data, curves)
    cov = steps_06.coverage(run["inversions"])
    res = steps_06.results(data, run["cals"], run["inversions"], curves, errors, cov, shape)
    one = res["rigs"]["one"]
    assert one["source"] == "one: simulated takes random, twist-circle"
    net = one["network"]["mocap"]["twist-circle"]["1"]["strain_error_mean"]
    assert net["paper"] == [0.89, 0.82, 0.6] and len(net["ours"]) == 3
    assert set(one["coverage_1sigma"]) == {"twist-circle"}
    assert set(one["tip_error_mean_mm"]["twist-circle"]) == {"network", "inversion", "hybrid"}
    assert "vs_truth" not in res


# ----------------------------------------------------------------------------- the notebook
def run_notebook(data_dir, out, tmp_path):
    import papermill as pm

    from hallnb.face.outputs import results_path

    nb = steps_06.__file__.rsplit("/hallnb/", 1)[0] + "/notebooks/06_calibrated_inversion.ipynb"
    params = dict(data_dir=str(data_dir), out_dir=str(out), calib_seconds=10.0, net_epochs=2,
                  fractions=[0.3, 1.0], max_frames=150, test_stride=4)  # fmt: skip
    done = pm.execute_notebook(
        nb, str(tmp_path / "06.ipynb"), parameters=params, progress_bar=False, cwd=str(tmp_path)
    )
    printed = "".join("".join(o.get("text", "")) for c in done.cells for o in c.get("outputs", []))
    return printed, json.loads(results_path("06_calibration", out).read_text())


@pytest.mark.slow
def test_notebook_skips_a_rig_without_magnet_layout(tmp_path):
    data = write_rig(tmp_path / "data", truth=False, magnets=False)
    before = snapshot(data)
    printed, res = run_notebook(data, tmp_path / "out", tmp_path)
    assert steps_06.NO_LAYOUT.format(rig="one") in printed
    assert "no rig gives magnet_layout" in printed
    assert res["rigs"] == {} and "vs_truth" not in res
    assert not (tmp_path / "out" / "data" / "processed").exists()  # nothing processed for it
    assert snapshot(data) == before


@pytest.mark.slow
def test_notebook_on_a_rig_with_magnet_layout_and_no_truth(tmp_path):
    data = write_rig(tmp_path / "data", truth=False)
    assert not list(data.rglob("truth.npz"))
    before = snapshot(data)
    printed, res = run_notebook(data, tmp_path / "out", tmp_path)
    assert "no take has a truth file" in printed
    one = res["rigs"]["one"]
    assert one["source"] == "one: simulated takes random, twist-circle"
    assert set(one) >= {"network", "inversion", "hybrid", "coverage_1sigma", "tip_error_mean_mm"}
    assert "vs_truth" not in res
    assert (tmp_path / "out" / "figures" / "06_learning_curve_one.png").is_file()
    assert (tmp_path / "out" / "figures" / "06_inversion_one_twist-circle.png").is_file()
    assert snapshot(data) == before


def test_load_puts_the_training_takes_one_after_another(tmp_path, monkeypatch):
    """Two training takes on their own board clocks: the rows that train (valid, label not
    flagged) in the order of the takes' names, their time running on across the takes so
    that the first calib_seconds are the start of the recording."""
    import pandas as pd

    from hallnb.data.folder import Rig, Take
    from hallnb.data.tables import field_columns, strain_columns
    from hallnb.face import pipeline

    man = make_device(1, 0).manipulator
    man.save(tmp_path / "manipulator.json")

    def table(t0, n, flagged):
        df = pd.DataFrame({"t": t0 + np.arange(n) / 90.0, "valid": True, "label_status": 0})
        df.loc[flagged, "label_status"] = 1  # uncertain: left out
        for c in field_columns(1) + strain_columns(1):
            df[c] = 1e-3
        return df

    tables = {"a": table(100.0, 20, [3]), "b": table(5.0, 10, [])}
    monkeypatch.setattr(pipeline, "rig_tables", lambda rig, out_dir=None: tables)
    takes = tuple(Take(k, tmp_path / k, "train", tmp_path / "manipulator.json") for k in "ab")
    rig = Rig("r", tmp_path, tmp_path / "manipulator.json", takes, ())  # by name, as find_rigs
    d = steps_06.load([rig], tmp_path)["r"]
    assert d.takes == (("a", 19), ("b", 10)) and d.tests == {}
    np.testing.assert_allclose(d.t_board[:19], np.delete(tables["a"]["t"].to_numpy(), 3))
    np.testing.assert_allclose(d.t[:19], d.t_board[:19] - 100.0)
    np.testing.assert_allclose(d.t[19:], d.t[18] + np.arange(10) / 90.0)
    assert d.sizes == steps_06.sizes(1, True)
