"""`vdyn bench --only gateway --quick --json`: the live section's figures are measured (present,
consistent with each other), not their values (speed is the bench's business, not a test's)."""

from __future__ import annotations

import json
import subprocess

import pytest
from live_conftest import VDYN, child_env

pytestmark = pytest.mark.hil


def test_bench_gateway_section():
    proc = subprocess.run([VDYN, "bench", "--only", "gateway", "--quick", "--json"],
                          capture_output=True, text=True, env=child_env(), timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)
    lat = doc["gateway_latency_us"]
    assert set(lat) == {"p50", "p99", "max"}
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"]
    assert 0 < doc["gateway_cpu_percent"] < 200
    assert 50 < doc["gateway_peak_rss_mb"] < 4096
    assert doc["gateway_baseline_process_us"] > 0
    run = doc["gateway_live_run"]
    assert run["cycles"] >= 1250 and run["cycles_answered_share"] > 0.99
    targets = doc["gateway_targets"]
    assert set(targets) == {"p99_us", "max_us", "cpu_percent", "rss_mb"}
    assert targets["p99_us"]["reached"] == pytest.approx(lat["p99"], abs=0.1)
    assert targets["p99_us"]["met"] == (lat["p99"] <= 500.0)
