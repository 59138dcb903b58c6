"""Bad inputs to the commands: numbers refused by the argument parser, output paths checked
before any work, nothing recorded or computed overwritten without --force."""

from __future__ import annotations

import time

import pytest

from hallnb.face.cli import build_parser, main
from tests.rigs import snapshot

SIM = ["simulate", "--segments", "1", "--seconds", "1", "--quiet"]


def _parse_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    ("option", "value", "said"),
    [
        ("--seconds", "inf", "expected a number from 1 to 3600 s, got 'inf'"),
        ("--seconds", "nan", "expected a number from 1 to 3600 s, got 'nan'"),
        ("--seconds", "1e-9", "expected a number from 1 to 3600 s, got '1e-9'"),
        ("--seconds", "1e9", "expected a number from 1 to 3600 s, got '1e9'"),
        ("--seed", "-1", "expected an integer 0 to 4294967295, got '-1'"),
        ("--seed", "1.5", "expected an integer 0 to 4294967295, got '1.5'"),
        ("--device-seed", "99999999999", "expected an integer 0 to 4294967295"),
    ],
)
def test_simulate_refuses_numbers_out_of_range_before_any_work(
    tmp_path, capsys, option, value, said
):
    out = tmp_path / "take"
    err = _parse_error(["simulate", "--segments", "1", option, value, "--out", str(out)], capsys)
    assert f"argument {option}: {said}" in err and "Traceback" not in err
    assert not out.exists()


def test_simulate_states_its_ranges_in_the_help():
    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices)
    helps = {o: a.help for a in sub.choices["simulate"]._actions for o in a.option_strings}
    assert "1 to 3600 s" in helps["--seconds"]
    assert "0 to 4294967295" in helps["--seed"] and "0 to 4294967295" in helps["--device-seed"]
    assert "--force" in helps and "refused unless --force" in helps["--out"]


def test_simulate_never_overwrites_a_take_without_force(tmp_path, capsys):
    out = tmp_path / "take"
    assert main([*SIM, "--seed", "1", "--out", str(out)]) == 0
    before = snapshot(out)
    assert main([*SIM, "--seed", "2", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"hallnb simulate: error: --out {out}: already holds a take (manipulator.json, " in err
    assert "pass --force to replace it" in err
    assert snapshot(out) == before  # nothing written
    assert main([*SIM, "--seed", "2", "--out", str(out), "--force"]) == 0
    after = snapshot(out)
    assert after.keys() == before.keys() and after["serial.log"] != before["serial.log"]


def test_simulate_checks_its_output_folder_first(tmp_path, capsys, monkeypatch):
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    monkeypatch.chdir(tmp_path)
    cases = [
        ("", "--out: expected a take folder, got ''"),
        (str(a_file), f"--out {a_file}: expected a take folder, got an existing file"),
        (str(a_file / "sub"), f"--out {a_file / 'sub'}: cannot create the take folder, "),
    ]
    for out, said in cases:
        assert main([*SIM, "--out", out]) == 1
        err = capsys.readouterr().err
        assert said in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    assert a_file.read_text() == "mine"


def test_design_checks_its_output_before_computing(tmp_path, capsys):
    # the default grid (180 designs) takes minutes; a bad output is refused at once
    t0 = time.perf_counter()
    assert main(["design", "--quiet", "-o", str(tmp_path)]) == 1
    assert time.perf_counter() - t0 < 10
    assert f"--output {tmp_path}: expected a file to write, got a folder" in capsys.readouterr().err
    assert main(["design", "--quiet", "-o", str(tmp_path / "no" / "g.csv")]) == 1
    assert (
        f"cannot write it, its folder {tmp_path / 'no'} does not exist" in capsys.readouterr().err
    )
    old = tmp_path / "g.csv"
    old.write_text("my earlier grid\n")
    assert main(["design", "--quiet", "-o", str(old)]) == 1
    assert "already exists; pass --force to replace it" in capsys.readouterr().err
    assert old.read_text() == "my earlier grid\n"
    err = _parse_error(["design", "--h-count", "0", "-o", str(tmp_path / "x.csv")], capsys)
    assert "argument --h-count: expected an integer 1 to 1000, got '0'" in err
    err = _parse_error(["design", "--d-mm", "inf", "-o", str(tmp_path / "x.csv")], capsys)
    assert "argument --d-mm: expected a number above 0 to 100 mm, got 'inf'" in err
    err = _parse_error(["design", "--n-per-axis", "1", "-o", str(tmp_path / "x.csv")], capsys)
    assert "argument --n-per-axis: expected an integer 2 to 101" in err


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["--seconds", "inf"], "argument --seconds: expected a number above 0 to 604800 s"),
        (["--seconds", "-1"], "argument --seconds: expected a number above 0 to 604800 s"),
        (["--seconds", "1", "--baud", "0"], "argument --baud: expected an integer 300 to 4000000"),
        (["--seconds", "1", "--stall-timeout", "nan"], "argument --stall-timeout: expected"),
    ],
)
def test_acquire_refuses_numbers_out_of_range(tmp_path, capsys, argv, said):
    err = _parse_error(
        ["acquire", "--port", "hallsim://", *argv, "--out", str(tmp_path / "t")], capsys
    )
    assert said in err
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["--seconds", "inf"], "argument --seconds: expected a number above 0 to 3600 s"),
        (["--seconds", "0"], "argument --seconds: expected a number above 0 to 3600 s"),
        (["--baud", "0"], "argument --baud: expected an integer 300 to 4000000"),
    ],
)
def test_check_refuses_numbers_out_of_range(capsys, argv, said):
    assert said in _parse_error(["check", "--port", "hallsim://", *argv], capsys)


