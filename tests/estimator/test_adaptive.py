"""The innovation-based adaptive measurement noise (estimator.adaptive): off is the plain filter,
on equals filterpy's UKF fed the independently recomputed R schedule, it survives a model
mismatch the plain filter resets on, the compiled kernels carry and clear the same means."""

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.bank import EstimatorBank
from vdyn.estimator.model import NativeModel, rk4, rk4_step
from vdyn.estimator.params import EstimatorConfig, VehicleParams
from vdyn.estimator.srukf import SRUKF

from vdyn.config import config_from_dict
from vdyn.errors import ConfigError

P = VehicleParams()
ALL = (True, True, True)
DT, V = 0.004, 15.0


def mismatch_run(n, amp, seed=1):
    """The quarter car plus a force the corner model does not know: from 1.0 s to 1.6 s the body
    is pushed by the rest of the vehicle (a roll, as at the far corner of a one-sided bump), a
    half-sine body acceleration of amplitude ``amp``; the accelerometer feels it.
    Returns (x (n, 5), y (n, 3))."""
    rng = np.random.default_rng(seed)
    x, road = np.zeros(5), 0.0
    X, Y = np.empty((n, 5)), np.empty((n, 3))
    for k in range(n):
        t = k * DT
        a = amp * np.sin(np.pi * (t - 1.0) / 0.6) if 1.0 <= t < 1.6 else 0.0
        road = 0.98 * road + rng.normal(scale=0.05)
        x = rk4_step(x, V, road, P, DT, substeps=8)
        x[qc.X_B] += 0.5 * a * DT * DT
        x[qc.XD_B] += a * DT
        X[k] = x
        Y[k] = qc.measurements(x, V, road, P) + rng.normal(size=3) * [0.3, 0.2, 1e-4]
        Y[k, qc.Y_ACC_B] += a
    return X, Y


def make_filterpy(cfg, p):
    """filterpy's UKF on the same model, sigma points, Q, R and P_ini (as in test_srukf)."""
    model = NativeModel(p)
    points = MerweScaledSigmaPoints(5, cfg.sigma_alpha, cfg.sigma_beta, cfg.sigma_kappa)
    ukf = UnscentedKalmanFilter(dim_x=5, dim_z=3, dt=cfg.sample_time, points=points,
                                fx=lambda x, dt, v, xd_o: rk4(model, x, v, xd_o, dt),
                                hx=lambda x, v, xd_o: model.measurements(x, v, xd_o))
    ukf.x = np.zeros(5)
    ukf.Q = np.diag(np.square(cfg.process_noise))
    ukf.R = np.diag(np.square(cfg.measurement_noise))
    ukf.P = cfg.initial_covariance_factor * ukf.Q
    return ukf


def rel_errors(x, P, x_ref, P_ref):
    sig = np.sqrt(np.diagonal(P_ref))
    return (np.max(np.abs(x - x_ref) / np.maximum(np.abs(x_ref), sig)),
            np.max(np.abs(P - P_ref) / np.outer(sig, sig)))


def run_bank(cfg, Y, backend="numba"):
    bank = EstimatorBank(cfg, [P] * 4, backend)
    est, resets = np.empty((len(Y), 5)), 0
    for k, y in enumerate(Y):
        out = bank.step(np.tile(y, (4, 1)), np.ones((4, 3), bool), V, np.zeros(4))
        est[k] = out.x[0]
        resets += int(out.reset[0])
    return est, resets, bank


def test_config_keys_are_validated():
    for key, bad in (("adaptive_r_max", 0.5), ("adaptive_r_max", float("nan")),
                     ("adaptive_r_threshold", 0.9), ("adaptive_r_tau", 0.0),
                     ("adaptive_r_channels", (True, False)),
                     ("adaptive_r_channels", (1, 0, 1))):
        with pytest.raises(ConfigError) as err:
            EstimatorConfig(**{key: bad})
        assert err.value.key == key
    cfg = config_from_dict({"estimator": {"adaptive_r_channels": [True, False, True],
                                          "adaptive_r_max": 1}}).estimator
    assert cfg.adaptive_r_channels == (True, False, True) and cfg.adaptive_r_max == 1.0
    with pytest.raises(ConfigError, match="estimator.adaptive_r_threshold"):
        config_from_dict({"estimator": {"adaptive_r_threshold": 0.5}})


