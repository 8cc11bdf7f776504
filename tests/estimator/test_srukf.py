"""The SR-UKF against filterpy's UKF (same model, sigma points and weights) and a linear KF.

filterpy 2.0 redraws the sigma points from (x^-, P^-) at the end of ``predict``, so its update
sees the process noise Q; ``SRUKF(redraw=True)`` (the default) does the same and is compared
with the stock ``UnscentedKalmanFilter``. ``SRUKF(redraw=False)`` keeps the propagated points
(Van der Merwe & Wan's algorithm); it is compared with a filterpy UKF whose predict skips the
redraw. Agreement is measured scale-free: |dx_i| / max(|x_i|, sigma_i) and
|dP_ij| / (sigma_i sigma_j).
"""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from filterpy.kalman.unscented_transform import unscented_transform
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.model import NativeModel, rk4
from vdyn.estimator.params import EstimatorConfig, VehicleParams
from vdyn.estimator.srukf import SRUKF

P_LIN = VehicleParams(transmission_slope=0.0, friction_force=0.0,
                      damper_velocity=(-1.0, 1.0), damper_force=(-1500.0, 1500.0))


class NoRedrawUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the propagated sigma points kept for the update."""

    def predict(self, dt=None, UT=None, fx=None, **fx_args):
        self.compute_process_sigmas(self._dt, fx, **fx_args)
        self.x, self.P = unscented_transform(self.sigmas_f, self.Wm, self.Wc, self.Q)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()


def make_filterpy(cfg, p, cls=UnscentedKalmanFilter, idx=(0, 1, 2)):
    model = NativeModel(p)
    idx = list(idx)
    points = MerweScaledSigmaPoints(5, cfg.sigma_alpha, cfg.sigma_beta, cfg.sigma_kappa)
    ukf = cls(dim_x=5, dim_z=len(idx), dt=cfg.sample_time, points=points,
              fx=lambda x, dt, v, xd_o: rk4(model, x, v, xd_o, dt),
              hx=lambda x, v, xd_o: model.measurements(x, v, xd_o)[idx])
    ukf.x = np.zeros(5)
    ukf.Q = np.diag(np.square(cfg.process_noise))
    ukf.R = np.diag(np.square(cfg.measurement_noise))[np.ix_(idx, idx)]
    ukf.P = cfg.initial_covariance_factor * ukf.Q
    return ukf


def q_lost(cfg):
    """Q of a step without the wheel acceleration: q(x_g) -> road_noise_lost (SRUKF.step)."""
    q = np.array(cfg.process_noise, dtype=float)
    q[4] = cfg.road_noise_lost
    return np.diag(q**2)


def rel_errors(x, P, x_ref, P_ref):
    sig = np.sqrt(np.diagonal(P_ref))
    ex = np.max(np.abs(x - x_ref) / np.maximum(np.abs(x_ref), sig))
    eP = np.max(np.abs(P - P_ref) / np.outer(sig, sig))
    return ex, eP


def run_pair(cfg, p, ys, xo, redraw, v=20.0):
    f = SRUKF(NativeModel(p), cfg, redraw=redraw)
    ref = make_filterpy(cfg, p, UnscentedKalmanFilter if redraw else NoRedrawUKF)
    worst = (0.0, 0.0)
    for y, o in zip(ys, xo, strict=False):
        f.step(y, np.ones(3, bool), v, o)
        ref.predict(v=v, xd_o=o)
        ref.update(y, v=v, xd_o=o)
        worst = np.maximum(worst, rel_errors(f.x, f.P, ref.x, ref.P))
    return worst


@pytest.mark.parametrize("alpha", [1.0, 0.5, 0.1])
@pytest.mark.parametrize("redraw", [True, False])
def test_srukf_equals_filterpy_ukf(corner_run, alpha, redraw):
    _, Y, _, R = corner_run
    cfg = EstimatorConfig(sigma_alpha=alpha)
    ex, eP = run_pair(cfg, VehicleParams(), Y[:500], R[:500], redraw)
    assert ex < 1e-9 and eP < 1e-9, (ex, eP)


def test_redraw_matters(corner_run):
    # the two variants are different filters: the tests above can tell them apart
    _, Y, _, R = corner_run
    a = SRUKF(NativeModel(VehicleParams()), EstimatorConfig(), redraw=True)
    b = SRUKF(NativeModel(VehicleParams()), EstimatorConfig(), redraw=False)
    for y, o in zip(Y[:50], R[:50], strict=False):
        a.step(y, np.ones(3, bool), 20.0, o)
        b.step(y, np.ones(3, bool), 20.0, o)
    assert np.max(np.abs(a.x - b.x) / np.sqrt(np.diagonal(a.P))) > 1e-3


@pytest.mark.parametrize("mask", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1)])
def test_measurement_subsets_equal_reduced_ukf(corner_run, mask):
    _, Y, _, R = corner_run
    cfg = EstimatorConfig()
    idx = tuple(k for k in range(3) if mask[k])
    f = SRUKF(NativeModel(VehicleParams()), cfg)
    ref = make_filterpy(cfg, VehicleParams(), idx=idx)
    if mask[0] and not mask[1]:  # body but no wheel acceleration: as a lost frame
        ref.Q = q_lost(cfg)
    for y, o in zip(Y[:150], R[:150], strict=False):
        y = y.copy()
        y[~np.array(mask, bool)] = np.nan  # an unused measurement is never read
        f.step(y, np.array(mask, bool), 20.0, o)
        ref.predict(v=20.0, xd_o=o)
        ref.update(y[list(idx)], v=20.0, xd_o=o)
        assert f.dof == len(idx)
    assert max(rel_errors(f.x, f.P, ref.x, ref.P)) < 1e-9


def test_no_measurement_is_predict_only(corner_run):
    cfg = EstimatorConfig()
    f = SRUKF(NativeModel(VehicleParams()), cfg)
    ref = make_filterpy(cfg, VehicleParams())
    _, Y, _, R = corner_run
    for k, (y, o) in enumerate(zip(Y[:120], R[:120], strict=False)):
        valid = np.ones(3, bool) if k % 3 else np.zeros(3, bool)
        nis = f.step(y, valid, 20.0, o)
        ref.predict(v=20.0, xd_o=o)
        if valid.any():
            ref.update(y, v=20.0, xd_o=o)
        else:
            assert nis == 0.0 and f.dof == 0
    assert max(rel_errors(f.x, f.P, ref.x, ref.P)) < 1e-9


def linear_model_matrices(p, v, dt):
    """The quarter car with i_b = 0, no friction and a linear damper: dx = A x + E xd_o,
    y = C x + D xd_o; RK4 of it is Phi = sum_k (hA)^k / k!, k <= 4."""
    A = np.empty((5, 5))
    E = qc.derivatives(np.zeros(5), v, 1.0, p)
    for j in range(5):
        A[:, j] = qc.derivatives(np.eye(5)[j], v, 0.0, p)
    Cm = np.empty((3, 5))
    for j in range(5):
        Cm[:, j] = qc.measurements(np.eye(5)[j], v, 0.0, p)
    Dm = qc.measurements(np.zeros(5), v, 1.0, p)
    hA = dt * A
    Phi = np.eye(5) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    G = dt * (np.eye(5) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ E
    return Phi, G, Cm, Dm


def test_srukf_on_linear_model_equals_kalman_filter(corner_run):
    _, Y, _, R = corner_run
    cfg = EstimatorConfig(sigma_alpha=0.5, adaptive_r_max=1.0)  # the plain filter: fixed R
    Phi, G, Cm, Dm = linear_model_matrices(P_LIN, 20.0, cfg.sample_time)
    kf = KalmanFilter(dim_x=5, dim_z=3, dim_u=1)
    kf.F, kf.B, kf.H = Phi, G[:, None], Cm
    kf.Q = np.diag(np.square(cfg.process_noise))
    kf.R = np.diag(np.square(cfg.measurement_noise))
    kf.P = cfg.initial_covariance_factor * kf.Q
    kf.x = np.zeros(5)
    f = SRUKF(NativeModel(P_LIN), cfg)
    for y, o in zip(Y[:500], R[:500], strict=False):
        f.step(y, np.ones(3, bool), 20.0, o)
        kf.predict(u=np.array([o]))
        kf.update(y - Dm * o)
    assert max(rel_errors(f.x, f.P, kf.x, kf.P)) < 1e-9
