"""``vdyn bench --only fmu``: the four-corner SR-UKF cycle with the FMU as prediction model.

Builds the shipped FMU into a temporary folder, then times ``EstimatorBank.step`` (four
corners, kind "srukf") over a simulated road with ``models`` = four FMU instances, and, as the
in-run baselines, the same NumPy bank on the native model and the compiled (numba) bank. BLAS
is limited to one thread first, as the gateway does (a multi-threaded OpenBLAS makes 5x5 solves
on a loaded 2-core machine ~10x slower). Not a test module.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import glob
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.params import CORNERS, EstimatorConfig, VehicleParams

T_S = 0.004
SPEED = 15.0


def limit_blas_threads() -> None:
    """One thread in every OpenBLAS numpy and scipy ship (their wheels bundle one each)."""
    for key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[key] = "1"
    import scipy

    for pkg in (np, scipy):
        for path in glob.glob(os.path.join(os.path.dirname(pkg.__file__) + ".libs",
                                           "*openblas*.so*")):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                         "openblas_set_num_threads64_", "openblas_set_num_threads"):
                fn = getattr(lib, name, None)
                if fn is not None:
                    fn(ctypes.c_int(1))
                    break


def road_measurements(p: VehicleParams, n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """y (n, 4, 3) and xd_o (n, 4) of four corners on a random road (RK4 of the native model)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((4, 5))
    u = np.zeros(4)
    ys = np.empty((n, 4, 3))
    us = np.empty((n, 4))
    for k in range(n):
        u = 0.9 * u + 0.1 * rng.normal(0.0, 0.5, 4)
        for c in range(4):
            x[c] = qc.rk4_step(x[c], SPEED, u[c], p, T_S)
            ys[k, c] = qc.measurements(x[c], SPEED, u[c], p)
        us[k] = u
    ys += rng.normal(0.0, 1.0, ys.shape) * np.array([0.3, 0.2, 0.001])
    return ys, us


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
    from vdyn.estimator.bank import EstimatorBank
    from vdyn.estimator.fmu import open_models
    from vdyn.estimator.fmu.build import build_fmu
    from vdyn.estimator.model import NativeModel

    limit_blas_threads()
    n = 300 if getattr(args, "quick", False) else 3000
    cfg = EstimatorConfig(kind="srukf")
    corners = [VehicleParams()] * len(CORNERS)
    ys, us = road_measurements(corners[0], n)
    with tempfile.TemporaryDirectory(prefix="vdyn-bench-fmu-") as tmp:
        models = open_models(build_fmu(Path(tmp) / "quarter_car.fmu"), corners)
        try:
            fmu = _time_bank(EstimatorBank(cfg, corners, backend="numpy", models=models), ys, us)
            fmu["model_call_us"] = _model_call_us(models[0], 2000)
        finally:
            for m in models:
                m.close()
    native = _time_bank(EstimatorBank(cfg, corners, backend="numpy"), ys, us)
    native["model_call_us"] = _model_call_us(NativeModel(corners[0]), 2000)
    out: dict[str, Any] = {"fmu_srukf": fmu, "fmu_baseline_numpy_srukf": native}
    fmu["ratio_to_native_numpy"] = round(fmu["cycle_us_median"] / native["cycle_us_median"], 3)
    try:
        compiled = _time_bank(EstimatorBank(cfg, corners, backend="numba"), ys, us)
    except Exception as err:  # the compiled bank is another helper's; report, don't fail
        out["fmu_baseline_numba_srukf"] = {"error": str(err)}
    else:
        out["fmu_baseline_numba_srukf"] = compiled
        fmu["ratio_to_native_numba"] = round(
            fmu["cycle_us_median"] / compiled["cycle_us_median"], 2)
    fmu["target_us"] = 2000.0
    return out
