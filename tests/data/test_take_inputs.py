"""process_take on take folders whose motive.csv or serial.log holds no usable data."""

from __future__ import annotations

import shutil

import pytest

from hallnb import data as gt
from hallnb.errors import MocapFormatError, ProtocolError
from hallnb.rig.sim import simulate


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim") / "take"
    simulate(1, "twist-circle", 6.0, 2, 0, folder, progress=False)
    return folder


def _copy(take, tmp_path, name):
    folder = tmp_path / name
    shutil.copytree(take, folder)
    return folder


def test_a_header_only_motive_csv_is_named(take, tmp_path):
    folder = _copy(take, tmp_path, "header-only")
    lines = (folder / "motive.csv").read_bytes().split(b"\r\n")
    (folder / "motive.csv").write_bytes(b"\r\n".join(lines[:7]) + b"\r\n")
    with pytest.raises(MocapFormatError, match=r"header-only/motive\.csv: no frames"):
        gt.process_take(folder)


@pytest.mark.parametrize(
    "tail",
    [b"", b"$1,2,zz*00\r\n! i2c addr=0x0D op=RM err=2\r\n", b"$0,1000,00,1,2,3*0000\r\n"],
    ids=["banner-only", "damaged", "bad-check"],
)
def test_a_serial_log_without_an_intact_data_line_is_named(take, tmp_path, tail):
    folder = _copy(take, tmp_path, "no-data")
    log = (folder / "serial.log").read_bytes()
    start = log.index(b"# hallnb-fw")
    end = log.index(b"\r\n", start) + 2
    (folder / "serial.log").write_bytes(log[:end] + tail)
    with pytest.raises(ProtocolError, match=r"no-data/serial\.log: no intact data line"):
        gt.process_take(folder)
