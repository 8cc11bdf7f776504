"""``vdyn bench --only fmu``: the four-corner SR-UKF cycle with the FMU as prediction model.

Builds the shipped FMU into a temporary folder, then times ``EstimatorBank.step`` (four
corners, kind "srukf") over a simulated road with ``models`` = four FMU instances, and, as the
in-run baselines, the same NumPy bank on the native model and the compiled (numba) bank. BLAS
is limited to one thread first, as the gateway does (a multi-threaded OpenBLAS makes 5x5 solves
on a loaded 2-core machine ~10x slower). Not a test module.
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from vdyn.estimator.bank import EstimatorBank
from vdyn.estimator.blas import limit_blas_threads
from vdyn.estimator.fmu.build import build_fmu
from vdyn.estimator.fmu.instances import close_models, open_models
from vdyn.estimator.model import NativeModel
from vdyn.estimator.params import CORNERS, EstimatorConfig, VehicleParams
from vdyn.estimator.stimulus import random_road

T_S = 0.004
SPEED = 15.0


def _time_bank(bank: Any, ys: np.ndarray, us: np.ndarray) -> dict[str, float]:
    valid = np.ones((4, 3), dtype=bool)
    bank.warm_up()
    t = np.empty(len(ys))
    cpu = np.empty(len(ys))
    gc.collect()
    gc.disable()  # as the gateway: no collector pauses inside a cycle
    try:
        for k in range(len(ys)):
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            bank.step(ys[k], valid, SPEED, us[k])
            t[k] = (time.perf_counter_ns() - t0) / 1e3
            cpu[k] = (time.thread_time_ns() - c0) / 1e3
    finally:
        gc.enable()
    # wall time (what the 4 ms period sees) and CPU time of this thread (without preemption
    # by other processes: the figure to compare across loaded and idle machines)
    return {"cycle_us_median": round(float(np.median(t)), 1),
            "cycle_us_p99": round(float(np.percentile(t, 99)), 1),
            "cpu_us_median": round(float(np.median(cpu)), 1),
            "cpu_us_p99": round(float(np.percentile(cpu, 99)), 1), "cycles": len(ys)}


def _model_call_us(model: Any, n: int) -> float:
    X = np.random.default_rng(2).normal(size=(11, 5)) * 0.01
    model.derivatives(X, SPEED, 0.0)
    t0 = time.perf_counter_ns()
    for _ in range(n):
        model.derivatives(X, SPEED, 0.0)
    return round((time.perf_counter_ns() - t0) / 1e3 / n, 2)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The ``fmu_srukf`` section: cycle µs (median, p99) and ratios to the native banks."""
    limit_blas_threads()
    n = 300 if getattr(args, "quick", False) else 3000
    cfg = EstimatorConfig(kind="srukf")
    corners = [VehicleParams()] * len(CORNERS)
    ys, us = random_road(corners[0], n, SPEED, seed=1, sample_time=T_S)
    with tempfile.TemporaryDirectory(prefix="vdyn-bench-fmu-") as tmp:
        models = open_models(build_fmu(Path(tmp) / "quarter_car.fmu"), corners)
        try:
            fmu = _time_bank(EstimatorBank(cfg, corners, backend="numpy", models=models), ys, us)
            fmu["model_call_us"] = _model_call_us(models[0], 2000)
        finally:
            close_models(models)
    native = _time_bank(EstimatorBank(cfg, corners, backend="numpy"), ys, us)
    native["model_call_us"] = _model_call_us(NativeModel(corners[0]), 2000)
    out: dict[str, Any] = {"fmu_srukf": fmu, "fmu_baseline_numpy_srukf": native}
    fmu["ratio_to_native_numpy"] = round(fmu["cycle_us_median"] / native["cycle_us_median"], 3)
    compiled = _time_bank(EstimatorBank(cfg, corners, backend="numba"), ys, us)
    out["fmu_baseline_numba_srukf"] = compiled
    fmu["ratio_to_native_numba"] = round(fmu["cycle_us_median"] / compiled["cycle_us_median"], 2)
    fmu["target_us"] = 2000.0
    return out
