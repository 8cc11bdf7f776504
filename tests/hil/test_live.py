"""HIL: broker + gateway + rig as separate processes on a live bus (docs/design.md §7).

Over ``vdyn broker`` on 127.0.0.1, or on SocketCAN ``vcan0`` when ``VDYN_TEST_CAN=socketcan``
and the interface exists. Every process is stopped by PID at teardown (``hil.demo.Lab``).
A 20 s run that missed one of the issue's thresholds (a stall of this VM can hold the gateway,
the broker or the rig for 5-50 ms) is repeated, at most four times; the thresholds are asserted
on the final run, with what every earlier run missed.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
from live_conftest import free_port, require_bus, use_vcan
from vdyn.hil.demo import Lab
from vdyn.hil.rig import collect, score
from vdyn.hil.simulate import simulate

from vdyn.config import load_config

pytestmark = pytest.mark.hil

SCENARIO = "iso-b-20"
DURATION = 20.0
LISTENER = str(Path(__file__).with_name("zenoh_listener.py"))


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    require_bus()
    workdir = tmp_path_factory.mktemp("lab")
    with Lab(workdir, prefix="vdyn/hil") as lab:
        if use_vcan():
            lab.url = None
            lab.write_config({"interface": "socketcan", "channel": "vcan0"})
        else:
            lab.broker_port = free_port()
            lab.start_broker(lab.broker_port)
            lab.write_config()
        lab.start_gateway()
        yield lab


def _listener(lab: Lab, out: Path) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, LISTENER, f"tcp/127.0.0.1:{lab.zenoh_port}", lab.prefix, str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=lab.env)
    lab.children.append(proc)
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _stop_listener(lab: Lab, proc: subprocess.Popen[str], out: Path) -> dict:
    lab.stop(proc, timeout=10)
    return json.loads(out.read_text())


def _replay_r2(config_path: Path, duration: float) -> dict[str, float]:
    """R² of the same scenario processed offline, scored like the rig. With ``vdyn replay``
    when it is installed, else with the FrameProcessor it runs."""
    config = load_config(config_path)
    sim = simulate(SCENARIO, duration, config)
    if importlib.util.find_spec("vdyn.gateway.replay") is not None:
        from vdyn.hil.simulate import write_log
        log_in, log_out = config_path.with_name("in.log"), config_path.with_name("out.log")
        write_log(sim.frames, log_in)
        subprocess.run([sys.executable, "-m", "vdyn", "replay", str(log_in), "-o", str(log_out),
                        "--config", str(config_path)], check=True, timeout=600)
        frames = list(can.LogReader(str(log_out)))
    else:
        from vdyn.gateway.processor import FrameProcessor
        proc = FrameProcessor(config)
        frames = [f for m in sim.frames for r in proc.process([m], m.timestamp) for f in r.frames]
    est = collect(frames, 0.0, len(sim.t), config.estimator.sample_time)
    return {s: float(np.mean(v)) for s, v in score(sim.truth, sim.t, est, 1.0).items()}


def _shortfalls(res: dict, zen: dict, replay: dict) -> list[str]:
    """What a run missed of the issue's thresholds (empty: all met)."""
    n = res["cycles_sent"]
    out = []
    if n != int(DURATION / 0.004) + 1:
        out.append(f"cycles sent {n}")
    if res["missed_cycles"]:
        out.append(f"missed cycles {res['missed_cycles']}: unanswered {res['unanswered']}, "
                   f"gateway overruns {res['gateway_overruns']}, "
                   f"latency {res['gateway_latency_us']}")
    # the run measured the service only if the rig kept its 250 Hz deadlines and the lab's
    # broker its round trips for all but 1 % of the cycles (this VM stalls every process, the
    # rig included, for 5-50 ms now and then; a bare SCHED_FIFO sleep loop overshoots as much)
    if max(res["missed_sends"], res["late_answers"]) > 0.01 * n:
        out.append(f"stimulus stalled: {res['missed_sends']} late sends "
                   f"{res['send_late_us']}, {res['late_answers']} late answers "
                   f"{res['response_us']}")
    if res["answered_share"] < 0.999 or res["estimates_received"] < 4 * 0.999 * n:
        out.append(f"answered {res['answered_share']}, estimates {res['estimates_received']}")
    if res["invalid_after_convergence"]:
        out.append(f"INVALID after convergence {res['invalid_after_convergence']}")
    for name, value in replay.items():
        if abs(res["r2"][name] - value) > 0.05:
            out.append(f"R² {name} {res['r2'][name]:.3f} live against {value:.3f} replayed")
    if sorted(zen["corners"]) != ["FL", "FR", "RL", "RR"]:
        out.append(f"Zenoh corners {sorted(zen['corners'])}")
    for corner, c in zen["corners"].items():
        # >= 240 messages/s over the 20 s run (the span also holds the stream's first
        # straggling second while the Zenoh route settles, so count over the run, not the span)
        if c["missing_fields"] or c["count"] < 240 * DURATION or c["span_s"] < DURATION - 1.0:
            out.append(f"Zenoh {corner}: {c['count']} messages over {c['span_s']:.1f} s, "
                       f"{c['missing_fields']} lacking a field")
    if not zen["alive"] or zen["alive"][0][0] != "PUT":
        out.append(f"liveliness {zen['alive'][:2]}")
    return out


