"""Fixtures of the FMU tests: the shipped quarter car built once per session (gcc)."""

from __future__ import annotations

from pathlib import Path

import pytest

from estimator.fmu.benchmark import limit_blas_threads
from estimator.fmu.build import build_fmu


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
