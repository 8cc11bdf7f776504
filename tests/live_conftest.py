"""Helpers for the live (multi-process) tests of the gateway and the rig.

Test modules import the helpers with ``from live_conftest import free_port, ...`` (tests/ is put
on sys.path by tests/conftest.py, which also provides the ``procs`` fixture). Every process is
started through the lab's one launcher, :class:`vdyn.hil.children.Children`: each child in its
own process group, stopped **by PID** (SIGTERM, then SIGKILL) and reaped at teardown, also when
the test fails. The bus between processes is the python-can-remote broker (``vdyn broker``) on
127.0.0.1, or SocketCAN ``vcan0`` when ``VDYN_TEST_CAN=socketcan`` and the interface exists.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from vdyn.hil.children import Children, child_env, free_port

__all__ = ["VDYN", "child_env", "free_port", "procs", "require_bus", "start_broker",
           "use_vcan", "wait_for"]

VENV_BIN = Path(sys.executable).parent
VDYN = str(VENV_BIN / "vdyn")


def use_vcan() -> bool:
    """True when the live tests are asked to run on SocketCAN (``VDYN_TEST_CAN=socketcan``);
    they then skip, cleanly, on a machine without ``vcan0`` (see :func:`require_bus`)."""
    return os.environ.get("VDYN_TEST_CAN") == "socketcan"


def require_bus() -> None:
    """Skip when SocketCAN was asked for but ``vcan0`` does not exist."""
    if use_vcan() and not Path("/sys/class/net/vcan0").exists():
        pytest.skip("VDYN_TEST_CAN=socketcan but there is no vcan0 on this machine")


@pytest.fixture()
def procs():
    """The children of one test, each stopped by PID at its teardown."""
    with Children() as children:
        yield children


def start_broker(procs: Children, port: int = 0) -> tuple[subprocess.Popen[str], str]:
    """``vdyn broker`` on 127.0.0.1; returns the process and its URL (first stdout line)."""
    proc = procs.start([VDYN, "broker", "--port", str(port)])
    url = proc.stdout.readline().strip()
    if not url.startswith("ws://127.0.0.1:"):
        procs.stop(proc)
        raise RuntimeError(f"broker did not start: {url!r} {proc.stderr.read()}")
    return proc, url


def wait_for(predicate, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return predicate()
