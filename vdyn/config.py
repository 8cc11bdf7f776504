"""One TOML file configures vdyn (docs/design.md §4).

Each table is a frozen dataclass; every key has a default, so a file holds only what it changes.
:func:`load_config` reads the file as a list of ``_load_*`` steps; an unknown key, a wrong type
or an out-of-range value raises :class:`~vdyn.errors.ConfigError` naming the file and the key::

    gateway.toml: key "vehicle.FL.body_mass" must be a positive number, not -1.0

Tables: ``[can]`` (passed to ``can.Bus``; any python-can keyword), ``[estimator]``,
``[vehicle]`` with ``[vehicle.FL]`` ... overrides and ``[vehicle.geometry]``, ``[zenoh]``.
A package that needs more keys adds a dataclass here and a field on :class:`Config`.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vdyn.errors import ConfigError
from vdyn.estimator.params import CORNERS, EstimatorConfig, Geometry, VehicleParams


@dataclass(frozen=True)
class ZenohConfig:
    """Monitoring over Zenoh (docs/design.md §6). Scouting is always off: endpoints are
    explicit, and the defaults stay on loopback."""

    enabled: bool = True
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    key_prefix: str = "vdyn/romo"

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f'key "mode" must be peer, client or router, not "{self.mode}"',
                              "mode")
        if not self.key_prefix or self.key_prefix.startswith("/") or self.key_prefix.endswith("/"):
            raise ConfigError(f'key "key_prefix" is not a Zenoh key expression: '
                              f'"{self.key_prefix}"', "key_prefix")


@dataclass(frozen=True)
class GatewayConfig:
    """The live shell of ``vdyn gateway`` (real-time options, watchdog, reconnection).

    ``affinity``: CPUs to pin the process to (empty: leave as is); ``priority``: SCHED_FIFO
    priority 1..99 (0: normal scheduling); ``lock_memory``: mlockall. Each is applied when
    permitted and reported (harmless otherwise). ``stale_after``: seconds without a completed
    cycle after which the service is unhealthy (no WATCHDOG=1, status INVALID);
    ``reconnect_min``/``reconnect_max``: backoff bounds (s) when the bus is lost;
    ``status_period``: seconds between two Zenoh status messages."""

    affinity: tuple[int, ...] = ()
    priority: int = 0
    lock_memory: bool = False
    stale_after: float = 0.5
    reconnect_min: float = 0.05
    reconnect_max: float = 0.5
    status_period: float = 0.5

    def __post_init__(self) -> None:
        if any(c < 0 for c in self.affinity):
            raise ConfigError('key "affinity" must list CPU numbers >= 0', "affinity")
        if not 0 <= self.priority <= 99:
            raise ConfigError(f'key "priority" must be 0..99, not {self.priority}', "priority")
        for key in ("stale_after", "reconnect_min", "reconnect_max", "status_period"):
            if not getattr(self, key) > 0:
                raise ConfigError(f'key "{key}" must be a positive number, not '
                                  f'{getattr(self, key)}', key)
        if self.reconnect_max < self.reconnect_min:
            raise ConfigError('key "reconnect_max" must be >= reconnect_min', "reconnect_max")


@dataclass(frozen=True)
class SensorConfig:
    """The simulated vehicle's sensors (``vdyn simulate``/``rig``/``eval``, hil/sensors.py).

    Std devs of the *real* sensor noise (m/s^2, m, rad/s, m/s): smaller than the estimator's
    ``measurement_noise`` (0.3, 0.2, 0.001 in the paper), which also covers model error.
    ``jitter``: timestamp jitter (s, uniform in [0, jitter]); ``seed``: default random seed."""

    body_accel_noise: float = 0.05
    wheel_accel_noise: float = 0.1
    damper_noise: float = 2e-4
    rate_noise: float = 0.002
    speed_noise: float = 0.02
    jitter: float = 2e-5
    seed: int = 1

    def __post_init__(self) -> None:
        for key in ("body_accel_noise", "wheel_accel_noise", "damper_noise", "rate_noise",
                    "speed_noise", "jitter"):
            value = getattr(self, key)
            if not value >= 0:
                raise ConfigError(f'key "{key}" must be a number >= 0, not {value!r}', key)
        if self.jitter >= 1e-3:
            raise ConfigError(f'key "jitter" must be below 1 ms, not {self.jitter}', "jitter")


@dataclass(frozen=True)
class ChecksConfig:
    """Input checks and cycle formation of the frame processor (gateway/checks.py,
    gateway/processor.py; docs/bus.md). Times in s.

    ``timeout_factor``: a message is lost after this many cycle times without a usable frame;
    ``max_delta_counter``: largest alive-counter step still accepted (frames lost between);
    ``max_bad_frames``: bad-frame hysteresis (opendbc MAX_BAD_COUNTER): a message with this many
    more bad than good frames is unhealthy until good frames bring the count down;
    ``stuck_frames``: identical raw values of a moving sensor for this many frames = stuck (0 off);
    ``recover_cycles``: clean cycles before a corner goes back from DEGRADED to OK;
    ``speed_hold``: a stale speed is held this long, then ``fallback_speed`` (m/s) is used;
    ``bind_early``: a frame this much before its BODY_IMU belongs to that IMU's cycle;
    ``close_after``: a cycle closes this long after its BODY_IMU with what it has;
    ``imu_grace``: this long past the expected BODY_IMU a cycle starts without it;
    ``max_gap``: a silence longer than this resets the filters instead of filling cycles;
    ``rate_filter_tau``: time constant of the low-pass on the differentiated roll/pitch rates."""

    timeout_factor: float = 3.0
    max_delta_counter: int = 2
    max_bad_frames: int = 5
    stuck_frames: int = 50
    recover_cycles: int = 10
    speed_hold: float = 0.5
    fallback_speed: float = 15.0
    bind_early: float = 0.0005
    close_after: float = 0.003
    imu_grace: float = 0.002
    max_gap: float = 1.0
    rate_filter_tau: float = 0.004

    def __post_init__(self) -> None:
        for key in ("timeout_factor", "speed_hold", "close_after", "imu_grace", "max_gap",
                    "rate_filter_tau"):
            if not getattr(self, key) > 0:
                raise ConfigError(f'key "{key}" must be a positive number, not '
                                  f'{getattr(self, key)!r}', key)
        for key in ("fallback_speed", "bind_early"):
            if not getattr(self, key) >= 0:
                raise ConfigError(f'key "{key}" must be a number >= 0, not '
                                  f'{getattr(self, key)!r}', key)
        if not 1 <= self.max_delta_counter <= 13:
            raise ConfigError('key "max_delta_counter" must be 1..13', "max_delta_counter")
        for key in ("max_bad_frames", "recover_cycles"):
            if getattr(self, key) < 1:
                raise ConfigError(f'key "{key}" must be >= 1', key)
        if self.stuck_frames < 0:
            raise ConfigError('key "stuck_frames" must be >= 0 (0: off)', "stuck_frames")


DEFAULT_CAN: Mapping[str, Any] = {"interface": "socketcan", "channel": "can0", "bitrate": 1000000}


@dataclass(frozen=True)
class Config:
    """The whole configuration. ``corners`` holds the four corners' parameters (FL FR RL RR),
    ``vehicle`` the common table they start from."""

    can: Mapping[str, Any] = field(default_factory=lambda: dict(DEFAULT_CAN))
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    corners: tuple[VehicleParams, ...] = field(
        default_factory=lambda: tuple(VehicleParams() for _ in CORNERS))
    geometry: Geometry = field(default_factory=Geometry)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    gateway: GatewayConfig = field(default_factory=GatewayConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    checks: ChecksConfig = field(default_factory=ChecksConfig)
    source: str = "<defaults>"


# --- generic table -> dataclass ---------------------------------------------------------------

def _convert(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f'key "{key}" must be true or false, not {value!r}', key)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f'key "{key}" must be an integer, not {value!r}', key)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f'key "{key}" must be a number, not {value!r}', key)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f'key "{key}" must be a string, not {value!r}', key)
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f'key "{key}" must be an array, not {value!r}', key)
        args = typing.get_args(tp)
        item = args[0] if len(args) == 2 and args[1] is Ellipsis else None
        if item is None and len(args) != len(value):
            raise ConfigError(f'key "{key}" must have {len(args)} entries, not {len(value)}',
                              key)
        return tuple(_convert(v, item if item is not None else args[k], f"{key}[{k}]")
                     for k, v in enumerate(value))
    raise ConfigError(f'key "{key}" has a type vdyn cannot read ({tp})', key)


def from_table(cls: type, table: Mapping[str, Any], prefix: str = "",
               base: Any = None) -> Any:
    """Build the frozen dataclass ``cls`` from a TOML table; keys missing from the table come
    from ``base`` (an instance) or the defaults. Errors name ``prefix.key``."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    where = f"{prefix}." if prefix else ""
    for key in table:
        if key not in names:
            known = ", ".join(sorted(names))
            raise ConfigError(f'unknown key "{where}{key}" (known: {known})', f"{where}{key}")
    values = {k: _convert(v, hints[k], f"{where}{k}") for k, v in table.items()}
    try:
        return dataclasses.replace(base, **values) if base is not None else cls(**values)
    except ConfigError as err:
        key = f"{where}{err.key}" if err.key else prefix
        raise ConfigError(str(err).replace(f'"{err.key}"', f'"{key}"', 1), key) from err


