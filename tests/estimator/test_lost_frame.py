"""A lost wheel frame costs one sample, not a transient (road_noise_lost, SRUKF.step; the
EKF: xdd_b only with z_d, the damper input from the estimate without z_d, EKF.step)."""

import dataclasses

import numpy as np
import pytest
from vdyn.estimator.bank import EstimatorBank
from vdyn.hil import runner
from vdyn.hil.evaluate import tuned_noise
from vdyn.hil.simulate import simulate

from vdyn.config import load_config


def _run(run, cfg, lost, channels=slice(1, None), backend="numba"):
    bank = EstimatorBank(cfg.estimator, cfg.corners, backend=backend)
    bank.warm_up()
    y, speed, xd_o = runner.bank_inputs(run, cfg)
    out = np.empty((run.t.size, 4))
    for k in range(run.t.size):
        valid = np.ones((4, 3), dtype=bool)
        row = valid[lost[k]]
        row[:, channels] = False  # as the processor forms a cycle without the wheel frame
        valid[lost[k]] = row
        out[k] = bank.step(np.where(valid, y[k], 0.0), valid, float(speed[k]), xd_o[k]).body_vel
    return out


def _ekf_body_velocity_moved(channels, backend="numba"):
    """RMS(lost - clean) / spread of the EKF's (tuned Q) body velocity, mean of the corners, 1 %
    of the wheel frames' ``channels`` lost on a 10 s ISO B road."""
    cfg = load_config(None)
    est = dataclasses.replace(cfg.estimator, kind="ekf", process_noise=tuned_noise("ekf"))
    cfg = dataclasses.replace(cfg, estimator=est)
    run = simulate("iso-b-20", 10.0, cfg, 1, encode=False)
    lost = np.random.default_rng(1).random((run.t.size, 4)) < 0.01
    clean = _run(run, cfg, np.zeros_like(lost), channels, backend)
    lossy = _run(run, cfg, lost, channels, backend)
    s = slice(250, None)
    rel = np.sqrt(np.mean((lossy[s] - clean[s]) ** 2, axis=0)) / clean[s].std(axis=0)
    return rel.mean()


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ekf_lost_wheel_frames_move_body_velocity_little(backend):
    # 20 s, three roads: 58-75 % when xdd_b updated the EKF alone, 10-11 % now; what is left is
    # the lost xdd_w sample (an exact damper input on the lost steps leaves 12 %)
    assert _ekf_body_velocity_moved(slice(1, None), backend) < 0.15


def test_ekf_lost_damper_deflection_costs_one_sample():
    # z_d alone lost (its signal invalid): 11-16 % with the held rate and xdd_b alone, 2-3 % now
    assert _ekf_body_velocity_moved([2]) < 0.06


def test_one_percent_lost_wheel_frames_move_body_velocity_little():
    cfg = load_config(None)
    run = simulate("iso-b-20", 10.0, cfg, 1, encode=False)
    lost = np.random.default_rng(1).random((run.t.size, 4)) < 0.01
    clean = _run(run, cfg, np.zeros_like(lost))
    lossy = _run(run, cfg, lost)
    s = slice(250, None)
    rel = np.sqrt(np.mean((lossy[s] - clean[s]) ** 2, axis=0)) / clean[s].std(axis=0)
    assert rel.mean() < 0.06  # 12 % with q(x_g) on the lost steps, 5 % with road_noise_lost
