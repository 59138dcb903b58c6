"""The console script answers --help and --version."""

from __future__ import annotations

import subprocess
import sys

from hallnb import __version__
from hallnb.cli import main


def test_version_and_help(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out
    assert main([]) == 0
    assert "usage: hallnb" in capsys.readouterr().out


def test_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "hallnb", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "hallnb" in out.stdout


def test_every_option_of_every_command_says_what_it_does():
    import argparse

    from hallnb.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [
        f"hallnb {name} {'/'.join(action.option_strings) or action.dest}"
        for name, p in sub.choices.items()
        for action in p._actions
        if not isinstance(action, argparse._HelpAction)
        and (action.help is None or not action.help.strip())
    ]
    assert not missing, f"options without help text: {missing}"
