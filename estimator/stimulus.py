"""The benchmarks' input: four quarter cars driving a random road (paper section 5's kind of
run, not its measured roads).

Each corner's obstacle velocity xd_o (eq. 12) is a low-passed white noise; the native quarter
car (:mod:`~vdyn.estimator.quarter_car`, RK4 one step per sample) gives the measurements
y = [acc_b, acc_w, z_d] (eq. 11), plus white sensor noise of the paper's R. It feeds the timed
bank steps of ``vdyn bench`` (sections "estimator" and "fmu"); the golden log and the lab's
roads have their own generators (``gateway/synthetic.py``, ``hil/roads.py``).
"""

from __future__ import annotations

import numpy as np
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.model import rk4_step
from vdyn.estimator.params import VehicleParams

SENSOR_STD = (0.3, 0.2, 0.001)  # acc_b m/s^2, acc_w m/s^2, z_d m (the default R)


def random_road(p: VehicleParams, n: int, speed: float, seed: int,
                sample_time: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """y (n, 4, 3) and xd_o (n, 4) of four corners with parameters ``p`` at ``speed`` (m/s),
    each on its own random road (seeded: the same ``seed``, the same run)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((4, 5))
    u = np.zeros(4)
    ys = np.empty((n, 4, 3))
    us = np.empty((n, 4))
    for k in range(n):
        u = 0.9 * u + 0.1 * rng.normal(0.0, 0.5, 4)
        for c in range(4):
            x[c] = rk4_step(x[c], speed, u[c], p, sample_time)
            ys[k, c] = qc.measurements(x[c], speed, u[c], p)
        us[k] = u
    ys += rng.normal(0.0, 1.0, ys.shape) * np.array(SENSOR_STD)
    return ys, us


__all__ = ["SENSOR_STD", "random_road"]
