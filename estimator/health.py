"""Numerical health of the corner filters: when to reset, when an estimate is converged.

A corner is reset to its safe state (x = 0 static equilibrium, S_x = sqrt(P_ini)) when

1. an input is not finite (a valid measurement, the speed or the obstacle velocity): cause
   ``CAUSE_INPUT``; the step is skipped;
2. the step produced a non-finite state/factor/NIS, a state beyond ``STATE_LIMIT`` (no
   suspension moves 1 km or 1 km/s: the filter has diverged, and the outputs would overflow), or
   a non-positive-definite factor (a failed Cholesky downdate, a non-positive diagonal):
   ``CAUSE_NUMERIC``;
3. the normalised innovation squared exceeded the chi-square gate of probability
   ``nis_gate_probability`` (dof = number of measurements used) in ``nis_reset_steps``
   consecutive updates: ``CAUSE_NIS``. Steps without a measurement neither count nor clear.
   The NIS is that of the adapted measurement noise (:mod:`vdyn.estimator.adaptive`): a channel
   whose model no longer fits is first de-weighted (at most ``adaptive_r_max``), so this rule
   fires only when the mismatch outgrows that, or on a true divergence.

A legitimate obstacle (a curb strike) gives large innovations for some tens of milliseconds;
with the defaults (p = 0.9999, 50 steps = 0.2 s) the filter has re-locked long before the
count is reached, so only a filter that has truly diverged is reset (tested in
``tests/estimator/test_health.py``).

``converged`` is True once the corner has run ``CONVERGE_TIME`` without a reset (also after
start-up): the covariance has then left P_ini and settled, so the gateway reports INVALID before.
"""

from __future__ import annotations

import math

import numpy as np

# the causes and the state limit are defined with the compiled kernels, which freeze them
from vdyn.estimator.kernels import CAUSE_INPUT, CAUSE_NIS, CAUSE_NONE, CAUSE_NUMERIC, STATE_LIMIT
from vdyn.estimator.params import EstimatorConfig

CAUSE_NAMES = ("none", "input", "numeric", "nis")

CONVERGE_TIME = 0.5  # s without a reset until an estimate counts as converged


def chi2_sf(x: float, dof: int) -> float:
    """Chi-square survival function 1 - CDF in closed form for dof 1..3 (half-integer
    incomplete gamma); the complementary form keeps its precision in the far tail."""
    if x <= 0.0:
        return 1.0
    if dof == 1:
        return math.erfc(math.sqrt(x / 2.0))
    if dof == 2:
        return math.exp(-x / 2.0)
    if dof == 3:
        return math.erfc(math.sqrt(x / 2.0)) + math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)
    raise ValueError(f"dof must be 1, 2 or 3, not {dof}")


def chi2_ppf(probability: float, dof: int) -> float:
    """Quantile: the x with CDF(x) = probability, by bisection on :func:`chi2_sf`.

    Written out rather than taken from scipy.stats: scipy.stats alone would add ~60 MB and
    0.5 s to the service's start-up for three numbers."""
    tail = 1.0 - probability
    lo, hi = 0.0, 1.0
    while chi2_sf(hi, dof) > tail:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_sf(mid, dof) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return 0.5 * (lo + hi)


def nis_gates(probability: float) -> np.ndarray:
    """Chi-square gate per dof 0..3 (dof 0: never fails)."""
    gates = np.full(4, np.inf)
    gates[1:] = [chi2_ppf(probability, k) for k in (1, 2, 3)]
    return gates


def converge_steps(config: EstimatorConfig) -> int:
    """Samples of ``CONVERGE_TIME``."""
    return int(math.ceil(CONVERGE_TIME / config.sample_time - 1e-9))


def finite_inputs(y: np.ndarray, valid: np.ndarray, v: float, xd_o: float) -> bool:
    """True when every valid measurement, the speed and the obstacle velocity are finite."""
    return bool(math.isfinite(v) and math.isfinite(xd_o) and np.all(np.isfinite(y[valid])))


def factor_healthy(x: np.ndarray, S: np.ndarray, nis: float) -> bool:
    """Bounded finite state, finite NIS, finite lower factor with a positive diagonal (PD)."""
    return bool(np.all(np.abs(x) < STATE_LIMIT) and np.all(np.abs(S) < STATE_LIMIT)
                and math.isfinite(nis)
                and np.all(np.diagonal(S) > 0.0))


class Health:
    """Per-corner reset bookkeeping (the NumPy reference of the compiled kernels' logic).

    Attributes
    ----------
    fail_count : (n,) consecutive gate failures; since_reset : (n,) steps since the last reset;
    reset_counts : (n,) resets so far; last_cause : (n,) cause code of the last reset.
    """

    def __init__(self, config: EstimatorConfig, n_corner: int = 4) -> None:
        self.gates = nis_gates(config.nis_gate_probability)
        self.reset_steps = config.nis_reset_steps
        self.converge_steps = converge_steps(config)
        # one (n, 4) array, shared with the compiled kernels; the attributes are column views
        self.counters = np.zeros((n_corner, 4), dtype=np.int64)
        self.fail_count = self.counters[:, 0]
        self.since_reset = self.counters[:, 1]
        self.reset_counts = self.counters[:, 2]
        self.last_cause = self.counters[:, 3]

    def judge(self, c: int, healthy: bool, nis: float, dof: int) -> int:
        """The reset cause of corner ``c`` after a step (``CAUSE_NONE``: keep going)."""
        if not healthy:
            return CAUSE_NUMERIC
        if dof > 0:
            if nis > self.gates[dof]:
                self.fail_count[c] += 1
            else:
                self.fail_count[c] = 0
        if self.fail_count[c] >= self.reset_steps:
            return CAUSE_NIS
        return CAUSE_NONE

    def record(self, c: int, cause: int) -> None:
        """Book the outcome of a step."""
        if cause == CAUSE_NONE:
            self.since_reset[c] += 1
            return
        self.fail_count[c] = 0
        self.since_reset[c] = 0
        self.reset_counts[c] += 1
        self.last_cause[c] = cause

    def clear(self, c: int) -> None:
        """A requested reset (not counted as a fault)."""
        self.fail_count[c] = 0
        self.since_reset[c] = 0

    def converged(self) -> np.ndarray:
        return self.since_reset >= self.converge_steps


__all__ = ["Health", "nis_gates", "converge_steps", "finite_inputs", "factor_healthy",
           "CAUSE_NONE", "CAUSE_INPUT", "CAUSE_NUMERIC", "CAUSE_NIS", "CAUSE_NAMES",
           "CONVERGE_TIME", "STATE_LIMIT"]
