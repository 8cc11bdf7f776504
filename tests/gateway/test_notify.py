"""sd_notify over a real unix datagram socket (the hand-written protocol of gateway/notify.py)."""

from __future__ import annotations

import os
import socket

import pytest
from vdyn.gateway.notify import Notifier


@pytest.fixture()
def notify_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    yield path, sock
    sock.close()


def _fields(sock: socket.socket) -> dict[str, str]:
    data = sock.recv(4096).decode()
    return dict(line.split("=", 1) for line in data.split("\n"))


def test_messages_arrive_as_key_value_datagrams(notify_socket):
    path, sock = notify_socket
    n = Notifier(environ={"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("warm")
    assert _fields(sock) == {"READY": "1", "STATUS": "warm"}
    assert n.watchdog()
    assert _fields(sock) == {"WATCHDOG": "1"}
    assert n.status("bus lost")
    assert _fields(sock) == {"STATUS": "bus lost"}
    assert n.stopping()
    assert _fields(sock) == {"STOPPING": "1"}
    n.close()


def test_abstract_namespace_address():
    name = f"vdyn-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        n = Notifier(environ={"NOTIFY_SOCKET": "@" + name})
        assert n.ready()
        assert _fields(sock) == {"READY": "1"}
    finally:
        sock.close()


def test_without_socket_is_a_no_op():
    n = Notifier(environ={})
    assert not n.enabled
    assert n.ready() is False
    assert n.watchdog_interval is None


def test_vanished_socket_is_not_raised(tmp_path):
    n = Notifier(environ={"NOTIFY_SOCKET": str(tmp_path / "nobody")})
    assert n.ready() is False
    assert n.watchdog() is False


def test_watchdog_interval_is_half_of_watchdog_usec():
    assert Notifier(environ={"WATCHDOG_USEC": "5000000"}).watchdog_interval == 2.5
    other = Notifier(environ={"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_interval is None
    assert Notifier(environ={"WATCHDOG_USEC": "junk"}).watchdog_interval is None
