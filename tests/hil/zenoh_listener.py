"""A Zenoh subscriber in its own process for the live tests (not a test module).

    python zenoh_listener.py ENDPOINT PREFIX OUT.json

Subscribes (callbacks) to ``PREFIX/wheel/*/state``, ``PREFIX/status`` and the ``PREFIX/alive``
liveliness token,
prints ``ready`` once declared, and on SIGTERM undeclares, closes and writes OUT.json:
per corner the message count, arrival span, rates in whole seconds, samples lacking a field of
docs/design.md §6; the status messages (status, bus, time); the liveliness events (kind, time).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time

import zenoh
from vdyn.gateway.publisher import zenoh_config

from vdyn.config import ZenohConfig

FIELDS = ("t", "body_vel", "wheel_vel", "tire_force", "status")


def main() -> None:
    endpoint, prefix, out = sys.argv[1:4]
    lock = threading.Lock()
    arrivals: dict[str, list[float]] = {}
    bad: dict[str, int] = {}
    alive: list[tuple[str, float]] = []
    health: list[tuple[str, str, float]] = []

    def on_state(sample: zenoh.Sample) -> None:
        now = time.monotonic()
        corner = str(sample.key_expr).split("/")[-2]
        doc = json.loads(sample.payload.to_bytes())
        with lock:
            arrivals.setdefault(corner, []).append(now)
            if not all(isinstance(doc.get(f), int | float) for f in FIELDS):
                bad[corner] = bad.get(corner, 0) + 1

    def on_status(sample: zenoh.Sample) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with lock:
            health.append((doc.get("status"), doc.get("bus"), time.monotonic()))

    def on_alive(sample: zenoh.Sample) -> None:
        with lock:
            alive.append((str(sample.kind).rsplit(".", 1)[-1], time.monotonic()))

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = zenoh.open(zenoh_config(ZenohConfig(listen=(), connect=(endpoint,))))
    subs = [session.declare_subscriber(f"{prefix}/wheel/*/state", on_state),
            session.declare_subscriber(f"{prefix}/status", on_status),
            session.liveliness().declare_subscriber(f"{prefix}/alive", on_alive, history=True)]
    print("ready", flush=True)
    stop.wait()
    for sub in subs:
        sub.undeclare()
    session.close()
    result: dict = {"alive": alive, "health": health, "corners": {}}
    for corner, ts in arrivals.items():
        buckets = [sum(1 for t in ts if ts[0] + k <= t < ts[0] + k + 1)
                   for k in range(1, int(ts[-1] - ts[0]))]
        result["corners"][corner] = {"count": len(ts), "span_s": ts[-1] - ts[0],
                                     "first": ts[0], "last": ts[-1],
                                     "per_second": buckets, "missing_fields": bad.get(corner, 0)}
    with open(out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
