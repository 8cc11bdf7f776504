"""Helpers for the live (multi-process) tests of the gateway and the rig.

Import the fixtures into a test module with ``from tests.live_conftest import *``-free style::

    from live_conftest import procs, free_port, ...      (see the test modules)

Every process is started through :class:`Processes`, which stops each child **by PID** (SIGTERM,
then SIGKILL) at teardown, also when the test fails. The bus between processes is the
python-can-remote broker (``vdyn broker``) on 127.0.0.1, or SocketCAN ``vcan0`` when
``VDYN_TEST_CAN=socketcan`` and the interface exists.
"""

from __future__ import annotations

import json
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
    return os.environ.get("VDYN_TEST_CAN") == "socketcan" and Path("/sys/class/net/vcan0").exists()


def child_env() -> dict[str, str]:
    from gateway.rt import single_thread_env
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


def can_table(url: str | None) -> dict[str, Any]:
    if use_vcan() or url is None:
        return {"interface": "socketcan", "channel": "vcan0"}
    return {"interface": "remote", "channel": url, "preserve_timestamps": True}


def toml_value(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, bool) else ("true" if v else "false")


def write_config(path: Path, can: dict[str, Any], zenoh_port: int | None = None,
                 extra: str = "") -> Path:
    """A gateway/rig config on the given bus; Zenoh listening on 127.0.0.1:zenoh_port
    (disabled when None)."""
    lines = ["[can]"] + [f"{k} = {toml_value(v)}" for k, v in can.items()]
    if zenoh_port is None:
        lines += ["[zenoh]", "enabled = false"]
    else:
        lines += ["[zenoh]", "enabled = true",
                  f'listen = ["tcp/127.0.0.1:{zenoh_port}"]', 'key_prefix = "vdyn/test"']
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def wait_for(predicate, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return predicate()
