"""``hallnb check``: a healthy simulated board passes, each fault gets its own row.

The simulated board is deterministic for a seed, so each fault's row is too; the boards
run faster than real time (``speed``) except where a silence must be real (a stall).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import pytest
import serial

from hallnb.face.cli import main
from hallnb.kernels.manipulator import Manipulator
from hallnb.physics.mlx90393 import MLX90393Settings
from hallnb.rig.board import register_url_handlers
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.check import FAIL, PASS, WARN, BoardReading, check_rig, read_board
from hallnb.rig.board.grading import evaluate
from hallnb.rig.board.protocol_hallsim import parse_url
from hallnb.rig.sim import make_device

register_url_handlers()

#: The rod rests for a minute after each reset; no random faults.
SPEED = 8
HEALTHY = f"hallsim://?rest=60&faults=none&speed={SPEED}"
SECONDS = 1.5


def url(**opts: object) -> str:
    return HEALTHY + "".join(f"&{k}={v}" for k, v in opts.items())


def statuses(result, check: str) -> dict:
    """``{sensor: status}`` of one check's rows."""
    return {r.sensor: r.status for r in result.find(check)}


@pytest.fixture(scope="module")
def healthy():
    return check_rig(HEALTHY, seconds=SECONDS)


def test_a_healthy_board_passes_every_row(healthy):
    bad = [r for r in healthy.rows if r.status != PASS]
    assert not bad, healthy.table()
    assert healthy.ok and healthy.worst == PASS
    checks = {r.check for r in healthy.rows}
    assert {
        "protocol",
        "settings",
        "sensors",
        "addresses",
        "rate",
        "damaged lines",
        "missing frames",
        "resets",
        "stalls",
        "at rest",
        "i2c",
        "status",
        "noise",
        "field at rest",
        "headroom",
    } <= checks
    for check in ("i2c", "status", "noise", "field at rest", "headroom"):
        assert sorted(statuses(healthy, check)) == [1, 2, 3], check
    # the simulator's noise (SPEC section 4) is below the datasheet's at these settings
    want = MLX90393Settings().datasheet_noise_rms
    assert np.all(healthy.noise < want) and np.all(healthy.noise > 0.1 * want)
    assert healthy.reading.n_frames > 0.8 * SPEED * 90 * (SECONDS - 1)
    df = healthy.to_dataframe()
    assert list(df.columns) == ["check", "sensor", "result", "measured", "expected", "what to do"]
    assert "3 pass" not in healthy.table() and "0 fail: OK" in healthy.table()


@pytest.mark.parametrize(
    ("opts", "check", "sensor", "status", "words"),
    [
        ({"magnet": "flipped:2"}, "field at rest", 2, FAIL, "flipped"),
        ({"magnet": "missing:3"}, "field at rest", 3, FAIL, "missing"),
        ({"magnet": "near:1"}, "field at rest", 1, FAIL, "saturated"),
        ({"magnet": "far:2"}, "field at rest", 2, FAIL, "too far"),
        ({"dead": "2"}, "status", 2, FAIL, "never answers"),
        ({"dead": "2"}, "i2c", 2, FAIL, "does not always answer"),
        ({"faults": "error:0.05"}, "status", None, FAIL, "ERROR bits"),
        ({"faults": "error:0.002"}, "status", None, WARN, "ERROR bits"),
        ({"faults": "diag:0.01"}, "i2c", None, WARN, "does not always answer"),
        ({"faults": "corrupt:0.05"}, "damaged lines", None, FAIL, "baud"),
        ({"faults": "corrupt:0.004"}, "damaged lines", None, WARN, "baud"),
        ({"faults": "drop:0.05"}, "missing frames", None, FAIL, "lines lost"),
        ({"faults": "drop:0.003"}, "missing frames", None, WARN, "lines lost"),
    ],
)
def test_each_fault_gets_its_row(opts, check, sensor, status, words):
    result = check_rig(url(**opts), seconds=SECONDS)
    rows = result.find(check, sensor)
    assert rows, result.table()
    got = [r for r in rows if r.status == status]
    assert got, result.table()
    assert all(words in r.action for r in got), result.table()
    assert result.ok is (FAIL not in [r.status for r in result.rows])
    if status == FAIL:
        assert not result.ok
    # the other sensors' rows of that check stay clean
    if sensor is not None:
        others = [r for r in result.find(check) if r.sensor != sensor]
        assert all(r.status == PASS for r in others), result.table()


def test_a_stall_fails_its_row():
    """The board stops talking for 1.5 s (in real time: the silence must be real)."""
    result = check_rig("hallsim://?rest=60&faults=stall:0.5/1.5&speed=1", seconds=3.5)
    assert statuses(result, "stalls") == {None: FAIL}, result.table()
    assert "sketch blocked" in result.find("stalls")[0].action
    assert statuses(result, "rate") == {None: PASS}, result.table()  # the median period


def test_a_moving_rod_is_noticed():
    """Without the rest the training program bends the rod within the first seconds."""
    result = check_rig("hallsim://?faults=none&speed=8", seconds=2.5)
    assert statuses(result, "at rest") == {None: WARN}, result.table()


def test_no_banner_fails_with_what_to_do():
    t0 = time.monotonic()
    result = check_rig("loop://", seconds=1.0)
    assert time.monotonic() - t0 < 3.0
    assert [(r.check, r.status) for r in result.rows] == [("banner", FAIL)]
    assert "baud rate" in result.rows[0].action and not result.ok


