"""The parameters' own rules (estimator/params.py, estimator/bounds.py): ranges written beside
the fields, the damper map's shape and signs, the RK4 stability rule, the FMU contract's size."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from vdyn.estimator.bounds import Bound, bound_of, check_bounds
from vdyn.estimator.fmu import contract
from vdyn.estimator.model import rk4_step
from vdyn.estimator.params import (
    MAX_DAMPER_POINTS,
    EstimatorConfig,
    Geometry,
    VehicleParams,
    rk4_amplification,
    substeps_needed,
)

from vdyn.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def test_the_damper_map_size_is_the_fmu_contracts():
    header = (ROOT / "estimator" / "fmu" / "src" / "quarter_car.h").read_text()
    c_size = int(re.search(r"#define QC_MAX_POINTS (\d+)", header).group(1))
    assert MAX_DAMPER_POINTS == contract.MAX_POINTS == c_size
    v = tuple(0.1 * k for k in range(MAX_DAMPER_POINTS))
    VehicleParams(damper_velocity=v, damper_force=v)
    v = (*v, 0.1 * MAX_DAMPER_POINTS)
    with pytest.raises(ConfigError, match="damper_velocity.*2..32 entries"):
        VehicleParams(damper_velocity=v, damper_force=v)


@pytest.mark.parametrize("v, f, key, words", [
    ((0.0,), (0.0,), "damper_velocity", "2..32 entries"),
    ((0.0, 1.0), (0.0, 1.0, 2.0), "damper_force", "same length"),
    ((0.0, 1.0, 0.5), (0.0, 1.0, 2.0), "damper_velocity", "strictly increasing"),
    ((0.0, 1.0), (5.0, 1.0), "damper_force", "non-decreasing"),
    ((-1.0, 1.0), (100.0, 300.0), "damper_force", "wrong sign"),     # pushes in rebound
    ((-1.0, 0.0, 1.0), (-100.0, 10.0, 300.0), "damper_force", "wrong sign"),  # force at rest
    ((-1.0, math.nan), (-1.0, 1.0), "damper_velocity", "finite"),
])
def test_a_damper_map_the_model_cannot_use_is_refused(v, f, key, words):
    with pytest.raises(ConfigError, match=words) as err:
        VehicleParams(damper_velocity=v, damper_force=f)
    assert err.value.key == key


def test_direct_construction_is_checked_like_the_file():
    for cls, key, bad in ((VehicleParams, "body_mass", math.nan),
                          (VehicleParams, "body_mass", "197.5"),
                          (EstimatorConfig, "integration_substeps", 1.5),
                          (EstimatorConfig, "integration_substeps", True),
                          (EstimatorConfig, "sigma_kappa", -5.0),
                          (Geometry, "imu_position", (0.0, 0.0, math.inf)),
                          (Geometry, "imu_position", (0.0, 2.0, 0.0))):
        with pytest.raises(ConfigError) as err:
            cls(**{key: bad})
        assert err.value.key == key, (key, bad, str(err.value))


def test_a_bound_describes_itself():
    b = Bound(0, 5000.0, open_low=True, unit="kg")
    assert b.text() == "(0, 5000] kg" and b.inside(1.0) and not b.inside(0.0)
    per_entry = Bound((1e-4, 1e-6), (30.0, 0.15), unit=("m/s^2", "m"), length=(2, 2))
    assert per_entry.text() == "[[0.0001, 30] m/s^2; [1e-06, 0.15] m], 2 entries"
    fields = {f.name: f for f in VehicleParams.__dataclass_fields__.values()}
    assert bound_of(fields["body_mass"]).text() == "(0, 5000] kg"


def test_check_bounds_names_the_entry():
    p = VehicleParams()
    object.__setattr__(p, "damper_force", (*p.damper_force[:-1], math.inf))
    with pytest.raises(ConfigError, match=r'"damper_force" entry 8 must be a finite number'):
        check_bounds(p)


def free_response(p: VehicleParams, substeps: int, seconds: float = 4.0) -> float:
    """|xd_w - xd_b| after ``seconds`` of the nonlinear corner released from a 1 cm wheel
    offset, RK4 with ``substeps`` per 4 ms (the filters' integration)."""
    x = np.array([0.0, 0.0, 0.01, 0.0, 0.0])
    for _ in range(int(round(seconds / 0.004))):
        for _ in range(substeps):
            x = rk4_step(x, 20.0, 0.0, p, 0.004 / substeps)
    return abs(x[3] - x[1])


def test_the_stability_rule_predicts_the_integration():
    """A 5 kg wheel: the rule asks for 2 sub-steps at 4 ms; with 1 the nonlinear corner never
    comes to rest (it chatters at about 1 cm/s), with 2 it settles like the default corner."""
    light = VehicleParams(wheel_mass=5.0)
    assert rk4_amplification(VehicleParams(), 0.004) <= 1.0
    assert substeps_needed(VehicleParams(), EstimatorConfig()) == 1
    assert substeps_needed(light, EstimatorConfig()) == 2
    assert free_response(light, 1) > 5e-3
    assert free_response(light, 2) < 1e-5 and free_response(VehicleParams(), 1) < 1e-5
    assert substeps_needed(VehicleParams(wheel_mass=0.2), EstimatorConfig()) is None
    # the EKF's model has the damper as an input: only springs and tire limit its step
    assert substeps_needed(light, EstimatorConfig(kind="ekf")) == 1
