"""The lab's child processes: one launcher for ``vdyn demo``, the live benchmark and the tests.

Every child starts in its own session and process group (``start_new_session``): a Ctrl-C on
the terminal reaches the parent alone, which then stops its children in order instead of all
of them dying at once. :class:`Children` stops each child **by PID** (SIGTERM, then SIGKILL
after a timeout), reaps it and closes its pipes; as a context manager (or a pytest fixture's
teardown) it does so also when the parent fails.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from typing import Any

from vdyn.gateway.rt import single_thread_env

VDYN = [sys.executable, "-m", "vdyn"]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 at the time of the call."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def child_env() -> dict[str, str]:
    """The environment of a lab child: one BLAS/OpenMP thread (the service's own setting, see
    ``gateway.rt.single_thread_env``) and unbuffered output (its lines arrive as written)."""
    env = single_thread_env()
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _kill(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):      # it ended by itself meanwhile
        os.kill(pid, sig)


class Children:
    """The child processes of one parent (a lab run, a test), each stopped by PID."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        self.env = child_env() if env is None else env
        self.children: list[subprocess.Popen[str]] = []

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def start(self, argv: list[str], **kw: Any) -> subprocess.Popen[str]:
        """``argv`` as a child in its own process group; stdout and stderr are pipes unless
        given (a pipe nobody reads can fill up and block the child: pass a file for a child
        that writes much)."""
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        kw.setdefault("env", self.env)
        proc = subprocess.Popen(argv, text=True, start_new_session=True, **kw)
        self.children.append(proc)
        return proc

    @staticmethod
    def stop(proc: subprocess.Popen[str] | None, timeout: float = 3.0) -> int | None:
        """SIGTERM to ``proc``'s PID, SIGKILL after ``timeout`` s; reaped. Its exit code."""
        if proc is None:
            return None
        if proc.poll() is None:          # not reaped: its PID cannot have been reused
            _kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                _kill(proc.pid, signal.SIGKILL)
                proc.wait()
        return proc.returncode

    def stop_all(self) -> None:
        """Stop every child, the last started first, and close the pipes to them."""
        for proc in reversed(self.children):
            self.stop(proc)
            for stream in (proc.stdin, proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()