def test_off_is_the_plain_ukf_under_mismatch():
    # adaptive_r_max = 1: the filter is filterpy's UKF with fixed R, even on data that drives
    # the adaptation hard (the R schedule test below shows it does)
    _, Y = mismatch_run(500, 3.0)
    cfg = EstimatorConfig(adaptive_r_max=1.0, adaptive_r_channels=ALL)
    f, ref = SRUKF(NativeModel(P), cfg), make_filterpy(cfg, P)
    worst = np.zeros(2)
    for y in Y:
        f.step(y, np.ones(3, bool), V, 0.0)
        ref.predict(v=V, xd_o=0.0)
        ref.update(y, v=V, xd_o=0.0)
        worst = np.maximum(worst, rel_errors(f.x, f.P, ref.x, ref.P))
    assert np.all(worst < 1e-9), worst


@pytest.mark.parametrize("channels", [ALL, (False, False, True)])
def test_adaptive_srukf_equals_filterpy_ukf_with_the_r_schedule(channels):
    """The oracle recomputes lambda from filterpy's own innovations: nu = ukf.y and the nominal
    predicted variance s_k = diag(ukf.S) - lambda_k R_k + R_k, smoothed with a = 1 - e^(-T/tau)."""
    _, Y = mismatch_run(500, 3.0)
    cfg = EstimatorConfig(adaptive_r_channels=channels)
    f, ref = SRUKF(NativeModel(P), cfg), make_filterpy(cfg, P)
    a = 1.0 - np.exp(-cfg.sample_time / cfg.adaptive_r_tau)
    R = np.square(cfg.measurement_noise)
    pn, ps = np.zeros(3), np.zeros(3)
    worst, lam_seen = np.zeros(2), 1.0
    for y in Y:
        ratio = np.divide(pn, cfg.adaptive_r_threshold * ps, out=np.ones(3), where=ps > 0)
        lam = np.where(channels, np.clip(ratio, 1.0, cfg.adaptive_r_max), 1.0)
        lam_seen = max(lam_seen, lam.max())
        f.step(y, np.ones(3, bool), V, 0.0)
        ref.predict(v=V, xd_o=0.0)
        ref.update(y, R=np.diag(lam * R), v=V, xd_o=0.0)
        s = np.diagonal(ref.S) - lam * R + R
        pn += a * (ref.y**2 - pn)
        ps += a * (s - ps)
        worst = np.maximum(worst, rel_errors(f.x, f.P, ref.x, ref.P))
    assert lam_seen > 10.0  # the schedule was exercised
    assert np.all(worst < 1e-9), worst
    np.testing.assert_allclose(f.adapter.pn, pn, rtol=1e-8)
    np.testing.assert_allclose(f.adapter.ps, ps, rtol=1e-8)


@pytest.mark.parametrize("kind", ["srukf", "ekf"])
def test_model_mismatch_no_reset_and_smaller_error(kind, compiled_kernels):
    X, Y = mismatch_run(750, 3.0)
    on, resets_on, _ = run_bank(EstimatorConfig(kind=kind), Y)
    off, resets_off, _ = run_bank(EstimatorConfig(kind=kind, adaptive_r_max=1.0), Y)
    assert resets_on == 0
    sl = slice(250, 500)  # the pushed second and its aftermath
    err = [np.sqrt(np.mean((e[sl, qc.XD_W] - X[sl, qc.XD_W]) ** 2)) for e in (on, off)]
    if kind == "srukf":
        assert resets_off >= 1  # the plain filter's NIS gate fires on the mismatch
        assert err[0] < 0.7 * err[1], err
    else:
        assert err[0] <= err[1], err