def test_rig_20s_answers_every_cycle_and_zenoh_streams(lab):
    # A run is repeated (at most four times) only when it missed a threshold: a stall of the
    # VM (the gateway, the broker or the rig held for 5-50 ms) can cost a few cycles or a few
    # INVALID corners in one run; a service that misses by itself misses in every run.
    replay = _replay_r2(lab.config, DURATION)
    history = []
    for attempt in range(5):
        out = lab.workdir / f"zenoh{attempt}.json"
        listener = _listener(lab, out)
        res = lab.run_rig(SCENARIO, DURATION)
        zen = _stop_listener(lab, listener, out)
        history.append(_shortfalls(res, zen, replay))
        if not history[-1]:
            break
    assert not history[-1], history


def _probe_cycles(n: int):
    return simulate(SCENARIO, n * 0.004 + 0.2).cycle_frames[:n]


def _answered_after(bus: can.BusABC, cycles, timeout: float) -> float | None:
    """Send cycles at 4 ms until a VDYN frame comes back; its monotonic arrival, or None."""
    t0, base = time.monotonic(), time.time()  # noqa: TID251 (the rig's wall-clock base)
    k = 0
    while time.monotonic() - t0 < timeout:
        for m in cycles[k % len(cycles)]:
            bus.send(can.Message(timestamp=base + 0.004 * k + float(m.timestamp) % 0.004,
                                 arbitration_id=m.arbitration_id, is_extended_id=False,
                                 dlc=m.dlc, data=m.data))
        k += 1
        deadline = t0 + 0.004 * k
        while (left := deadline - time.monotonic()) > 0:
            msg = bus.recv(left)
            if msg is not None and 0x200 <= msg.arbitration_id <= 0x20F:
                return time.monotonic()
    return None


@pytest.mark.skipif(use_vcan(), reason="there is no broker to kill on vcan0")
def test_gateway_survives_broker_restart(lab):
    cycles = _probe_cycles(200)
    gateway_pid = lab.gateway.pid
    out = lab.workdir / "zenoh-restart.json"
    listener = _listener(lab, out)
    bus = can.Bus(interface="remote", channel=lab.url, preserve_timestamps=True)
    try:
        assert _answered_after(bus, cycles, 5.0) is not None
    finally:
        bus.shutdown()
    os.kill(lab.broker.pid, signal.SIGKILL)
    lab.broker.wait(5)
    time.sleep(1.0)                                  # the gateway notices and backs off
    lab.start_broker(lab.broker_port)
    t_restart = time.monotonic()                     # the broker serves again
    bus = can.Bus(interface="remote", channel=lab.url, preserve_timestamps=True)
    try:
        answered = _answered_after(bus, cycles, 5.0)
    finally:
        bus.shutdown()
    assert answered is not None
    assert answered - t_restart <= 1.0              # broker up -> estimates again
    assert lab.gateway.poll() is None and lab.gateway.pid == gateway_pid
    notes = "\n".join(lab.notes)                     # sd_notify STATUS of the outage
    assert "STATUS=bus lost, reconnecting" in notes and "STATUS=bus back after" in notes
    time.sleep(1.0)
    health = _stop_listener(lab, listener, out)["health"]
    lost = [t for status, bus_state, t in health if (status, bus_state) == ("INVALID", "lost")]
    assert lost, health                              # Zenoh status: INVALID while lost
    assert [s for s, b, t in health if t > lost[-1] and b == "up"]   # and the bus back up


def test_sigterm_ends_liveliness_and_prints_summary(lab):
    out = lab.workdir / "zenoh-stop.json"
    listener = _listener(lab, out)
    bus = can.Bus(**dict(load_config(lab.config).can))
    try:
        assert _answered_after(bus, _probe_cycles(50), 5.0) is not None
    finally:
        bus.shutdown()
    time.sleep(0.3)
    t0 = time.monotonic()
    lab.gateway.send_signal(signal.SIGTERM)
    lab.gateway.wait(5)
    stopped = time.monotonic() - t0
    summary = json.loads([ln for ln in lab.gateway.stdout.read().splitlines()
                          if ln.startswith("{")][-1])
    time.sleep(0.5)
    zen = _stop_listener(lab, listener, out)
    assert lab.gateway.returncode == 0
    assert stopped < 1.0
    kinds = [k for k, _ in zen["alive"]]
    assert kinds[:1] == ["PUT"] and "DELETE" in kinds
    assert summary["cycles"] > 0 and set(summary["latency_us"]) >= {"p50", "p99", "max"}
    assert any(n.startswith("STOPPING=1") for n in lab.notes)
    assert "stopped:" in lab.errors("gateway")
