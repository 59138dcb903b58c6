"""The model file of the strain networks (hallnb.learn._model_file): damaged, foreign, oversized
and non-finite files are refused with a clear error naming the file."""

from __future__ import annotations

import io
import struct
import warnings
import zipfile

import numpy as np
import pytest
import torch

from hallnb.errors import InputError
from hallnb.learn import ModelFileError
from hallnb.learn._mlp import (
    MinMaxScaler,
    init_weights,
)
from hallnb.learn.strainnet import StrainNet, StrainNetSet, read_strainnet
from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Fields (T) of the simulated rig's layout for random strains in +-20 rad/m."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-20.0, 20.0, (n, 3))
    return field_at_sensor(RIG_LAYOUT, q), q


def _small_net() -> StrainNet:
    """A fitted 3-4-3 network with seeded weights and scaling (a file of about 3 kB)."""
    rng = np.random.default_rng(7)
    net = StrainNet((4,), name="small")
    theta = init_weights(net._shapes, torch.Generator().manual_seed(7))
    net._set(
        theta,
        MinMaxScaler.fit(rng.uniform(-1e-3, 1e-3, (50, 3))),
        MinMaxScaler.fit(rng.uniform(-20.0, 20.0, (50, 3))),
    )
    return net


def _zip_header_bytes(data: bytes) -> list[int]:
    """Byte offsets of every local file header, the central directory and the end records."""
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        infos = z.infolist()
    offsets: list[int] = []
    end_of_data = 0
    for info in infos:
        at = info.header_offset
        name_len, extra_len = struct.unpack("<HH", data[at + 26 : at + 30])
        size = 30 + name_len + extra_len
        offsets.extend(range(at, at + size))
        end_of_data = max(end_of_data, at + size + info.compress_size)
    central = data.index(b"PK\x01\x02", end_of_data)
    offsets.extend(range(central, len(data)))  # central headers, zip64 and end records
    return offsets


#: Outcome of the bit-flip test below for the file of ``_small_net`` (docs/strainnet.md,
#: "File format"): cases, clear ModelFileError, loads that gave the same weights.
BITFLIP_COUNTS = (8056, 4265, 3791)


@pytest.mark.slow
def test_every_bit_flip_in_the_zip_structure_is_caught_or_harmless(tmp_path) -> None:
    net = _small_net()
    good = net.save(tmp_path / "small.npz").read_bytes()
    n_bits = 8 * len(good)
    bits = {8 * b + k for b in _zip_header_bytes(good) for k in range(8)}
    bits |= set(range(8 * 64))  # the first 64 bytes
    bits |= {int(b) for b in np.random.default_rng(11).choice(n_bits, 2000, replace=False)}
    path = tmp_path / "flipped.npz"
    clear = accepted = 0
    for bit in sorted(bits):
        data = bytearray(good)
        data[bit // 8] ^= 1 << (bit % 8)
        path.write_bytes(bytes(data))
        try:
            back = StrainNet.load(path)
        except ModelFileError as exc:
            assert str(path) in str(exc)
            clear += 1
            continue
        assert torch.equal(back.theta, net.theta), bit
        for a, b in ((back.x_scaler, net.x_scaler), (back.y_scaler, net.y_scaler)):
            np.testing.assert_array_equal(a.xmin, b.xmin)
            np.testing.assert_array_equal(a.xmax, b.xmax)
        accepted += 1
    counts = (len(bits), clear, accepted)
    print("bit flips: cases, clear errors, accepted (same weights):", counts)
    assert clear + accepted == len(bits)
    assert counts == BITFLIP_COUNTS, "update BITFLIP_COUNTS and docs/strainnet.md"


def _write_unchecked(path, arrays: dict, header_json: str) -> None:
    """Write a model file with a valid checksum over whatever ``arrays`` hold."""
    from hallnb.learn._model_file import _digest

    np.savez(
        path,
        __header__=np.frombuffer(header_json.encode(), dtype=np.uint8),
        __sha256__=np.frombuffer(_digest(arrays, header_json).encode(), dtype=np.uint8),
        **arrays,
    )


@pytest.mark.parametrize(("key", "bad"), [("theta", np.nan), ("x_max", np.inf), ("y_min", -np.inf)])
def test_non_finite_weights_are_refused_at_load(tmp_path, key, bad) -> None:
    path = _small_net().save(tmp_path / "net.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    header_json = arrays.pop("__header__").tobytes().decode()
    arrays.pop("__sha256__")
    arrays[key] = arrays[key].copy()
    arrays[key][1] = bad
    nan_file = tmp_path / "nan.npz"
    _write_unchecked(nan_file, arrays, header_json)
    with pytest.raises(ModelFileError, match=rf"nan\.npz: array '{key}' holds 1 NaN or infinite"):
        StrainNet.load(nan_file)
    with pytest.raises(ModelFileError, match=rf"array '{key}'"):
        read_strainnet(nan_file)


def test_non_finite_weights_are_refused_at_save(tmp_path) -> None:
    net = _small_net()
    net.theta[3] = float("nan")
    with pytest.raises(InputError, match=r"net\.npz: refusing to save array 'theta'.*1 NaN"):
        net.save(tmp_path / "net.npz")
    assert not (tmp_path / "net.npz").exists()
    nets = StrainNetSet([_small_net(), net])
    with pytest.raises(InputError, match=r"set\.npz: refusing to save array 'net1/theta'"):
        nets.save(tmp_path / "set.npz")


def _arrays_and_header(path) -> tuple[dict, str]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    header_json = arrays.pop("__header__").tobytes().decode()
    arrays.pop("__sha256__")
    return arrays, header_json


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("theta", lambda a: a.astype(np.complex128) + 1j, r"array 'theta': expected real float"),
        ("theta", lambda a: np.rint(a * 10).astype(np.int64), r"'theta': .*got dtype int64"),
        ("x_min", lambda a: a.astype(np.int32), r"array 'x_min': .*got dtype int32"),
        ("theta", lambda a: a[:-1], r"expected 31 weights \(theta\) for hidden=\(4,\)"),
        (
            "x_max",
            lambda a: np.zeros((3, 1)),
            r"\(3,\) scaling arrays, got shapes .*'x_max': \(3, 1\)",
        ),
    ],
)
def test_weights_of_the_wrong_kind_are_refused_even_with_a_recomputed_checksum(
    tmp_path, key, value, match
) -> None:
    arrays, header_json = _arrays_and_header(_small_net().save(tmp_path / "net.npz"))
    arrays[key] = value(arrays[key])
    bad = tmp_path / "bad.npz"
    with warnings.catch_warnings():  # the checksum of complex numbers drops their imaginary part
        warnings.simplefilter("ignore", np.exceptions.ComplexWarning)
        _write_unchecked(bad, arrays, header_json)
    with pytest.raises(ModelFileError, match=rf"bad\.npz: .*{match}"):
        read_strainnet(bad)


