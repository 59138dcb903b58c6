"""Tests of the strain network (hallnb.learn.strainnet) and its evaluation (hallnb.learn.metrics).

The oracle is the physics itself: fields from Magpylib (hallnb.physics.magnetics.field_at_sensor)
for random strains of the simulated rig's layout; the network has to invert that map.
"""

from __future__ import annotations

import shutil
import subprocess
import warnings
import zipfile

import numpy as np
import pytest
import torch

from hallnb.errors import HallnbError, InputError
from hallnb.learn import ModelFileError, TrainOptions, time_ordered_split
from hallnb.learn._mlp import (
    MinMaxScaler,
    forward,
    init_weights,
    jacobian,
    jtr,
    layer_shapes,
    unflatten,
)
from hallnb.learn.metrics import compare_with_paper, strain_errors
from hallnb.learn.numpy_net import _tanh_inplace
from hallnb.learn.plot import plot_error_histogram, plot_strain_timeseries, plot_training_curve
from hallnb.learn.strainnet import StrainNet, StrainNetSet, read_strainnet, train_strainnet
from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor
from hallnb.physics.mlx90393 import MLX90393Settings
from tests.conftest import MACHINE, ROUND_OFF, TIGHT

#: Strain range of the synthetic data (rad/m) and the stated accuracy of a trained net.
Q_RANGE = 20.0
LM_MEAN_ABS_TOL = 0.03  # rad/m, mean absolute test error after 60 LM epochs
LM_MAX_ABS_TOL = 0.3  # rad/m
F32_TOL = 1e-4  # relative to the strain range: float32 C evaluation against float64


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-Q_RANGE, Q_RANGE, (n, 3))
    return field_at_sensor(RIG_LAYOUT, q), q


@pytest.fixture(scope="module")
def trained() -> tuple[StrainNet, np.ndarray, np.ndarray]:
    B, q = _data(3000, seed=1)
    net, split = train_strainnet(
        B, q, epochs=60, seed=3, layout=RIG_LAYOUT, sensor=MLX90393Settings()
    )
    return net, B[split.test], q[split.test]


