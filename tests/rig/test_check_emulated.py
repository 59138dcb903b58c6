"""``hallnb check`` on the real firmware (the emulated board, ``hallemu://``): a healthy
board passes, the emulator's faults (NACKs, a dead sensor, ERROR replies) get their rows.

The field file holds the simulated device's field at rest (its magnets as built and the
Earth's field) plus white noise at the simulator's level; ``manipulator.json`` is that
device's (its designed ``magnet_layout``). Needs the firmware toolchain and simavr, as
tests/rig/test_firmware_emulated.py says (its ``build`` fixture builds them).
"""

from __future__ import annotations

import numpy as np
import pytest

from hallnb.physics.mlx90393 import MLX90393Settings
from hallnb.rig.board.check import FAIL, PASS, WARN, check_rig
from hallnb.rig.board.protocol_hallemu import simulated_fields, write_fields
from hallnb.rig.sim import make_device
from tests.rig.test_firmware_emulated import build  # noqa: F401 - the fixture

SECONDS = 3.0

#: each check reads the emulated board for seconds, in real time
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def rest_fields(tmp_path_factory):
    """60 emulated seconds of the device's rest field with noise, at 900 rows/s."""
    _, B = simulated_fields(0.2, segments=3, seed=0, device_seed=0)
    rng = np.random.default_rng(7)
    t = np.arange(60 * 900) / 900
    noisy = B[0] + rng.normal(size=(t.size, 3, 3)) * MLX90393Settings().noise_rms
    return write_fields(tmp_path_factory.mktemp("check") / "rest.txt", t, noisy)


@pytest.fixture(scope="module")
def manipulator():
    return make_device(3, 0).manipulator


def emu(build, fields, faults: str = "") -> str:  # noqa: F811 - the fixture
    return f"hallemu://?elf={build['elf']}&fields={fields}&speed=1&faults={faults}"


def test_a_healthy_emulated_board_passes(build, rest_fields, manipulator):  # noqa: F811
    result = check_rig(emu(build, rest_fields), manipulator, SECONDS)
    bad = [r for r in result.rows if r.status != PASS]
    assert not bad, result.table()
    assert result.reading.n_frames > 0.8 * 90 * (SECONDS - 1), result.table()


@pytest.mark.parametrize(
    ("faults", "check", "sensor", "status", "words"),
    [
        ("0x0D:dead:0", "status", 2, FAIL, "never answers"),
        ("0x0D:dead:0", "i2c", 2, FAIL, "does not always answer"),
        ("0x0E:dead:1000", "i2c", 3, FAIL, "does not always answer"),
        ("0x0E:nack:500:3", "i2c", 3, WARN, "does not always answer"),
        # one ERROR reply: a WARN while the board gives over 100 frames (FAIL from 1 %),
        # which holds well below test_a_healthy_emulated_board_passes' floor on a busy machine
        ("0x0C:error:500:1", "status", 1, WARN, "ERROR bits"),
        ("0x0C:error:500:40", "status", 1, FAIL, "ERROR bits"),
    ],
)
def test_each_emulated_fault_gets_its_row(
    build,  # noqa: F811
    rest_fields,
    manipulator,
    faults,
    check,
    sensor,
    status,
    words,
):
    result = check_rig(emu(build, rest_fields, faults), manipulator, SECONDS)
    row = result.find(check, sensor)
    assert row and row[0].status == status and words in row[0].action, result.table()
    others = [r for r in result.find(check) if r.sensor != sensor]
    assert all(r.status == PASS for r in others), result.table()
    assert result.ok is (status != FAIL), result.table()
