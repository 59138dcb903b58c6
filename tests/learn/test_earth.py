"""Tests of the Earth's field along the chain (hallnb.learn.earth).

The oracle: Magpylib's field of the rig's pair for strains of a three-segment rod, plus a
known Earth's field turned by the true chain (PCAS, eq. (2), (4)) into each sensor. The
compensation must find that field and remove the error it causes behind segment 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from hallnb.errors import HallnbWarning, InputError
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.manipulator import Manipulator
from hallnb.learn import ModelFileError
from hallnb.learn.earth import EARTH_FIELD_MAX_T, EarthChainNetSet, train_earth_chain
from hallnb.learn.earth_field import earth_change, estimate_earth_field, sensor_arcs
from hallnb.learn.numpy_net import fast_model
from hallnb.learn.strainnet import StrainNetSet, read_strainnet, train_strainnet
from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor
from tests.conftest import CLOSE, ROUND_OFF

#: The Earth's field in the rod's base frame (T): the simulator's 48 uT, as the clamp
#: holds it (docs/simulator.md).
EARTH = np.array([42.3e-6, 21.4e-6, 5.9e-6])
Q_RANGE = 20.0  # rad/m
EPOCHS = 40


def _smooth_strains(n: int, segments: int, seed: int) -> np.ndarray:
    """Smooth random strains (n, N, 3) in about +-Q_RANGE: sums of sinusoids in time."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 90.0
    q = np.zeros((n, segments, 3))
    for i in range(segments):
        for k in range(3):
            f = rng.uniform(0.05, 0.6, 4)
            ph = rng.uniform(0, 2 * np.pi, 4)
            q[:, i, k] = np.sin(2 * np.pi * f[:, None] * t + ph[:, None]).sum(0)
    return Q_RANGE * np.tanh(q / 2.0)


def _fields(man: Manipulator, q: np.ndarray, earth: np.ndarray, seed: int) -> np.ndarray:
    """Magnet field of each pair plus the Earth's turned by the whole chain, plus 1 uT
    of noise."""
    R = man.rod.poses(q, np.asarray(man.sensor_s))[..., :3, :3]  # (n, N, 3, 3)
    B = field_at_sensor(RIG_LAYOUT, q) + np.einsum("nsji,j->nsi", R, earth)
    return B + np.random.default_rng(seed).normal(0, 1e-6, B.shape)


@pytest.fixture(scope="module")
def rig():
    man = Manipulator.three_segment()
    q = _smooth_strains(6000, 3, 0)
    q_test = _smooth_strains(2000, 3, 1)
    return man, q, _fields(man, q, EARTH, 2), q_test, _fields(man, q_test, EARTH, 3)


@pytest.fixture(scope="module")
def models(rig):
    man, q, B, _, _ = rig
    chain, split = train_earth_chain(B, q, man, epochs=EPOCHS, seed=0)
    plain, _ = train_strainnet(B, q, epochs=EPOCHS, seed=0)
    return chain, plain, split


def test_earth_change_is_the_chains_part_of_the_earths_field(rng):
    man = Manipulator.three_segment()
    q = rng.uniform(-25, 25, (200, 3, 3))
    arcs = sensor_arcs(man)
    dE = earth_change(q, EARTH, man.lengths, arcs)
    R = man.rod.poses(q, np.asarray(man.sensor_s))[..., :3, :3]
    whole = np.einsum("nsji,j->nsi", R, EARTH)
    own = np.einsum("nsji,j->nsi", exp_so3(q * arcs[None, :, None]), EARTH)
    assert np.allclose(dE, whole - own, rtol=0, atol=ROUND_OFF * 1e-4)
    assert np.all(dE[:, 0] == 0.0)
    assert np.abs(dE[:, 1:]).max() > 50e-6  # the chain turns it by tens of uT


def test_sensor_arcs_of_the_rigs():
    assert np.allclose(sensor_arcs(Manipulator.three_segment()), [0.04, 0.04, 0.04])
    assert np.allclose(sensor_arcs(Manipulator.one_segment()), [0.025])
    bad = Manipulator((0.08, 0.08), (0.04, 0.03))
    with pytest.raises(InputError, match="sensor 2 on segment 2"):
        sensor_arcs(bad)


