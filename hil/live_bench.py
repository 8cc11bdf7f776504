"""The ``gateway`` section of ``vdyn bench``: the live service measured on a live bus.

``vdyn broker`` and ``vdyn gateway`` run as separate processes (as in the HIL tests); this
process is the vehicle: it simulates the scenario and plays it in real time on the broker's bus
(``hil.rig.drive``) for 20 s (5 s with ``--quick``). Broker, gateway loop and player run at
SCHED_FIFO 20 when permitted (as the unit runs the service), else normally. Reported:

- ``gateway_latency_us`` {p50, p99, max}: the gateway's own per-cycle record (last input frame
  received → its output frames handed to the bus), from its final summary;
- ``gateway_cpu_percent``: CPU time (user + system, /proc) of the gateway process over the
  real-time window, in % of one core; ``gateway_rss_mb`` / ``gateway_peak_rss_mb``;
- ``gateway_baseline_process_us``: the frame processor's time per cycle measured offline in
  this run, and ``gateway_latency_p50_over_process`` the ratio to it (what the shell adds: bus
  I/O, clock, publishing); the machines are shared, so the ratio is what compares;
- the rig's view: cycles answered, round trip through the broker, R² means, deadline misses;
- ``targets``: p99 ≤ 500 µs, max ≤ 2000 µs, CPU ≤ 10 %, RSS ≤ 200 MB, and whether each is met.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import can
from vdyn.gateway.rt import apply_realtime
from vdyn.hil.demo import Lab
from vdyn.hil.rig import drive

from vdyn.config import load_config

SCENARIO = "iso-b-20"
TARGETS = {"p99_us": 500.0, "max_us": 2000.0, "cpu_percent": 10.0, "rss_mb": 200.0}


def _baseline_us(config: Any, sim: Any, cycles: int = 500) -> float:
    """Offline FrameProcessor time per cycle on the first ``cycles`` cycles (warm)."""
    from vdyn.gateway.processor import FrameProcessor
    proc = FrameProcessor(config)
    proc.warm_up()
    frames = [m for c in sim.cycle_frames[:cycles] for m in c]
    t0 = time.perf_counter()
    n = 0
    for msg in frames:
        n += len(proc.process([msg], msg.timestamp))
    return (time.perf_counter() - t0) / max(n, 1) * 1e6


def run(args: argparse.Namespace) -> dict[str, Any]:
    duration = 5.0 if getattr(args, "quick", False) else 20.0
    from vdyn.hil.simulate import simulate
    with tempfile.TemporaryDirectory(prefix="vdyn-bench-") as tmp, \
            Lab(Path(tmp), prefix="vdyn/bench") as lab:
        lab.start_broker()
        config_path = lab.write_config()
        lab.start_gateway()
        config = load_config(config_path)
        sim = simulate(SCENARIO, duration, config)
        baseline = _baseline_us(config, sim)
        bus = can.Bus(**dict(config.can))
        window: list[float] = []
        policy = os.sched_getscheduler(0), os.sched_getparam(0)
        apply_realtime(priority=lab.rig_priority)    # the vehicle side, as in the rig
        try:
            u0 = lab.gateway_usage()
            rig = drive(bus, sim, config.estimator.sample_time, 1.0, window)
            u1 = lab.gateway_usage()
        finally:
            os.sched_setscheduler(0, *policy)
            bus.shutdown()
        summary = lab.stop_gateway()
    cpu = 100.0 * (u1["cpu_s"] - u0["cpu_s"]) / (window[1] - window[0])
    lat = summary.get("latency_us", {})
    out = {
        "gateway_latency_us": {k: lat.get(k, 0.0) for k in ("p50", "p99", "max")},
        "gateway_jitter_us": {"p99": lat.get("jitter_p99", 0.0),
                              "max": lat.get("jitter_max", 0.0)},
        "gateway_cpu_percent": round(cpu, 1),
        "gateway_rss_mb": round(u1["rss_mb"], 1),
        "gateway_peak_rss_mb": round(u1["peak_rss_mb"], 1),
        "gateway_baseline_process_us": round(baseline, 1),
        "gateway_latency_p50_over_process": round(lat.get("p50", 0.0) / baseline, 2)
        if baseline > 0 else None,
        "gateway_live_run": {"scenario": SCENARIO, "duration_s": duration,
                             "cycles": summary.get("cycles", 0),
                             "cycles_answered_share": round(rig["answered_share"], 5),
                             "missed_cycles": rig["missed_cycles"],
                             "unanswered": rig["unanswered"],
                             "missed_sends": rig["missed_sends"],
                             "gateway_overruns": rig["gateway_overruns"],
                             "late_answers": rig["late_answers"],
                             "round_trip_us": rig["response_us"], "r2": rig["r2"]},
    }
    got = {"p99_us": lat.get("p99", 0.0), "max_us": lat.get("max", 0.0),
           "cpu_percent": cpu, "rss_mb": u1["peak_rss_mb"]}
    out["gateway_targets"] = {k: {"target": v, "reached": round(got[k], 1),
                                  "met": bool(got[k] <= v)} for k, v in TARGETS.items()}
    return out
