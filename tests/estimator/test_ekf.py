"""The EKF: analytic Jacobians against finite differences, the linear case against filterpy's
KalmanFilter, the damper-rate input."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.ekf import EKF, DamperInput
from vdyn.estimator.jacobians import f_ekf, h_ekf, jac_f, jac_h, rk4_with_jacobian
from vdyn.estimator.params import EstimatorConfig, VehicleParams

P = VehicleParams(transmission_slope=2.0)  # a strong i_b so its terms matter
P_LIN = VehicleParams(transmission_slope=0.0, friction_force=0.0)


def fd_jacobian(fun, x, eps=1e-7):
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = eps
        cols.append((fun(x + e) - fun(x - e)) / (2 * eps))
    return np.array(cols).T


states = st.lists(st.floats(-0.05, 0.05), min_size=5, max_size=5).map(np.array)


@settings(max_examples=40, deadline=None)
@given(states, st.floats(-2000, 2000), st.floats(0, 40), st.floats(-1, 1))
def test_jacobians_equal_finite_differences(x, u, v, xo):
    A = jac_f(x, u, v, P)
    np.testing.assert_allclose(A, fd_jacobian(lambda z: f_ekf(z, u, v, xo, P), x),
                               rtol=1e-6, atol=1e-4)
    H = jac_h(x, u, v, P)
    np.testing.assert_allclose(H, fd_jacobian(lambda z: h_ekf(z, u, v, xo, P), x),
                               rtol=1e-6, atol=1e-4)
    x1, Phi = rk4_with_jacobian(x, u, v, xo, P, 0.004, 2)
    step = lambda z: rk4_with_jacobian(z, u, v, xo, P, 0.004, 2)[0]  # noqa: E731
    np.testing.assert_allclose(Phi, fd_jacobian(step, x), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(x1, step(x))


def test_ekf_model_is_the_quarter_car_without_friction():
    # with u = the map force at the true damper speed, f_ekf is the full model minus friction
    rng = np.random.default_rng(2)
    p = VehicleParams(friction_force=0.0)
    for _ in range(20):
        x = rng.normal(scale=0.03, size=5)
        i_wb = qc.transmission_ratio(x, p)
        u = float(qc.damper_map(i_wb * (x[qc.XD_W] - x[qc.XD_B]), p))
        np.testing.assert_allclose(f_ekf(x, u, 12.0, 0.2, p), qc.derivatives(x, 12.0, 0.2, p),
                                   rtol=1e-12, atol=1e-9)


def test_damper_input_finite_difference_and_hold():
    p = VehicleParams()
    d = DamperInput(p, 0.004)
    assert d.update(0.010, True) == 0.0  # no history yet
    u = d.update(0.0096, True)  # dz_d/dt = -0.1 m/s -> compression 0.1 m/s
    assert u == pytest.approx(float(qc.damper_map(0.1, p)))
    assert d.update(np.nan, False) == u  # missing, no state given: held
    u2 = d.update(0.0092, True)  # 0.4 mm over two samples: 0.05 m/s compression
    assert u2 == pytest.approx(float(qc.damper_map(0.05, p)))
    x = np.array([0.01, -0.2, 0.0, 0.3, 0.0])  # missing: the estimate's damper speed
    i_wb = p.transmission_ratio - p.transmission_slope * 0.01
    assert d.update(np.nan, False, x) == pytest.approx(float(qc.damper_map(i_wb * 0.5, p)))
    u3 = d.update(0.0086, True)  # the rate spans the gap: 0.6 mm over two samples
    assert u3 == pytest.approx(float(qc.damper_map(0.075, p)))


def test_ekf_on_linear_model_equals_kalman_filter(corner_run):
    """i_b = 0: the EKF model is linear with the known inputs (u, xd_o); filterpy's KF with the
    same Phi (RK4 of the linear system) and input matrix is the oracle."""
    _, Y, _, R = corner_run
    cfg = EstimatorConfig(kind="ekf")
    dt, v = cfg.sample_time, 20.0
    A = jac_f(np.zeros(5), 0.0, v, P_LIN)
    B = np.stack([f_ekf(np.zeros(5), 1.0, v, 0.0, P_LIN), f_ekf(np.zeros(5), 0.0, v, 1.0, P_LIN)],
                 axis=1)
    hA = dt * A
    Phi = np.eye(5) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    G = dt * (np.eye(5) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
    Hm = jac_h(np.zeros(5), 0.0, v, P_LIN)
    Dm = np.stack([h_ekf(np.zeros(5), 1.0, v, 0.0, P_LIN), h_ekf(np.zeros(5), 0.0, v, 1.0, P_LIN)],
                  axis=1)
    kf = KalmanFilter(dim_x=5, dim_z=3, dim_u=2)
    kf.F, kf.B, kf.H = Phi, G, Hm
    kf.Q = np.diag(np.square(cfg.process_noise))
    kf.R = np.diag(np.square(cfg.measurement_noise))
    kf.P = cfg.initial_covariance_factor * kf.Q
    kf.x = np.zeros(5)
    f = EKF(P_LIN, cfg)
    oracle_input = DamperInput(P_LIN, dt)
    worst = 0.0
    for y, o in zip(Y[:500], R[:500], strict=False):
        u = oracle_input.update(y[2], True)
        f.step(y, np.ones(3, bool), v, o)
        kf.predict(u=np.array([u, o]))
        kf.update(y - Dm @ np.array([u, o]))
        sig = np.sqrt(np.diagonal(kf.P))
        worst = max(worst, np.max(np.abs(f.x - kf.x) / np.maximum(np.abs(kf.x), sig)),
                    np.max(np.abs(f.P - kf.P) / np.outer(sig, sig)))
    assert worst < 1e-9


def test_ekf_measurement_subsets_equal_reduced_kalman_update(corner_run):
    """Random subsets of the measurements: filterpy's KF update with the rows of H and R of
    the used measurements (the valid ones, xdd_b only together with z_d; predict only when
    none is used); without z_d the damper input is the map at the damper speed of filterpy's
    own estimate."""
    _, Y, _, R = corner_run
    cfg = EstimatorConfig(kind="ekf")
    dt, v = cfg.sample_time, 20.0
    A = jac_f(np.zeros(5), 0.0, v, P_LIN)
    hA = dt * A
    Phi = np.eye(5) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    B = np.stack([f_ekf(np.zeros(5), 1.0, v, 0.0, P_LIN), f_ekf(np.zeros(5), 0.0, v, 1.0, P_LIN)],
                 axis=1)
    G = dt * (np.eye(5) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
    Hm = jac_h(np.zeros(5), 0.0, v, P_LIN)
    Dm = np.stack([h_ekf(np.zeros(5), 1.0, v, 0.0, P_LIN), h_ekf(np.zeros(5), 0.0, v, 1.0, P_LIN)],
                  axis=1)
    Rm = np.diag(np.square(cfg.measurement_noise))
    kf = KalmanFilter(dim_x=5, dim_z=3, dim_u=2)
    kf.F, kf.B = Phi, G
    kf.Q = np.diag(np.square(cfg.process_noise))
    kf.P = cfg.initial_covariance_factor * kf.Q
    kf.x = np.zeros(5)
    f = EKF(P_LIN, cfg)
    oracle_input = DamperInput(P_LIN, dt)
    rng = np.random.default_rng(7)
    for y, o in zip(Y[:300], R[:300], strict=False):
        valid = rng.random(3) < 0.6
        idx = np.flatnonzero(valid & np.array([valid[2], True, True]))
        u = oracle_input.update(y[2], bool(valid[2]))
        if not valid[2]:
            u = float(qc.damper_map(P_LIN.transmission_ratio * (kf.x[3] - kf.x[1]), P_LIN))
        f.step(np.where(valid, y, np.nan), valid, v, o)
        kf.predict(u=np.array([u, o]))
        if idx.size:
            kf.update((y - Dm @ np.array([u, o]))[idx], R=Rm[np.ix_(idx, idx)], H=Hm[idx])
        assert f.dof == idx.size
    sig = np.sqrt(np.diagonal(kf.P))
    assert np.max(np.abs(f.x - kf.x) / np.maximum(np.abs(kf.x), sig)) < 1e-9
    assert np.max(np.abs(f.P - kf.P) / np.outer(sig, sig)) < 1e-9


def test_ekf_tracks_the_quarter_car(corner_run):
    X, Y, F, R = corner_run
    f = EKF(VehicleParams(), EstimatorConfig(kind="ekf"))
    est = []
    for y, o in zip(Y, R, strict=False):
        f.step(y, np.ones(3, bool), 20.0, o)
        est.append(f.x.copy())
    est = np.array(est)[100:]
    truth = X[100:]
    r2 = 1 - np.sum((truth - est) ** 2, axis=0) / np.sum((truth - truth.mean(0)) ** 2, axis=0)
    assert r2[qc.XD_B] > 0.5 and r2[qc.XD_W] > 0.5
