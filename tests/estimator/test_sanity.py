"""A quick plausibility check: on the quarter car itself (random road, process noise), the
filters recover body velocity, wheel velocity and tire force (paper eq. 15, R^2 = 1 - J).

The road of ``simulate_corner`` is rough (road velocity ~0.25 m/s rms), so the road-state noise
is raised from the shipped default (tuning Q for the simulated vehicle is ``vdyn tune``'s job).
"""

import numpy as np
import pytest
from vdyn.estimator.bank import EstimatorBank
from vdyn.estimator.params import EstimatorConfig, VehicleParams


def r2(y, yhat):
    return 1.0 - np.sum((y - yhat) ** 2) / np.sum((y - y.mean()) ** 2)


@pytest.mark.parametrize("kind", ["srukf", "srukf_xo", "ekf"])
def test_estimates_explain_the_signals(kind, corner_run, compiled_kernels):
    X, Y, F, R = corner_run
    cfg = EstimatorConfig(kind=kind, process_noise=(1e-5, 2e-3, 1e-5, 4e-2, 2e-3))
    bank = EstimatorBank(cfg, [VehicleParams()] * 4, "numba")
    est = np.array([(o.body_vel[0], o.wheel_vel[0], o.tire_force[0]) for o in (
        bank.step(np.tile(y, (4, 1)), np.ones((4, 3), bool), 20.0, np.full(4, r))
        for y, r in zip(Y, R, strict=False))])
    s = slice(100, None)  # after convergence
    scores = [r2(X[s, 1], est[s, 0]), r2(X[s, 3], est[s, 1]), r2(F[s], est[s, 2])]
    assert min(scores) > 0.7, scores
