"""`vdyn broker`: python-can-remote on 127.0.0.1 only, frames pass between two clients."""

from __future__ import annotations

import signal
import time

import can
import pytest
from live_conftest import VDYN, free_port, start_broker, wait_for


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of LISTEN sockets on ``port`` from /proc/net/tcp{,6}."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(name).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if int(p, 16) == port and state == "0A":
                found.add(addr)
    return found


def test_broker_binds_loopback_and_relays_frames(procs):
    port = free_port()
    broker, url = start_broker(procs, port)
    assert url == f"ws://127.0.0.1:{port}/"
    assert _listening_addresses(port) == {"0100007F"}          # 127.0.0.1, nothing else
    a = can.Bus(interface="remote", channel=url, preserve_timestamps=True)
    b = can.Bus(interface="remote", channel=url, preserve_timestamps=True)
    try:
        sent = can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False,
                           timestamp=1234.5)
        a.send(sent)
        got = b.recv(2.0)
        assert got is not None
        assert got.arbitration_id == 0x123 and bytes(got.data) == bytes(range(8))
        assert got.timestamp == pytest.approx(1234.5)              # preserve_timestamps
        assert a.recv(0.2) is None                                 # no echo to the sender
    finally:
        a.shutdown()
        b.shutdown()
    broker.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    assert broker.wait(3) == 0
    assert time.monotonic() - t0 < 1.5


def test_port_in_use_is_a_one_line_error(procs):
    port = free_port()
    start_broker(procs, port)
    second = procs.start([VDYN, "broker", "--port", str(port)])
    assert second.wait(20) == 2
    err = second.stderr.read()
    assert "127.0.0.1" in err and "Traceback" not in err


def test_port_zero_picks_a_free_port(procs):
    _, url = start_broker(procs, 0)
    port = int(url.rsplit(":", 1)[1].strip("/"))
    assert wait_for(lambda: _listening_addresses(port) == {"0100007F"}, 2.0)
