"""The simulated vehicle's sensors and the frames they send (docs/design.md §2), with faults.

:func:`measure` turns a plant run into sensor values (noise from the ``[sensors]`` table, which is
the *real* sensor noise -- the estimator's ``measurement_noise`` is larger because it also covers
model error, paper section 5); :func:`build_frames` encodes them with the bus codec (E2E
Profile 1, quantisation by the DBC scaling) at their sampling instants plus a small jitter.

Timing of one 4 ms cycle k (t_k = k T_s, all senders sample at t_k)::

    BODY_IMU  t_k + j          (j uniform in [0, jitter]; its timestamp is the cycle's time)
    WHEEL_FL  t_k + 0.10 ms + j   ... WHEEL_RR t_k + 0.40 ms + j
    OBSTACLE  t_k + 0.50 ms + j   (when the scenario has an obstacle preview)
    VEHICLE_SPEED  t_k + 0.60 ms + j  every 5th cycle (20 ms)

A fault (:class:`Fault`) changes frames within [t0, t1): ``drop`` (not sent), ``stuck`` (a
signal holds its value from t0), ``burst`` (extra noise of std ``value`` on a signal), ``crc``
(CRC byte corrupted, with probability ``value``, default 1), ``repeat`` (counter not advanced),
``jump`` (counter skips ``value`` steps), ``late`` (frame delayed by ``value`` s). The target is a
message name, ``NAME.Signal`` (``stuck`` and ``burst`` only), a corner (``FL`` = WHEEL_FL) or
``*`` (every message). A spec that would change nothing -- an unknown kind, target or signal, a
``burst`` or ``late`` without a VALUE -- is refused, naming the spec and what is known
(``vdyn simulate --fault`` and ``vdyn rig --fault`` share :func:`parse_faults`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import can
import numpy as np
from numpy.typing import NDArray
from vdyn.estimator.lever_arm import RollPitchAcc, corner_accel, lever_arms
from vdyn.estimator.params import CORNERS, Geometry
from vdyn.gateway.contract import CONTRACT
from vdyn.hil.plant import PlantRun

from vdyn.config import ChecksConfig, SensorConfig
from vdyn.errors import HilError

Array = NDArray[np.float64]

SPEED_EVERY = 5  # VEHICLE_SPEED every 5th 4 ms cycle = 20 ms
OFFSETS = {"BODY_IMU": 0.0, "WHEEL_FL": 1e-4, "WHEEL_FR": 2e-4, "WHEEL_RL": 3e-4,
           "WHEEL_RR": 4e-4, "OBSTACLE": 5e-4, "VEHICLE_SPEED": 6e-4}
FAULT_KINDS = ("drop", "stuck", "burst", "crc", "repeat", "jump", "late")


@dataclass(frozen=True)
class SensorValues:
    """What the sensors read at the sample times ``t`` (N,).

    ``wheel_accel``, ``damper_defl``, ``obstacle_vel`` (N, 4); ``imu_accel``, ``roll_rate``,
    ``pitch_rate``, ``speed`` (N,)."""

    t: Array
    wheel_accel: Array
    damper_defl: Array
    imu_accel: Array
    roll_rate: Array
    pitch_rate: Array
    speed: Array
    obstacle_vel: Array
    has_obstacle: bool = False


def measure(run: PlantRun, geometry: Geometry, speed: float, sensors: SensorConfig,
            rng: np.random.Generator, obstacle_vel: Array | None = None,
            quarter: bool = False) -> SensorValues:
    """Sensor readings of a plant run. The IMU sits at ``geometry.imu_position``: its vertical
    acceleration is heave + y roll_acc - x pitch_acc (docs/design.md §3, small angles); on the
    quarter-car plant (no body rotation) it reads the FL body acceleration."""
    n = run.t.size
    x_imu, y_imu = geometry.imu_position[0], geometry.imu_position[1]
    if quarter:
        imu = run.body_acc[:, 0].copy()
    else:
        imu = run.heave_acc + y_imu * run.roll_acc - x_imu * run.pitch_acc
    s = sensors
    return SensorValues(
        t=run.t,
        wheel_accel=run.wheel_acc + s.wheel_accel_noise * rng.standard_normal((n, 4)),
        damper_defl=run.damper_deflection + s.damper_noise * rng.standard_normal((n, 4)),
        imu_accel=imu + s.body_accel_noise * rng.standard_normal(n),
        roll_rate=run.roll_rate + s.rate_noise * rng.standard_normal(n),
        pitch_rate=run.pitch_rate + s.rate_noise * rng.standard_normal(n),
        speed=np.maximum(speed + s.speed_noise * rng.standard_normal(n), 0.0),
        obstacle_vel=np.zeros((n, 4)) if obstacle_vel is None else obstacle_vel,
        has_obstacle=obstacle_vel is not None,
    )


# --- faults -----------------------------------------------------------------------------------

SENT = {m.name: m.signals for m in CONTRACT if m.direction == "in"}  # what the sensors send
VALUE_KINDS = ("stuck", "burst")  # the kinds that act on signals; the others on whole frames
#: VALUE of a kind that needs one (a burst of std 0 or a delay of 0 s would change nothing)
VALUE_RANGES = {"crc": (lambda v: 0 < v <= 1, "a probability in (0, 1]"),
                "burst": (lambda v: v > 0, "a noise std > 0"),
                "late": (lambda v: v > 0, "a delay > 0 s"),
                "jump": (lambda v: v == int(v) and 0 <= v <= 13,
                         "a whole number of skipped steps 1..13 (0 or none: 2)")}


def fault_targets() -> list[str]:
    """Every target a fault may name: ``*``, the corners, the messages the simulated sensors
    send and their signals (``NAME.Signal``)."""
    return (["*", *CORNERS, *SENT]
            + [f"{name}.{sig}" for name, sigs in SENT.items() for sig in sigs])


def _check_target(spec: str, kind: str, target: str) -> None:
    """Refuse a target no sensor sends (it would be silently ignored), naming the known ones."""
    base, _, sig = target.partition(".")
    name = f"WHEEL_{base}" if base in CORNERS else base
    if name != "*" and name not in SENT:
        raise HilError(f'fault "{spec}": unknown target "{target}" (known: *, '
                       f'{", ".join(CORNERS)}, {", ".join(SENT)}, or NAME.Signal)')
    if not sig:
        return
    if name == "*":
        raise HilError(f'fault "{spec}": name the message of the signal "{sig}" '
                       f'(NAME.Signal, e.g. BODY_IMU.AccelZ), not "*"')
    if kind not in VALUE_KINDS:
        raise HilError(f'fault "{spec}": a {kind} fault acts on whole frames: give a message '
                       f'or a corner, not the signal "{target}"')
    if sig not in SENT[name]:
        raise HilError(f'fault "{spec}": {name} has no signal "{sig}" '
                       f'(known: {", ".join(SENT[name])})')


@dataclass(frozen=True)
class Fault:
    """One injected fault (see the module docstring); ``value`` depends on the kind."""

    kind: str
    target: str
    t0: float
    t1: float
    value: float = 0.0

    def __post_init__(self) -> None:
        spec = (f"{self.kind}:{self.target}:{self.t0:g}:{self.t1:g}"
                + (f":{self.value:g}" if self.value else ""))
        if self.kind not in FAULT_KINDS:
            raise HilError(f'fault "{spec}": unknown kind "{self.kind}" '
                           f'(known: {", ".join(FAULT_KINDS)})')
        _check_target(spec, self.kind, self.target)
        if not (math.isfinite(self.t0) and self.t1 > self.t0):
            raise HilError(f'fault "{spec}": T0 must be a finite time and T1 after it')
        need = VALUE_RANGES.get(self.kind)
        if not math.isfinite(self.value) or (need is not None and not need[0](self.value)):
            raise HilError(f'fault "{spec}": VALUE must be '
                           f'{need[1] if need else "a finite number"}, not {self.value:g}')

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND:TARGET:T0:T1[:VALUE]``, e.g. ``drop:WHEEL_FL:5:5.5``, ``crc:*:0:60:0.01``."""
        parts = text.split(":")
        if len(parts) not in (4, 5):
            raise HilError(f'fault "{text}" must read KIND:TARGET:T0:T1[:VALUE]')
        try:
            nums = [float(v) for v in parts[2:]]
        except ValueError:
            raise HilError(f'fault "{text}": T0, T1 and VALUE must be numbers') from None
        value = nums[2] if len(nums) == 3 else (1.0 if parts[0] == "crc" else 0.0)
        return cls(parts[0], parts[1], nums[0], nums[1], value)

    def message(self) -> str:
        base = self.target.split(".")[0]
        return f"WHEEL_{base}" if base in CORNERS else base

    def signal(self) -> str | None:
        return self.target.split(".", 1)[1] if "." in self.target else None

    def hits(self, name: str, t: float) -> bool:
        target = self.message()
        return (target == "*" or target == name) and self.t0 <= t < self.t1


