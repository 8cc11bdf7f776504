"""`vdyn demo` end to end without a terminal (as in CI), and with one (the monitor runs).

The demo runs through the ``procs`` fixture: stopped by PID (SIGTERM, which the demo turns into
stopping its own children) when a test fails or times out."""

from __future__ import annotations

import json
import os
import pty
import subprocess
import threading

import pytest
from live_conftest import VDYN

pytestmark = pytest.mark.hil


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_demo_without_a_terminal_ends_with_r2_and_latency(procs):
    proc = procs.start([VDYN, "demo", "--duration", "4", "--json"])
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-2000:]
    lines = stdout.splitlines()
    doc = json.loads(lines[-1])
    text = "\n".join(lines[:-1])
    assert "R²" in text and "tire_force" in text and "gateway latency" in text
    rig, gateway = doc["rig"], doc["gateway"]
    assert rig["cycles_sent"] == 1001 and rig["answered_share"] > 0.99
    assert gateway["cycles"] >= 1000 and gateway["latency_us"]["p50"] > 0
    assert len(gateway["children"]) == 3                       # broker, gateway, rig
    assert all(_gone(pid) for pid in gateway["children"])


def test_demo_on_a_terminal_runs_the_monitor(procs):
    master, slave = pty.openpty()
    out: list[bytes] = []

    def read() -> None:
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                return
            if not chunk:
                return
            out.append(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    proc = procs.start([VDYN, "demo", "--duration", "4", "--json"], stdout=slave,
                       stderr=subprocess.PIPE)
    try:
        _, err = proc.communicate(timeout=600)
    finally:
        procs.stop(proc)
        os.close(slave)
    reader.join(5)
    os.close(master)
    text = b"".join(out).decode(errors="replace")
    assert proc.returncode == 0, err[-2000:]
    assert "vertical dynamics per corner" in text                # the monitor's dashboard
    doc = json.loads([ln for ln in text.splitlines() if ln.startswith('{"rig"')][-1])
    assert len(doc["gateway"]["children"]) == 4                # + the monitor
    assert all(_gone(pid) for pid in doc["gateway"]["children"])
