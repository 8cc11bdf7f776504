"""``vdyn broker``: a virtual CAN bus shared between processes on this machine (docs/design.md §7).

The kernels that build and test vdyn have no SocketCAN, so multi-process bus tests run over
python-can-remote: a websocket server that opens python-can's ``virtual`` interface once per
client, all on one channel, so every client sees every other client's frames. Clients use::

    [can]
    interface = "remote"
    channel = "ws://127.0.0.1:54701/"
    preserve_timestamps = true

The broker binds **127.0.0.1 only** (python-can-remote's default is every interface): it is a
test tool with no authentication and must never be reachable from another machine. It prints its
URL on the first line of stdout, then serves until SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from typing import Any

from vdyn.errors import BrokerError
from vdyn.extras import require

HOST = "127.0.0.1"
DEFAULT_PORT = 54701
CHANNEL = "vdyn"


def make_server(port: int = DEFAULT_PORT, channel: str = CHANNEL) -> Any:
    """A python-can-remote server on ``127.0.0.1:port`` (0 = any free port) serving the
    ``virtual`` interface on ``channel``. The caller runs ``serve_forever`` and closes it."""
    RemoteServer = require("can_remote", "vdyn broker").RemoteServer  # noqa: N806 (a class)
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    try:
        # the server forces interface and channel on every client (its config wins)
        return RemoteServer(HOST, port, bustype="virtual", channel=channel)
    except OSError as err:
        raise BrokerError(f"cannot listen on {HOST}:{port}: {err.strerror}") from err


def url_of(server: Any) -> str:
    host, port = server.server_address[:2]
    return f"ws://{host}:{port}/"


def run(args: argparse.Namespace) -> int:
    server = make_server(args.port, args.channel)
    if args.priority:                  # before any thread starts: they all inherit it
        from vdyn.gateway.rt import apply_realtime
        apply_realtime(priority=args.priority)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                              name="broker", daemon=True)
    thread.start()
    print(url_of(server), flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        server.shutdown()
        server.server_close()
        thread.join(1.0)
    print(f"vdyn broker: stopped ({len(server.clients)} client(s) still attached)",
          file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("broker", help="virtual CAN bus between processes on 127.0.0.1 "
                                      "(python-can-remote; a test tool)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port on 127.0.0.1 (default {DEFAULT_PORT}; 0 = any free port)")
    p.add_argument("--channel", default=CHANNEL, help="virtual channel name (default %(default)s)")
    p.add_argument("--priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority 1..99 when permitted (default 0: normal)")
    p.set_defaults(func=run)
