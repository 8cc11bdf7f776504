"""The extras match the uses: the service's commands start without filterpy, python-can-remote and
matplotlib; a command that needs one of them says which extra to install (exit 2, one line)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from vdyn.cli import main
from vdyn.extras import EXTRAS

REPO = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
OPTIONAL = {"filterpy": "filterpy", "can_remote": "python-can-remote", "matplotlib": "matplotlib"}

# a child interpreter in which the optional packages cannot be imported
BLOCKED = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}")
sys.meta_path.insert(0, Block())
"""


def test_the_core_dependencies_hold_no_optional_package():
    core = " ".join(PYPROJECT["project"]["dependencies"])
    extras = PYPROJECT["project"]["optional-dependencies"]
    for module, dist in OPTIONAL.items():
        assert dist not in core
        assert any(d.startswith(dist) for d in extras[EXTRAS[module]]), (module, extras)


@pytest.mark.parametrize("module", ["vdyn.gateway.daemon", "vdyn.gateway.replay",
                                    "vdyn.gateway.monitor", "vdyn.hil.simulate",
                                    "vdyn.estimator.fmu.cli", "vdyn.hil.evaluate"])
def test_the_service_commands_import_without_the_extras(module):
    code = BLOCKED.format(blocked=set(OPTIONAL)) + f"import {module}\nprint('ok')\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


@pytest.mark.parametrize("argv, extra", [
    (["bench", "--only", "estimator", "--quick"], "bench"),
    (["bench", "--only", "gateway", "--quick"], "lab"),
])
def test_a_command_without_its_extra_names_it(argv, extra, monkeypatch, capsys):
    for module in OPTIONAL:
        monkeypatch.setitem(sys.modules, module, None)  # import of it raises ImportError
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f'needs the "{extra}" extra: pip install "vdyn[{extra}]"' in err
    assert err.count("\n") == 1
