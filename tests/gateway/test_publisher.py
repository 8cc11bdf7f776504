"""The Zenoh publisher: docs/design.md §6 keys, fields, liveliness, non-blocking, failure-safe."""

from __future__ import annotations

import json
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from live_conftest import free_port, wait_for
from vdyn.estimator.params import CORNERS
from vdyn.gateway.publisher import ZenohPublisher, state_doc, state_json, zenoh_config

from vdyn.config import ZenohConfig

STATE_FIELDS = {"t", "body_vel", "wheel_vel", "tire_force", "status", "state", "std"}


def _result(k: int) -> SimpleNamespace:
    """A cycle result shaped like the frame processor's CycleResult (test data)."""
    x = np.arange(20, dtype=float).reshape(4, 5) + k
    return SimpleNamespace(t=0.004 * k, x=x, std=np.full((4, 5), 0.1), body_vel=x[:, 1],
                           wheel_vel=x[:, 3], tire_force=np.full(4, 2400.0 + k),
                           status=np.array([0, 1, 2, 0]), frames=[])


class Recorder:
    def __init__(self, port: int, prefix: str) -> None:
        cfg = zenoh_config(ZenohConfig(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
        self.session = zenoh.open(cfg)
        self.lock = threading.Lock()
        self.samples: list[tuple[str, dict]] = []
        self.alive: list[str] = []
        self.subs = [
            self.session.declare_subscriber(f"{prefix}/**", self._on),
            self.session.liveliness().declare_subscriber(
                f"{prefix}/alive", lambda s: self.alive.append(str(s.kind)), history=True)]

    def _on(self, s) -> None:
        with self.lock:
            self.samples.append((str(s.key_expr), json.loads(s.payload.to_bytes())))

    def keyed(self, key: str) -> list[dict]:
        with self.lock:
            return [d for k, d in self.samples if k == key]

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@pytest.fixture()
def zenoh_pair():
    port = free_port()
    zc = ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), key_prefix="vdyn/pubtest")
    pub = ZenohPublisher(zc)
    pub.start()
    rec = Recorder(port, zc.key_prefix)
    try:
        assert wait_for(lambda: rec.alive, 5.0)
        yield pub, rec
    finally:
        rec.close()
        pub.stop()


def test_state_doc_fields():
    doc = state_doc(_result(3), 1, 7, 123.4)
    assert STATE_FIELDS <= set(doc)
    assert doc["corner"] == "FR" and doc["body_vel"] == 9.0 and doc["status"] == 1
    assert doc["state"] == [8.0, 9.0, 10.0, 11.0, 12.0] and len(doc["std"]) == 5
    json.dumps(doc)


def test_cycles_status_and_liveliness(zenoh_pair):
    pub, rec = zenoh_pair
    time.sleep(0.3)                       # let the subscriber's declaration reach the peer
    for k in range(50):
        pub.cycle(_result(k), latency_us=100.0 + k)
    pub.health({"status": "OK", "bus": "up", "cycles": 50, "counters": {"rejected_crc": 2}})
    key = "vdyn/pubtest/wheel/{}/state"
    assert wait_for(lambda: all(len(rec.keyed(key.format(c))) == 50 for c in CORNERS), 5.0)
    assert wait_for(lambda: rec.keyed("vdyn/pubtest/status"), 5.0)
    rl = rec.keyed(key.format("RL"))
    assert [d["t"] for d in rl] == pytest.approx([0.004 * k for k in range(50)])
    assert all(STATE_FIELDS <= set(d) for d in rl) and rl[0]["status"] == 2
    status = rec.keyed("vdyn/pubtest/status")[0]
    assert status["counters"] == {"rejected_crc": 2} and status["status"] == "OK"
    assert status["latency_us"]["max"] == pytest.approx(149.0)
    assert status["latency_us"]["p50"] == pytest.approx(124.5)
    assert status["published"] == 200 and status["dropped"] == 0
    pub.stop()
    assert wait_for(lambda: rec.alive[-1:] == ["SampleKind.DELETE"], 5.0)


def test_full_queue_drops_instead_of_blocking():
    zc = ZenohConfig(listen=(f"tcp/127.0.0.1:{free_port()}",), key_prefix="vdyn/droptest")
    pub = ZenohPublisher(zc, maxsize=4, period=30.0)     # the thread does not drain meanwhile
    pub.start()
    try:
        for k in range(2000):
            pub.cycle(_result(k), 1.0)                       # never blocks
        assert pub.dropped == 1996 and pub.submitted == 2000
    finally:
        pub.stop()


def test_state_json_is_state_doc():
    r = _result(5)
    for corner in range(4):
        got, want = json.loads(state_json(r, corner, 9, 77.25)), state_doc(r, corner, 9, 77.25)
        assert set(got) == set(want)
        for key, value in want.items():
            assert got[key] == (pytest.approx(value, rel=1e-5) if not isinstance(value, str)
                                else value), key
    r.x[2, 0] = float("nan")                               # not JSON: the fallback path
    assert json.loads(state_json(r, 2, 1, 0.0))["state"][0] is None


def test_unopenable_session_disables_monitoring_only():
    port = free_port()
    zc = ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), key_prefix="vdyn/conflict")
    first = ZenohPublisher(zc)
    first.start()
    second = ZenohPublisher(zc)                 # same listen port: Zenoh cannot open
    try:
        second.start()
        assert second._thread is None and second._session is None  # noqa: SLF001
        second.cycle(_result(0), 1.0)           # silently nothing
        second.health({"status": "OK"})
        assert second.published == 0
    finally:
        second.stop()
        first.stop()
