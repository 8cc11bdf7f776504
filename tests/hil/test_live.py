"""HIL: broker + gateway + rig as separate processes on a live bus (docs/design.md §7).

Over ``vdyn broker`` on 127.0.0.1, or on SocketCAN ``vcan0`` when ``VDYN_TEST_CAN=socketcan``
and the interface exists. Every process is stopped by PID at teardown (``hil.demo.Lab``).

The 20 s run is repeated only when the **stimulus** stalled, by the rig's own report of its
deadlines (its late sends) and of the bus round trips (the broker's), reported apart from the
service's missed cycles: a stall of this VM can hold the rig, the broker and the service for
5-50 ms. Every service property is asserted on every attempt, with one allowance on an attempt
whose stimulus stalled: the cycles missed while the rig itself was held (the machine stalled,
``vdyn.hil.rig.rig_held``) and INVALID corners (inputs held past their timeout) are not held
against the service. Missed cycles while the rig kept time fail the test on any attempt; so does
a run that never gets a clean stimulus, and on a clean one there must be none at all.
"""

from __future__ import annotations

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
from vdyn.hil.simulate import simulate, write_log

from vdyn.config import load_config

pytestmark = pytest.mark.hil

SCENARIO = "iso-b-20"
DURATION = 20.0
ATTEMPTS = 5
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
    proc = lab.start([sys.executable, LISTENER, f"tcp/127.0.0.1:{lab.zenoh_port}", lab.prefix,
                      str(out)], stderr=subprocess.DEVNULL)
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _stop_listener(lab: Lab, proc: subprocess.Popen[str], out: Path) -> dict:
    lab.stop(proc, timeout=10)
    return json.loads(out.read_text())


def _replay_r2(config_path: Path, duration: float) -> dict[str, float]:
    """R² of the same scenario processed offline by ``vdyn replay``, scored like the rig."""
    config = load_config(config_path)
    sim = simulate(SCENARIO, duration, config)
    log_in, log_out = config_path.with_name("in.log"), config_path.with_name("out.log")
    write_log(sim.frames, log_in)
    subprocess.run([sys.executable, "-m", "vdyn", "replay", str(log_in), "-o", str(log_out),
                    "--config", str(config_path)], check=True, timeout=600)
    est = collect(can.LogReader(str(log_out)), 0.0, len(sim.t), config.estimator.sample_time)
    return {s: float(np.mean(v)) for s, v in score(sim.truth, sim.t, est, 1.0).items()}


def _stimulus_stalls(res: dict, timeout_s: float) -> list[str]:
    """How the stimulus stalled, by the rig's own report (empty: it was kept). It stalled when
    the rig sent a cycle, or the bus returned an answer, so late that the service had to take
    an input as lost (its timeout ``timeout_s``: ``checks.timeout_factor`` periods), or when
    more than 1 % of the cycles went out, or came back, more than a period late."""
    n, period_us = res["cycles_sent"], 1e6 * DURATION / (res["cycles_sent"] - 1)
    out = []
    if res["send_late_us"]["max"] + period_us >= 1e6 * timeout_s:
        out.append(f"the rig sent a cycle {res['send_late_us']['max']:.0f} us late")
    if res["response_us"]["max"] >= 1e6 * timeout_s:
        out.append(f"a round trip through the bus took {res['response_us']['max']:.0f} us")
    if max(res["missed_sends"], res["late_answers"]) > 0.01 * n:
        out.append(f"{res['missed_sends']} late sends, {res['late_answers']} late answers "
                   f"in {n} cycles")
    if res["missed_while_rig_held"]:
        out.append(f"{res['missed_while_rig_held']} cycles missed while the rig itself was held "
                   f"(its sends late by up to {res['send_late_us']['max']:.0f} us)")
    return out


def _service_faults(res: dict, zen: dict, replay: dict) -> list[str]:
    """The service properties no stall of the stimulus explains, missed (empty: all met)."""
    n = res["cycles_sent"]
    out = []
    if n != int(DURATION / 0.004) + 1:
        out.append(f"cycles sent {n}")
    if res["missed_cycles"] > res["missed_while_rig_held"]:
        out.append(f"{res['missed_cycles'] - res['missed_while_rig_held']} cycles missed while "
                   f"the rig kept time: unanswered {res['unanswered']}, gateway overruns "
                   f"{res['gateway_overruns']}, latency {res['gateway_latency_us']}")
    if res["answered_share"] < 0.999 or res["estimates_received"] < 4 * 0.999 * n:
        out.append(f"answered {res['answered_share']}, estimates {res['estimates_received']}")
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


def _stall_faults(res: dict) -> list[str]:
    """The service properties a stalled stimulus can explain, missed (empty: all met)."""
    out = []
    if res["missed_cycles"]:
        out.append(f"missed cycles {res['missed_cycles']}: unanswered {res['unanswered']}, "
                   f"gateway overruns {res['gateway_overruns']}, "
                   f"latency {res['gateway_latency_us']}")
    if res["invalid_after_convergence"]:
        out.append(f"INVALID after convergence {res['invalid_after_convergence']}")
    return out


def test_rig_20s_answers_every_cycle_and_zenoh_streams(lab):
    replay = _replay_r2(lab.config, DURATION)
    config = load_config(lab.config)
    timeout_s = config.checks.timeout_factor * config.estimator.sample_time
    stalled = []
    for attempt in range(ATTEMPTS):
        out = lab.workdir / f"zenoh{attempt}.json"
        listener = _listener(lab, out)
        res = lab.run_rig(SCENARIO, DURATION)
        zen = _stop_listener(lab, listener, out)
        stalls = _stimulus_stalls(res, timeout_s)
        faults = _service_faults(res, zen, replay)
        rig = {k: res[k] for k in ("missed_sends", "send_late_us", "late_answers",
                                   "response_us", "missed_while_rig_held")}
        assert not faults, f"attempt {attempt + 1} (stimulus: {stalls or rig}): {faults}"
        missed = _stall_faults(res)
        if not stalls:
            assert not missed, f"attempt {attempt + 1}, the stimulus kept ({rig}): {missed}"
            return
        stalled.append((stalls, missed))
    pytest.fail(f"the stimulus stalled in all {ATTEMPTS} attempts (what else each missed): "
                f"{stalled}")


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
