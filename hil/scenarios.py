"""Named scenarios of the simulated world (``vdyn simulate --list``).

A :class:`Scenario` says which plant runs over which excitation at which speed, and which
obstacle preview (the paper's setups of section 6.2) the ``OBSTACLE`` frame carries:

- setup 1: the obstacle velocity xd_o exactly; setup 2: its shape scaled by 0.5;
  setup 3: scaled by 0.5 and 50 ms late; 0: no obstacle sender.

Obstacle scenarios repeat their event every ``period`` seconds from ``first`` on, over a smooth
(ISO A) background; a curb alternates up and down. ``table4`` is the obstacle crossing of the
paper's Table 4 (3 cm bump, 2 cm pothole, 2.5 cm curb up and down, at 10 m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vdyn.hil.roads import Obstacle

from vdyn.errors import HilError


@dataclass(frozen=True)
class Scenario:
    """One named excitation. ``kind`` "road" (driving) or "rig" (four-post sine sweep at
    standstill); ``plant`` "full" (full vehicle) or "quarter" (paper section 3.2 quarter cars,
    all four corners on the left track)."""

    name: str
    description: str
    kind: str = "road"
    road_class: str | None = "B"  # None: flat (obstacles only)
    road_model: str = "iso"  # "iso" (ISO 8608) | "eq7" (paper eq. 7)
    speed: float = 20.0
    plant: str = "full"
    events: tuple[Obstacle, ...] = ()  # templates: "at" is ignored, placed every period
    first: float = 3.0  # s, first event
    period: float = 5.0  # s between events
    obstacle_setup: int = 0
    sweep: tuple[float, float] = (0.5, 20.0)  # Hz
    rig_phase: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    duration: float = 60.0

    def obstacles(self, duration: float) -> tuple[Obstacle, ...]:
        """The events placed along the path for a run of ``duration`` s."""
        if not self.events:
            return ()
        out = []
        n = max(1, int(math.floor((duration - self.first) / self.period)) + 1)
        for k in range(n):
            t = self.first + k * self.period
            if t > duration:
                break
            ev = self.events[k % len(self.events)]
            height = ev.height
            if ev.kind == "curb" and len(self.events) == 1 and k % 2 == 1:
                height = -height  # a lone curb goes up, then down again
            out.append(Obstacle(ev.kind, t * self.speed, height, ev.length, ev.side))
        return tuple(out)


def _iso(road_class: str, speed: int, **kw: object) -> Scenario:
    name = f"iso-{road_class.lower()}-{speed}"
    return Scenario(name, f"ISO 8608 class {road_class} random road at {speed} m/s, "
                          "full vehicle", road_class=road_class, speed=float(speed), **kw)


def _event(kind: str, side: str, speed: int, height: float, length: float) -> Scenario:
    what = {"bump": f"{height * 100:.0f} cm cosine bump, {length} m long",
            "curb": f"{height * 100:.0f} cm curb up and down (tire-enveloped step)",
            "pothole": f"{height * 100:.0f} cm deep pothole, {length} m long"}[kind]
    return Scenario(f"{kind}-{side}-{speed}",
                    f"{what}, {side} side{'s' if side == 'both' else ''}, every 5 s at "
                    f"{speed} m/s on ISO A, obstacle preview setup 1",
                    road_class="A", speed=float(speed),
                    events=(Obstacle(kind, 0.0, height, length, side),), obstacle_setup=1,
                    duration=30.0)


# Moderate obstacles, as the paper's observer is built for: its tire (eq. 6) never leaves the
# road, so while a wheel flies no preview, timely or late, describes what the tire touches. At
# twice these heights the tire is off the road in 2.9 % of the samples and setups 2 and 3 tie
# on body velocity (docs/lab.md "The simulated world").
_TABLE4_EVENTS = (Obstacle("bump", 0.0, 0.03, 0.6, "both"),
                  Obstacle("pothole", 0.0, 0.02, 0.4, "both"),
                  Obstacle("curb", 0.0, 0.025, 0.0, "both"),
                  Obstacle("curb", 0.0, -0.025, 0.0, "both"))


def _table4(setup: int) -> Scenario:
    suffix = "" if setup == 1 else f"-xo{setup}"
    what = {1: "perfect preview (setup 1)", 2: "preview shape x0.5 (setup 2)",
            3: "preview x0.5 and 50 ms late (setup 3)"}[setup]
    return Scenario(f"table4{suffix}", f"paper Table 4 obstacle crossing: 3 cm bump, 2 cm "
                    f"pothole, 2.5 cm curb up/down every 2.5 s at 10 m/s on ISO A, {what}",
                    road_class="A", speed=10.0, events=_TABLE4_EVENTS, first=2.0, period=2.5,
                    obstacle_setup=setup, duration=30.0)


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    _iso("A", 30), _iso("B", 20), _iso("C", 15), _iso("D", 10), _iso("E", 5),
    _iso("B", 30), _iso("C", 10), _iso("A", 15), _iso("B", 10),
    Scenario("eq7-b-20", "paper eq. 7 road (first-order filtered noise) of ISO B level at "
             "20 m/s, full vehicle", road_model="eq7"),
    Scenario("qc-iso-b-20", "ISO B at 20 m/s, quarter-car plant of paper section 3.2",
             plant="quarter"),
    Scenario("qc-iso-c-15", "ISO C at 15 m/s, quarter-car plant of paper section 3.2",
             plant="quarter", road_class="C", speed=15.0),
    Scenario("sweep", "four-post rig sine sweep 0.5-20 Hz at standstill, posts in phase "
             "(paper section 6.1)", kind="rig", road_class=None, speed=0.0),
    Scenario("sweep-roll", "four-post rig sine sweep 0.5-20 Hz, left and right posts in "
             "antiphase (roll)", kind="rig", road_class=None, speed=0.0,
             rig_phase=(0.0, math.pi, 0.0, math.pi)),
    Scenario("sweep-pitch", "four-post rig sine sweep 0.5-20 Hz, front and rear posts in "
             "antiphase (pitch)", kind="rig", road_class=None, speed=0.0,
             rig_phase=(0.0, 0.0, math.pi, math.pi)),
    Scenario("qc-sweep", "four-post rig sine sweep 0.5-20 Hz, quarter-car plant",
             kind="rig", road_class=None, speed=0.0, plant="quarter"),
    _event("bump", "left", 8, 0.06, 0.5), _event("bump", "both", 8, 0.06, 0.5),
    _event("curb", "both", 5, 0.08, 0.0), _event("curb", "left", 5, 0.08, 0.0),
    _event("pothole", "right", 10, 0.05, 0.5), _event("pothole", "both", 10, 0.05, 0.5),
    _table4(1), _table4(2), _table4(3),
)}


def list_scenarios() -> list[Scenario]:
    """Every named scenario, in a stable order."""
    return list(SCENARIOS.values())


def get(name: str) -> Scenario:
    """The scenario called ``name``; :class:`HilError` naming the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise HilError(f'unknown scenario "{name}" (known: {", ".join(SCENARIOS)})') from None