def test_the_fit_recovers_the_earths_field(rig):
    man, q, B, _, _ = rig
    fit = estimate_earth_field(B, q, man.lengths, sensor_arcs(man))
    assert fit.source == "fit"
    assert np.linalg.norm(fit.earth - EARTH) < 1.5e-6, fit.earth * 1e6  # of 48 uT
    assert fit.residual_rms < 0.5 * fit.residual_rms_zero
    # label noise in the strains (the response) does not bias it
    noisy = q + np.random.default_rng(5).normal(0, 1.0, q.shape)
    fit_n = estimate_earth_field(B, noisy, man.lengths, sensor_arcs(man))
    assert np.linalg.norm(fit_n.earth - EARTH) < 3e-6, fit_n.earth * 1e6


@pytest.mark.slow  # the module's networks: seconds of training
def test_the_compensation_removes_the_error_behind_segment_1(rig, models):
    man, q, _, q_test, B_test = rig
    chain, plain, _ = models
    err_plain = np.abs(plain.predict(B_test) - q_test).mean(axis=0)
    err_chain = np.abs(chain.predict(B_test) - q_test).mean(axis=0)
    # what a perfect compensation reaches: the same rig and noise without the Earth
    free, _ = train_strainnet(_fields(man, q, 0 * EARTH, 2), q, epochs=EPOCHS, seed=0)
    err_free = np.abs(free.predict(_fields(man, q_test, 0 * EARTH, 3)) - q_test).mean(axis=0)
    # segment 1: the same network, bit for bit
    assert np.array_equal(chain.predict(B_test)[:, 0], plain.predict(B_test)[:, 0])
    # behind it, the Earth's field of the chain is most of the plain network's error
    # (seen: 0.22-0.54 rad/m plain, 0.07-0.14 compensated, 0.08-0.13 without the Earth)
    assert np.all(err_chain[1:] < 0.5 * err_plain[1:]), (err_chain, err_plain)
    assert np.all(err_chain[1:] < 1.25 * err_free[1:] + 0.01), (err_chain, err_free)


@pytest.mark.slow  # the module's networks: seconds of training
def test_the_batch_equals_the_frame_loop(rig, models):
    _, _, _, _, B_test = rig
    chain = models[0]
    frame = chain.frame_estimator()
    q = chain.predict(B_test[:300])
    loop = np.stack([frame.predict_frame(b) for b in B_test[:300]])
    assert np.allclose(loop, q, rtol=0, atol=CLOSE)
    # leading axes: one frame as (N, 3), or (a, b, N, 3)
    assert np.allclose(chain.predict(B_test[7]), q[7], rtol=0, atol=ROUND_OFF)
    four = chain.predict(B_test[:300].reshape(3, 100, 3, 3))
    assert np.allclose(four.reshape(300, 3, 3), q, rtol=0, atol=ROUND_OFF)


@pytest.mark.slow  # the module's networks: seconds of training
def test_the_own_rotation_passes_converge(rig, models):
    _, _, _, _, B_test = rig
    chain = models[0]
    keep = chain.n_iter
    try:
        chain.n_iter = 10
        ref = chain.predict(B_test)
        chain.n_iter = keep
        assert np.percentile(np.abs(chain.predict(B_test) - ref), 99) < 0.01
        chain.n_iter = 0
        assert np.abs(chain.predict(B_test) - ref).max() > 0.01  # the passes do something
    finally:
        chain.n_iter = keep


def test_a_field_stronger_than_the_earths_trains_the_papers_networks():
    # a fit of 144 uT (three times the Earth's) is label error, not the Earth's field
    man = Manipulator.three_segment()
    q = _smooth_strains(1500, 3, 7)
    B = _fields(man, q, 3 * EARTH, 8)
    with pytest.warns(HallnbWarning, match=r"stronger than any .* the paper's") as rec:
        net, split = train_earth_chain(B, q, man, epochs=2, seed=0)
    assert "uT (14" in str(rec[0].message)  # |E| in the message
    plain, split_plain = train_strainnet(B, q, epochs=2, seed=0)
    assert not isinstance(net, EarthChainNetSet) and getattr(net, "earth", None) is None
    assert np.array_equal(net.predict(B), plain.predict(B))
    assert np.array_equal(split.train, split_plain.train)
    with pytest.warns(HallnbWarning, match="compensating with it anyway"):
        forced, _ = train_earth_chain(B, q, man, epochs=2, seed=0, fallback=False)
    assert np.linalg.norm(forced.earth - 3 * EARTH) < 5e-6
    assert EARTH_FIELD_MAX_T < np.linalg.norm(3 * EARTH)