# --- the file ---------------------------------------------------------------------------------

_TABLES = ("can", "estimator", "vehicle", "zenoh", "gateway", "sensors", "checks")


def _load_can(doc: Mapping[str, Any]) -> dict[str, Any]:
    table = doc.get("can", {})
    if not isinstance(table, Mapping):
        raise ConfigError('"can" must be a table', "can")
    can = dict(DEFAULT_CAN)
    can.update(table)
    return can


def _load_vehicle(doc: Mapping[str, Any]) -> tuple[VehicleParams, tuple[VehicleParams, ...],
                                                   Geometry]:
    table = dict(doc.get("vehicle", {}))
    geometry = from_table(Geometry, table.pop("geometry", {}), "vehicle.geometry")
    overrides = {c: table.pop(c) for c in CORNERS if c in table}
    base = from_table(VehicleParams, table, "vehicle")
    corners = tuple(from_table(VehicleParams, overrides.get(c, {}), f"vehicle.{c}", base=base)
                    for c in CORNERS)
    return base, corners, geometry


def config_from_dict(doc: Mapping[str, Any], source: str = "<dict>") -> Config:
    """A :class:`Config` from an already parsed document (a dict shaped like the TOML file)."""
    try:
        for key in doc:
            if key not in _TABLES:
                raise ConfigError(f'unknown table "{key}" (known: {", ".join(_TABLES)})', key)
        can = _load_can(doc)
        estimator = from_table(EstimatorConfig, doc.get("estimator", {}), "estimator")
        vehicle, corners, geometry = _load_vehicle(doc)
        zenoh = from_table(ZenohConfig, doc.get("zenoh", {}), "zenoh")
        gateway = from_table(GatewayConfig, doc.get("gateway", {}), "gateway")
        sensors = from_table(SensorConfig, doc.get("sensors", {}), "sensors")
        checks = from_table(ChecksConfig, doc.get("checks", {}), "checks")
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}", err.key) from err
    return Config(can=can, estimator=estimator, vehicle=vehicle, corners=corners,
                  geometry=geometry, zenoh=zenoh, gateway=gateway, sensors=sensors, checks=checks,
                  source=source)


def load_config(path: str | Path | None) -> Config:
    """Read a TOML configuration file; ``None`` gives the defaults.

    ``estimator.fmu`` comes out resolved against the file's folder (docs/design.md §4), the
    path every later step opens as it is."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the configuration: {err.strerror}") from err
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    config = config_from_dict(doc, str(path))
    if config.estimator.fmu:  # resolved here, once; the bank opens exactly this path
        fmu = str(_relative_to_file(config.estimator.fmu, path))
        config = dataclasses.replace(config, estimator=dataclasses.replace(
            config.estimator, fmu=fmu))
    return config


def _relative_to_file(name: str, source: Path) -> Path:
    """A path named in the file ``source``: ``~`` expanded, a relative path taken relative to
    the folder of ``source``, an absolute one as it is."""
    path = Path(name).expanduser()
    return path if path.is_absolute() else source.parent / path