def test_a_scaling_without_a_range_is_refused(tmp_path) -> None:
    arrays, header_json = _arrays_and_header(_small_net().save(tmp_path / "net.npz"))
    arrays["x_max"] = arrays["x_min"].copy()
    bad = tmp_path / "flat.npz"
    _write_unchecked(bad, arrays, header_json)
    with pytest.raises(ModelFileError, match=r"flat\.npz: x_min and x_max: expected .*x_min < x"):
        StrainNet.load(bad)
    arrays, header_json = _arrays_and_header(_small_net().save(tmp_path / "net.npz"))
    arrays["y_min"], arrays["y_max"] = arrays["y_max"], arrays["y_min"]
    _write_unchecked(bad, arrays, header_json)
    with pytest.raises(ModelFileError, match=r"y_min and y_max: expected .*y_min <= y_max"):
        StrainNet.load(bad)
    # and a network is never trained (and saved) on a field axis that does not change
    B, q = _data(200, seed=2)
    B[:, 1] = 1e-3
    with pytest.raises(InputError, match=r"B_train: field axis y never changes"):
        StrainNet().fit(B, q, epochs=1)


def test_a_header_nested_too_deep_is_a_clear_error(tmp_path, capsys) -> None:
    from hallnb.face.cli import main

    deep = '{"magic": ' + "[" * 100_000 + "]" * 100_000 + "}"
    path = tmp_path / "deep.npz"
    np.savez(
        path,
        __header__=np.frombuffer(deep.encode(), dtype=np.uint8),
        __sha256__=np.frombuffer(b"0" * 64, dtype=np.uint8),
    )
    with pytest.raises(ModelFileError, match=r"deep\.npz: unreadable header \(JSON nested too"):
        read_strainnet(path)
    assert main(["live", "--port", "hallsim://?segments=1", "--model", str(path)]) == 1
    assert "hallnb live: error: --model: " in capsys.readouterr().err


def test_many_members_each_below_the_bound_are_refused_together(tmp_path) -> None:
    """Members of 16 MiB each would pass one by one: their sum is bounded too."""
    from hallnb.learn._model_file import MAX_MODEL_MEMBER_BYTES, MAX_MODEL_TOTAL_BYTES

    good = _small_net().save(tmp_path / "net.npz")
    bomb = tmp_path / "many.npz"
    n = MAX_MODEL_TOTAL_BYTES // MAX_MODEL_MEMBER_BYTES + 1
    block = bytes(MAX_MODEL_MEMBER_BYTES - 128)
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
        for i in range(n):
            dst.writestr(f"pad{i}.npy", block)
    assert bomb.stat().st_size < 2 << 20
    with pytest.raises(ModelFileError, match=r"many\.npz: its \d+ members declare \d+ bytes"):
        read_strainnet(bomb)


def test_a_compressed_member_is_refused_before_it_is_inflated(tmp_path) -> None:
    import tracemalloc

    good = _small_net().save(tmp_path / "net.npz")
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
        with dst.open("pad.npy", "w", force_zip64=True) as fh:  # 400 MB of zeros
            np.lib.format.write_array_header_1_0(
                fh, {"descr": "<f8", "fortran_order": False, "shape": (50_000_000,)}
            )
            block = bytes(1 << 20)
            for _ in range(400):
                fh.write(block)
    assert bomb.stat().st_size < 2 << 20
    tracemalloc.start()
    try:
        with pytest.raises(
            ModelFileError,
            match=r"bomb\.npz: member 'pad.npy' declares 4\d+ "
            r"bytes uncompressed, .*refused before reading it",
        ):
            read_strainnet(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 << 20, peak
    # an .npy header that claims more than its member holds allocates nothing either
    claim = tmp_path / "claim.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(claim, "w") as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            buf, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)}
        )
        dst.writestr("huge.npy", buf.getvalue())
    with pytest.raises(ModelFileError, match=r"member 'huge.npy': its header declares shape"):
        read_strainnet(claim)
