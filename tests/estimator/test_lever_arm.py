"""Paper eq. 4 at the corners: the formula against the rigid-body acceleration (np.cross), the
lever arms' signs, and the rate differentiator behind phidd, thetadd."""

import numpy as np
import pytest
from vdyn.estimator.lever_arm import RollPitchAcc, corner_accel, lever_arms
from vdyn.estimator.params import Geometry


def _rigid_z(alpha, omega, r):
    """z of alpha x r + omega x (omega x r), computed with vectors."""
    return (np.cross(alpha, r) + np.cross(omega, np.cross(omega, r)))[2]


def test_corner_formula_is_the_z_component_of_the_rigid_body_acceleration():
    """Roll/pitch rates (no yaw rate, as BODY_IMU carries) and a level lever arm: the formula is
    exactly the z component of alpha x r + omega x (omega x r), whatever the yaw acceleration."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        p, q = rng.normal(0.0, 1.0, 2)
        alpha = rng.normal(0.0, 5.0, 3)
        r = np.array([*rng.normal(0.0, 1.5, 2), 0.0])
        acc_imu = rng.normal(0.0, 3.0)
        want = acc_imu + _rigid_z(alpha, np.array([p, q, 0.0]), r)
        assert corner_accel(acc_imu, alpha[0], alpha[1], r[0], r[1]) == pytest.approx(
            want, rel=1e-12, abs=1e-12)


def test_the_terms_left_out_are_those_the_module_names():
    """A yaw rate w adds w (p x + q y); a vertical lever arm dz adds -(p^2 + q^2) dz."""
    rng = np.random.default_rng(5)
    for _ in range(100):
        p, q, w, dz = rng.normal(0.0, 1.0, 4)
        alpha = rng.normal(0.0, 5.0, 3)
        x, y = rng.normal(0.0, 1.5, 2)
        formula = corner_accel(0.0, alpha[0], alpha[1], x, y)
        yawing = _rigid_z(alpha, np.array([p, q, w]), np.array([x, y, 0.0]))
        assert yawing - formula == pytest.approx(w * (p * x + q * y), abs=1e-12)
        raised = _rigid_z(alpha, np.array([p, q, 0.0]), np.array([x, y, dz]))
        assert raised - formula == pytest.approx(-(p * p + q * q) * dz, abs=1e-12)


def test_formula_broadcasts_over_arrays_as_over_floats():
    rng = np.random.default_rng(6)
    acc, phidd, thetadd = (rng.normal(size=(50, 1)) for _ in range(3))
    lx, ly = rng.normal(size=4), rng.normal(size=4)
    arrays = corner_accel(acc, phidd, thetadd, lx, ly)
    floats = [[corner_accel(float(acc[k, 0]), float(phidd[k, 0]), float(thetadd[k, 0]),
                            float(lx[c]), float(ly[c])) for c in range(4)] for k in range(50)]
    assert arrays.shape == (50, 4) and (arrays == np.array(floats)).all()


def test_lever_arms_follow_the_vehicle_axes():
    """x forward, y left (docs/design.md §3): FL ahead-left of an IMU at the centre, RR behind-
    right; the arms move with the IMU."""
    g = Geometry()
    lx, ly = lever_arms(g)
    assert lx[0] > 0 and ly[0] > 0 and lx[3] < 0 and ly[3] < 0
    assert lx[0] - lx[2] == pytest.approx(g.wheelbase) and ly[0] - ly[1] == pytest.approx(g.track)
    moved = lever_arms(Geometry(imu_position=(0.3, -0.2, 0.1)))
    assert moved[0] == pytest.approx([v - 0.3 for v in lx])
    assert moved[1] == pytest.approx([v + 0.2 for v in ly])


def test_rate_differentiator_tracks_a_ramp_and_restarts_after_a_gap():
    period, tau = 0.004, 0.02
    rates = RollPitchAcc(period, tau)
    for k in range(200):  # roll rate ramps at 2 rad/s^2, pitch rate at -1 rad/s^2
        rates.update(k * period, 2.0 * k * period, -1.0 * k * period)
    assert rates.acc == pytest.approx([2.0, -1.0], rel=1e-9)  # the low-pass has settled
    rates.update(199 * period + 2 * period, 2.0 * 201 * period, -1.0 * 201 * period)
    assert rates.acc == pytest.approx([2.0, -1.0], rel=1e-9)  # a lost sample: dt = 2 periods
    rates.update(1.0, 5.0, 5.0)  # 4 periods or more later: start over
    assert rates.acc == [0.0, 0.0]


def test_interrupt_keeps_the_value_until_the_next_sample_starts_over():
    rates = RollPitchAcc(0.004, 1e-9)
    rates.update(0.0, 0.0, 0.0)
    rates.update(0.004, 0.004, 0.0)
    assert rates.acc == pytest.approx([1.0, 0.0])
    rates.interrupt()
    assert rates.acc == pytest.approx([1.0, 0.0])
    rates.update(0.008, 0.5, 0.5)  # a jump right after the interruption is no acceleration
    assert rates.acc == [0.0, 0.0]
