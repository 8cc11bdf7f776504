"""The lab and plot commands on an install without their extra: one line naming the extra to
install, exit code 2, no traceback, and nothing started or computed first.

The optional package is made unimportable in this process (``sys.modules[name] = None`` makes
``import name`` raise ImportError, as on an install without it)."""

from __future__ import annotations

import sys

import pytest
from vdyn.hil import plots

from vdyn.cli import main
from vdyn.errors import MissingExtraError, VdynError


def _one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


def test_demo_without_python_can_remote_names_the_lab_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "can_remote", None)
    err = _one_line_error(capsys, ["demo", "--duration", "1", "--no-monitor"])
    assert err.startswith('vdyn demo: error: vdyn demo needs the "lab" extra: '
                          'pip install "vdyn[lab]"'), err


def test_rig_on_the_broker_bus_without_python_can_remote_names_the_lab_extra(
        monkeypatch, capsys, tmp_path):
    config = tmp_path / "lab.toml"
    config.write_text('[can]\ninterface = "remote"\nchannel = "ws://127.0.0.1:9/"\n')
    monkeypatch.setitem(sys.modules, "can_remote", None)
    err = _one_line_error(capsys, ["rig", "iso-b-20", "--config", str(config),
                                   "--duration", "1"])
    assert 'vdyn rig needs the "lab" extra: pip install "vdyn[lab]"' in err, err


def test_eval_plots_without_matplotlib_names_the_plots_extra_before_evaluating(
        monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    err = _one_line_error(capsys, ["eval", "--duration", "1", "--plots", str(tmp_path)])
    assert 'vdyn eval --plots needs the "plots" extra: pip install "vdyn[plots]"' in err, err
    assert not any(tmp_path.iterdir())


def test_the_plotter_itself_asks_for_the_plots_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(MissingExtraError, match=r'"plots" extra') as info:
        plots.pyplot()
    assert isinstance(info.value, VdynError)
