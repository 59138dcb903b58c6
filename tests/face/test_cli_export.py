"""hallnb export-header: a model file in, the C header of its networks out."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from hallnb.face.cli import main
from hallnb.learn import EarthChainNetSet, StrainNet, StrainNetSet
from hallnb.learn._mlp import MinMaxScaler, init_weights


def _net(seed: int) -> StrainNet:
    """A fitted 3-4-3 network with seeded weights and scaling."""
    rng = np.random.default_rng(seed)
    net = StrainNet((4,), name=f"net {seed}")
    net._set(
        init_weights(net._shapes, torch.Generator().manual_seed(seed)),
        MinMaxScaler.fit(rng.uniform(-1e-3, 1e-3, (50, 3))),
        MinMaxScaler.fit(rng.uniform(-20.0, 20.0, (50, 3))),
    )
    return net


def test_one_network_and_a_set_become_their_headers(tmp_path, capsys):
    one, both = tmp_path / "one.npz", tmp_path / "set.npz"
    _net(1).save(one)
    StrainNetSet([_net(1), _net(2)]).save(both)
    assert main(["export-header", str(one), str(tmp_path / "one.h")]) == 0
    assert (tmp_path / "one.h").read_text() == _net(1).c_header("strainnet")
    assert "one network, strainnet_eval" in capsys.readouterr().out
    assert main(["export-header", str(both), str(tmp_path / "set.h"), "--prefix", "hall"]) == 0
    text = (tmp_path / "set.h").read_text()
    assert text == StrainNetSet([_net(1), _net(2)]).c_header("hall")
    assert "hall_seg1_eval" in text and "hall_seg2_eval" in text
    assert "2 networks" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("make", "args", "message"),
    [
        (lambda p: p.write_bytes(b"not a zip"), [], r"bad\.npz: not a hallnb strain-network"),
        (lambda p: None, [], r"missing\.npz: no such file"),
        (lambda p: _net(1).save(p), ["--prefix", "2x"], r"--prefix: expected a C identifier"),
    ],
    ids=["damaged", "missing", "prefix"],
)
def test_a_bad_model_or_prefix_is_refused_and_nothing_written(
    tmp_path, capsys, make, args, message
):
    name = "missing.npz" if "missing" in message else "bad.npz"
    make(tmp_path / name)
    out = tmp_path / "out.h"
    assert main(["export-header", str(tmp_path / name), str(out), *args]) == 1
    err = capsys.readouterr().err
    assert err.startswith("hallnb export-header: error: ")
    assert re.search(message, err), err
    assert not out.exists()


def test_an_existing_header_needs_force(tmp_path, capsys):
    model, out = tmp_path / "m.npz", tmp_path / "m.h"
    _net(3).save(model)
    out.write_text("/* mine */\n")
    assert main(["export-header", str(model), str(out)]) == 1
    assert "already exists; pass --force" in capsys.readouterr().err
    assert out.read_text() == "/* mine */\n"
    assert main(["export-header", str(model), str(out), "--force"]) == 0
    assert out.read_text() == _net(3).c_header()


def test_the_earth_compensated_model_is_refused(tmp_path, capsys):
    model = tmp_path / "chain.npz"
    EarthChainNetSet([_net(1), _net(2)], [30e-6, 0.0, 0.0], [0.1, 0.1], [0.05, 0.05]).save(model)
    assert main(["export-header", str(model), str(tmp_path / "c.h")]) == 1
    assert "without the Earth compensation" in capsys.readouterr().err
    assert not (tmp_path / "c.h").exists()