FAULT_METAVAR = "KIND:TARGET:T0:T1[:VALUE]"


def add_fault_option(parser) -> None:
    """``--fault`` of ``vdyn simulate`` and ``vdyn rig``: one syntax, one meaning."""
    parser.add_argument("--fault", action="append", default=[], metavar=FAULT_METAVAR,
                        help=f"inject a fault ({', '.join(FAULT_KINDS)}) into the simulated "
                             "frames; TARGET a message, a corner, NAME.Signal or *; repeatable")


def parse_faults(specs: Sequence[str]) -> list[Fault]:
    """The faults of ``--fault`` options; a malformed spec, an unknown kind or target is refused
    (HilError naming the spec and what is known), never silently ignored."""
    return [Fault.parse(text) for text in specs]


@dataclass
class _Sender:
    """Alive counter and stuck values of one message."""

    counter: int = 0
    stuck: dict[str, float] = field(default_factory=dict)


def _apply_value_faults(faults: Sequence[Fault], name: str, t: float, values: dict[str, float],
                        sender: _Sender, rng: np.random.Generator) -> None:
    for f in faults:
        sig = f.signal()
        if not f.hits(name, t) or f.kind not in ("stuck", "burst"):
            continue
        names = [sig] if sig else list(values)
        for s in names:
            if s not in values:
                raise HilError(f'fault "{f.kind}:{f.target}": message "{name}" has no signal '
                               f'"{s}"')
            if f.kind == "stuck":
                values[s] = sender.stuck.setdefault(f"{id(f)}.{s}", values[s])
            else:
                values[s] += f.value * rng.standard_normal()


