"""Live estimator: numpy MLP vs torch, specialised kinematics vs Rod, stream vs batch."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
import torch

from hallnb import InputError, ProtocolError
from hallnb.kernels.lanes import FrameKinematics
from hallnb.kernels.manipulator import Manipulator
from hallnb.learn.numpy_net import (
    NumpyMLP,
    NumpyMLPSet,
    PerSensorModels,
    StrainModel,
    fast_model,
)
from hallnb.physics.mlx90393 import MLX90393Settings
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.lines import format_data_line, parse_data_line
from hallnb.shape.live import (
    LiveEstimator,
)
from hallnb.shape.reconstruct import reconstruct
from tests.conftest import CLOSE, TIGHT

SIZES = (3, 10, 8, 6, 3)  # the paper's network
X_MIN, X_MAX = np.array([-0.04, -0.03, -0.05]), np.array([0.04, 0.05, 0.03])
Y_MIN, Y_MAX = np.array([-8.0, -12.0, -10.0]), np.array([9.0, 11.0, 10.0])


def _torch_net(seed: int) -> torch.nn.Sequential:
    g = torch.Generator().manual_seed(seed)
    layers: list[torch.nn.Module] = []
    for i, o in pairwise(SIZES):
        lin = torch.nn.Linear(i, o, dtype=torch.float64)
        with torch.no_grad():
            lin.weight.copy_(torch.randn(o, i, generator=g, dtype=torch.float64) / i**0.5)
            lin.bias.copy_(torch.randn(o, generator=g, dtype=torch.float64) * 0.3)
        layers += [lin, torch.nn.Tanh()]
    return torch.nn.Sequential(*layers[:-1])


def _numpy_of(net: torch.nn.Sequential) -> NumpyMLP:
    lins = [m for m in net if isinstance(m, torch.nn.Linear)]
    return NumpyMLP(
        [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in lins],
        X_MIN,
        X_MAX,
        Y_MIN,
        Y_MAX,
    )


class TorchStrainNet:
    """A per-sensor torch model with min-max scaling, as a network stage would hold one."""

    def __init__(self, seed: int) -> None:
        self.net = _torch_net(seed)

    def predict(self, B: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(2 * (np.asarray(B) - X_MIN) / (X_MAX - X_MIN) - 1)
        with torch.no_grad():
            y = self.net(x).numpy()
        return (y + 1) / 2 * (Y_MAX - Y_MIN) + Y_MIN


class WithWeights(TorchStrainNet):
    def numpy_weights(self) -> dict:
        return _numpy_of(self.net).numpy_weights()


@pytest.fixture
def three():
    return Manipulator.three_segment()


def _fields(rng, n, s=3):
    return rng.uniform(-0.03, 0.03, size=(n, s, 3))


def test_numpy_mlp_equals_torch_with_the_same_weights(rng):
    torch_model = TorchStrainNet(7)
    mlp = _numpy_of(torch_model.net)
    B = rng.uniform(-0.05, 0.05, size=(200, 3))
    assert np.allclose(mlp.predict(B), torch_model.predict(B), atol=TIGHT)
    # the folded block-diagonal set gives the same, in batch and per frame
    nets = [TorchStrainNet(s) for s in (1, 2, 3)]
    mset = NumpyMLPSet([_numpy_of(n.net) for n in nets])
    B3 = _fields(rng, 50)
    want = np.stack([n.predict(B3[:, i]) for i, n in enumerate(nets)], axis=1)
    assert np.allclose(mset.predict(B3), want, atol=TIGHT)
    assert np.allclose(np.stack([mset.predict_frame(b) for b in B3]), want, atol=TIGHT)
    # saturated units (fields far outside the training range) too
    big = 50 * B3
    want_big = np.stack([n.predict(big[:, i]) for i, n in enumerate(nets)], axis=1)
    assert np.allclose(mset.predict(big), want_big, atol=TIGHT)
    # a round trip through numpy_weights
    again = fast_model(WithWeights(1))
    assert np.allclose(again.predict(B3[:, :1]), want[:, :1], atol=TIGHT)


@pytest.mark.parametrize("man", [Manipulator.one_segment(), Manipulator.three_segment()])
def test_specialised_kinematics_equal_the_rod(man, rng):
    rod = man.rod
    q = rng.uniform(-15, 15, size=(40, rod.n_segments, 3))
    q[0] = 0.0
    q[1] = 1e-9
    q[2, :, 1:] = 0.0  # pure torsion
    q[3, :, 0] = 0.0
    s = np.linspace(0, rod.total_length, 23)
    p = np.zeros((23, 3))
    if man.markers is not None:
        s = np.concatenate([s, man.markers.s_array])
        p = np.concatenate([p, man.markers.p_array])
    fk = FrameKinematics(rod, s, p)
    want = rod.points(q, s, p)
    assert np.allclose(fk.positions(q), want, atol=TIGHT)
    assert np.allclose(np.stack([fk.positions_frame(x) for x in q]), want, atol=TIGHT)
    # evenly spaced points only (a backbone: sines by rotation), and in a shuffled order
    s_bb = np.linspace(0, rod.total_length, 41)
    assert np.allclose(FrameKinematics(rod, s_bb).positions(q), rod.backbone(q, 41), atol=TIGHT)
    order = rng.permutation(s.size)
    shuffled = FrameKinematics(rod, s[order], p[order]).positions(q)
    assert np.allclose(shuffled, want[:, order], atol=TIGHT)


def _take(rng, n, banner, t0=0):
    counts = banner.settings.tesla_to_counts(_fields(rng, n, banner.n_sensors))
    lines = [
        format_data_line(i, t0 + 11111 * i, [0] * banner.n_sensors, c, banner.version)
        for i, c in enumerate(counts)
    ]
    return counts, lines


@pytest.mark.parametrize("fast", [True, False])
def test_stream_equals_batch_frame_by_frame(three, rng, fast):
    banner = Banner()
    nets = [WithWeights(s) if fast else TorchStrainNet(s) for s in (1, 2, 3)]
    model = nets if fast else PerSensorModels(nets)
    est = LiveEstimator(model, three, banner, n_points=30)
    assert (est.fast is not None) is fast
    counts, lines = _take(rng, 60, banner)
    frames = [est.update(ln) for ln in lines]
    log = b"garbage\r\n" + banner.format().encode() + b"\r\n! boot ok\r\n" + b"".join(lines)
    batch = LiveEstimator(model, three, None, n_points=30).replay(log)
    assert batch.n_bad == 0 and batch.q.shape == (60, 3, 3)
    assert np.array_equal(batch.seq, [f.seq for f in frames])
    assert np.array_equal(batch.t_us, [f.t_us for f in frames])
    for name in ("B", "q", "backbone", "tip", "markers"):
        loop = np.stack([getattr(f, name) for f in frames])
        assert np.allclose(loop, getattr(batch, name), atol=TIGHT), name
    # and both equal the generic path: the network's own predict, then the Rod
    B = counts * banner.settings.sensitivity
    q = np.stack([n.predict(B[:, i]) for i, n in enumerate(nets)], axis=1)
    assert np.allclose(batch.q, q, atol=CLOSE)
    rec = reconstruct(three, batch.q, n_points=30)
    assert np.allclose(batch.backbone, rec.backbone, atol=TIGHT)
    assert np.allclose(batch.markers, rec.markers, atol=TIGHT)
    assert np.allclose(batch.tip, rec.tip, atol=TIGHT)
    # a parsed DataLine gives the same frame as its bytes
    f = est.update(parse_data_line(lines[5], 3))
    assert np.allclose(f.backbone, frames[5].backbone, atol=TIGHT)


@pytest.mark.parametrize("versions", [(2, 2), (1, 2), (2, 1)])
def test_replay_drops_bad_lines_and_follows_banner_changes(three, rng, versions):
    b1 = Banner(version=versions[0])
    b2 = Banner(settings=MLX90393Settings(gain=3, res=0, osr=0, filt=2), version=versions[1])
    est = LiveEstimator([WithWeights(s) for s in (1, 2, 3)], three, b1)
    c1, l1 = _take(rng, 20, b1)
    c2, l2 = _take(rng, 10, b2, t0=5)
    bad = bytearray(l1[3])
    bad[5:6] = b"9" if bad[5:6] != b"9" else b"8"  # breaks the checksum
    lines = [*l1[:3], bytes(bad), *l1[4:], b2.format().encode() + b"\r\n", *l2, b"$1,2*00\r\n"]
    out = est.replay(lines)
    assert out.n_bad == 2
    want = np.concatenate(
        [np.delete(c1, 3, axis=0) * b1.settings.sensitivity, c2 * b2.settings.sensitivity]
    )
    assert np.allclose(out.B, want, atol=TIGHT)
    # the stream does the same with skip_bad, and counts
    s = LiveEstimator([WithWeights(s) for s in (1, 2, 3)], three, b1, skip_bad=True)
    got = [f for f in map(s.update, lines) if f is not None]
    assert s.n_bad == 2 and len(got) == 29
    assert np.allclose(np.stack([f.B for f in got]), want, atol=TIGHT)


class Wrong:
    def predict(self, B):
        return np.zeros((len(B), 2, 3))


def test_bad_inputs_give_clear_errors(three, rng):
    banner = Banner()
    nets = [WithWeights(s) for s in (1, 2, 3)]
    _, lines = _take(rng, 3, banner)
    with pytest.raises(ProtocolError, match="before any banner"):
        LiveEstimator(nets, three).update(lines[0])
    with pytest.raises(ProtocolError, match="2 sensors"):
        LiveEstimator(nets, three, Banner(addresses=(0x0C, 0x0D)))
    with pytest.raises(InputError, match="one per segment"):
        LiveEstimator(nets[:2], three, banner)
    with pytest.raises(InputError, match="StrainModel"):
        LiveEstimator(object(), three, banner)
    with pytest.raises(InputError, match=r"expected strains of shape \(1, 3, 3\)"):
        LiveEstimator(Wrong(), three, banner).update(lines[0])
    with pytest.raises(InputError, match="bytes, str or DataLine"):
        LiveEstimator(nets, three, banner).update(42)
    cc = int(lines[0][-4:-2], 16)
    broken = lines[0][:-4] + f"{cc ^ 1:02X}".encode() + b"\r\n"
    with pytest.raises(ProtocolError, match="checksum"):
        LiveEstimator(nets, three, banner).update(broken)
    with pytest.raises(InputError, match=r"W of shape \(out, 3\)"):
        NumpyMLP([(np.zeros((4, 2)), np.zeros(4))], X_MIN, X_MAX, Y_MIN, Y_MAX)
    with pytest.raises(InputError, match="3 outputs"):
        NumpyMLP([(np.zeros((4, 3)), np.zeros(4))], X_MIN, X_MAX, Y_MIN, Y_MAX)
    with pytest.raises(InputError, match="x_max > x_min"):
        NumpyMLP([(np.zeros((3, 3)), np.zeros(3))], X_MAX, X_MIN, Y_MIN, Y_MAX)
    with pytest.raises(InputError, match="missing key"):
        NumpyMLP.from_weights({"layers": []})
    with pytest.raises(InputError, match="same depth"):
        NumpyMLPSet(
            [
                _numpy_of(_torch_net(1)),
                NumpyMLP([(np.eye(3), np.zeros(3))], X_MIN, X_MAX, Y_MIN, Y_MAX),
            ]
        )
    assert isinstance(PerSensorModels(nets), StrainModel)
    # diagnostics and empty lines are not frames, and not errors
    est = LiveEstimator(nets, three, banner)
    assert est.update(b"! I2C retry\r\n") is None and est.update(b"\r\n") is None
    assert est.n_bad == 0


def test_strainnet_fast_path_equals_predict():
    """The live fast path built from a trained StrainNetSet gives its predictions."""
    from hallnb.learn.strainnet import StrainNetSet
    from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor

    rng = np.random.default_rng(3)
    q = rng.uniform(-20, 20, size=(600, 2, 3))
    B = field_at_sensor(RIG_LAYOUT, q)
    nets = StrainNetSet.new(2).fit(B, q, epochs=5)
    fm = fast_model(nets)
    assert fm is not None
    assert np.allclose(fm.predict(B), nets.predict(B), atol=CLOSE)


def test_the_earth_compensation_runs_the_same_per_frame_and_in_batch(three):
    """An EarthChainNetSet (hallnb.learn.earth) goes through its frame estimator per frame
    and its predict in a batch; both give its predictions and their shapes."""
    from hallnb.learn import EarthChainNetSet, sensor_arcs
    from hallnb.learn.strainnet import StrainNetSet
    from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor

    rng = np.random.default_rng(4)
    q = rng.uniform(-20, 20, size=(800, 3, 3))
    nets = StrainNetSet.new(3).fit(field_at_sensor(RIG_LAYOUT, q), q, epochs=5)
    earth = np.array([42e-6, 21e-6, 6e-6])
    model = EarthChainNetSet(nets.nets, earth, three.lengths, sensor_arcs(three))
    banner = Banner()
    est = LiveEstimator(model, three, banner, n_points=30)
    assert est.chain is not None and est.fast is None
    counts = banner.settings.tesla_to_counts(field_at_sensor(RIG_LAYOUT, q[:60]))
    lines = [format_data_line(i, 11111 * i, [0] * 3, c) for i, c in enumerate(counts)]
    frames = [est.update(ln) for ln in lines]
    batch = LiveEstimator(model, three, banner, n_points=30).replay(b"".join(lines))
    B = counts * banner.settings.sensitivity
    want = model.predict(B)
    assert np.abs(want - nets.predict(B))[:, 1:].max() > 0.01  # the compensation acts
    assert np.allclose(np.stack([f.q for f in frames]), want, atol=CLOSE)
    assert np.allclose(batch.q, want, atol=CLOSE)
    rec = reconstruct(three, want, n_points=30)
    assert np.allclose(np.stack([f.markers for f in frames]), rec.markers, atol=CLOSE)
    assert np.allclose(batch.backbone, rec.backbone, atol=CLOSE)
    other = Manipulator((0.07, 0.08, 0.08), (0.035, 0.11, 0.19))
    with pytest.raises(InputError, match="Earth compensation"):
        LiveEstimator(model, other, banner)
