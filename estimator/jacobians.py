"""The EKF's prediction model and its analytic Jacobians (paper section 4.2).

The damper is taken out of the state equations and enters as a fictitious input ``u``: the map
force F_d,map evaluated at the damper speed derived from the measured deflection (see
:mod:`vdyn.estimator.ekf`). Friction is neglected. What remains is nonlinear only through the
transmission ratio i_wb(x) = i_a + i_b (x_w - x_b) (eq. 1)::

    F_s  = k_b i_wb^2 (x_w - x_b),   F_d = i_wb u,   F_st = k_w (x_g - x_w),
    xd_g = -beta v x_g + xd_o,       F_dt = d_w (xd_g - xd_w)
    f(x, u) = [xd_b, (F_s + F_d)/m_b, xd_w, (-F_s - F_d + F_st + F_dt)/m_w, xd_g]
    h(x, u) = [f_2, f_4, i_wb (x_b - x_w)]

The discrete transition Jacobian is the exact Jacobian of the RK4 step (the chain rule through
the four stages with the inputs held), not RK4 applied to the linearisation; the two agree to
O(T_s^5) but only the former is the derivative of the map the filter actually propagates.
"""

from __future__ import annotations

import numpy as np
from vdyn.estimator.params import VehicleParams
from vdyn.estimator.quarter_car import N_X, X_B, X_G, X_W, XD_B, XD_W, Array


def f_ekf(x: Array, u: float, v: float, xd_o: float, p: VehicleParams) -> Array:
    """dx/dt of the EKF model (damper force input ``u`` at the damper, N; no friction)."""
    dx = x[X_W] - x[X_B]
    i_wb = p.transmission_ratio + p.transmission_slope * dx  # eq. 1
    F_s = p.spring_stiffness * i_wb**2 * dx
    F_d = i_wb * u  # eq. 9 with the map value as input
    xd_g = -p.road_beta * v * x[X_G] + xd_o  # eq. 8 / 12
    F_st = p.tire_stiffness * (x[X_G] - x[X_W])
    F_dt = p.tire_damping * (xd_g - x[XD_W])
    return np.array([x[XD_B], (F_s + F_d) / p.body_mass, x[XD_W],
                     (-F_s - F_d + F_st + F_dt) / p.wheel_mass, xd_g])


def h_ekf(x: Array, u: float, v: float, xd_o: float, p: VehicleParams) -> Array:
    """y = [xdd_b, xdd_w, z_d] of the EKF model (eq. 11)."""
    f = f_ekf(x, u, v, xd_o, p)
    i_wb = p.transmission_ratio + p.transmission_slope * (x[X_W] - x[X_B])
    return np.array([f[XD_B], f[XD_W], i_wb * (x[X_B] - x[X_W])])


def jac_f(x: Array, u: float, v: float, p: VehicleParams) -> Array:
    """A = df/dx, (5, 5)."""
    dx = x[X_W] - x[X_B]
    i_wb = p.transmission_ratio + p.transmission_slope * dx
    g = p.spring_stiffness * (i_wb**2 + 2.0 * i_wb * p.transmission_slope * dx) + \
        p.transmission_slope * u  # d(F_s + F_d)/d(x_w - x_b)
    A = np.zeros((N_X, N_X))
    A[X_B, XD_B] = 1.0
    A[XD_B, X_B] = -g / p.body_mass
    A[XD_B, X_W] = g / p.body_mass
    A[X_W, XD_W] = 1.0
    A[XD_W, X_B] = g / p.wheel_mass
    A[XD_W, X_W] = (-g - p.tire_stiffness) / p.wheel_mass
    A[XD_W, XD_W] = -p.tire_damping / p.wheel_mass
    A[XD_W, X_G] = (p.tire_stiffness - p.tire_damping * p.road_beta * v) / p.wheel_mass
    A[X_G, X_G] = -p.road_beta * v
    return A


def jac_h(x: Array, u: float, v: float, p: VehicleParams) -> Array:
    """H = dh/dx, (3, 5)."""
    A = jac_f(x, u, v, p)
    e = x[X_B] - x[X_W]
    i_wb = p.transmission_ratio - p.transmission_slope * e
    H = np.zeros((3, N_X))
    H[0] = A[XD_B]
    H[1] = A[XD_W]
    H[2, X_B] = i_wb - p.transmission_slope * e  # d(i_wb e)/dx_b
    H[2, X_W] = -i_wb + p.transmission_slope * e
    return H


def rk4_with_jacobian(x: Array, u: float, v: float, xd_o: float, p: VehicleParams, dt: float,
                      substeps: int = 1) -> tuple[Array, Array]:
    """x(t + dt) by RK4 of :func:`f_ekf` and Phi = d x(t + dt) / d x(t), the Jacobian of the
    RK4 map itself (stage chain rule: dk_i = A(x_i) (I + c_i h dk_{i-1}))."""
    h = dt / substeps
    Phi = np.eye(N_X)
    I5 = np.eye(N_X)
    for _ in range(substeps):
        k1 = f_ekf(x, u, v, xd_o, p)
        d1 = jac_f(x, u, v, p)
        x2 = x + 0.5 * h * k1
        k2 = f_ekf(x2, u, v, xd_o, p)
        d2 = jac_f(x2, u, v, p) @ (I5 + 0.5 * h * d1)
        x3 = x + 0.5 * h * k2
        k3 = f_ekf(x3, u, v, xd_o, p)
        d3 = jac_f(x3, u, v, p) @ (I5 + 0.5 * h * d2)
        x4 = x + h * k3
        k4 = f_ekf(x4, u, v, xd_o, p)
        d4 = jac_f(x4, u, v, p) @ (I5 + h * d3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        Phi = (I5 + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)) @ Phi
    return x, Phi


__all__ = ["f_ekf", "h_ekf", "jac_f", "jac_h", "rk4_with_jacobian"]
