"""The EKF with numeric Jacobians on a prediction model (the FMU): equal to a linear KF on a
linear quarter car, and the FMU-backed EKF equal to the native-backed one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.fmu.ekf import ModelEKF
from vdyn.estimator.fmu.instances import open_models
from vdyn.estimator.model import NativeModel
from vdyn.estimator.params import EstimatorConfig, VehicleParams

T_S = 0.004


def test_model_ekf_is_the_kalman_filter_on_a_linear_model(linear_corner, corner_road) -> None:
    p, A, C = linear_corner(15.0)
    cfg = EstimatorConfig(kind="ekf")
    hA = T_S * A
    Phi = np.eye(5) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24  # RK4
    Q = np.diag(np.asarray(cfg.process_noise) ** 2)
    R = np.diag(np.asarray(cfg.measurement_noise) ** 2)
    ekf = ModelEKF(NativeModel(p), cfg)
    x, P = np.zeros(5), ekf.P.copy()
    for y in corner_road(p, 400, seed=2)[1]:
        ekf.step(y, np.ones(3, dtype=bool), 15.0, 0.0)
        x, P = Phi @ x, Phi @ P @ Phi.T + Q
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y - C @ x)
        P = (np.eye(5) - K @ C) @ P @ (np.eye(5) - K @ C).T + K @ R @ K.T
        np.testing.assert_allclose(ekf.x, x, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(ekf.P, P, rtol=1e-5, atol=1e-12)


def test_fmu_ekf_equals_native_ekf_and_tracks(fmu2: Path, corner_road) -> None:
    p = VehicleParams()
    cfg = EstimatorConfig(kind="ekf")
    truth, ys, _ = corner_road(p, 1000, seed=8)
    (m,) = open_models(fmu2, [p])
    try:
        native, fmu = ModelEKF(NativeModel(p), cfg), ModelEKF(m, cfg)
        worst, est = 0.0, []
        valid = np.ones(3, dtype=bool)
        for y in ys:
            native.step(y, valid, 15.0, 0.0)
            fmu.step(y, valid, 15.0, 0.0)
            worst = max(worst, float(np.max(np.abs(native.x - fmu.x))),
                        float(np.max(np.abs(native.P - fmu.P))))
            est.append(fmu.x[[qc.XD_B, qc.XD_W]])
        assert worst <= 1e-9
        est, truth = np.array(est)[200:], truth[200:][:, [qc.XD_B, qc.XD_W]]
        for i in range(2):  # body and wheel velocity follow the truth
            assert np.corrcoef(est[:, i], truth[:, i])[0, 1] > 0.8
    finally:
        m.close()