def test_consistent_data_leaves_the_filter_untouched(corner_run):
    # the quarter car's own data: the smoothed innovations stay within the threshold, lambda = 1
    _, Y, _, R = corner_run
    a = SRUKF(NativeModel(P), EstimatorConfig(adaptive_r_channels=(False, True, True)))
    b = SRUKF(NativeModel(P), EstimatorConfig(adaptive_r_max=1.0))
    for y, o in zip(Y, R, strict=False):
        a.step(y, np.ones(3, bool), 20.0, o)
        b.step(y, np.ones(3, bool), 20.0, o)
        assert np.array_equal(a.x, b.x) and np.array_equal(a.S_x, b.S_x)
    assert np.all(a.adapter.ps[1:] > 0)  # the means were tracked all along


@pytest.mark.parametrize("kind", ["srukf", "ekf"])
def test_compiled_means_equal_numpy_and_reset_clears_them(kind, compiled_kernels):
    _, Y = mismatch_run(400, 3.0)
    cfg = EstimatorConfig(kind=kind, adaptive_r_channels=ALL)
    fast, _, fb = run_bank(cfg, Y, "numba")
    ref, _, rb = run_bank(cfg, Y, "numpy")
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-12)
    aux = fb._compiled.aux[0]
    np.testing.assert_allclose(aux[3:6], rb._filters[0].adapter.pn, rtol=1e-9)
    np.testing.assert_allclose(aux[6:9], rb._filters[0].adapter.ps, rtol=1e-9)
    assert np.all(aux[3:9] > 0)
    fb.reset(0)
    rb.reset(0)
    assert np.all(fb._compiled.aux[0] == 0.0)
    assert np.all(rb._filters[0].adapter.pn == 0) and np.all(rb._filters[0].adapter.ps == 0)


def test_model_ekf_equals_the_kalman_filter_with_the_r_schedule(linear_corner):
    """ModelEKF (the FMU path's EKF) on a linear corner: the hand-written KF of eq. 6/11 with
    lambda recomputed from its own innovations (s_k = (C P C^T)_kk + R_k)."""
    from vdyn.estimator.fmu.ekf import ModelEKF

    p, A, Cm = linear_corner(V)
    hA = DT * A
    Phi = np.eye(5) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24  # RK4
    cfg = EstimatorConfig(kind="ekf", adaptive_r_channels=ALL)
    Q = np.diag(np.square(cfg.process_noise))
    R = np.square(cfg.measurement_noise)
    a = 1.0 - np.exp(-cfg.sample_time / cfg.adaptive_r_tau)
    ekf = ModelEKF(NativeModel(p), cfg)
    x, P, pn, ps, lam_seen = np.zeros(5), ekf.P.copy(), np.zeros(3), np.zeros(3), 1.0
    _, Y = mismatch_run(400, 3.0)  # the nonlinear, pushed corner: a model mismatch
    for y in Y:
        ratio = np.divide(pn, cfg.adaptive_r_threshold * ps, out=np.ones(3), where=ps > 0)
        lam = np.clip(ratio, 1.0, cfg.adaptive_r_max)
        lam_seen = max(lam_seen, lam.max())
        ekf.step(y, np.ones(3, dtype=bool), V, 0.0)
        x, P = Phi @ x, Phi @ P @ Phi.T + Q
        CPC = Cm @ P @ Cm.T
        S = CPC + np.diag(lam * R)
        K = P @ Cm.T @ np.linalg.inv(S)
        nu = y - Cm @ x
        x = x + K @ nu
        P = (np.eye(5) - K @ Cm) @ P @ (np.eye(5) - K @ Cm).T + K @ np.diag(lam * R) @ K.T
        pn += a * (nu**2 - pn)
        ps += a * (np.diagonal(CPC) + R - ps)
        np.testing.assert_allclose(ekf.x, x, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(ekf.P, P, rtol=1e-5, atol=1e-12)
    assert lam_seen > 3.0  # the schedule was exercised
