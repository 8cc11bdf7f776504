"""The bus section of `vdyn bench` runs and reports its figures (no speed is asserted here)."""

import argparse
import math

from vdyn.gateway.benchmark import run


def test_bus_bench_section_reports_its_figures():
    out = run(argparse.Namespace(quick=True))
    for key in ("replay_x_realtime", "replay_x_realtime_1proc", "replay_x_realtime_2proc",
                "replay_x_realtime_cpu", "bus_load_percent", "decode_us_per_frame",
                "cantools_decode_us_per_frame", "decode_speedup_vs_cantools",
                "bank_us_per_step", "processor_us_per_cycle"):
        assert key in out and math.isfinite(out[key]) and out[key] > 0, key
    assert out["bus_load_percent"] <= 35.0
    assert out["replay_log_seconds"] >= 19.9
