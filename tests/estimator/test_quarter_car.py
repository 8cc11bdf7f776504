"""The quarter-car model against the paper's equations, computed by hand."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.model import rk4_step
from vdyn.estimator.params import GRAVITY, VehicleParams

P = VehicleParams()


def test_rest_is_equilibrium():
    x = np.zeros(5)
    assert np.all(qc.derivatives(x, 20.0, 0.0, P) == 0.0)
    assert np.all(qc.measurements(x, 20.0, 0.0, P) == 0.0)
    assert qc.tire_force(x, 0.0, 0.0, P) == (P.body_mass + P.wheel_mass) * GRAVITY


def test_damper_map_interpolates_and_extrapolates():
    f = qc.damper_map(np.array([0.025, -0.125, 1.5, -2.0]), P)
    np.testing.assert_allclose(f, [45.0, -350.0, 1000 + 0.5 * 760, -1700 - 1.0 * 1300])


@given(st.lists(st.floats(-0.1, 0.1), min_size=5, max_size=5), st.floats(0, 40),
       st.floats(-1, 1))
def test_equations_by_hand(xs, v, xo):
    x = np.array(xs)
    x_b, xd_b, x_w, xd_w, x_g = x
    i_wb = P.transmission_ratio + P.transmission_slope * (x_w - x_b)  # eq. 1
    F_s = P.spring_stiffness * i_wb**2 * (x_w - x_b)
    F_d = i_wb * np.interp(i_wb * (xd_w - xd_b), P.damper_velocity, P.damper_force)
    F_f = i_wb * P.friction_force * np.tanh((xd_w - xd_b) / P.friction_epsilon)
    xd_g = -P.road_beta * v * x_g + xo
    F_st = P.tire_stiffness * (x_g - x_w)
    F_dt = P.tire_damping * (xd_g - xd_w)
    dx = qc.derivatives(x, v, xo, P)
    np.testing.assert_allclose(dx, [xd_b, (F_s + F_d + F_f) / P.body_mass, xd_w,
                                    (-F_s - F_d + F_st + F_dt - F_f) / P.wheel_mass, xd_g],
                               rtol=1e-12, atol=1e-9)
    y = qc.measurements(x, v, xo, P)
    np.testing.assert_allclose(y, [dx[1], dx[3], i_wb * (x_b - x_w)], rtol=1e-12, atol=1e-12)


def test_rk4_is_fourth_order():
    # a smooth model (map kinks and the stiff tanh would spoil the order)
    p = VehicleParams(damper_velocity=(-1.0, 1.0), damper_force=(-2000.0, 2000.0),
                      friction_force=0.0)
    x0 = np.array([0.01, 0.0, -0.02, 0.3, 0.0])
    ref = rk4_step(x0, 10.0, 0.0, p, 0.004, substeps=64)
    e1 = np.abs(rk4_step(x0, 10.0, 0.0, p, 0.004, substeps=1) - ref).max()
    e2 = np.abs(rk4_step(x0, 10.0, 0.0, p, 0.004, substeps=2) - ref).max()
    assert 8.0 < e1 / e2 < 40.0  # ~16 for a 4th-order method


def test_batched_sigma_points_equal_single():
    rng = np.random.default_rng(1)
    X = rng.normal(scale=0.02, size=(11, 5))
    batched = rk4_step(X, 15.0, 0.1, P, 0.004)
    single = np.array([rk4_step(x, 15.0, 0.1, P, 0.004) for x in X])
    np.testing.assert_array_equal(batched, single)
