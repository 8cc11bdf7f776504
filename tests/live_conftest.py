"""Helpers for the live (multi-process) tests of the gateway and the rig.

Test modules import the helpers with ``from live_conftest import free_port, ...`` (tests/ is put
on sys.path by tests/conftest.py, which also provides the ``procs`` fixture). Every process is
started through :class:`Processes`, which stops each child **by PID** (SIGTERM,
then SIGKILL) at teardown, also when the test fails. The bus between processes is the
python-can-remote broker (``vdyn broker``) on 127.0.0.1, or SocketCAN ``vcan0`` when
``VDYN_TEST_CAN=socketcan`` and the interface exists.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

VENV_BIN = Path(sys.executable).parent
VDYN = str(VENV_BIN / "vdyn")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def use_vcan() -> bool:
    """True when the live tests are asked to run on SocketCAN (``VDYN_TEST_CAN=socketcan``);
    they then skip, cleanly, on a machine without ``vcan0`` (see :func:`require_bus`)."""
    return os.environ.get("VDYN_TEST_CAN") == "socketcan"


def require_bus() -> None:
    """Skip when SocketCAN was asked for but ``vcan0`` does not exist."""
    if use_vcan() and not Path("/sys/class/net/vcan0").exists():
        pytest.skip("VDYN_TEST_CAN=socketcan but there is no vcan0 on this machine")


def child_env() -> dict[str, str]:
    from vdyn.gateway.rt import single_thread_env
    env = single_thread_env()
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Processes:
    """Children of one test; :meth:`stop_all` ends each by PID."""

    def __init__(self) -> None:
        self.children: list[subprocess.Popen[str]] = []

    def start(self, args: list[str], **kw: Any) -> subprocess.Popen[str]:
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        kw.setdefault("env", child_env())
        proc = subprocess.Popen(args, text=True, **kw)
        self.children.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen[str], timeout: float = 3.0) -> None:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(5)

    def stop_all(self) -> None:
        for proc in reversed(self.children):
            try:
                self.stop(proc)
            except ProcessLookupError:
                pass
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()


@pytest.fixture()
def procs():
    p = Processes()
    try:
        yield p
    finally:
        p.stop_all()


def start_broker(procs: Processes, port: int = 0) -> tuple[subprocess.Popen[str], str]:
    """``vdyn broker`` on 127.0.0.1; returns the process and its URL (first stdout line)."""
    proc = procs.start([VDYN, "broker", "--port", str(port)])
    url = proc.stdout.readline().strip()
    if not url.startswith("ws://127.0.0.1:"):
        proc.kill()
        raise RuntimeError(f"broker did not start: {url!r} {proc.stderr.read()}")
    return proc, url


def wait_for(predicate, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return predicate()
