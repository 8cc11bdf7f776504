"""Fixtures of the FMU tests: the shipped quarter car built once per session (gcc)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.blas import limit_blas_threads
from vdyn.estimator.fmu.build import build_fmu
from vdyn.estimator.model import NativeModel, rk4_step
from vdyn.estimator.params import VehicleParams


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread() -> None:
    """5x5 solves in a multi-threaded OpenBLAS on a shared 2-core machine are ~10x slower."""
    limit_blas_threads()


@pytest.fixture(scope="session")
def fmu2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The FMI 2.0 Model Exchange FMU of ``vdyn fmu build``."""
    return build_fmu(tmp_path_factory.mktemp("fmu") / "quarter_car.fmu", fmi_version=2)


@pytest.fixture(scope="session")
def fmu3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The FMI 3.0 Model Exchange FMU of ``vdyn fmu build --fmi-version 3``."""
    return build_fmu(tmp_path_factory.mktemp("fmu3") / "quarter_car3.fmu", fmi_version=3)


def simulated_road(p: VehicleParams, n: int, seed: int, speed: float = 15.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth (n, 5), noisy measurements (n, 3) and the obstacle input xd_o (n,) of one corner
    driving a random road: the quarter car of estimator/quarter_car.py integrated by RK4 with 8
    sub-steps of the 4 ms sample, xd_o a low-passed random signal (eq. 12), the paper's R."""
    rng = np.random.default_rng(seed)
    x, xd_o = np.zeros(5), 0.0
    truth, ys, obstacle = [], [], []
    sigma = np.array([0.3, 0.2, 0.001])
    for _ in range(n):
        xd_o = 0.9 * xd_o + 0.1 * rng.normal(0.0, 0.5)
        x = rk4_step(x, speed, xd_o, p, 0.004, substeps=8)
        truth.append(x)
        ys.append(qc.measurements(x, speed, xd_o, p) + rng.normal(0.0, sigma))
        obstacle.append(xd_o)
    return np.array(truth), np.array(ys), np.array(obstacle)


@pytest.fixture(scope="session")
def corner_road() -> Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`simulated_road`, for the tests that compare an FMU-backed filter with the native
    one."""
    return simulated_road


def assert_model_equals_native(model, x, v: float, xd_o: float) -> None:
    """An FMU-backed model gives the native model's derivatives, measurements and tire force
    at one state (the per-state oracle of the FMI 2 and FMI 3 property tests)."""
    native = NativeModel(model.params)
    np.testing.assert_allclose(model.derivatives(x, v, xd_o), native.derivatives(x, v, xd_o),
                               rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(model.measurements(x, v, xd_o),
                               native.measurements(x, v, xd_o), rtol=1e-13, atol=1e-15)
    assert model.tire_force(x, v, xd_o) == pytest.approx(
        float(qc.tire_force(x, v, xd_o, model.params)), rel=1e-13, abs=1e-9)


@pytest.fixture(scope="session")
def equals_native() -> Callable[..., None]:
    """:func:`assert_model_equals_native`, for the FMI 2 and FMI 3 property tests."""
    return assert_model_equals_native
