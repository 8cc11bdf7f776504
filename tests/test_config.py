"""The configuration contract (docs/design.md §4): defaults, overrides, errors naming the key."""

import pytest
from vdyn.estimator.params import VehicleParams

from vdyn.config import config_from_dict, load_config
from vdyn.errors import ConfigError


def test_defaults_are_the_romo_corner():
    cfg = load_config(None)
    assert cfg.vehicle.body_mass == 197.5 and cfg.vehicle.tire_stiffness == 269000.0
    assert cfg.estimator.sample_time == 0.004
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert len(cfg.corners) == 4


def test_file_holds_only_what_it_changes(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text('[can]\ninterface = "virtual"\n[vehicle]\nbody_mass = 210\n'
                 '[vehicle.RL]\nwheel_mass = 60.0\n[vehicle.geometry]\ntrack = 1.6\n')
    cfg = load_config(f)
    assert cfg.can["interface"] == "virtual" and cfg.can["bitrate"] == 1000000
    assert [c.body_mass for c in cfg.corners] == [210.0] * 4
    assert [c.wheel_mass for c in cfg.corners] == [55.8, 55.8, 60.0, 55.8]
    assert cfg.geometry.track == 1.6


@pytest.mark.parametrize("doc, key", [
    ({"vehicle": {"body_mas": 1.0}}, "vehicle.body_mas"),
    ({"vehicle": {"body_mass": -1.0}}, "vehicle.body_mass"),
    ({"vehicle": {"FL": {"wheel_mass": 0.0}}}, "vehicle.FL.wheel_mass"),
    ({"vehicle": {"damper_velocity": [0.0, 1.0, 0.5], "damper_force": [0.0, 1.0, 2.0]}},
     "vehicle.damper_velocity"),
    ({"vehicle": {"damper_velocity": [0.0, 1.0], "damper_force": [5.0, 1.0]}},
     "vehicle.damper_force"),
    ({"estimator": {"kind": "pf"}}, "estimator.kind"),
    ({"estimator": {"process_noise": [1.0, 2.0]}}, "estimator.process_noise"),
    ({"estimator": {"sample_time": "4ms"}}, "estimator.sample_time"),
    ({"zenoh": {"enabled": 1}}, "zenoh.enabled"),
    ({"vehicle": {"geometry": {"cog_to_front_axle": 3.0}}}, "vehicle.geometry.cog_to_front_axle"),
    ({"extra": {}}, "extra"),
])
def test_bad_key_is_named(doc, key):
    with pytest.raises(ConfigError) as err:
        config_from_dict(doc, "x.toml")
    assert err.value.key == key
    assert f'"{key}"' in str(err.value) and str(err.value).startswith("x.toml: ")


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_config(bad)


def test_vehicle_params_validate_directly():
    with pytest.raises(ConfigError, match="spring_stiffness"):
        VehicleParams(spring_stiffness=0.0)
