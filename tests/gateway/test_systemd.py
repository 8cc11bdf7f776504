"""The systemd unit: `systemd-analyze verify` on a copy pointed at the test venv, and the
hardening exposure of `systemd-analyze security --offline=yes` (skipped without systemd)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from live_conftest import VDYN, child_env, free_port

from vdyn.config import load_config

UNIT_DIR = Path(__file__).resolve().parents[2] / "systemd"
UNIT = UNIT_DIR / "vdyn-gateway.service"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed")


def _unit_copy(tmp_path: Path) -> Path:
    vdyn = Path(sys.executable).with_name("vdyn")
    text = re.sub(r"^ExecStart=\S+", f"ExecStart={vdyn}", UNIT.read_text(), flags=re.M)
    copy = tmp_path / UNIT.name
    copy.write_text(text)
    return copy


def _directives(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_declares_the_service_contract():
    d = _directives(UNIT.read_text())
    assert d["Type"] == ["notify"]
    assert d["Restart"] == ["on-failure"]
    assert d["WatchdogSec"]
    assert d["DynamicUser"] == ["yes"] or d.get("User")
    assert "--config /etc/vdyn/gateway.toml" in d["ExecStart"][0]
    for key in ("CPUAffinity", "LimitMEMLOCK"):
        assert key in d, key


def test_only_the_can_loop_is_real_time_and_memory_is_bounded():
    """No unit-wide SCHED_FIFO (it put Zenoh's and the publisher's threads at FIFO 50 on the
    pinned CPU): the daemon raises its CAN loop itself ([gateway] priority of the example
    config), permitted by LimitRTPRIO (and CAP_SYS_NICE); memory capped."""
    d = _directives(UNIT.read_text())
    for key in ("CPUSchedulingPolicy", "CPUSchedulingPriority", "CPUSchedulingResetOnFork"):
        assert key not in d, key
    assert d["AmbientCapabilities"] == ["CAP_SYS_NICE"]
    assert d["CapabilityBoundingSet"] == ["CAP_SYS_NICE"]
    priority = load_config(UNIT_DIR / "gateway.toml").gateway.priority
    assert 1 <= priority <= int(d["LimitRTPRIO"][0])
    high, top = (_bytes(d[k][0]) for k in ("MemoryHigh", "MemoryMax"))
    assert 170 * 2**20 < high < top <= 1024 * 2**20    # above the gateway's ~170 MB RSS


def _bytes(text: str) -> int:
    return int(text[:-1]) * 2 ** (10 * "KMG".index(text[-1]) + 10)


def test_example_config_beside_the_unit_loads():
    path = UNIT_DIR / "gateway.toml"
    config = load_config(path)
    doc = tomllib.loads(path.read_text())
    assert config.can["interface"] == doc["can"]["interface"]
    assert config.gateway.reconnect_max == doc["gateway"]["reconnect_max"]


@needs_analyze
def test_systemd_analyze_verify_passes(tmp_path):
    copy = _unit_copy(tmp_path)
    proc = subprocess.run([ANALYZE, "verify", str(copy)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "vdyn-gateway.service" not in proc.stderr, proc.stderr


@needs_analyze
def test_systemd_analyze_verify_catches_a_broken_copy(tmp_path):
    copy = _unit_copy(tmp_path)
    copy.write_text(copy.read_text().replace("Type=notify", "Type=bogus"))
    proc = subprocess.run([ANALYZE, "verify", str(copy)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode != 0 or "bogus" in proc.stderr


@needs_analyze
def test_security_exposure_at_most_3(tmp_path):
    copy = _unit_copy(tmp_path)
    proc = subprocess.run([ANALYZE, "security", "--offline=yes", str(copy)],
                          capture_output=True, text=True, timeout=60)
    if "Unknown option" in proc.stderr or "unrecognized option" in proc.stderr:
        pytest.skip("this systemd-analyze has no --offline")
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", proc.stdout)
    assert match, proc.stdout[-2000:] + proc.stderr
    assert float(match.group(1)) <= 3.0


# --- SCHED_FIFO for the calling thread only ------------------------------------------------------

_THREADS = """
import json, os, sys, threading
from vdyn.gateway.rt import apply_realtime

def policy(tid):
    return [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]