def test_acquire_appends_only_when_asked_and_keeps_every_summary(tmp_path, capsys):
    import json

    from hallnb.rig.board.capture import read_capture

    out = tmp_path / "take"
    port = "hallsim://?segments=1&seed=3&program=twist-circle"
    argv = ["acquire", "--port", port, "--seconds", "0.3", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    first = (out / "serial.log").read_bytes()
    summary = json.loads((out / "serial.summary.json").read_text())
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"--out {out}: serial.log already holds a recording ({len(first)} bytes); pass " in err
    assert (out / "serial.log").read_bytes() == first
    assert main([*argv, "--append"]) == 0
    both = (out / "serial.log").read_bytes()
    assert both.startswith(first) and len(both) > len(first)
    assert read_capture(out / "serial.log").counters.resets == 1  # a second board session
    now = json.loads((out / "serial.summary.json").read_text())
    assert now["previous_runs"] == [summary]
    assert main([*argv, "--append"]) == 0
    third = json.loads((out / "serial.summary.json").read_text())
    assert third["previous_runs"] == [
        summary,
        {k: v for k, v in now.items() if k != "previous_runs"},
    ]


@pytest.mark.parametrize(
    ("kwargs", "said"),
    [
        ({"seconds": 1e-9}, r"seconds: expected a take of 1 to 3600 s, got 1e-09"),
        ({"seconds": 1e9}, r"seconds: expected a take of 1 to 3600 s, got 1e\+09"),
        ({"seconds": float("inf")}, r"seconds: expected a finite duration > 0 \(s\), got inf"),
        ({"seed": -1}, r"seed: expected a non-negative integer, got -1"),
        ({"seed": 1.5}, r"seed: expected a non-negative integer, got 1.5"),
    ],
)
def test_the_simulator_refuses_what_the_command_line_refuses(kwargs, said):
    from hallnb.errors import InputError
    from hallnb.rig.sim import make_device, simulate_take

    with pytest.raises(InputError, match=said):
        simulate_take(make_device(1, 0), "train", **{"seconds": 2.0, **kwargs})
    with pytest.raises(InputError, match=r"device_seed: expected a non-negative integer, got -1"):
        make_device(1, -1)