def _reading(banner: Banner, frames: int = 200, B=None) -> BoardReading:
    """A synthetic reading of a board at rest: ``B (S, 3)`` T plus a little noise."""
    from hallnb.rig.board.reader import ReaderCounters

    n = banner.n_sensors
    rng = np.random.default_rng(0)
    B = np.full((n, 3), 20e-3) if B is None else np.asarray(B)
    field = B + rng.normal(size=(frames, n, 3)) * 1e-6
    counts = banner.settings.tesla_to_counts(field)
    return BoardReading(
        port="test",
        seconds=3.0,
        elapsed_s=3.0,
        banner=banner,
        seq=np.arange(frames),
        t_us=np.arange(frames) * int(1e6 / banner.rate),
        segment=np.zeros(frames, np.int64),
        status=np.full((frames, n), 0x22),
        counts=counts,
        B=counts * banner.settings.sensitivity,
        t_host=np.arange(frames) / banner.rate,
        counters=ReaderCounters(lines=frames + 1, frames=frames, banners=1),
    )


def test_the_banner_against_the_rig_file():
    three = make_device(3, 0).manipulator
    one = replace(Manipulator.one_segment(), magnet_layout=three.magnet_layout[:1])
    b3 = Banner()
    r = evaluate(_reading(b3), one)
    sensors = r.find("sensors")[0]
    assert sensors.status == FAIL and "3 in the banner" in sensors.measured, r.table()
    assert not r.ok
    # no rig file: a warning that says what it would check
    r = evaluate(_reading(b3), None)
    assert r.find("sensors")[0].status == WARN and "--manipulator" in r.find("sensors")[0].action
    assert {x.status for x in r.find("headroom")} == {WARN}
    # an old firmware and two sensors on one address
    r = evaluate(_reading(Banner(addresses=(0x0C, 0x0C, 0x0E), version=1)), three)
    assert r.find("protocol")[0].status == WARN
    assert r.find("addresses")[0].status == FAIL and "0x0C twice" in r.find("addresses")[0].action


def test_headroom_and_noise_follow_the_banners_settings():
    man = make_device(3, 0).manipulator
    # gain 7: a 4.9 mT range, the magnets saturate it at rest and over the strains
    b7 = Banner(settings=MLX90393Settings(gain=7, res=0))
    r = evaluate(_reading(b7, B=np.full((3, 3), 30e-3)), man)
    assert {x.status for x in r.find("headroom")} == {FAIL}, r.table()
    assert {x.status for x in r.find("field at rest")} == {FAIL}
    # a rod allowed to bend to 200 rad/m clips at gain 0 too
    r = evaluate(_reading(Banner()), replace(man, max_strain=200.0))
    head = r.find("headroom")
    assert {x.status for x in head} == {FAIL} and "max_strain_rad_per_m" in head[0].measured
    # noise 10 times the datasheet's fails; a flat line warns
    noisy = _reading(Banner())
    rng = np.random.default_rng(1)
    noisy.B = noisy.B + rng.normal(size=noisy.B.shape) * 40e-6
    assert {x.status for x in evaluate(noisy, man).find("noise")} == {FAIL}
    flat = _reading(Banner())
    flat.B = np.broadcast_to(flat.B[:1], flat.B.shape).copy()
    assert {x.status for x in evaluate(flat, man).find("noise")} == {WARN}


def test_read_board_keeps_every_frame_and_the_deadline():
    t0 = time.monotonic()
    rd = read_board("hallsim://?rest=60&faults=none&speed=0", seconds=1.0)
    assert time.monotonic() - t0 < 2.0
    assert rd.error is None and rd.banner is not None
    assert np.all(np.diff(rd.seq) == 1)  # no frame lost on the way in
    assert rd.counts.shape == (rd.n_frames, 3, 3) and rd.B.shape == rd.counts.shape


def test_hallsim_fault_options_are_checked():
    o = parse_url("hallsim://?magnet=flipped:2,missing:3&dead=1,3&rest=5")
    assert o["magnet"] == (("flipped", 1), ("missing", 2)) and o["dead"] == (0, 2)
    for bad in ("magnet=upside:2", "magnet=flipped:4", "dead=0", "rest=-1"):
        with pytest.raises(serial.SerialException, match=bad.split("=")[0]):
            parse_url(f"hallsim://?{bad}")


def test_flipped_magnet_reverses_the_field_exactly():
    from hallnb.physics.magnetics import field_at_sensor
    from hallnb.rig.board.protocol_hallsim import faulty_device

    dev = make_device(3, 0)
    flipped = faulty_device(dev, (("flipped", 1),))
    q = np.array([[0.0, 0.0, 0.0], [5.0, -10.0, 20.0]])
    np.testing.assert_allclose(
        field_at_sensor(flipped.layouts[1], q), -field_at_sensor(dev.layouts[1], q), atol=1e-12
    )
    assert flipped.layouts[0] == dev.layouts[0]


def test_cli_prints_the_table_exits_by_the_result_and_keeps_its_time(tmp_path, capsys):
    from hallnb.face.cli import check as cli_check
    from hallnb.rig.board.driver import DEFAULT_BAUD

    assert cli_check.DEFAULT_BAUD == DEFAULT_BAUD
    out = tmp_path / "check.json"
    t0 = time.monotonic()
    rc = main(["check", "--port", HEALTHY, "--seconds", "2", "--json", str(out)])
    took = time.monotonic() - t0
    text = capsys.readouterr().out
    assert rc == 0, text
    assert took < 2 + 2.0, took
    assert "field at rest" in text and "0 fail: OK" in text
    saved = json.loads(out.read_text())
    assert saved["ok"] is True and len(saved["rows"]) > 20
    rc = main(["check", "--port", url(magnet="flipped:2"), "--seconds", "2"])
    text = capsys.readouterr().out
    assert rc == 1 and "flipped" in text and "1 fail: FAIL" in text