stop, ready = threading.Event(), threading.Event()
out = {}
def loop():                          # the CAN loop: raises itself, then starts a thread
    out["report"] = apply_realtime(priority=int(sys.argv[1]))
    later = threading.Thread(target=stop.wait)
    later.start()
    out["tids"] = {"loop": threading.get_native_id(), "later": later.native_id}
    ready.set()
    stop.wait()
    later.join()
early = threading.Thread(target=stop.wait)   # started before: e.g. Zenoh, the publisher
early.start()
worker = threading.Thread(target=loop)
worker.start()
ready.wait()
tids = {"main": threading.get_native_id(), "early": early.native_id, **out["tids"]}
out["policy"] = {name: policy(tid) for name, tid in tids.items()}
out["tasks"] = {tid: policy(int(tid)) for tid in os.listdir("/proc/self/task")}
stop.set()
print(json.dumps(out))
"""


def _fifo_child(priority: int) -> dict:
    proc = subprocess.run([sys.executable, "-c", _THREADS, str(priority)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    if out["report"].get("sched_fifo") != "ok":
        pytest.skip(f"SCHED_FIFO {out['report'].get('sched_fifo')} here")
    return out


def _check_only_the_loop(out: dict, priority: int) -> None:
    fifo, other = [os.SCHED_FIFO, priority], [os.SCHED_OTHER, 0]
    pol = out["policy"]
    assert pol["loop"] == fifo
    assert pol["main"] == other and pol["early"] == other   # threads that existed: untouched
    assert pol["later"] == fifo                 # a thread the loop starts afterwards inherits
    raised = {int(tid) for tid, pol in out["tasks"].items() if pol != other}
    assert raised == {out["tids"]["loop"], out["tids"]["later"]}, out   # every other task too


def test_apply_realtime_raises_the_calling_thread_only():
    """Real threads in a child process: after apply_realtime(priority=) in one thread, that
    thread is SCHED_FIFO and the threads that were running keep SCHED_OTHER (Linux
    sched_setscheduler(0) is per thread; threads started later inherit it, which is why the
    daemon starts Zenoh and the publisher first)."""
    _check_only_the_loop(_fifo_child(7), 7)


def _policies(pid: int) -> dict[str, list]:
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            out[tid] = [comm, os.sched_getscheduler(int(tid))]
        except (OSError, ProcessLookupError):
            continue                                # a thread that just ended
    return out


def _ready(sock: socket.socket, proc: subprocess.Popen) -> bool:
    """Wait for READY=1 (the first start compiles the kernels) while the gateway runs."""
    while proc.poll() is None:
        try:
            if b"READY=1" in sock.recv(4096):
                return True
        except TimeoutError:
            continue
    return False


def test_the_gateway_runs_only_its_can_loop_at_sched_fifo(tmp_path):
    """`vdyn gateway` with [gateway] priority and Zenoh on: once READY=1, its main thread (the
    CAN loop) is SCHED_FIFO and every other thread -- Zenoh's runtime, the publisher -- is
    SCHED_OTHER (the daemon starts them before it raises the loop)."""
    port = free_port()
    cfg = tmp_path / "gw.toml"
    cfg.write_text('[can]\ninterface = "virtual"\nchannel = "fifo-threads"\n'
                   f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n[gateway]\npriority = 9\n')
    sock_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(1.0)
    proc = subprocess.Popen([VDYN, "gateway", "--config", str(cfg)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True,
                            env={**child_env(), "NOTIFY_SOCKET": sock_path})
    try:
        assert _ready(sock, proc), "the gateway ended before READY=1"
        threads = _policies(proc.pid)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        sock.close()
    if "sched_fifo: not permitted" in err:
        pytest.skip("SCHED_FIFO not permitted here")
    assert "real-time sched_fifo: ok" in err, err
    fifo = {tid for tid, (_, pol) in threads.items() if pol == os.SCHED_FIFO}
    assert fifo == {str(proc.pid)}, threads            # the main thread: the CAN loop
    names = [comm for tid, (comm, _) in threads.items() if tid != str(proc.pid)]
    assert "vdyn" in names, threads                    # a Python thread: the publisher
    assert {"app-0", "net-0"} <= set(names), threads   # Zenoh's runtime