def test_jacobian_matches_autograd() -> None:
    shapes = layer_shapes(3, (10, 8, 6), 3)
    theta = init_weights(shapes, torch.Generator().manual_seed(0))
    x = torch.randn(7, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    y, J = jacobian(unflatten(theta, shapes), x)
    J_ref = torch.func.jacrev(lambda t: forward(unflatten(t, shapes), x))(theta)
    assert J.shape == (7, 3, 203)
    torch.testing.assert_close(J, J_ref, rtol=0, atol=1e-13)
    torch.testing.assert_close(y, forward(unflatten(theta, shapes), x))


def test_scaler_is_mapminmax() -> None:
    x = np.array([[0.0, 5.0, 1.0], [2.0, 7.0, 1.0], [1.0, 6.0, 1.0]])
    s = MinMaxScaler.fit(x)
    y = s.apply(x)
    np.testing.assert_allclose(y[:, :2], [[-1, -1], [1, 1], [0, 0]])
    np.testing.assert_allclose(s.reverse(y), x)  # constant axis passes through


def test_lm_inverts_the_physics(trained) -> None:
    net, B_test, q_test = trained
    assert net.n_params == 203
    err = strain_errors(q_test, net.predict(B_test))
    assert (err["mean_abs"] < LM_MEAN_ABS_TOL).all(), err
    assert (err["max_abs"] < LM_MAX_ABS_TOL).all(), err
    h = net.history
    assert h.method == "lm" and 1 <= h.best_epoch <= h.epochs <= 60
    assert h.val_mse[h.best_epoch - 1] == min(h.val_mse)


def test_lm_beats_adam_in_the_same_epochs() -> None:
    B, q = _data(1500, seed=2)
    epochs = 40
    lm, _ = train_strainnet(B, q, epochs=epochs, max_fail=epochs, seed=0)
    adam, _ = train_strainnet(B, q, method="adam", lr=1e-2, epochs=epochs, max_fail=epochs, seed=0)
    assert lm.history.best_val_mse * 10 < adam.history.best_val_mse, (
        lm.history.best_val_mse,
        adam.history.best_val_mse,
    )


def test_lbfgs_option_trains() -> None:
    B, q = _data(800, seed=4)
    net, _ = train_strainnet(B, q, method="lbfgs", epochs=8, seed=0)
    assert net.history.method == "lbfgs"
    assert net.history.best_val_mse < 0.1 * net.history.initial_val_mse


def test_stops_on_time_limit_and_restores_threads() -> None:
    B, q = _data(300, seed=9)
    threads = torch.get_num_threads()
    net, _ = train_strainnet(B, q, time_limit=0.0, threads=1)
    assert net.history.stop_reason == "time" and net.history.epochs == 1
    assert torch.get_num_threads() == threads


def test_same_seed_same_weights_other_seed_not() -> None:
    B, q = _data(600, seed=5)
    a, _ = train_strainnet(B, q, epochs=5, seed=11)
    b, _ = train_strainnet(B, q, epochs=5, seed=11)
    c, _ = train_strainnet(B, q, epochs=5, seed=12)
    assert torch.equal(a.theta, b.theta)
    assert not torch.equal(a.theta, c.theta)
    a2, _ = train_strainnet(B, q, method="adam", epochs=2, seed=11)
    b2, _ = train_strainnet(B, q, method="adam", epochs=2, seed=11)
    assert torch.equal(a2.theta, b2.theta)


def test_splits_follow_time() -> None:
    s = time_ordered_split(1000)
    idx = [np.arange(1000)[p] for p in (s.train, s.val, s.test)]
    assert s.sizes() == (700, 150, 150)
    assert idx[0].max() < idx[1].min() and idx[1].max() < idx[2].min()
    assert sum(len(i) for i in idx) == 1000
    g = time_ordered_split(1000, gap=10)
    gi = [np.arange(1000)[p] for p in (g.train, g.val, g.test)]
    assert gi[1].min() - gi[0].max() == 11 and gi[2].min() - gi[1].max() == 11
    with pytest.raises(InputError, match="too few"):
        time_ordered_split(3)
    with pytest.raises(InputError, match="fractions"):
        time_ordered_split(100, (0.5, 0.5))


def test_fit_without_validation_keeps_the_last_frames() -> None:
    B, q = _data(400, seed=6)
    net = StrainNet().fit(B, q, epochs=2)
    assert net.history.n_train + net.history.n_val == 400
    lo, hi = net.input_range  # the scaling saw only the first (training) frames
    n_tr = net.history.n_train
    np.testing.assert_array_equal(lo, B[:n_tr].min(axis=0))
    np.testing.assert_array_equal(hi, B[:n_tr].max(axis=0))


def test_predict_batch_equals_loop_and_torch_module(trained) -> None:
    net, B_test, _ = trained
    q = net.predict(B_test[:20])
    loop = np.array([net.predict(b) for b in B_test[:20]])
    np.testing.assert_allclose(q, loop, rtol=0, atol=ROUND_OFF)
    with torch.no_grad():
        qt = net.torch_module()(torch.as_tensor(B_test[:20])).numpy()
    np.testing.assert_allclose(q, qt, rtol=0, atol=TIGHT)
    assert net.predict(B_test[:6].reshape(2, 3, 3)).shape == (2, 3, 3)
    a = np.array([-1e3, -30.0, -1.0, -1e-9, 0.0, 1e-9, 0.5, 30.0, 1e3])
    ref = np.tanh(a)
    _tanh_inplace(a)
    np.testing.assert_allclose(a, ref, rtol=MACHINE, atol=4e-16)


def test_save_load_round_trip(trained, tmp_path) -> None:
    net, B_test, _ = trained
    path = net.save(tmp_path / "net.npz")
    back = StrainNet.load(path)
    np.testing.assert_array_equal(back.predict(B_test), net.predict(B_test))
    assert back.hidden == net.hidden and back.range_margin == net.range_margin
    assert back.metadata["train_data_sha256"] == net.metadata["train_data_sha256"]
    assert back.metadata["layout"]["d"] == RIG_LAYOUT.d
    assert back.metadata["sensor"]["gain"] == 0
    assert back.metadata["versions"]["torch"] == torch.__version__
    assert back.history.val_mse == net.history.val_mse
    assert isinstance(read_strainnet(path), StrainNet)
    with zipfile.ZipFile(path) as z:  # plain arrays only, no pickled objects
        assert all(n.endswith(".npy") for n in z.namelist())


def test_tampered_or_wrong_files(trained, tmp_path) -> None:
    net, _, _ = trained
    path = net.save(tmp_path / "net.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["theta"] = arrays["theta"].copy()
    arrays["theta"][5] += 1e-3
    bad = tmp_path / "tampered.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ModelFileError, match="checksum mismatch"):
        StrainNet.load(bad)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ModelFileError, match="not a hallnb strain-network file"):
        StrainNet.load(cut)
    text = tmp_path / "notes.npz"
    text.write_text("hello\n")
    with pytest.raises(ModelFileError, match="not a hallnb strain-network file"):
        StrainNet.load(text)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ModelFileError, match="no header"):
        StrainNet.load(other)
    with pytest.raises(ModelFileError, match="no such file"):
        StrainNet.load(tmp_path / "missing.npz")
    with pytest.raises(ModelFileError, match="expected a set"):
        StrainNetSet.load(path)
    assert issubclass(ModelFileError, HallnbError)


