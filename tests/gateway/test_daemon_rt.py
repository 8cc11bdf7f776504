"""The shell's real-time helpers (gateway/rt.py): latency record against numpy, options applied
when permitted and reported otherwise, GC policy, BLAS threads."""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from vdyn.gateway import rt


def test_latency_record_matches_numpy_percentiles():
    rec = rt.LatencyRecord(sample_time=0.004, size=1000)
    rng = np.random.default_rng(0)
    lat = rng.uniform(50e-6, 400e-6, 1500)
    t_out = 10.0 + 0.004 * np.arange(1500) + rng.uniform(0, 1e-4, 1500)
    for t, dl in zip(t_out, lat, strict=True):
        rec.add(t - dl, t)
    s = rec.summary()
    kept = lat[-1000:] * 1e6                             # the ring keeps the newest 1000
    assert s["p50"] == pytest.approx(np.percentile(kept, 50), abs=0.1)
    assert s["p99"] == pytest.approx(np.percentile(kept, 99), abs=0.1)
    assert s["max"] == pytest.approx(kept.max(), abs=0.1)
    jit = np.abs(np.diff(t_out) - 0.004)[-1000:] * 1e6
    assert s["jitter_max"] == pytest.approx(jit.max(), abs=0.1)
    last = rec.summary(last=10)
    assert last["max"] == pytest.approx((lat[-10:] * 1e6).max(), abs=0.1)


def test_empty_record_and_outage_gap():
    rec = rt.LatencyRecord()
    assert rec.summary()["p99"] == 0.0
    rec.add(0.0, 0.0001)
    rec.reset_jitter()
    rec.add(5.0, 5.0001)                                 # 5 s later: not jitter
    assert rec.summary()["jitter_max"] == 0.0


def test_realtime_options_in_a_child_process():
    code = ("import json, os; from vdyn.gateway import rt; "
            "cpus = sorted(os.sched_getaffinity(0)); "
            "r = rt.apply_realtime((cpus[0],), 10, True); "
            "r['now'] = sorted(os.sched_getaffinity(0)); "
            "r['policy'] = os.sched_getscheduler(0); print(json.dumps(r))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    report = json.loads(out.stdout)
    assert report["affinity"] == "ok" and len(report["now"]) == 1
    if report["sched_fifo"] == "ok":                     # permitted (root, CAP_SYS_NICE)
        assert report["policy"] == os.SCHED_FIFO
    else:
        assert report["sched_fifo"].startswith("not permitted")
        assert report["policy"] == os.SCHED_OTHER
    assert report["mlockall"] == "ok" or report["mlockall"].startswith("not permitted")


def test_no_options_no_report():
    assert rt.apply_realtime() == {}


def test_gc_policy_keeps_collection_off_the_hot_path():
    policy = rt.GcPolicy(period=0.0)
    switch = sys.getswitchinterval()
    try:
        policy.start()
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        policy.idle(time.monotonic())
        assert policy.collections == 1
    finally:
        policy.stop()
        sys.setswitchinterval(switch)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_blas_limited_to_one_thread():
    env = rt.single_thread_env({})
    assert env["OPENBLAS_NUM_THREADS"] == "1" and env["OMP_NUM_THREADS"] == "1"
    code = ("from vdyn.gateway import rt; import numpy as np; print(rt.limit_blas_threads()); "
            "print(np.show_config(mode='dicts')['Build Dependencies']['blas']['name'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    if "openblas" in out[1]:
        assert out[0] == "True"


def test_proc_usage_of_self():
    u = rt.proc_usage()
    assert u["cpu_s"] > 0 and 10 < u["rss_mb"] <= u["peak_rss_mb"]


_WITHOUT_LINALG = """
import json, sys
from vdyn.gateway import rt
assert rt.skip_scipy_linalg()
import dataclasses
from vdyn.gateway.processor import FrameProcessor
from vdyn.hil.simulate import simulate
from vdyn.config import load_config
out = {}
for kind in ("srukf", "srukf_xo", "ekf"):
    c = load_config(None)
    c = dataclasses.replace(c, estimator=dataclasses.replace(c.estimator, kind=kind))
    proc = FrameProcessor(c)
    proc.warm_up()
    sim = simulate("bump-left-8", 0.6, c, 3, encode=True)
    out[kind] = [bytes(f.data).hex() for m in sim.frames for r in proc.process([m], m.timestamp)
                 for f in r.frames]
out["linalg"] = [m for m in ("scipy.linalg.cython_blas", "scipy.linalg._fblas")
                 if sys.modules.get(m) is not None]
print(json.dumps(out))
"""


def test_service_without_scipy_linalg_gives_the_same_frames():
    """The gateway keeps scipy.linalg out (rt.skip_scipy_linalg, ~13 MB of RSS): every kind's
    kernels still compile and give the frames of a process that has it."""
    import dataclasses

    from vdyn.gateway.processor import FrameProcessor
    from vdyn.hil.simulate import simulate

    from vdyn.config import load_config

    run = subprocess.run([sys.executable, "-c", _WITHOUT_LINALG], capture_output=True,
                         text=True, timeout=600, env=rt.single_thread_env())
    assert run.returncode == 0, run.stderr[-2000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert got.pop("linalg") == []
    for kind, frames in got.items():
        c = load_config(None)
        c = dataclasses.replace(c, estimator=dataclasses.replace(c.estimator, kind=kind))
        proc = FrameProcessor(c)
        sim = simulate("bump-left-8", 0.6, c, 3, encode=True)
        want = [bytes(f.data).hex() for m in sim.frames for r in proc.process([m], m.timestamp)
                for f in r.frames]
        assert frames == want and len(want) > 500, kind
