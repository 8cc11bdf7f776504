"""Innovation-based adaptive measurement noise: the filters' guard against model mismatch.

The quarter-car model is exact only for a corner on its own. When the body rolls or pitches (a
one-sided bump or curb) the far corner's body is moved by the other corners' forces through the
rigid body, and its measurements disagree with the model for some tenths of a second. A filter
that trusts them fully reconciles them by corrupting the wheel and road states, and its NIS gate
then resets it. Production estimators detect such inconsistency from the innovations and
de-weight the channel until it is consistent again (covariance matching, Mehra 1972; the
noise-statistics estimator of Sage & Husa 1969; compare the Huber-weighted update of Karlgaard &
Schaub 2007, whose weight min(1, c / |e|) is the one-sample form of the factor below).

Per measurement channel k (body accel, wheel accel, damper deflection), after each update that
used it, with the innovation nu_k and its predicted variance s_k under the NOMINAL R::

    s_k       = sum_i Wc_i (Y_ik - y^_k)^2 + R_k            (SR-UKF;  EKF: (H P^- H^T)_kk + R_k)
    <nu_k^2> <- <nu_k^2> + a (nu_k^2 - <nu_k^2>)            a = 1 - exp(-T_s / tau)
    <s_k>    <- <s_k>    + a (s_k    - <s_k>)

and the next update of that channel uses R_k * lambda_k with::

    lambda_k  = clip(<nu_k^2> / (kappa <s_k>), 1, lambda_max)      (1 while <s_k> = 0)

kappa = ``adaptive_r_threshold`` (how much larger than predicted the smoothed innovation power
must be before the channel is de-weighted: a consistent filter has ratio 1, a mildly
overconfident one 2-3), tau = ``adaptive_r_tau``, lambda_max = ``adaptive_r_max`` (1: the
plain filter, bit for bit); only the channels flagged in ``adaptive_r_channels`` are adapted
(lambda = 1 for the others). A filter reset clears the means (lambda = 1). The NIS and its gate
are computed with the adapted R, so a de-weighted mismatch no longer counts as divergence.

**Channel faults** (a noise burst, a drift, a stuck value of an in-range sensor) are caught by
the same innovations: a windowed per-channel NIS, the normalised innovation squared of the
channel (chi-square with 1 dof for a consistent filter) averaged over ``FAULT_TAU``::

    q_k <- q_k + g (min(nu_k^2 / s0_k, FAULT_CAP * on_k) - q_k)     g = 1 - exp(-T_s / FAULT_TAU)

with s0_k the predicted variance *before this step's process noise* (SR-UKF: the spread of the
propagated sigma points, before the redraw; EKF: (H P^- H^T)_kk - (H Q H^T)_kk; plus R_k): the
tuned road-state noise (1 cm per step) alone gives the wheel acceleration a predicted spread of
~50 m/s^2, under which a noise burst of that size would look like road.

Channel k is *faulty* from q_k > on_k (``FAULT_ON``) until q_k < ``FAULT_OFF`` * on_k; while
faulty its R is scaled by ``FAULT_LAMBDA`` (sigma x 1000: excluded from the estimate, but its
innovation is still formed and monitored, so the end of the fault is seen) and the bank reports
the channel in ``out.fault`` (the gateway reports the corner DEGRADED) until ``FAULT_HOLD``
updates after its release. An excluded channel's predicted variance grows (nothing corrects
the states it alone observes), so a lasting fault is released and re-flagged within a few
samples; the hold keeps the report steady through that. The cap bounds what one
sample can add, so q_k is back under the release level at most ln(2 FAULT_CAP) FAULT_TAU
(0.1 s) after the fault ends. on_k sits above the windowed NIS a clean channel reaches on the
shipped roads and obstacles (docs/estimator.md). With ``adaptive_r_max = 1`` faults are reported
but nothing is de-weighted (the plain filter).

The compiled kernels (:mod:`vdyn.estimator.kernels`) implement the same rules on the ``aux``
state columns ``AUX_PN`` (the three <nu^2>), ``AUX_PS`` (the three <s>), ``AUX_Q`` (q) and
``AUX_F`` (the fault flags); the constants are defined there.
"""

from __future__ import annotations

import math

import numpy as np
from vdyn.estimator.kernels import (
    FAULT_CAP,
    FAULT_HOLD,
    FAULT_LAMBDA,
    FAULT_OFF,
    FAULT_ON,
    FAULT_TAU,
)
from vdyn.estimator.params import EstimatorConfig
from vdyn.estimator.sigma_points import Array

N_Y = 3


def smoothing_gain(config: EstimatorConfig) -> float:
    """a = 1 - exp(-T_s / tau)."""
    return -math.expm1(-config.sample_time / config.adaptive_r_tau)


def fault_gain(config: EstimatorConfig) -> float:
    """g = 1 - exp(-T_s / FAULT_TAU), the fault monitor's smoothing gain."""
    return -math.expm1(-config.sample_time / FAULT_TAU)


class NoiseAdapter:
    """The per-channel smoothed innovation power and predicted variance of one corner."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.gain = smoothing_gain(config)
        self.threshold = config.adaptive_r_threshold
        self.lam_max = config.adaptive_r_max
        self.channels = config.adaptive_r_channels
        self.fault_gain = fault_gain(config)
        self.reset()

    def reset(self) -> None:
        self.pn = np.zeros(N_Y)  # <nu_k^2>
        self.ps = np.zeros(N_Y)  # <s_k>
        self.q = np.zeros(N_Y)  # windowed per-channel NIS
        self.flag = np.zeros(N_Y)  # 1 faulty, -n released and reported n more updates, 0

    @property
    def fault(self) -> np.ndarray:
        """(3,) the channels reported faulty (excluded, or released less than FAULT_HOLD
        updates ago)."""
        return self.flag != 0.0

    def scale(self, idx: np.ndarray) -> Array:
        """lambda of the channels ``idx`` (from the means before this update)."""
        lam = np.ones(idx.size)
        for c, k in enumerate(idx):
            if self.flag[k] > 0.0 and self.lam_max > 1.0:
                lam[c] = FAULT_LAMBDA
            elif self.channels[k] and self.ps[k] > 0.0:
                lam[c] = min(max(self.pn[k] / (self.threshold * self.ps[k]), 1.0), self.lam_max)
        return lam

    def observe(self, idx: np.ndarray, nu: Array, s: Array, s0: Array | None = None) -> None:
        """Fold in the innovations ``nu`` and nominal predicted variances ``s`` of ``idx``;
        ``s0`` (default ``s``): the predicted variances without this step's process noise, which
        the fault monitor normalises by."""
        s0 = s if s0 is None else s0
        for c, k in enumerate(idx):
            nu2 = nu[c] * nu[c]
            self.pn[k] += self.gain * (nu2 - self.pn[k])
            self.ps[k] += self.gain * (s[c] - self.ps[k])
            cap = FAULT_CAP * FAULT_ON[k]
            r = min(nu2 / s0[c], cap) if s0[c] > 0.0 else cap
            self.q[k] += self.fault_gain * (r - self.q[k])
            f = self.flag[k]
            if f > 0.0:
                if self.q[k] < FAULT_OFF * FAULT_ON[k]:
                    f = -float(FAULT_HOLD)
            elif self.q[k] > FAULT_ON[k]:
                f = 1.0
            elif f < 0.0:
                f += 1.0
            self.flag[k] = f


__all__ = ["NoiseAdapter", "smoothing_gain", "fault_gain", "N_Y"]
