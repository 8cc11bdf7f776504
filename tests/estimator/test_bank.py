"""The four-corner bank: the interface, both backends alike, corner independence."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.bank import EstimatorBank
from vdyn.estimator.health import covariance_bounds
from vdyn.estimator.model import NativeModel
from vdyn.estimator.params import EstimatorConfig, VehicleParams
from vdyn.estimator.srukf import SRUKF

from vdyn.errors import EstimatorError, FmuError

KINDS = ("srukf", "srukf_xo", "ekf")
BACKENDS = ("numpy", "numba")


def drive(bank, Y, R, n, fault=None):
    """Step the bank n samples with the same corner data at all corners (R feeds xd_o);
    ``fault(k, y, valid)`` may corrupt the inputs. Returns the list of outputs."""
    outs = []
    for k in range(n):
        y = np.tile(Y[k], (4, 1))
        valid = np.ones((4, 3), bool)
        if fault is not None:
            fault(k, y, valid)
        outs.append(bank.step(y, valid, 20.0, np.full(4, R[k])))
    return outs


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_interface(kind, backend, corner_run, compiled_kernels):
    _, Y, _, R = corner_run
    bank = EstimatorBank(EstimatorConfig(kind=kind), [VehicleParams()] * 4, backend=backend)
    bank.warm_up()
    out = drive(bank, Y, R, 3)[-1]
    assert out.x.shape == (4, 5) and out.std.shape == (4, 5)
    for a in (out.body_vel, out.wheel_vel, out.tire_force, out.reset, out.nis, out.converged):
        assert a.shape == (4,)
    np.testing.assert_array_equal(out.body_vel, out.x[:, qc.XD_B])
    np.testing.assert_array_equal(out.wheel_vel, out.x[:, qc.XD_W])
    assert out.reset.dtype == bool and out.converged.dtype == bool
    assert out.fault.shape == (4, 3) and out.fault.dtype == bool and not out.fault.any()
    assert not out.reset.any() and not out.converged.any()  # 3 samples: not yet converged
    assert np.all(out.tire_force > 0) and np.all(out.std > 0)


@pytest.mark.parametrize("kind", KINDS)
def test_backends_agree_over_a_run(kind, corner_run, compiled_kernels):
    _, Y, _, R = corner_run
    corners = [VehicleParams(), VehicleParams(wheel_mass=50.0), VehicleParams(road_beta=0.2),
               VehicleParams(transmission_slope=0.0)]
    a = drive(EstimatorBank(EstimatorConfig(kind=kind), corners, "numpy"), Y, R, 400)
    b = drive(EstimatorBank(EstimatorConfig(kind=kind), corners, "numba"), Y, R, 400)
    for oa, ob in zip(a, b, strict=False):
        np.testing.assert_allclose(oa.x, ob.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(oa.tire_force, ob.tire_force, rtol=1e-12)
        np.testing.assert_array_equal(oa.converged, ob.converged)
        np.testing.assert_array_equal(oa.fault, ob.fault)
    assert b[-1].converged.all()  # the covariance has come down from the safe factor


def test_kind_srukf_ignores_the_obstacle_input(corner_run):
    _, Y, _, R = corner_run
    plain = EstimatorBank(EstimatorConfig(kind="srukf"), [VehicleParams()] * 4, "numpy")
    xo = EstimatorBank(EstimatorConfig(kind="srukf_xo"), [VehicleParams()] * 4, "numpy")
    ref = SRUKF(NativeModel(VehicleParams()), EstimatorConfig())
    ref.S_x = np.diag(covariance_bounds(EstimatorConfig(), VehicleParams())[1])  # the bank's start
    for k in range(15):
        a = plain.step(np.tile(Y[k], (4, 1)), np.ones((4, 3), bool), 20.0, np.full(4, np.nan))
        b = xo.step(np.tile(Y[k], (4, 1)), np.ones((4, 3), bool), 20.0, np.full(4, R[k]))
        ref.step(Y[k], np.ones(3, bool), 20.0, 0.0)
        assert not a.reset.any()  # an unused obstacle input may be NaN
    np.testing.assert_array_equal(a.x[0], ref.x)
    assert np.max(np.abs(a.x - b.x)) > 1e-4


@pytest.mark.parametrize("backend", BACKENDS)
def test_srukf_xo_without_obstacle_is_the_srukf(backend, corner_run, compiled_kernels):
    _, Y, _, _ = corner_run
    zeros = np.zeros(len(Y))
    a = drive(EstimatorBank(EstimatorConfig(kind="srukf"), [VehicleParams()] * 4, backend),
              Y, zeros, 20)
    b = drive(EstimatorBank(EstimatorConfig(kind="srukf_xo"), [VehicleParams()] * 4, backend),
              Y, zeros, 20)
    for oa, ob in zip(a, b, strict=False):
        np.testing.assert_array_equal(oa.x, ob.x)
        np.testing.assert_array_equal(oa.std, ob.std)


def test_wrong_shapes_are_refused():
    bank = EstimatorBank(EstimatorConfig(), [VehicleParams()] * 4, "numpy")
    with pytest.raises(EstimatorError, match="y \\(4, 3\\)"):
        bank.step(np.zeros(12), np.ones(12, bool), 10.0, np.zeros(4))


def test_per_corner_parameters(corner_run):
    _, Y, _, R = corner_run
    corners = [VehicleParams(body_mass=150.0 + 40 * c) for c in range(4)]
    bank = EstimatorBank(EstimatorConfig(), corners, "numpy")
    refs = [SRUKF(NativeModel(p), EstimatorConfig()) for p in corners]
    for r, p in zip(refs, corners, strict=True):  # the bank's start: each corner's safe factor
        r.S_x = np.diag(covariance_bounds(EstimatorConfig(), p)[1])
    for k in range(20):
        out = bank.step(np.tile(Y[k], (4, 1)), np.ones((4, 3), bool), 20.0, np.zeros(4))
        for r in refs:
            r.step(Y[k], np.ones(3, bool), 20.0, 0.0)
    for c in range(4):
        np.testing.assert_array_equal(out.x[c], refs[c].x)
        F = float(qc.tire_force(refs[c].x, 20.0, 0.0, corners[c]))
        assert out.tire_force[c] == pytest.approx(F)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_fault_in_one_corner_leaves_the_others_bit_identical(kind, backend, corner_run,
                                                               compiled_kernels):
    _, Y, _, R = corner_run
    cfg = EstimatorConfig(kind=kind)

    def fault(k, y, valid):
        if k in (10, 11, 30):
            y[2, 1] = np.nan  # corner RL: a NaN wheel acceleration
        if 40 <= k < 45:
            valid[2] = False  # then nothing at all

    clean = drive(EstimatorBank(cfg, [VehicleParams()] * 4, backend), Y, R, 48)
    dirty = drive(EstimatorBank(cfg, [VehicleParams()] * 4, backend), Y, R, 48, fault)
    for k, (a, b) in enumerate(zip(clean, dirty, strict=False)):
        for c in (0, 1, 3):
            for f in ("x", "std", "tire_force", "nis", "reset", "converged"):
                assert np.array_equal(getattr(a, f)[c], getattr(b, f)[c]), (k, c, f)
    assert [k for k, o in enumerate(dirty) if o.reset[2]] == [10, 11, 30]


def test_models_force_the_numpy_path_and_ekf_runs_on_them():
    models = [NativeModel(VehicleParams()) for _ in range(4)]
    bank = EstimatorBank(EstimatorConfig(), [VehicleParams()] * 4, "numba", models=models)
    assert bank.backend == "numpy"
    ekf = EstimatorBank(EstimatorConfig(kind="ekf"), [VehicleParams()] * 4, models=models)
    assert ekf.backend == "numpy"
    from vdyn.estimator.fmu.ekf import ModelEKF

    single = ModelEKF(NativeModel(VehicleParams()), EstimatorConfig(kind="ekf"))
    single.P = np.diag(np.square(covariance_bounds(EstimatorConfig(kind="ekf"),
                                                   VehicleParams())[1]))  # the bank's start
    rng = np.random.default_rng(3)
    for _ in range(20):
        y = rng.normal([0.0, 0.0, 0.0], [0.5, 2.0, 0.002], size=(4, 3))
        out = ekf.step(y, np.ones((4, 3), dtype=bool), 10.0, np.zeros(4))
        single.step(y[2], np.ones(3, dtype=bool), 10.0, 0.0)
    assert not out.reset.any()
    np.testing.assert_array_equal(out.x[2], single.x)  # the bank runs ModelEKF on models
    with pytest.raises(EstimatorError, match="backend"):
        EstimatorBank(EstimatorConfig(), [VehicleParams()] * 4, backend="cuda")
    with pytest.raises(EstimatorError, match="4 corners"):
        EstimatorBank(EstimatorConfig(), [VehicleParams()] * 3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_reset_one_corner(backend, corner_run, compiled_kernels):
    _, Y, _, R = corner_run
    bank = EstimatorBank(EstimatorConfig(), [VehicleParams()] * 4, backend)
    drive(bank, Y, R, 400)  # converged
    bank.reset(1)
    out = bank.step(np.zeros((4, 3)), np.zeros((4, 3), bool), 20.0, np.zeros(4))
    fresh = EstimatorBank(EstimatorConfig(), [VehicleParams()] * 4, backend)
    first = fresh.step(np.zeros((4, 3)), np.zeros((4, 3), bool), 20.0, np.zeros(4))
    np.testing.assert_array_equal(out.converged, [True, False, True, True])
    np.testing.assert_array_equal(out.x[1], first.x[1])
    np.testing.assert_array_equal(out.std[1], first.std[1])
    assert not np.array_equal(out.x[0], first.x[0])


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(-1e3, 1e3), st.just(0.0))


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(y=arrays(np.float64, (6, 4, 3), elements=finite_or_not),
       valid=arrays(np.bool_, (6, 4, 3)), speed=finite_or_not,
       xo=arrays(np.float64, (4,), elements=finite_or_not), kind=st.sampled_from(KINDS))
def test_no_nan_ever_leaves(y, valid, speed, xo, kind, compiled_kernels):
    bank = EstimatorBank(EstimatorConfig(kind=kind), [VehicleParams()] * 4, "numba")
    for k in range(6):
        out = bank.step(y[k], valid[k], speed, xo)
        for a in (out.x, out.std, out.body_vel, out.wheel_vel, out.tire_force, out.nis):
            assert np.all(np.isfinite(a))
        assert np.all(out.tire_force >= 0)


class FlakyModel(NativeModel):
    """A prediction model that refuses to evaluate when told to (like an FMU returning
    fmi2Error on a diverged state)."""

    fail = False

    def derivatives(self, x, v, xd_o):
        if self.fail:
            raise FmuError("qc.fmu: GetDerivatives failed in instance FL (Error)")
        return super().derivatives(x, v, xd_o)


def test_a_model_error_resets_the_corner_but_not_in_warm_up():
    models = [FlakyModel(VehicleParams()) for _ in range(4)]
    bank = EstimatorBank(EstimatorConfig(), [VehicleParams()] * 4, "numpy", models=models)
    models[0].fail = True
    with pytest.raises(FmuError):
        bank.warm_up()
    out = bank.step(np.zeros((4, 3)), np.ones((4, 3), bool), 10.0, np.zeros(4))
    np.testing.assert_array_equal(out.reset, [True, False, False, False])
    assert np.all(np.isfinite(out.x))
