"""Monitoring over Zenoh (docs/design.md §6), off the CAN critical section.

Keys under ``key_prefix``:

- ``<prefix>/wheel/<FL|FR|RL|RR>/state``: JSON per cycle: ``t`` (s, the cycle's BODY_IMU
  timestamp), ``body_vel``, ``wheel_vel`` (m/s), ``tire_force`` (N), ``status`` (the value of
  :class:`~vdyn.gateway.status.CornerStatus`: 0 OK, 1 DEGRADED, 2 INVALID), ``state``
  [x_b, xd_b, x_w, xd_w, x_g], ``std`` (same order), ``cycle``, ``latency_us``;
- ``<prefix>/status``: JSON health at least once a second: ``status`` (a CornerStatus name),
  ``bus`` (up/lost), ``cycles``, ``rate_hz``, ``latency_us`` {p50, p99, max} over the last
  seconds, ``counters`` (the frame processor's counters: rejections by cause, resets...),
  ``foreign_outputs`` ({message: frames} of VDYN_* frames this vdyn did not send: a second
  sender on its outputs, :mod:`vdyn.gateway.foreign`; ``{}`` none), ``published``,
  ``dropped``;
- ``<prefix>/alive``: a liveliness token while the service runs.

The shell only appends the cycle to a bounded deque (one atomic operation, no lock, no thread
wake-up); a thread drains it every ``period`` (10 ms), turns the cycles into JSON and puts them
with congestion control DROP. A full deque drops the oldest (counted). Zenoh failing to open or
to put is logged once and never reaches the CAN path. Every session opened by vdyn has multicast
scouting and gossip off and explicit endpoints.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from vdyn.estimator.params import CORNERS

from vdyn.config import ZenohConfig

log = logging.getLogger(__name__)


def zenoh_config(zc: ZenohConfig, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None) -> Any:
    """A ``zenoh.Config`` from the ``[zenoh]`` table: its mode and endpoints (or the given ones),
    multicast scouting and gossip always off."""
    import zenoh
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(zc.mode))
    cfg.insert_json5("listen/endpoints", json.dumps(list(zc.listen if listen is None else listen)))
    cfg.insert_json5("connect/endpoints",
                     json.dumps(list(zc.connect if connect is None else connect)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    return cfg


class Publisher(Protocol):
    """What the daemon needs from monitoring (tests substitute a recorder)."""

    def start(self) -> None: ...
    def cycle(self, result: Any, latency_us: float) -> None: ...
    def health(self, doc: Mapping[str, Any]) -> None: ...
    def stop(self) -> None: ...


class NullPublisher:
    """Monitoring disabled (``[zenoh] enabled = false``)."""

    def start(self) -> None: ...
    def cycle(self, result: Any, latency_us: float) -> None: ...
    def health(self, doc: Mapping[str, Any]) -> None: ...
    def stop(self) -> None: ...


_STATE = ('{"t":%.6f,"corner":"%s","body_vel":%.6g,"wheel_vel":%.6g,"tire_force":%.6g,'
          '"status":%d,"state":[%.6g,%.6g,%.6g,%.6g,%.6g],"std":[%.6g,%.6g,%.6g,%.6g,%.6g],'
          '"cycle":%d,"latency_us":%.1f}')


def state_json(result: Any, corner: int, cycle: int, latency_us: float) -> str:
    """:func:`state_doc` as JSON text, formatted directly (a few µs instead of json.dumps of
    a dict); a value that is not finite goes through :func:`state_doc` (null)."""
    x, std = result.x[corner], result.std[corner]
    values = (float(result.t), CORNERS[corner], float(result.body_vel[corner]),
              float(result.wheel_vel[corner]), float(result.tire_force[corner]),
              int(result.status[corner]), *map(float, x), *map(float, std), cycle,
              float(latency_us))
    if all(math.isfinite(v) for v in values if isinstance(v, float)):
        return _STATE % values
    return json.dumps(state_doc(result, corner, cycle, latency_us))


def _num(v: Any) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def state_doc(result: Any, corner: int, cycle: int, latency_us: float) -> dict[str, Any]:
    """The JSON object of ``<prefix>/wheel/<C>/state`` for one corner of a CycleResult
    (a value that is not finite becomes null)."""
    return {"t": float(result.t), "corner": CORNERS[corner],
            "body_vel": _num(result.body_vel[corner]),
            "wheel_vel": _num(result.wheel_vel[corner]),
            "tire_force": _num(result.tire_force[corner]),
            "status": int(result.status[corner]),
            "state": [_num(v) for v in result.x[corner]],
            "std": [_num(v) for v in result.std[corner]],
            "cycle": cycle, "latency_us": round(float(latency_us), 1)}


class ZenohPublisher:
    """Publishes cycles and health from a thread; see the module docstring."""

    def __init__(self, zc: ZenohConfig, maxsize: int = 1024, window: int = 1250,
                 period: float = 0.01) -> None:
        self.zc = zc
        self.period = period
        self._queue: deque[tuple[str, Any, Any]] = deque(maxlen=maxsize)
        self._stop = threading.Event()
        self.submitted = self.taken = 0
        self._thread: threading.Thread | None = None
        self._session: Any = None
        self._token: Any = None
        self._pubs: list[Any] = []
        self._status_pub: Any = None
        self._latency: deque[float] = deque(maxlen=window)  # ~5 s of cycles at 250 Hz
        self._times: deque[float] = deque(maxlen=window)
        self.published = 0
        self.errors = 0
        self.cycles = 0

    def start(self) -> None:
        import zenoh
        try:
            self._session = zenoh.open(zenoh_config(self.zc))
            prefix = self.zc.key_prefix
            drop = zenoh.CongestionControl.DROP
            self._pubs = [self._session.declare_publisher(f"{prefix}/wheel/{c}/state",
                                                          congestion_control=drop)
                          for c in CORNERS]
            self._status_pub = self._session.declare_publisher(f"{prefix}/status",
                                                               congestion_control=drop)
            self._token = self._session.liveliness().declare_token(f"{prefix}/alive")
        except Exception as err:  # zenoh raises its own ZError; monitoring must not stop CAN
            log.error("Zenoh disabled: cannot open the session on %s: %s",
                      list(self.zc.listen) + list(self.zc.connect), err)
            self._close_session()
            return
        self._thread = threading.Thread(target=self._run, name="zenoh-publisher", daemon=True)
        self._thread.start()

    def cycle(self, result: Any, latency_us: float) -> None:
        self._put(("cycle", result, latency_us))

    def health(self, doc: Mapping[str, Any]) -> None:
        self._put(("health", dict(doc), None))

    def _put(self, item: tuple[str, Any, Any]) -> None:
        if self._thread is not None:
            self._queue.append(item)           # atomic; a full deque drops its oldest
            self.submitted += 1

    @property
    def dropped(self) -> int:
        return max(0, self.submitted - self.taken - len(self._queue))

    def stop(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(1.0)
            self._thread = None
        self._close_session()

    def _close_session(self) -> None:
        for obj in [self._token, self._status_pub, *self._pubs]:
            if obj is not None:
                try:
                    obj.undeclare()
                except Exception as err:  # already gone with a broken session
                    log.debug("zenoh undeclare: %s", err)
        self._token, self._status_pub, self._pubs = None, None, []
        if self._session is not None:
            try:
                self._session.close()
            except Exception as err:
                log.debug("zenoh close: %s", err)
            self._session = None

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self._drain()
        self._drain()

    def _drain(self) -> None:
        while self._queue:
            kind, item, latency = self._queue.popleft()
            self.taken += 1
            try:
                if kind == "cycle":
                    self._publish_cycle(item, latency)
                else:
                    self._publish_health(item)
            except Exception as err:  # a put failing must not kill the thread or the CAN path
                self.errors += 1
                if self.errors == 1:
                    log.error("Zenoh put failed: %s (further failures counted)", err)

    def _publish_cycle(self, result: Any, latency_us: float) -> None:
        self.cycles += 1
        self._latency.append(latency_us)
        self._times.append(time.monotonic())
        for k, pub in enumerate(self._pubs):
            pub.put(state_json(result, k, self.cycles, latency_us))
            self.published += 1

    def _publish_health(self, doc: dict[str, Any]) -> None:
        lat = np.asarray(self._latency) if self._latency else np.zeros(1)
        span = self._times[-1] - self._times[0] if len(self._times) > 1 else 0.0
        recent = time.monotonic() - self._times[-1] < 1.0 if self._times else False
        doc.update({
            "latency_us": {"p50": round(float(np.percentile(lat, 50)), 1),
                           "p99": round(float(np.percentile(lat, 99)), 1),
                           "max": round(float(lat.max()), 1)},
            "rate_hz": round((len(self._times) - 1) / span, 1) if span > 0 and recent else 0.0,
            "published": self.published, "dropped": self.dropped, "errors": self.errors})
        self._status_pub.put(json.dumps(doc))