def test_bad_inputs_raise_clear_errors(trained) -> None:
    net, B_test, _ = trained
    with pytest.raises(InputError, match=r"expected shape \(\.\.\., 3\), got \(5, 2\)"):
        net.predict(np.zeros((5, 2)))
    nan = B_test[:4].copy()
    nan[2, 1] = np.nan
    with pytest.raises(InputError, match="1 NaN"):
        net.predict(nan)
    with pytest.raises(InputError, match="not trained"):
        StrainNet().predict(B_test)
    with pytest.raises(InputError, match="same number of frames"):
        StrainNet().fit(B_test[:10], B_test[:9])
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        StrainNet().fit(B_test[:12].reshape(2, 2, 3, 3), B_test[:12].reshape(2, 2, 3, 3))
    with pytest.raises(InputError, match="method"):
        TrainOptions(method="sgd")
    with pytest.raises(InputError, match="hidden"):
        StrainNet(hidden=(10, 0))
    with pytest.raises(InputError, match="training options"):
        StrainNet().fit(B_test[:20], B_test[:20], epoch=3)


def test_out_of_range_is_flagged(trained) -> None:
    net, B_test, _ = trained
    lo, hi = net.input_range
    _, flags = net.predict_with_flags(B_test)
    inside = np.all((B_test >= lo) & (B_test <= hi), axis=1)
    assert not flags[inside].any()
    far = np.array([hi + 0.5 * (hi - lo), lo, [lo[0], hi[1] + 0.2 * (hi - lo)[1], lo[2]]])
    near = lo + 0.5 * (hi - lo) + [0.0, 0.0, 0.52 * (hi - lo)[2]]  # inside the 5% margin
    q, flags = net.predict_with_flags(np.vstack([far, near]))
    assert flags.tolist() == [True, False, True, False]
    assert q.shape == (4, 3)


def test_c_header_compiles_and_matches(trained, tmp_path) -> None:
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        pytest.skip("no C compiler on this machine")
    net, B_test, q_test = trained
    (tmp_path / "net.h").write_text(net.c_header("seg"))
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "net.h"\n'
        "int main(void) { float B[3], q[3];\n"
        '  while (scanf("%f %f %f", &B[0], &B[1], &B[2]) == 3) {\n'
        '    seg_eval(B, q); printf("%.9g %.9g %.9g\\n", q[0], q[1], q[2]); }\n'
        "  return 0; }\n"
    )
    exe = tmp_path / "net"
    subprocess.run(
        [gcc, "-std=c99", "-Wall", "-Werror", "-O2", "-o", str(exe), "main.c", "-lm"],
        cwd=tmp_path,
        check=True,
    )
    B = B_test[:200]
    text = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in B) + "\n"
    out = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True)
    q_c = np.array([[float(v) for v in line.split()] for line in out.stdout.splitlines()])
    span = q_test.max() - q_test.min()
    np.testing.assert_allclose(q_c, net.predict(B), rtol=0, atol=F32_TOL * span)
    # whole-number weights (an untrained net's zero biases) must still be C literals
    raw = StrainNet().fit(B_test[:30], q_test[:30], epochs=1)
    theta = raw.theta.clone()
    theta[:4] = torch.tensor([0.0, 1.0, -2.0, 1e-30])
    raw._set(theta, raw.x_scaler, raw.y_scaler)
    (tmp_path / "net.h").write_text(raw.c_header("seg"))
    subprocess.run(
        [gcc, "-std=c99", "-Wall", "-Werror", "-o", str(exe), "main.c", "-lm"],
        cwd=tmp_path,
        check=True,
    )


def test_torchscript_and_export(trained, tmp_path) -> None:
    net, B_test, _ = trained
    ts = net.export_torchscript(tmp_path / "net.ts")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.load is deprecated
        mod = torch.jit.load(str(ts))
    with torch.no_grad():
        q_ts = mod(torch.as_tensor(B_test)).numpy()
    np.testing.assert_allclose(q_ts, net.predict(B_test), rtol=0, atol=TIGHT)
    ep = torch.export.load(str(net.export_program(tmp_path / "net.pt2")))
    with torch.no_grad():
        q_ep = ep.module()(torch.as_tensor(B_test[:7])).numpy()
    np.testing.assert_allclose(q_ep, net.predict(B_test[:7]), rtol=0, atol=TIGHT)