def test_one_segment_is_the_plain_network():
    man = Manipulator.one_segment()
    q = _smooth_strains(3000, 1, 4)
    B = _fields(man, q, EARTH, 5)
    chain, split = train_earth_chain(B, q, man, epochs=15, seed=0)
    plain, split_p = train_strainnet(B, q, epochs=15, seed=0)
    assert chain.fit_info["source"] == "one segment"
    assert np.all(chain.earth == 0)
    assert split == split_p
    assert np.array_equal(chain.nets[0].theta.numpy(), plain.nets[0].theta.numpy())
    assert np.array_equal(chain.predict(B), plain.predict(B))


@pytest.mark.slow  # the module's networks: seconds of training
def test_the_model_file_keeps_the_compensation(tmp_path, rig, models):
    _, _, _, _, B_test = rig
    chain, plain, _ = models
    path = chain.save(tmp_path / "chain.npz")
    back = read_strainnet(path)
    assert isinstance(back, EarthChainNetSet)
    assert np.array_equal(back.earth, chain.earth)
    assert np.array_equal(back.lengths, chain.lengths)
    assert back.n_iter == chain.n_iter
    assert back.fit_info == chain.fit_info
    assert np.array_equal(back.predict(B_test), chain.predict(B_test))
    assert isinstance(EarthChainNetSet.load(path), EarthChainNetSet)
    # an old file (no earth_chain metadata) loads as the plain networks it is
    old = plain.save(tmp_path / "plain.npz")
    assert type(read_strainnet(old)) is StrainNetSet
    assert type(StrainNetSet.load(old)) is StrainNetSet
    with pytest.raises(ModelFileError, match="without the Earth compensation"):
        EarthChainNetSet.load(old)


@pytest.mark.slow  # the module's networks: seconds of training
def test_a_damaged_compensation_is_refused(tmp_path, models):
    chain = models[0]
    nets = StrainNetSet(chain.nets)
    meta = chain.chain_metadata()
    cases = {
        "short earth": {**meta, "earth_T": [1e-5, 2e-5]},
        "nan earth": {**meta, "earth_T": [float("nan"), 0.0, 0.0]},
        "negative length": {**meta, "lengths_m": [0.08, -0.08, 0.08]},
        "arc beyond its segment": {**meta, "sensor_arcs_m": [0.04, 0.09, 0.04]},
        "float n_iter": {**meta, "n_iter": 2.5},
        "future format": {**meta, "format": 99},
        "missing key": {k: v for k, v in meta.items() if k != "earth_T"},
    }
    try:
        for what, bad in cases.items():
            for n in nets.nets:
                n.metadata["earth_chain"] = bad
            path = nets.save(tmp_path / "bad.npz")
            with pytest.raises(ModelFileError, match=r"bad\.npz"):
                read_strainnet(path)
            assert what
        nets.nets[0].metadata["earth_chain"] = meta  # networks that disagree
        with pytest.raises(ModelFileError, match="same earth_chain"):
            read_strainnet(nets.save(tmp_path / "bad.npz"))
    finally:
        for n in chain.nets:
            n.metadata["earth_chain"] = meta


@pytest.mark.slow  # the module's networks: seconds of training
def test_the_plain_fast_path_is_refused(models):
    chain = models[0]
    assert fast_model(chain) is None  # the weights alone would ignore the compensation
    with pytest.raises(InputError, match="C header"):
        chain.c_header()


@pytest.mark.slow  # the module's networks: seconds of training
def test_wrong_inputs_are_refused(rig, models):
    man, q, B, _, _ = rig
    chain = models[0]
    with pytest.raises(InputError):
        chain.predict(B[:, :2])
    with pytest.raises(InputError):
        train_earth_chain(B, q[:, :2], man)
    with pytest.raises(InputError, match="label_ok"):
        train_earth_chain(B, q, man, label_ok=np.ones(3, bool))
    with pytest.raises(InputError, match="Manipulator"):
        train_earth_chain(B, q, man.rod)
    with pytest.raises(InputError, match="earth"):
        EarthChainNetSet(chain.nets, [1.0, 2.0], man.lengths, sensor_arcs(man))
