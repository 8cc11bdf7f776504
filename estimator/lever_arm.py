"""Body acceleration at the wheel corners from one body IMU: the z component of paper eq. 4.

The paper's eq. 4 moves the IMU's acceleration to corner i along the lever arm
r_i = (x_i - x_imu, y_i - y_imu, 0)::

    Delta zdd_b = [alpha_v x r_i + omega_v x (omega_v x r_i)]_z

With the body rates of BODY_IMU, omega_v = (phid, thetad, 0) (roll, pitch; docs/design.md §3 axes),
and a level lever arm, the centripetal term has no z component and the z component of
alpha_v x r_i is the corner formula of :func:`corner_accel`::

    zdd_i = zdd_imu + (y_i - y_imu) phidd - (x_i - x_imu) thetadd

Left out: a yaw rate r (it adds r (phid x_i + thetad y_i)) and a vertical lever arm dz (it adds
-(phid^2 + thetad^2) dz); BODY_IMU carries no yaw rate and the corner heights are not configured.
phidd and thetadd are not measured: :class:`RollPitchAcc` differentiates the rates and low-passes
them. The paper neglects the whole term and finds that this is what costs accuracy under
roll/pitch excitation (section 6.1, Table 3). The frame processor (per cycle) and the simulated
runs that bypass it (per sample array) use these two, so both form the corners alike.
"""

from __future__ import annotations

from typing import TypeVar

from vdyn.estimator.params import CORNERS, Geometry

T = TypeVar("T")


def lever_arms(geometry: Geometry) -> tuple[list[float], list[float]]:
    """(x_i - x_imu, y_i - y_imu) of the corners FL FR RL RR, m (vehicle axes, docs/design.md
    §3)."""
    x_imu, y_imu = geometry.imu_position[0], geometry.imu_position[1]
    pos = [geometry.corner_position(c) for c in CORNERS]
    return [x - x_imu for x, _ in pos], [y - y_imu for _, y in pos]


def corner_accel(acc_imu: T, roll_acc: T, pitch_acc: T, lever_x: T, lever_y: T) -> T:
    """zdd_i = zdd_imu + (y_i - y_imu) phidd - (x_i - x_imu) thetadd (module docstring), in
    m/s^2; floats or broadcasting NumPy arrays alike (one order of operations for both)."""
    return acc_imu + lever_y * roll_acc - lever_x * pitch_acc


class RollPitchAcc:
    """phidd, thetadd (rad/s^2) from the roll and pitch rates of successive IMU samples.

    Backward difference over whole sample periods (the IMU samples on its own clock: bus jitter
    is not in the spacing), first-order low-pass of time constant ``tau``
    (``checks.rate_filter_tau``)::

        acc += dt / (tau + dt) * ((rate - rate_prev) / dt - acc),   dt = n * period

    The first sample, and a sample 0 or more than 3 periods after the previous one, start the
    difference over with ``acc = 0``. :meth:`interrupt` (rates missing or invalid) makes the next
    sample such a start while ``acc`` keeps its value until then.
    """

    __slots__ = ("period", "tau", "prev", "acc")

    def __init__(self, period: float, tau: float) -> None:
        self.period = period
        self.tau = tau
        self.prev: tuple[float, float, float] | None = None  # (t, roll rate, pitch rate)
        self.acc = [0.0, 0.0]  # phidd, thetadd

    def update(self, t: float, roll_rate: float, pitch_rate: float) -> None:
        """Take the sample at time ``t`` (s); the result is in :attr:`acc`."""
        prev = self.prev
        self.prev = (t, roll_rate, pitch_rate)
        if prev is None:
            self.acc = [0.0, 0.0]
            return
        n = round((t - prev[0]) / self.period)
        if not 1 <= n <= 3:
            self.acc = [0.0, 0.0]
            return
        dt = n * self.period
        alpha = dt / (self.tau + dt)
        acc = self.acc
        acc[0] += alpha * ((roll_rate - prev[1]) / dt - acc[0])
        acc[1] += alpha * ((pitch_rate - prev[2]) / dt - acc[1])

    def interrupt(self) -> None:
        """The rates of this sample are missing or invalid: the next sample starts over."""
        self.prev = None


__all__ = ["lever_arms", "corner_accel", "RollPitchAcc"]