def test_strain_net_set(tmp_path) -> None:
    B1, q1 = _data(500, seed=7)
    layout2 = RIG_LAYOUT.with_(theta=np.deg2rad(55.0))
    q2 = np.random.default_rng(8).uniform(-Q_RANGE, Q_RANGE, (500, 3))
    B = np.stack([B1, field_at_sensor(layout2, q2)], axis=1)
    q = np.stack([q1, q2], axis=1)
    nets, split = train_strainnet(B, q, epochs=3, layout=[RIG_LAYOUT, layout2])
    assert isinstance(nets, StrainNetSet) and len(nets) == 2
    pred = nets.predict(B[split.test])
    assert pred.shape == (len(range(*split.test.indices(500))), 2, 3)
    np.testing.assert_array_equal(pred[:, 1], nets[1].predict(B[split.test][:, 1]))
    assert nets[1].metadata["layout"]["theta"] == pytest.approx(np.deg2rad(55.0))
    assert nets.out_of_range(B[:4]).shape == (4, 2)
    back = read_strainnet(nets.save(tmp_path / "set.npz"))
    assert isinstance(back, StrainNetSet)
    np.testing.assert_array_equal(back.predict(B), nets.predict(B))
    header = nets.c_header("rod")
    assert "rod_seg1_eval" in header and "rod_seg2_eval" in header
    with pytest.raises(InputError, match=r"\(\.\.\., 2, 3\)"):
        nets.predict(B[:, 0])
    with pytest.raises(ModelFileError, match="one network"):
        StrainNet.load(tmp_path / "set.npz")


def test_error_metrics_closed_form_and_paper_frame() -> None:
    q_true = np.zeros((4, 3))
    q_pred = np.array([[1.0, 0, 0], [-3.0, 0, 2], [0, 0, 0], [0, 4.0, 0]])
    e = strain_errors(q_true, q_pred)
    np.testing.assert_allclose(e["max_abs"], [3.0, 4.0, 2.0])
    np.testing.assert_allclose(e["mean_abs"], [1.0, 1.0, 0.5])
    np.testing.assert_allclose(e["rmse"], np.sqrt([10 / 4, 16 / 4, 4 / 4]))
    two = np.stack([q_pred, 2 * q_pred], axis=1)
    per = strain_errors(np.zeros_like(two), two, per_segment=True)
    np.testing.assert_allclose(per.loc[2, "max_abs"], [6.0, 8.0, 4.0])
    cmp_ = compare_with_paper(e, "three segments")
    assert cmp_["max_abs paper"].tolist() == [5.17, 4.61, 3.39]
    assert cmp_["mean_abs paper"].tolist() == [0.73, 0.48, 0.53]
    one = compare_with_paper(e, "one segment")
    assert one["max_abs paper"].tolist() == [3.0, 3.4, 3.0]
    assert one["mean_abs paper"].tolist() == [0.89, 0.82, 0.6]
    with pytest.raises(InputError, match="case"):
        compare_with_paper(e, "two segments")
    with pytest.raises(InputError, match="same shape"):
        strain_errors(q_true, q_pred[:3])


def test_figures(trained, tmp_path) -> None:
    net, B_test, q_test = trained
    t = np.arange(len(q_test)) / 90.0
    q_hat = net.predict(B_test)
    fig = plot_strain_timeseries(t, q_test, q_hat)
    assert len(fig.axes) == 3
    two = np.stack([q_test, q_test], axis=1)
    assert len(plot_strain_timeseries(t, two, two).axes) == 6
    assert len(plot_error_histogram(q_test, q_hat).axes) == 3
    fig = plot_training_curve(net.history)
    assert len(fig.axes[0].lines) >= 2
    fig.savefig(tmp_path / "curve.png")
    with pytest.raises(InputError, match="t: expected shape"):
        plot_strain_timeseries(t[:-1], q_test, q_hat)


def test_float32_gauss_newton_option() -> None:
    shapes = layer_shapes(3, (10, 8, 6), 3)
    theta = init_weights(shapes, torch.Generator().manual_seed(2))
    x = torch.randn(9, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    target = torch.randn(9, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    y, J = jacobian(unflatten(theta, shapes), x)
    Jtr = J.reshape(-1, 203).T @ (y - target).reshape(-1)
    torch.testing.assert_close(jtr(unflatten(theta, shapes), x, target), Jtr)
    B, q = _data(800, seed=10)
    a, _ = train_strainnet(B, q, epochs=20, seed=1)
    b, _ = train_strainnet(B, q, epochs=20, seed=1, jtj_float32=True)
    assert b.history.best_val_mse < 3 * a.history.best_val_mse


def test_fit_records_the_sha256_of_its_training_and_validation_frames() -> None:
    from hallnb.learn._provenance import data_hash

    rng = np.random.default_rng(3)
    B, q = rng.uniform(-1e-3, 1e-3, (60, 3)), rng.uniform(-20.0, 20.0, (60, 3))
    net = StrainNet((4,)).fit(B[:40], q[:40], B[40:], q[40:], epochs=1)
    assert net.metadata["train_data_sha256"] == data_hash(B[:40], q[:40])
    assert net.metadata["val_data_sha256"] == data_hash(B[40:], q[40:])
    assert len(data_hash(B)) == 64 and data_hash(B) != data_hash(B[:-1])
