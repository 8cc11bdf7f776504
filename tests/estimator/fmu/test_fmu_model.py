"""The built FMU: valid for FMPy, self-contained, and the same model as estimator/quarter_car.py."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from hypothesis import given, settings
from hypothesis import strategies as st
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.fmu import contract as C
from vdyn.estimator.fmu.build import fmi_headers
from vdyn.estimator.fmu.instances import open_models
from vdyn.estimator.fmu.loader import open_fmu
from vdyn.estimator.fmu.model import FmuModel
from vdyn.estimator.model import NativeModel, rk4_step
from vdyn.estimator.params import VehicleParams

SCALE = np.array([0.05, 1.0, 0.05, 3.0, 0.05])  # typical |x|: m, m/s, m, m/s, m


@pytest.fixture(scope="module")
def spec(fmu2: Path):
    return open_fmu(fmu2)


@pytest.fixture(scope="module")
def model(spec):
    m = FmuModel(spec, VehicleParams(), "FL")
    yield m
    m.close()


@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_fmpy_validate_passes(version: int, request: pytest.FixtureRequest) -> None:
    fmu = request.getfixturevalue(f"fmu{version}")
    assert validate_fmu(str(fmu)) == []
    proc = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "No problems found" in proc.stdout


def test_archive_layout(fmu2: Path) -> None:
    names = set(zipfile.ZipFile(fmu2).namelist())
    assert {"modelDescription.xml", "binaries/linux64/vdyn_quarter_car.so",
            "sources/quarter_car.c", "sources/quarter_car.h", "sources/fmi2_quarter_car.c",
            "sources/fmu_build.h"} <= names
    md = read_model_description(str(fmu2))
    assert md.fmiVersion == "2.0" and md.coSimulation is None
    assert md.modelExchange.modelIdentifier == C.MODEL_IDENTIFIER
    assert [u.variable.name for u in md.derivatives] == list(C.DERIVATIVES)


def test_sources_compile_standalone(fmu2: Path, tmp_path: Path) -> None:
    """sources/ is what a Modelica tool ships: it builds with only the FMI headers."""
    with zipfile.ZipFile(fmu2) as zf:
        zf.extractall(tmp_path)
    src = tmp_path / "sources"
    out = tmp_path / "rebuilt.so"
    gcc = shutil.which("gcc") or "cc"
    proc = subprocess.run([gcc, "-shared", "-fPIC", "-Werror", "-Wall", f"-I{src}",
                           f"-I{fmi_headers()}", str(src / "quarter_car.c"),
                           str(src / "fmi2_quarter_car.c"), "-o", str(out), "-lm"],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_size > 0


def test_start_values_are_the_binary_defaults(fmu2: Path) -> None:
    """modelDescription.xml starts == what the C code initialises == VehicleParams()."""
    from fmpy.fmi2 import FMU2Model

    s = open_fmu(fmu2)
    md = read_model_description(str(fmu2))
    fmu = FMU2Model(guid=s.guid, unzipDirectory=str(s.unzipdir),
                    modelIdentifier=s.model_identifier, instanceName="defaults")
    fmu.instantiate()
    try:
        for v in md.modelVariables:
            if v.start is None:
                continue
            got = (fmu.getInteger if v.type == "Integer" else fmu.getReal)([v.valueReference])[0]
            assert got == float(v.start), v.name
        p = VehicleParams()
        assert fmu.getReal(list(s.vr_params)) == [getattr(p, k) for k in C.PARAMETERS]
    finally:
        fmu.freeInstance()


states = st.lists(st.floats(-3.0, 3.0), min_size=5, max_size=5).map(
    lambda a: np.array(a) * SCALE)


@settings(max_examples=200, deadline=None)
@given(x=states, v=st.floats(0.0, 60.0), xd_o=st.floats(-2.0, 2.0))
def test_derivatives_equal_native_at_random_states(model: FmuModel, equals_native, x, v,
                                                   xd_o) -> None:
    equals_native(model, x, v, xd_o)


@st.composite
def vehicles(draw: st.DrawFn) -> VehicleParams:
    n = draw(st.integers(2, C.MAX_POINTS))
    steps = draw(st.lists(st.floats(0.01, 0.5), min_size=n - 1, max_size=n - 1))
    v = np.concatenate(([-draw(st.floats(0.1, 1.5))], np.cumsum(steps)))
    v = v - v[0] - draw(st.floats(0.1, 1.5)) * 0.5 * (v[-1] - v[0])
    f = np.cumsum(draw(st.lists(st.floats(0.0, 800.0), min_size=n, max_size=n)))
    f = f - f[np.argmin(np.abs(v))]
    pos = st.floats(0.5, 2.0)
    return VehicleParams(
        body_mass=197.5 * draw(pos), wheel_mass=55.8 * draw(pos),
        spring_stiffness=2e4 * draw(pos), tire_stiffness=2.69e5 * draw(pos),
        tire_damping=650 * draw(pos), transmission_ratio=0.815 * draw(pos),
        transmission_slope=draw(st.floats(-1.0, 1.0)), friction_force=draw(st.floats(0, 100)),
        friction_epsilon=0.01 * draw(pos), road_beta=draw(st.floats(0.0, 0.5)),
        damper_velocity=tuple(float(a) for a in v), damper_force=tuple(float(a) for a in f))


@settings(max_examples=40, deadline=None)
@given(p=vehicles(), data=st.data())
def test_parameters_from_the_vehicle_table(spec, p: VehicleParams, data: st.DataObject) -> None:
    """Every [vehicle] key (and a damper map of 2..32 points) reaches the FMU."""
    m = FmuModel(spec, p, "random")
    try:
        X = np.stack([data.draw(states) for _ in range(11)])
        X[:, qc.XD_W] *= 0.5  # damper speeds well inside and beyond the map
        v, xd_o = data.draw(st.floats(0.0, 50.0)), data.draw(st.floats(-1.0, 1.0))
        native = NativeModel(p)
        np.testing.assert_allclose(m.derivatives(X, v, xd_o), native.derivatives(X, v, xd_o),
                                   rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(m.measurements(X, v, xd_o),
                                   native.measurements(X, v, xd_o), rtol=1e-12, atol=1e-12)
    finally:
        m.close()


def test_stack_shapes_and_rows_are_independent(model: FmuModel) -> None:
    rng = np.random.default_rng(3)
    X = rng.normal(size=(2, 11, 5)) * SCALE
    d = model.derivatives(X, 20.0, 0.1)
    assert d.shape == (2, 11, 5)
    assert model.measurements(X, 20.0, 0.1).shape == (2, 11, 3)
    assert model.tire_force(X, 20.0, 0.1).shape == (2, 11)
    np.testing.assert_array_equal(d[1, 4], model.derivatives(X[1, 4], 20.0, 0.1))
    np.testing.assert_array_equal(model.derivatives(X[::-1], 20.0, 0.1), d[::-1])


def test_jacobian_by_central_differences(model: FmuModel) -> None:
    p = model.params
    x = np.array([0.01, 0.1, -0.005, -0.3, 0.002])
    v = 15.0
    A = model.jacobian(x, v, 0.0)
    assert A[qc.X_B, qc.XD_B] == pytest.approx(1.0)
    assert A[qc.X_W, qc.XD_W] == pytest.approx(1.0)
    assert A[qc.X_G, qc.X_G] == pytest.approx(-p.road_beta * v)
    k_wg = (p.tire_stiffness - p.tire_damping * p.road_beta * v) / p.wheel_mass
    assert A[qc.XD_W, qc.X_G] == pytest.approx(k_wg, rel=1e-6)
    # the body and wheel rows balance: the suspension forces depend on x_w - x_b only
    assert A[qc.XD_B, qc.X_B] == pytest.approx(-A[qc.XD_B, qc.X_W], rel=1e-6)
    h = 1e-7
    for j in range(5):
        e = np.zeros(5)
        e[j] = h
        col = (qc.derivatives(x + e, v, 0.0, p) - qc.derivatives(x - e, v, 0.0, p)) / (2 * h)
        np.testing.assert_allclose(A[:, j], col, rtol=1e-4, atol=1e-4)


def test_fmpy_simulation_agrees_with_native_rk4(fmu2: Path) -> None:
    """A standard importer (FMPy's own solver) sees the same dynamics as the native model."""
    from fmpy import simulate_fmu

    x0 = np.array([0.02, 0.0, 0.0, 0.0, 0.0])
    res = simulate_fmu(str(fmu2), start_time=0.0, stop_time=0.5, output_interval=0.004,
                       start_values=dict(zip(C.STATES, x0, strict=True)) | {"v": 10.0},
                       output=list(C.STATES), solver="CVode", relative_tolerance=1e-10)
    x = x0
    native = NativeModel(VehicleParams())
    for _ in range(125):
        x = rk4_step(x, 10.0, 0.0, native.params, 0.004, substeps=8)
    got = np.array([res[s][-1] for s in C.STATES])
    np.testing.assert_allclose(got, x, atol=2e-5)


def test_open_models_gives_one_instance_per_corner(fmu2: Path) -> None:
    corners = [VehicleParams(body_mass=150.0 + 20 * k) for k in range(4)]
    ms = open_models(fmu2, corners)
    try:
        assert [m.name for m in ms] == ["FL", "FR", "RL", "RR"]
        x = np.array([0.01, 0.2, 0.0, -0.1, 0.0])
        acc_b = [m.derivatives(x, 10.0, 0.0)[qc.XD_B] for m in ms]
        want = [qc.derivatives(x, 10.0, 0.0, p)[qc.XD_B] for p in corners]
        np.testing.assert_allclose(acc_b, want, rtol=1e-14)
        assert len(set(acc_b)) == 4
    finally:
        for m in ms:
            m.close()


def test_foreign_state_order_is_mapped(tmp_path: Path) -> None:
    """A tool may order the states its own way (OpenModelica: alphabetically, x_b x_g x_w xd_b
    xd_w); vdyn maps them by name through ModelStructure/Derivatives."""
    from vdyn.estimator.fmu.build import build_fmu

    order = tuple(C.STATES.index(s) for s in sorted(C.STATES))
    path = build_fmu(tmp_path / "alpha.fmu", state_order=order)
    assert validate_fmu(str(path)) == []
    spec = open_fmu(path)
    assert spec.perm == order != tuple(range(5))
    m = FmuModel(spec, VehicleParams(), "FL")
    try:
        X = np.random.default_rng(5).normal(size=(11, 5)) * SCALE
        native = NativeModel(m.params)
        np.testing.assert_array_equal(m.derivatives(X, 12.0, 0.2), native.derivatives(X, 12.0, 0.2))
        np.testing.assert_array_equal(m.measurements(X, 12.0, 0.2),
                                      native.measurements(X, 12.0, 0.2))
    finally:
        m.close()


@pytest.mark.parametrize("version", [2, 3])
def test_compiled_loop_equals_ctypes_loop(fmu2: Path, fmu3: Path, version: int) -> None:
    """The numba loop of fastcall.py and the ctypes reference loop give the same numbers."""
    spec = open_fmu(fmu2 if version == 2 else fmu3)
    fast, ref = FmuModel(spec, VehicleParams(), "fast"), FmuModel(spec, VehicleParams(), "ref",
                                                                   compiled=False)
    try:
        assert fast._fast is not None and ref._fast is None
        X = np.random.default_rng(6).normal(size=(3, 11, 5)) * SCALE
        for v, u in ((0.0, 0.0), (25.0, -0.4)):
            np.testing.assert_array_equal(fast.derivatives(X, v, u), ref.derivatives(X, v, u))
            np.testing.assert_array_equal(fast.measurements(X, v, u), ref.measurements(X, v, u))
            np.testing.assert_array_equal(fast.tire_force(X, v, u), ref.tire_force(X, v, u))
    finally:
        fast.close()
        ref.close()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="FMPy's build helper needs cmake")
def test_fmpy_rebuilds_the_binary_from_sources(fmu2: Path, tmp_path: Path) -> None:
    """``fmpy.build.build_platform_binary`` (FMPy's own CMake flow) compiles sources/ too."""
    from fmpy.build import build_platform_binary
    from fmpy.util import create_zip_archive

    unzipped = tmp_path / "unzipped"
    with zipfile.ZipFile(fmu2) as zf:
        zf.extractall(unzipped)
    (unzipped / "binaries" / "linux64" / "vdyn_quarter_car.so").unlink()
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipped.resolve(), build_dir=(tmp_path / "build").resolve())
    rebuilt = tmp_path / "rebuilt.fmu"
    create_zip_archive(rebuilt, unzipped)
    (m,) = open_models(rebuilt, [VehicleParams()])
    try:
        X = np.random.default_rng(2).normal(size=(11, 5)) * SCALE
        np.testing.assert_allclose(m.derivatives(X, 10.0, 0.0),
                                   NativeModel(m.params).derivatives(X, 10.0, 0.0),
                                   rtol=1e-13, atol=1e-12)
    finally:
        m.close()
