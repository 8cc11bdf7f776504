"""A lost wheel frame costs one sample, not a transient (road_noise_lost, SRUKF.step)."""

import numpy as np
from vdyn.estimator.bank import EstimatorBank
from vdyn.hil import runner
from vdyn.hil.simulate import simulate

from vdyn.config import load_config


def _run(run, cfg, lost):
    bank = EstimatorBank(cfg.estimator, cfg.corners, backend="numba")
    bank.warm_up()
    y, speed, xd_o = runner.bank_inputs(run, cfg)
    out = np.empty((run.t.size, 4))
    for k in range(run.t.size):
        valid = np.ones((4, 3), dtype=bool)
        valid[lost[k], 1:] = False  # as the processor forms a cycle without the wheel frame
        out[k] = bank.step(np.where(valid, y[k], 0.0), valid, float(speed[k]), xd_o[k]).body_vel
    return out


def test_one_percent_lost_wheel_frames_move_body_velocity_little():
    cfg = load_config(None)
    run = simulate("iso-b-20", 10.0, cfg, 1, encode=False)
    lost = np.random.default_rng(1).random((run.t.size, 4)) < 0.01
    clean = _run(run, cfg, np.zeros_like(lost))
    lossy = _run(run, cfg, lost)
    s = slice(250, None)
    rel = np.sqrt(np.mean((lossy[s] - clean[s]) ** 2, axis=0)) / clean[s].std(axis=0)
    assert rel.mean() < 0.06  # 12 % with q(x_g) on the lost steps, 5 % with road_noise_lost
