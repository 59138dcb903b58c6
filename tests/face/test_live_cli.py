"""hallnb live: the simulated board through the driver into the live estimator."""

from __future__ import annotations

import numpy as np
import pytest

from hallnb.face.cli import main
from hallnb.face.cli.live import HallsimTruth
from hallnb.learn.strainnet import train_strainnet
from hallnb.rig.sim import read_truth, simulate

URL = "hallsim://?segments=1&program=twist-circle&seconds=20&seed=3&speed=0&faults=none"


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    return simulate(1, "twist-circle", 20.0, 3, 0, tmp_path_factory.mktemp("live") / "take")


@pytest.fixture(scope="module")
def model_file(take, tmp_path_factory):
    # a small network trained on the simulator's truth of the same device
    tr = read_truth(take)
    net, _ = train_strainnet(
        tr.sensor_B_true[:, 0], tr.sensor_pcas[:, 0], seed=0, epochs=40, time_limit=5.0
    )
    path = tmp_path_factory.mktemp("model") / "net.npz"
    net.save(path)
    return path


def test_truth_lookup_matches_the_take_of_the_same_seed(take):
    # the lookup re-simulates the stream; the take folder of the same seed is the oracle
    tr = read_truth(take)
    truth = HallsimTruth(URL)
    for k in (0, 450, 901, 1700):
        seq = int(tr.sensor_seq[k])
        np.testing.assert_allclose(truth.strains(seq), tr.sensor_u[k], atol=1e-12)
    with pytest.raises(Exception, match="no sample with seq"):
        truth.tip(-5)


def test_live_prints_tip_and_error(model_file, capsys):
    rc = main(["live", "--port", URL, "--model", str(model_file), "--seconds", "1.5"])
    out = capsys.readouterr().out
    assert rc == 0
    lines = out.splitlines()
    assert lines[0].startswith("# hallnb-fw 2 sensors=1")
    rows = [ln.split() for ln in lines if ln and ln[0] != "#" and not ln.lstrip().startswith("seq")]
    assert len(rows) >= 5
    vals = np.array([[float(x) for x in r] for r in rows])
    assert np.all(np.diff(vals[:, 0]) > 0)  # seq rising
    tip, true, err = vals[:, 2:5], vals[:, 5:8], vals[:, 8]
    np.testing.assert_allclose(err, np.linalg.norm(tip - true, axis=1), atol=0.02)
    # at rest (start of the program) the tip is 50 mm out along x, estimated and true
    np.testing.assert_allclose(true[0], [50.0, 0.0, 0.0], atol=0.05)
    assert np.abs(tip[0] - true[0]).max() < 5.0
    assert "tip error vs the simulator's truth: mean" in lines[-1]


def test_bad_model_file(tmp_path, capsys):
    bad = tmp_path / "net.npz"
    bad.write_text("not a network")
    assert main(["live", "--port", URL, "--model", str(bad), "--seconds", "1"]) == 1
    err = capsys.readouterr().err
    assert "hallnb live: error: --model" in err and str(bad) in err
    assert main(["live", "--port", URL, "--model", str(tmp_path / "none.npz")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_plot_without_a_display_prints(model_file, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    argv = ["live", "--port", URL, "--model", str(model_file), "--seconds", "0.5", "--plot"]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "no display; printing instead of plotting" in cap.err
    assert "frames; tip error vs the simulator's truth" in cap.out.splitlines()[-1]


def test_live_says_whether_the_model_is_of_the_ports_device(take, model_file, tmp_path, capsys):
    from hallnb.learn import read_strainnet, training_source

    net = read_strainnet(model_file)
    # the take folder of the same device says so; another device seed, or a file that
    # says nothing, is named as such
    for dev, expect in ((0, "the device this port simulates"), (7, "not the same device")):
        src = training_source(take, "truth")
        assert src["simulated"] and src["device_seed"] == 0 and src["segments"] == 1
        src["device_seed"] = dev
        net.metadata["trained_on"] = src
        path = tmp_path / f"net{dev}.npz"
        net.save(path)
        assert read_strainnet(path).metadata["trained_on"]["device_seed"] == dev
        assert main(["live", "--port", URL, "--model", str(path), "--seconds", "0.5"]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert lines[0].startswith("# hallnb-fw 2")
        assert (
            lines[1].startswith("# the model was trained on simulated device")
            and expect in lines[1]
        )
    assert main(["live", "--port", URL, "--model", str(model_file), "--seconds", "0.5"]) == 0
    assert "does not say which device" in capsys.readouterr().out
    recorded = tmp_path / "my-take"
    recorded.mkdir()
    assert training_source(recorded)["simulated"] is False
