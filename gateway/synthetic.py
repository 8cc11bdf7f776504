"""A small synthetic sensor stream for the bus tests and ``vdyn bench`` (not the simulated world).

Four quarter cars (:mod:`vdyn.estimator.quarter_car`, RK4 at the sample time) driven by a random
road (:func:`vdyn.estimator.stimulus.road_velocity`, the project's one random-road generator,
seeded); the rear wheels see the front road ``wheelbase / v`` later
and left equals right, so the corner motions are those of a rigid body in heave and pitch and
the IMU signals are consistent with them (docs/design.md §3)::

    zdd_F = zdd - x_F thetadd,  zdd_R = zdd - x_R thetadd   ->  zdd, thetadd at the IMU

The realistic full-vehicle plant is ``hil/`` (which gateway/ never imports); this generator
only has to be consistent, fast and deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.model import NativeModel, rk4
from vdyn.estimator.params import Geometry, VehicleParams
from vdyn.estimator.stimulus import road_velocity
from vdyn.gateway.codec import Codec

WHEELS = ("WHEEL_FL", "WHEEL_FR", "WHEEL_RL", "WHEEL_RR")


@dataclass
class SyntheticRun:
    """``frames`` in time order; truth arrays (N, 4) at the cycle times ``t`` (N,)."""

    frames: list[can.Message]
    t: np.ndarray
    body_vel: np.ndarray
    wheel_vel: np.ndarray
    tire_force: np.ndarray
    speed: float


def generate(duration: float = 2.0, seed: int = 0, speed: float = 20.0,
             params: VehicleParams | None = None, geometry: Geometry | None = None,
             codec: Codec | None = None, noise: float = 1.0, amplitude: float = 0.01,
             period: float = 0.004, t0: float = 0.0, obstacle: bool = True) -> SyntheticRun:
    """Sensor frames of ``duration`` s: per period BODY_IMU at t_k, then WHEEL_FL..RR, OBSTACLE
    (0.1 ms apart), VEHICLE_SPEED every 5th period. ``noise`` scales the sensor noise (body
    0.05, wheel 0.1 m/s^2, damper 0.2 mm, rate 0.002 rad/s, speed 0.02 m/s)."""
    p = params or VehicleParams()
    g = geometry or Geometry()
    codec = codec or Codec()
    rng = np.random.default_rng(seed + 1)
    n = int(round(duration / period))
    t = t0 + period * np.arange(n)
    road = road_velocity(np.random.default_rng(seed), duration, amplitude)
    delay = g.wheelbase / speed
    x_f = g.cog_to_front_axle
    x_r = x_f - g.wheelbase
    model = NativeModel(p)
    x = np.zeros((2, 5))  # front, rear quarter car
    truth = np.zeros((3, n, 4))
    frames: list[can.Message] = []
    tr = t - t0
    xd_o_all = np.stack([road(tr), road(tr - delay) * (tr >= delay)], axis=1)
    for k in range(n):
        xd_o = xd_o_all[k]
        y = qc.measurements(x, speed, xd_o, p)  # (2, 3)
        F = qc.tire_force(x, speed, xd_o, p)
        thetadd = (y[1, 0] - y[0, 0]) / (x_f - x_r)
        zdd = y[0, 0] + x_f * thetadd
        thetad = (x[1, qc.XD_B] - x[0, qc.XD_B]) / (x_f - x_r)
        zdd_imu = zdd - g.imu_position[0] * thetadd  # no roll: y_imu does not enter
        e = rng.standard_normal(12) * noise
        tk = float(t[k])
        frames.append(codec.encode("BODY_IMU", {
            "AccelZ": zdd_imu + 0.05 * e[0], "RollRate": 0.002 * e[1],
            "PitchRate": thetad + 0.002 * e[2]}, k, tk))
        for c in range(4):
            a = c // 2
            frames.append(codec.encode(WHEELS[c], {
                "Accel": y[a, 1] + 0.1 * e[3 + c], "DamperDefl": y[a, 2] + 2e-4 * e[7 + c]},
                k, tk + 1e-4 * (c + 1)))
            truth[:, k, c] = x[a, qc.XD_B], x[a, qc.XD_W], F[a]
        if obstacle:
            frames.append(codec.encode("OBSTACLE", {
                "Vel_FL": xd_o[0], "Vel_FR": xd_o[0], "Vel_RL": xd_o[1], "Vel_RR": xd_o[1]},
                k, tk + 5e-4))
        if k % 5 == 0:
            frames.append(codec.encode("VEHICLE_SPEED", {"Speed": speed + 0.02 * e[11]},
                                       k // 5, tk + 6e-4))
        x = rk4(model, x, speed, xd_o, period)
    return SyntheticRun(frames, t, truth[0], truth[1], truth[2], speed)


__all__ = ["generate", "SyntheticRun"]
