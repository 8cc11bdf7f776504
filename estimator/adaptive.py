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

The compiled kernels (:mod:`vdyn.estimator.kernels`) implement the same rule on the ``aux`` state
columns ``AUX_PN`` (the three <nu^2>) and ``AUX_PS`` (the three <s>).
"""

from __future__ import annotations

import math

import numpy as np
from vdyn.estimator.params import EstimatorConfig
from vdyn.estimator.sigma_points import Array

N_Y = 3


def smoothing_gain(config: EstimatorConfig) -> float:
    """a = 1 - exp(-T_s / tau)."""
    return -math.expm1(-config.sample_time / config.adaptive_r_tau)


class NoiseAdapter:
    """The per-channel smoothed innovation power and predicted variance of one corner."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.gain = smoothing_gain(config)
        self.threshold = config.adaptive_r_threshold
        self.lam_max = config.adaptive_r_max
        self.channels = config.adaptive_r_channels
        self.reset()

    def reset(self) -> None:
        self.pn = np.zeros(N_Y)  # <nu_k^2>
        self.ps = np.zeros(N_Y)  # <s_k>

    def scale(self, idx: np.ndarray) -> Array:
        """lambda of the channels ``idx`` (from the means before this update)."""
        lam = np.ones(idx.size)
        for c, k in enumerate(idx):
            if self.channels[k] and self.ps[k] > 0.0:
                lam[c] = min(max(self.pn[k] / (self.threshold * self.ps[k]), 1.0), self.lam_max)
        return lam

    def observe(self, idx: np.ndarray, nu: Array, s: Array) -> None:
        """Fold in the innovations ``nu`` and nominal predicted variances ``s`` of ``idx``."""
        for c, k in enumerate(idx):
            self.pn[k] += self.gain * (nu[c] * nu[c] - self.pn[k])
            self.ps[k] += self.gain * (s[c] - self.ps[k])


__all__ = ["NoiseAdapter", "smoothing_gain", "N_Y"]
