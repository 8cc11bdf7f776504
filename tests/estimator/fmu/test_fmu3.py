"""The FMI 3.0 Model Exchange build: valid, the same model, the same SR-UKF estimates."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from hypothesis import given, settings
from hypothesis import strategies as st
from vdyn.estimator.fmu import contract as C
from vdyn.estimator.fmu.build import build_fmu
from vdyn.estimator.fmu.instances import open_models
from vdyn.estimator.fmu.loader import open_fmu
from vdyn.estimator.fmu.model import FmuModel
from vdyn.estimator.model import NativeModel
from vdyn.estimator.params import EstimatorConfig, VehicleParams
from vdyn.estimator.srukf import SRUKF

SCALE = np.array([0.05, 1.0, 0.05, 3.0, 0.05])


@pytest.fixture(scope="module")
def model3(fmu3: Path):
    m = FmuModel(open_fmu(fmu3), VehicleParams(), "FL")
    yield m
    m.close()


def test_fmi3_is_model_exchange(fmu3: Path) -> None:
    md = read_model_description(str(fmu3))
    assert md.fmiVersion == "3.0" and md.coSimulation is None and md.modelExchange
    names = set(zipfile.ZipFile(fmu3).namelist())
    assert "binaries/x86_64-linux/vdyn_quarter_car.so" in names
    assert "sources/buildDescription.xml" in names
    spec = open_fmu(fmu3)
    assert spec.fmi_version == 3 and spec.damper_array == C.MAX_POINTS


@settings(max_examples=100, deadline=None)
@given(x=st.lists(st.floats(-3.0, 3.0), min_size=5, max_size=5).map(
    lambda a: np.array(a) * SCALE), v=st.floats(0.0, 60.0), xd_o=st.floats(-2.0, 2.0))
def test_fmi3_derivatives_equal_native(model3: FmuModel, equals_native, x, v, xd_o) -> None:
    equals_native(model3, x, v, xd_o)


def test_fmi3_damper_array_from_the_vehicle_table(fmu3: Path) -> None:
    p = VehicleParams(damper_velocity=(-0.6, -0.1, 0.0, 0.3), damper_force=(-900, -200, 0, 400),
                      body_mass=240.0, road_beta=0.2)
    (m,) = open_models(fmu3, [p])
    try:
        X = np.random.default_rng(9).normal(size=(11, 5)) * SCALE
        np.testing.assert_allclose(m.derivatives(X, 20.0, 0.0),
                                   NativeModel(p).derivatives(X, 20.0, 0.0), rtol=1e-13,
                                   atol=1e-12)
    finally:
        m.close()


def test_fmi3_srukf_equals_native_over_1000_steps(fmu3: Path, corner_road) -> None:
    p = VehicleParams()
    cfg = EstimatorConfig(kind="srukf_xo")
    _, ys, obstacle = corner_road(p, 1000, seed=4)
    (m,) = open_models(fmu3, [p])
    try:
        native, fmu = SRUKF(NativeModel(p), cfg), SRUKF(m, cfg)
        worst = 0.0
        valid = np.ones(3, dtype=bool)
        for y, u in zip(ys, obstacle, strict=True):
            native.step(y, valid, 15.0, u)
            fmu.step(y, valid, 15.0, u)
            worst = max(worst, float(np.max(np.abs(native.x - fmu.x))),
                        float(np.max(np.abs(native.S_x - fmu.S_x))))
        assert worst <= 1e-9
    finally:
        m.close()


def test_fmi3_foreign_state_order(tmp_path: Path) -> None:
    order = (4, 2, 0, 3, 1)
    path = build_fmu(tmp_path / "order3.fmu", fmi_version=3, state_order=order)
    assert validate_fmu(str(path)) == []
    spec = open_fmu(path)
    assert spec.perm == order
    m = FmuModel(spec, VehicleParams(), "RR")
    try:
        X = np.random.default_rng(1).normal(size=(11, 5)) * SCALE
        np.testing.assert_array_equal(m.derivatives(X, 8.0, 0.1),
                                      NativeModel(m.params).derivatives(X, 8.0, 0.1))
    finally:
        m.close()


def test_fmi3_missing_binary(fmu3: Path, tmp_path: Path) -> None:
    from vdyn.errors import FmuError

    path = tmp_path / "nobin3.fmu"
    with zipfile.ZipFile(fmu3) as zin, zipfile.ZipFile(path, "w") as zout:
        for name in zin.namelist():
            if not name.startswith("binaries/"):
                zout.writestr(name, zin.read(name))
    with pytest.raises(FmuError, match="binaries/x86_64-linux/vdyn_quarter_car.so is absent"):
        open_fmu(path)


def test_fmi3_bad_parameter_names_the_fmu_message(fmu3: Path) -> None:
    from vdyn.errors import FmuError

    p = VehicleParams(damper_velocity=(0.0, 1.0), damper_force=(0.0, 1.0))
    object.__setattr__(p, "damper_velocity", (1.0, 0.0))  # past the config's own check
    with pytest.raises(FmuError, match="cannot instantiate.*damper_velocity must be strictly"):
        FmuModel(open_fmu(fmu3), p, "FL")