def _frame(codec, name: str, values: dict[str, float], t: float, sender: _Sender,
           faults: Sequence[Fault], rng: np.random.Generator) -> can.Message | None:
    active = [f for f in faults if f.hits(name, t)]
    if any(f.kind == "drop" for f in active):
        return None
    _apply_value_faults(active, name, t, values, sender, rng)
    counter = sender.counter
    step = 1
    for f in active:
        if f.kind == "repeat":
            step = 0
        elif f.kind == "jump":
            step = 1 + int(f.value or 2)
    layout = codec.layout(name)
    data = codec.pack(layout, [values[s.name] for s in layout.signals], counter)
    sender.counter = (counter + step) % 15
    for f in active:
        if f.kind == "crc" and rng.random() < f.value:
            data[0] ^= 0x5A
        elif f.kind == "late":
            t += f.value
    return can.Message(timestamp=t, arbitration_id=layout.frame_id,
                       is_extended_id=layout.is_extended, dlc=layout.length, data=data)


def _cycle_values(sv: SensorValues, k: int) -> list[tuple[str, dict[str, float]]]:
    out: list[tuple[str, dict[str, float]]] = [
        ("BODY_IMU", {"AccelZ": sv.imu_accel[k], "RollRate": sv.roll_rate[k],
                      "PitchRate": sv.pitch_rate[k]})]
    for c, name in enumerate(CORNERS):
        out.append((f"WHEEL_{name}", {"Accel": sv.wheel_accel[k, c],
                                      "DamperDefl": sv.damper_defl[k, c]}))
    if sv.has_obstacle:
        out.append(("OBSTACLE", {f"Vel_{name}": sv.obstacle_vel[k, c]
                                 for c, name in enumerate(CORNERS)}))
    if k % SPEED_EVERY == 0:
        out.append(("VEHICLE_SPEED", {"Speed": sv.speed[k]}))
    return out


def build_frames(sv: SensorValues, sensors: SensorConfig, rng: np.random.Generator,
                 faults: Sequence[Fault] = (), codec=None, sample_time: float = 0.004
                 ) -> tuple[list[can.Message], list[list[can.Message]]]:
    """All frames in time order and the frames of each 4 ms cycle (by timestamp: cycle k holds
    the frames stamped in [t_k, t_k+1); a late frame lands in a later cycle)."""
    if codec is None:
        from vdyn.gateway.codec import Codec

        codec = Codec()
    senders: dict[str, _Sender] = {}
    n = sv.t.size
    jitter = sensors.jitter * rng.random((n, len(OFFSETS)))
    jitter[0, 0] = 0.0  # the first frame at t = 0: relative-time formats keep the clock
    frames: list[can.Message] = []
    for k in range(n):
        for name, values in _cycle_values(sv, k):
            # a plain float: np.float64 stamps reach loggers as "np.float64(0.0)" (.csv)
            t = float(sv.t[k] + OFFSETS[name] + jitter[k, list(OFFSETS).index(name)])
            msg = _frame(codec, name, values, t, senders.setdefault(name, _Sender()), faults,
                         rng)
            if msg is not None:
                frames.append(msg)
    frames.sort(key=lambda m: m.timestamp)
    cycles: list[list[can.Message]] = [[] for _ in range(n)]
    for msg in frames:
        k = min(int(math.floor(msg.timestamp / sample_time + 1e-9)), n - 1)
        cycles[k].append(msg)
    return frames, cycles


def corner_body_accel(sv: SensorValues, geometry: Geometry, sample_time: float,
                      tau: float = ChecksConfig.rate_filter_tau, lever_arm: bool = True) -> Array:
    """Body acceleration at each corner from the IMU (N, 4), as the frame processor forms it
    (:mod:`vdyn.estimator.lever_arm`, the same functions): paper eq. 4 (z), zdd_i = zdd_imu +
    (y_i - y_imu) phidd - (x_i - x_imu) thetadd, phidd and thetadd the backward differences of
    the rates through a first-order low-pass of time constant ``tau``
    (``checks.rate_filter_tau``). Without ``lever_arm``: the paper's approximation, the IMU value
    at every corner."""
    if not lever_arm:
        return np.repeat(sv.imu_accel[:, None], 4, axis=1)
    rates = RollPitchAcc(sample_time, tau)
    acc = np.empty((sv.t.size, 2))
    for k, sample in enumerate(zip(sv.t.tolist(), sv.roll_rate.tolist(),
                                   sv.pitch_rate.tolist(), strict=True)):
        rates.update(*sample)
        acc[k] = rates.acc
    lever_x, lever_y = (np.array(v) for v in lever_arms(geometry))
    return corner_accel(sv.imu_accel[:, None], acc[:, :1], acc[:, 1:], lever_x, lever_y)
