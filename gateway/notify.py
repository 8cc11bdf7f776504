"""sd_notify for the gateway, hand-written (no libsystemd, no python-systemd dependency).

The protocol is a few lines over a socket: systemd passes the path of a unix **datagram**
socket in ``NOTIFY_SOCKET`` (a leading ``@`` means the abstract namespace), and the service
sends newline-separated ``KEY=VALUE`` assignments in one datagram each time, e.g. ``READY=1``,
``STATUS=...``, ``WATCHDOG=1``, ``STOPPING=1`` (see ``sd_notify(3)``). ``WATCHDOG_USEC`` (and
``WATCHDOG_PID``) tell the service how often systemd expects ``WATCHDOG=1``.

Without ``NOTIFY_SOCKET`` (run by hand, in tests) every call is a no-op. A failing send is
logged once and never raised: the notification channel must not stop the CAN path.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends sd_notify datagrams to ``address`` (default: ``$NOTIFY_SOCKET``)."""

    def __init__(self, address: str | None = None,
                 environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.address = env.get("NOTIFY_SOCKET", "") if address is None else address
        if self.address.startswith("@"):
            self.address = "\0" + self.address[1:]
        self._sock: socket.socket | None = None
        self._failed = False
        self.watchdog_usec = _watchdog_usec(env)
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)      # a reader that stalls must not stall a cycle

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @property
    def watchdog_interval(self) -> float | None:
        """Seconds between two ``WATCHDOG=1`` (half of ``WATCHDOG_USEC``), or None."""
        return self.watchdog_usec / 2e6 if self.watchdog_usec else None

    def notify(self, **fields: str | int) -> bool:
        """Send ``KEY=VALUE`` lines (keys upper-cased); True when a datagram went out."""
        if self._sock is None:
            return False
        text = "\n".join(f"{k.upper()}={v}" for k, v in fields.items())
        try:
            self._sock.sendto(text.encode("utf-8", "replace"), self.address)
        except OSError as err:
            if not self._failed:
                log.warning("sd_notify to %r failed: %s (further failures not logged)",
                            self.address, err)
                self._failed = True
            return False
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify(ready=1, **({"status": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.notify(status=text)

    def watchdog(self) -> bool:
        return self.notify(watchdog=1)

    def stopping(self, status: str = "") -> bool:
        return self.notify(stopping=1, **({"status": status} if status else {}))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _watchdog_usec(env: Mapping[str, str]) -> int:
    """``WATCHDOG_USEC`` if it is meant for this process (``WATCHDOG_PID`` unset or ours)."""
    pid = env.get("WATCHDOG_PID", "")
    if pid and pid != str(os.getpid()):
        return 0
    try:
        return max(0, int(env.get("WATCHDOG_USEC", "0")))
    except ValueError:
        return 0
