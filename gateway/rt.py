"""Real-time helpers of the gateway shell: BLAS threads (:mod:`vdyn.estimator.blas`, re-exported
here for the shell and the lab), CPU affinity, SCHED_FIFO, mlockall,
garbage collection off the hot path, and the per-cycle latency record.

Every option is applied *when permitted* and reported; none is fatal. On the car the systemd
unit permits them (``LimitRTPRIO=``/``CAP_SYS_NICE`` for ``[gateway] priority``, which raises the
calling thread -- the CAN loop -- only; ``CPUAffinity=``, ``LimitMEMLOCK=``); in the lab an
unprivileged user simply gets normal scheduling.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from vdyn.estimator.blas import BLAS_ENV as BLAS_ENV  # re-exported: the shell's names
from vdyn.estimator.blas import limit_blas_threads as limit_blas_threads
from vdyn.estimator.blas import single_thread_env as single_thread_env

log = logging.getLogger(__name__)


def skip_scipy_linalg() -> bool:
    """Keep scipy.linalg out of this process (True when it was not loaded yet). numba loads
    scipy.linalg's BLAS/LAPACK bindings when its CPU target starts, for ``np.linalg`` in
    nopython mode; the kernels (``vdyn.estimator.kernels``) call none and the service imports no
    scipy, so the bindings are ~13 MB of RSS for nothing. numba treats the missing module as
    "no linear algebra" (``numba.np.linalg.ensure_blas`` would raise at compile time if a kernel
    ever used it, and the tests compile every kernel in such a process)."""
    if "scipy.linalg" in sys.modules and sys.modules["scipy.linalg"] is not None:
        return False
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]   # import raises ImportError
    return True


def apply_realtime(affinity: tuple[int, ...] = (), priority: int = 0,
                   lock_memory: bool = False) -> dict[str, str]:
    """Apply the requested real-time options; returns option -> "ok" or the reason it was not
    applied (never raises). Affinity and SCHED_FIFO apply to the calling thread and the threads
    it starts afterwards (Linux ``pid 0``), so threads started before stay at normal
    scheduling; mlockall applies to the process."""
    report: dict[str, str] = {}
    if affinity:
        try:
            os.sched_setaffinity(0, set(affinity))
            report["affinity"] = "ok"
        except OSError as err:
            report["affinity"] = f"not applied: {err.strerror}"
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            report["sched_fifo"] = "ok"
        except OSError as err:
            report["sched_fifo"] = f"not permitted: {err.strerror}"
    if lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.mlockall(3) == 0:                  # MCL_CURRENT | MCL_FUTURE
            report["mlockall"] = "ok"
        else:
            report["mlockall"] = f"not permitted: {os.strerror(ctypes.get_errno())}"
    for key, value in report.items():
        (log.info if value == "ok" else log.warning)("real-time %s: %s", key, value)
    return report


class GcPolicy:
    """Garbage collection kept off the hot path: after start-up everything alive is frozen
    (``gc.freeze``, never scanned again) and automatic collection is off; :meth:`idle`, called
    right after a cycle's frames went out, collects at most once per ``period`` seconds."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._last = time.monotonic()
        self.collections = 0
        self.max_pause_us = 0.0

    def start(self) -> None:
        gc.collect()
        gc.freeze()
        gc.disable()
        sys.setswitchinterval(0.0002)          # the publisher thread yields the GIL quickly

    def idle(self, now: float) -> None:
        if now - self._last < self.period:
            return
        gc.collect()
        self._last = time.monotonic()
        self.max_pause_us = max(self.max_pause_us, (self._last - now) * 1e6)
        self.collections += 1

    def stop(self) -> None:
        gc.enable()
        gc.unfreeze()


@dataclass
class LatencyRecord:
    """Per-cycle gateway latency (µs) and cycle-to-cycle jitter (µs), in preallocated rings
    (no allocation per cycle). ``add`` takes the monotonic time of the last input frame and of
    the hand-over of the cycle's output frames."""

    sample_time: float = 0.004
    size: int = 1 << 16
    latency: np.ndarray = field(init=False)
    jitter: np.ndarray = field(init=False)
    count: int = 0
    _last_out: float = float("nan")

    def __post_init__(self) -> None:
        self.latency = np.zeros(self.size)
        self.jitter = np.zeros(self.size)

    def add(self, t_in: float, t_out: float) -> float:
        i = self.count % self.size
        lat = (t_out - t_in) * 1e6
        self.latency[i] = lat
        self.jitter[i] = abs(t_out - self._last_out - self.sample_time) * 1e6 \
            if self.count else 0.0
        self._last_out = t_out
        self.count += 1
        return lat

    def reset_jitter(self) -> None:
        """After an outage the next gap is not jitter."""
        self._last_out = float("nan")

    def summary(self, last: int | None = None) -> dict[str, float]:
        """p50/p99/max latency and p99/max jitter over the last ``last`` cycles (all kept)."""
        n = min(self.count, self.size, last or self.size)
        if n == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0, "jitter_p99": 0.0, "jitter_max": 0.0}
        idx = (self.count - 1 - np.arange(n)) % self.size
        lat, jit = self.latency[idx], self.jitter[idx]
        jit = jit[np.isfinite(jit)]
        p50, p99 = np.percentile(lat, [50, 99])
        return {"p50": round(float(p50), 1), "p99": round(float(p99), 1),
                "max": round(float(lat.max()), 1),
                "jitter_p99": round(float(np.percentile(jit, 99)), 1) if jit.size else 0.0,
                "jitter_max": round(float(jit.max()), 1) if jit.size else 0.0}


def proc_usage(pid: int | str = "self") -> dict[str, float]:
    """CPU seconds (user+system) and RSS / peak RSS in MB of a process, from /proc."""
    ticks = os.sysconf("SC_CLK_TCK")
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / ticks
    mem: dict[str, float] = {}
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:")):
                mem[line.split(":")[0]] = int(line.split()[1]) / 1024.0
    return {"cpu_s": cpu, "rss_mb": mem.get("VmRSS", 0.0), "peak_rss_mb": mem.get("VmHWM", 0.0)}
