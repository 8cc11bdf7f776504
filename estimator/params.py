"""Parameters of the observer: one quarter-car corner, the vehicle geometry, the filter settings.

Each is a frozen dataclass whose defaults are the paper's ROMO corner (Table 1) plus the values
the text does not give (documented below). Construction validates and raises
:class:`vdyn.errors.ConfigError` naming the bad key; :func:`vdyn.config.load_config` adds the
file and table to the name.

Values not in the paper (chosen, documented in docs/configuration.md "Model defaults"):

- damper map: a digressive twin-tube characteristic, rebound about 1.7x compression; slope at
  the damper 1.8 kNs/m (compression) and 3.0 kNs/m (rebound) below 0.05 m/s, i.e. about
  1.6 kNs/m at the wheel through i_wb^2 -- a damping ratio near 0.3 for the body mode;
- i_b = 0.5 1/m: the ratio grows from 0.795 to 0.835 over +-40 mm of travel (push-rod rocker);
- friction F_f,const = 40 N at the damper with epsilon_f = 0.01 m/s;
- road beta = 0.1 1/m: the road state x_g relaxes with time constant 1/(beta v), 0.5 s at 20 m/s,
  which anchors the otherwise unobservable common-mode height of body, wheel and road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vdyn.errors import ConfigError

CORNERS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
GRAVITY = 9.80665  # m/s^2, docs/design.md §3

ESTIMATOR_KINDS = ("srukf", "srukf_xo", "ekf")
MODEL_BACKENDS = ("native", "fmu")


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f'key "{name}" must be a positive number, not {value!r}', name)


def _non_negative(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f'key "{name}" must be a number >= 0, not {value!r}', name)


@dataclass(frozen=True)
class VehicleParams:
    """One corner of the quarter-vehicle model (paper section 3.2, Table 1; docs/design.md §3).

    Parameters
    ----------
    body_mass : m_b, kg
    wheel_mass : m_w, kg
    spring_stiffness : k_b, N/m (at the spring, scaled to the wheel by i_wb^2)
    tire_stiffness : k_w, N/m
    tire_damping : d_w, N s/m
    transmission_ratio : i_a, -   (eq. 1)
    transmission_slope : i_b, 1/m (eq. 1)
    friction_force : F_f,const, N (eq. 10)
    friction_epsilon : epsilon_f, m/s (eq. 10)
    road_beta : beta, 1/m (eq. 8)
    damper_velocity : characteristic points of the damper map, m/s, strictly increasing,
        positive in compression (eq. 9)
    damper_force : force at those points, N, positive pushing the body up; non-decreasing
    """

    body_mass: float = 197.5
    wheel_mass: float = 55.8
    spring_stiffness: float = 20000.0
    tire_stiffness: float = 269000.0
    tire_damping: float = 650.0
    transmission_ratio: float = 0.815
    transmission_slope: float = 0.5
    friction_force: float = 40.0
    friction_epsilon: float = 0.01
    road_beta: float = 0.1
    damper_velocity: tuple[float, ...] = (-1.0, -0.5, -0.2, -0.05, 0.0, 0.05, 0.2, 0.5, 1.0)
    damper_force: tuple[float, ...] = (
        -1700.0, -1050.0, -550.0, -150.0, 0.0, 90.0, 330.0, 620.0, 1000.0,
    )

    def __post_init__(self) -> None:
        _positive(self, "body_mass", "wheel_mass", "spring_stiffness", "tire_stiffness",
                  "transmission_ratio", "friction_epsilon")
        _non_negative(self, "tire_damping", "friction_force", "road_beta")
        if not math.isfinite(self.transmission_slope):
            raise ConfigError('key "transmission_slope" must be finite', "transmission_slope")
        v, f = self.damper_velocity, self.damper_force
        if len(v) != len(f):
            raise ConfigError(
                f'keys "damper_velocity" ({len(v)} points) and "damper_force" ({len(f)} points) '
                "must have the same length", "damper_force")
        if len(v) < 2:
            raise ConfigError('key "damper_velocity" needs at least 2 points', "damper_velocity")
        if not all(math.isfinite(a) for a in (*v, *f)):
            raise ConfigError('key "damper_force" has a non-finite point', "damper_force")
        for k in range(1, len(v)):
            if not v[k] > v[k - 1]:
                raise ConfigError(
                    f'key "damper_velocity" must be strictly increasing: point {k} ({v[k]}) '
                    f"is not above point {k - 1} ({v[k - 1]})", "damper_velocity")
            if f[k] < f[k - 1]:
                raise ConfigError(
                    f'key "damper_force" must be non-decreasing (a damper dissipates): point {k} '
                    f"({f[k]}) is below point {k - 1} ({f[k - 1]})", "damper_force")


@dataclass(frozen=True)
class Geometry:
    """The full vehicle, for the simulated plant and roll/pitch-aware body acceleration.

    Lengths in m from the centre of gravity (ISO 8855: x forward, y left, z up);
    inertias of the sprung body in kg m^2 (not in the paper: a 790 kg body of 2.5 m wheelbase).
    """

    wheelbase: float = 2.5
    track: float = 1.55
    cog_to_front_axle: float = 1.25
    imu_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cog_height: float = 0.5
    roll_inertia: float = 240.0
    pitch_inertia: float = 950.0

    def __post_init__(self) -> None:
        _positive(self, "wheelbase", "track", "roll_inertia", "pitch_inertia")
        _non_negative(self, "cog_height")
        if not 0.0 < self.cog_to_front_axle < self.wheelbase:
            raise ConfigError(
                f'key "cog_to_front_axle" must lie between 0 and the wheelbase ({self.wheelbase})'
                f", not {self.cog_to_front_axle}", "cog_to_front_axle")
        if len(self.imu_position) != 3:
            raise ConfigError('key "imu_position" must be [x, y, z]', "imu_position")

    def corner_position(self, corner: str) -> tuple[float, float]:
        """(x_i, y_i) of a wheel from the centre of gravity, m."""
        x = self.cog_to_front_axle if corner[0] == "F" else self.cog_to_front_axle - self.wheelbase
        y = self.track / 2 if corner[1] == "L" else -self.track / 2
        return x, y


@dataclass(frozen=True)
class EstimatorConfig:
    """The observer: kind, prediction-model backend, noise and sigma-point settings.

    ``process_noise`` holds the std dev per state of the discrete noise added per sample step
    (Q = diag(q^2)); ``measurement_noise`` the std devs of body accel, wheel accel, damper
    deflection (paper eq. 13). P_ini = initial_covariance_factor * Q (paper section 5).
    """

    kind: str = "srukf"
    model: str = "native"
    fmu: str = ""
    sample_time: float = 0.004
    measurement_noise: tuple[float, ...] = (0.3, 0.2, 0.001)
    # tuned by `vdyn tune` over a mix of roads, plants and perturbed vehicles
    # (hil/data/tuned_srukf.toml)
    process_noise: tuple[float, ...] = (
        1.86275e-06, 1.98957e-06, 1.06703e-07, 0.00352507, 0.0101669)
    initial_covariance_factor: float = 10.0
    sigma_alpha: float = 1.0
    sigma_beta: float = 2.0
    sigma_kappa: float = 0.0
    nis_gate_probability: float = 0.9999
    nis_reset_steps: int = 50
    integration_substeps: int = 1
    # innovation-based adaptive measurement noise (estimator/adaptive.py, docs/estimator.md):
    # R_k is scaled by lambda_k = clip(<nu_k^2> / (threshold <s_k>), 1, adaptive_r_max), the
    # means <.> smoothed with time constant adaptive_r_tau; adaptive_r_max = 1 is the plain filter
    adaptive_r_max: float = 100.0
    adaptive_r_threshold: float = 5.0
    adaptive_r_tau: float = 0.1
    adaptive_r_channels: tuple[bool, ...] = (False, False, True)  # [acc_b, acc_w, z_d]

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATOR_KINDS:
            raise ConfigError(
                f'key "kind" must be one of {", ".join(ESTIMATOR_KINDS)}, not "{self.kind}"',
                "kind")
        if self.model not in MODEL_BACKENDS:
            raise ConfigError(
                f'key "model" must be one of {", ".join(MODEL_BACKENDS)}, not "{self.model}"',
                "model")
        if self.model == "fmu" and not self.fmu:
            raise ConfigError('key "fmu" must name an FMU file when model = "fmu"', "fmu")
        _positive(self, "sample_time", "initial_covariance_factor", "sigma_alpha")
        _non_negative(self, "sigma_beta")
        if len(self.measurement_noise) != 3:
            raise ConfigError('key "measurement_noise" must have 3 entries', "measurement_noise")
        if len(self.process_noise) != 5:
            raise ConfigError('key "process_noise" must have 5 entries', "process_noise")
        for name in ("measurement_noise", "process_noise"):
            for k, s in enumerate(getattr(self, name)):
                if not (math.isfinite(s) and s > 0):
                    raise ConfigError(f'key "{name}" entry {k} must be > 0, not {s!r}', name)
        if not 0.0 < self.nis_gate_probability < 1.0:
            raise ConfigError('key "nis_gate_probability" must lie in (0, 1)',
                              "nis_gate_probability")
        if self.nis_reset_steps < 1:
            raise ConfigError('key "nis_reset_steps" must be >= 1', "nis_reset_steps")
        if self.integration_substeps < 1:
            raise ConfigError('key "integration_substeps" must be >= 1', "integration_substeps")
        for name in ("adaptive_r_max", "adaptive_r_threshold"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 1.0):
                raise ConfigError(f'key "{name}" must be a number >= 1, not {value!r}', name)
        _positive(self, "adaptive_r_tau")
        if len(self.adaptive_r_channels) != 3 or not all(
                isinstance(b, bool) for b in self.adaptive_r_channels):
            raise ConfigError('key "adaptive_r_channels" must be 3 booleans [acc_b, acc_w, z_d]',
                              "adaptive_r_channels")


__all__ = [
    "CORNERS", "GRAVITY", "ESTIMATOR_KINDS", "MODEL_BACKENDS",
    "VehicleParams", "Geometry", "EstimatorConfig",
]
