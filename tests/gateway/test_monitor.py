"""`vdyn monitor --once --json` in another process, against a live Zenoh publisher."""

from __future__ import annotations

import json
import subprocess
import time
from types import SimpleNamespace

import numpy as np
from live_conftest import VDYN, child_env, free_port
from vdyn.estimator.params import CORNERS
from vdyn.gateway.monitor import Snapshot, sparkline
from vdyn.gateway.publisher import ZenohPublisher

from vdyn.config import ZenohConfig


def _result(k: int) -> SimpleNamespace:
    v = np.array([0.1, -0.2, 0.3, -0.4]) * np.sin(k / 10)
    return SimpleNamespace(t=0.004 * k, x=np.zeros((4, 5)), std=np.ones((4, 5)), body_vel=v,
                           wheel_vel=2 * v, tire_force=np.full(4, 2480.0),
                           status=np.zeros(4, int), frames=[])


def test_once_json_snapshot_from_another_process(tmp_path):
    port = free_port()
    zc = ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), key_prefix="vdyn/montest")
    cfg = tmp_path / "m.toml"
    cfg.write_text(f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\nkey_prefix = "vdyn/montest"\n')
    pub = ZenohPublisher(zc)
    pub.start()
    mon = subprocess.Popen([VDYN, "monitor", "--config", str(cfg), "--once", "--json",
                            "--timeout", "20"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env=child_env())
    try:
        k = 0
        while mon.poll() is None and k < 20 * 250:
            pub.cycle(_result(k), 50.0)
            if k % 50 == 0:
                pub.health({"status": "OK", "bus": "up", "cycles": k, "counters": {}})
            k += 1
            time.sleep(0.004)
        out, err = mon.communicate(timeout=20)
    finally:
        if mon.poll() is None:
            mon.kill()
            mon.wait()
        pub.stop()
    assert mon.returncode == 0, err
    doc = json.loads(out)
    assert doc["alive"] is True and doc["status"]["status"] == "OK"
    assert set(doc["corners"]) == set(CORNERS)
    for c, d in doc["corners"].items():
        assert {"t", "body_vel", "wheel_vel", "tire_force", "status"} <= set(d), c
        assert d["tire_force"] == 2480.0 and d["messages"] > 0
    assert doc["status"]["latency_us"]["p50"] == 50.0


def test_once_without_a_service_exits_1(tmp_path):
    port = free_port()
    proc = subprocess.run([VDYN, "monitor", "--connect", f"tcp/127.0.0.1:{port}", "--once",
                           "--json", "--timeout", "0.5"], capture_output=True, text=True,
                          env=child_env(), timeout=60)
    assert proc.returncode == 1
    doc = json.loads(proc.stdout)
    assert doc["alive"] is False and doc["status"] == {}


def test_sparkline_and_render():
    assert sparkline([0.0, 1.0]) == "▁█"
    assert sparkline([]) == ""
    from rich.console import Console
    from vdyn.gateway.monitor import render
    snap = Snapshot()
    console = Console(record=True, width=140, file=open("/dev/null", "w"))
    console.print(render(snap))
    assert "FL" in console.export_text()


def test_render_names_the_corner_statuses():
    """The status column shows the CornerStatus name of the value on the wire; "-" for a
    value that is none of them."""
    from rich.console import Console
    from vdyn.gateway.monitor import render
    snap = Snapshot()
    for corner, status in zip(("FL", "FR", "RL", "RR"), (0, 1, 2, 7), strict=True):
        snap.corners[corner] = {"body_vel": 0.1, "wheel_vel": 0.2, "tire_force": 3000.0,
                                "status": status}
    console = Console(record=True, width=140, file=open("/dev/null", "w"))
    console.print(render(snap))
    rows = {line.split()[1]: line for line in console.export_text().splitlines()
            if line.split()[1:2] and line.split()[1] in ("FL", "FR", "RL", "RR")}
    assert "OK" in rows["FL"] and "DEGRADED" in rows["FR"] and "INVALID" in rows["RL"]
    assert not any(name in rows["RR"] for name in ("OK", "DEGRADED", "INVALID"))
