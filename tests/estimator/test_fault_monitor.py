"""The channel fault monitor (estimator.adaptive): an in-range sensor fault is found from the
innovations of its channel (windowed per-channel NIS), the channel excluded (R x FAULT_LAMBDA),
reported in ``out.fault``, and released soon after the fault ends; compiled = NumPy."""

from __future__ import annotations

import numpy as np
import pytest
from vdyn.estimator import kernels as kn
from vdyn.estimator.bank import BACKENDS, EstimatorBank
from vdyn.estimator.params import EstimatorConfig, VehicleParams

T_S = 0.004
K0, K1 = 250, 500  # the fault: samples [K0, K1) = 1 s
SIGMA = (0.0, 50.0, 0.2)  # noise burst per channel [acc_b, acc_w, z_d] (50 m/s^2 on acc_w)


def run(backend, channel, cfg=None, n=700, seed=5, corner_run=None):
    _, Y, _, R = corner_run
    bank = EstimatorBank(cfg or EstimatorConfig(), [VehicleParams()] * 4, backend)
    rng = np.random.default_rng(seed)
    outs = []
    for k in range(n):
        y = np.tile(Y[k % len(Y)], (4, 1))
        if channel is not None and K0 <= k < K1:
            y[0, channel] += SIGMA[channel] * rng.standard_normal()
        outs.append(bank.step(y, np.ones((4, 3), bool), 20.0, np.full(4, R[k % len(R)])))
    return outs


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("channel", [1, 2])
def test_a_noise_burst_is_flagged_within_50ms_and_released(backend, channel, corner_run,
                                                           compiled_kernels):
    outs = run(backend, channel, corner_run=corner_run)
    flags = np.array([o.fault for o in outs])  # (n, 4, 3)
    assert not flags[:K0].any()  # clean data: never
    first = K0 + int(np.argmax(flags[K0:, 0, channel]))
    assert flags[first, 0, channel] and (first - K0) * T_S <= 0.05
    assert flags[first:K1, 0, channel].mean() > 0.95  # held while the fault lasts
    assert not flags[:, 1:].any()  # the other corners: never
    release = K1 + int(np.argmin(flags[K1:, 0, channel]))
    assert not flags[release:, 0, channel].any() and (release - K1) * T_S <= 0.5


@pytest.mark.parametrize("channel", [1, 2])
def test_the_flagged_channel_is_excluded(channel, corner_run, compiled_kernels):
    """The other corners see clean data: the reference. With the faulty channel excluded the
    corner stays near them and is never reset; with adaptive_r_max = 1 (reported, nothing
    de-weighted) the noise drives it metres per second off and into NIS resets."""
    def error(cfg):
        outs = run("numba", channel, cfg, corner_run=corner_run)
        assert any(o.fault[0, channel] for o in outs[K0:K1])  # reported either way
        err = np.array([o.body_vel[0] - o.body_vel[1] for o in outs[K0:K1]])
        return np.sqrt(np.mean(err**2)), sum(int(o.reset[0]) for o in outs)

    (excluded, resets), (plain, _) = error(None), error(EstimatorConfig(adaptive_r_max=1.0))
    assert resets == 0 and excluded < plain / 5


def test_compiled_fault_monitor_equals_numpy(corner_run, compiled_kernels):
    a = run("numpy", 2, n=560, corner_run=corner_run)
    b = run("numba", 2, n=560, corner_run=corner_run)
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa.fault, ob.fault)
        np.testing.assert_allclose(oa.x, ob.x, rtol=1e-9, atol=1e-12)


def test_thresholds_and_release_time():
    """Release: from the cap to FAULT_OFF x on within 0.2 s, plus the hold, within 0.5 s of
    the end of the fault."""
    g = -np.expm1(-T_S / kn.FAULT_TAU)
    steps = np.log(kn.FAULT_OFF / kn.FAULT_CAP) / np.log1p(-g)
    assert steps * T_S < 0.2 and (steps + kn.FAULT_HOLD) * T_S < 0.5
    assert len(kn.FAULT_ON) == 3 and kn.FAULT_LAMBDA >= 1e4
