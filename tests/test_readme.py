"""The README's configuration reference lists every key of every table (docs/design.md §4:
every key has a documented default)."""

import dataclasses
import re
from pathlib import Path

from vdyn.estimator.params import EstimatorConfig, Geometry, VehicleParams

from vdyn.config import DEFAULT_CAN, ChecksConfig, GatewayConfig, SensorConfig, ZenohConfig

README = Path(__file__).resolve().parents[1] / "README.md"
TABLES = {"estimator": EstimatorConfig, "vehicle": VehicleParams, "vehicle.geometry": Geometry,
          "zenoh": ZenohConfig, "gateway": GatewayConfig, "checks": ChecksConfig,
          "sensors": SensorConfig}


def _rows() -> dict[tuple[str, str], str]:
    rows = re.findall(r"^\| `\[([\w.]+)\]` \| `(\w+)` \| `(.*)` \|$",
                      README.read_text(encoding="utf-8"), flags=re.M)
    return {(t, k): v for t, k, v in rows}


def _documented() -> set[tuple[str, str]]:
    return set(_rows())


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


def test_every_config_key_is_in_the_readme_reference():
    documented = _documented()
    expected = {("can", k) for k in DEFAULT_CAN}
    expected |= {(t, f.name) for t, cls in TABLES.items() for f in dataclasses.fields(cls)}
    assert expected - documented == set(), "README 'Reference' lacks these keys"
    assert documented - expected == set(), "README 'Reference' lists keys that do not exist"


def test_the_readme_reference_gives_the_actual_defaults():
    rows = _rows()
    for table, cls in TABLES.items():
        default = cls()
        for f in dataclasses.fields(cls):
            assert rows[(table, f.name)] == _toml(getattr(default, f.name)), (table, f.name)
