"""The ``vdyn`` dispatcher (vdyn/cli.py): every command from the entry points, and a command's
module imported only to run it."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import entry_points

import pytest

from vdyn.cli import GROUP, _command, build_parser, main

COMMANDS = sorted(ep.name for ep in entry_points(group=GROUP))


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert len(COMMANDS) >= 11 and all(f"    {name} " in out for name in COMMANDS)


@pytest.mark.parametrize("name", COMMANDS)
def test_each_command_parses_alone(name, capsys):
    assert _command([name, "--help"]) == name
    parser = build_parser(name)
    with pytest.raises(SystemExit) as stop:
        parser.parse_args([name, "--help"])
    assert stop.value.code == 0 and f"usage: vdyn {name}" in capsys.readouterr().out


def test_unknown_command_is_a_clean_error(capsys):
    assert _command(["nosuch"]) is None
    with pytest.raises(SystemExit) as stop:
        main(["nosuch"])
    assert stop.value.code == 2 and "invalid choice: 'nosuch'" in capsys.readouterr().err


def test_the_service_does_not_load_the_tools():
    """``vdyn gateway`` parses without the tuner's scipy, the plots' matplotlib, the simulator
    or numba (which the service loads once, for its own kernels)."""
    code = ("import sys, json; from vdyn.cli import build_parser, _command; "
            "build_parser(_command(['gateway', '--config', 'x.toml'])); "
            "print(json.dumps([m for m in ('scipy', 'matplotlib', 'hil', 'numba', 'rich') "
            "if m in sys.modules]))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout) == []
