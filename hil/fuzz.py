"""The fuzz run (docs/bus.md "Fuzz run"): ``python -m vdyn.hil.fuzz --frames 1000000 --json``.

A genuine simulated drive (:func:`vdyn.hil.simulate.simulate`) with garbage mixed into it
(:mod:`vdyn.hil.fuzz_stream`: random frames, valid-CRC garbage on vdyn's identifiers, replays,
29-bit/RTR/error/FD frames, timestamp faults, bit flips, drops, duplicates, reordering,
delays) is fed to a :class:`~vdyn.gateway.processor.FrameProcessor` one frame per call, as the
daemon does (``process([msg], msg.timestamp)``); the genuine drive alone goes through a second
processor, the clean run. Checked:

- **exceptions**: no call raises;
- **hangs**: no call runs longer than ``budget_s`` of CPU time (the calling thread's CPU clock,
  read by a watchdog thread, so a loaded machine does not trip it; a hung call is interrupted
  and the frame it hung on reported);
- **outputs per call**: no call returns more than ``max_outputs`` frames (the maximum recorded);
- **invalid outputs**: every output frame decodes with cantools against the DBC, has a correct
  E2E P01 CRC (``e2e_p01_check``), the next counter of its identifier, the DBC's DLC, a classic
  11-bit data frame, values in their DBC range, a finite timestamp, and no Status OK with a
  value clipped at its DBC limit (a clipped output is not OK);
- **OK error**: no corner-cycle with Status OK has a BodyVel more than ``tol`` (0.05 m/s) from
  the clean run's at the same instant, and none is OK at an instant the clean run has no cycle;
- **recovery**: within ``recovery_limit`` (1 s) after each garbage window ends, the cycles are
  the clean run's again (every corner: the same Status, BodyVel within ``tol``) and stay so.

After an exception or a hang the processor is replaced by a new one (as systemd would restart
the service) and the run goes on. The run is deterministic for a seed; progress goes to stderr.
With ``--json`` one object with the figures is printed; the exit code is 1 when a check fails
(named on stderr), 2 for a bad argument.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import math
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass

import can
import numpy as np
from vdyn.gateway.codec import Codec
from vdyn.gateway.processor import FrameProcessor
from vdyn.hil import fuzz_check as oracle
from vdyn.hil.fuzz_check import Cycles, OutputChecker, describe
from vdyn.hil.fuzz_stream import KINDS, RATES, Episode, Forger, schedule, stream
from vdyn.hil.simulate import simulate

from vdyn.config import Config, load_config
from vdyn.errors import VdynError

GENUINE_RATE = 1300.0  # sensor frames per s of the simulated drive (5 per 4 ms + speed)
CHECKS = ("frames", "exceptions", "hangs", "outputs_per_call", "invalid_outputs", "ok_error",
          "recovery")


@dataclass
class Settings:
    """Parameters of a fuzz run (the command's options)."""

    frames: int = 1_000_000
    seed: int = 1
    scenario: str = "iso-b-20"
    garbage_s: float = 1.0  # garbage window
    clean_s: float = 1.5  # genuine frames alone after it (recovery is measured there)
    lead_s: float = 3.0  # genuine frames alone at the start: the filters converge
    budget_s: float = 0.5  # CPU time one call may take
    max_outputs: int = 40  # frames one call may return (8 cycles: a 20 ms delayed frame + 2)
    tol: float = 0.05  # m/s, BodyVel against the clean run
    recovery_limit: float = 1.0  # s
    progress_every: int = 100_000  # calls between progress lines (0: none)


class CallHung(BaseException):  # noqa: N818 - raised into the hung call, not an error type
    """Raised into the fuzzed call by :class:`Watchdog` when it exceeds its budget."""


class Watchdog:
    """A CPU-time budget per call, checked by a thread: ``arm()`` before the call, ``disarm()``
    after it (raises :class:`CallHung` if the budget ran out, the pending one cleared)."""

    def __init__(self, budget_s: float) -> None:
        self.budget = budget_s
        self.tid = threading.get_ident()
        self.clock = time.pthread_getcpuclockid(self.tid)
        self.lock = threading.Lock()
        self.started: float | None = None
        self.fired = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fuzz-watchdog", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(min(0.05, self.budget / 4)):
            with self.lock:
                s = self.started
                if s is not None and not self.fired and \
                        time.clock_gettime(self.clock) - s > self.budget:
                    self.fired = True
                    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self.tid),
                                                               ctypes.py_object(CallHung))

    def arm(self) -> None:
        with self.lock:
            self.fired = False
            self.started = time.clock_gettime(self.clock)

    def disarm(self) -> None:
        with self.lock:
            self.started = None
            if self.fired:
                ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self.tid), None)
                raise CallHung

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


class FuzzDriver:
    """The processor under fuzz, one frame per call, with the watchdog and the restarts."""

    def __init__(self, config: Config, settings: Settings, checker: OutputChecker) -> None:
        self.config, self.settings, self.checker = config, settings, checker
        self.proc = self._new()
        self.watchdog = Watchdog(settings.budget_s)
        self.cycles = Cycles()
        self.calls = self.restarts = self.max_outputs = 0
        self.max_call_s = 0.0
        self.exceptions: Counter = Counter()  # kind -> n
        self.hangs: Counter = Counter()
        self.over: Counter = Counter()  # kind -> calls over max_outputs
        self.max_by_kind: Counter = Counter()
        self.examples: list[dict] = []

    def _new(self) -> FrameProcessor:
        proc = FrameProcessor(self.config)
        proc.warm_up()
        return proc

    def _failed(self, what: str, msg: can.Message, kind: str | None, err: str) -> None:
        (self.hangs if what == "hang" else self.exceptions)[kind or "genuine"] += 1
        if len(self.examples) < 10:
            self.examples.append({"what": what, "call": self.calls, "kind": kind,
                                  "frame": describe(msg), "error": err})
        self.proc.close()
        self.proc = self._new()
        self.checker.restart()
        self.restarts += 1

    def feed(self, msg: can.Message, kind: str | None) -> None:
        self.calls += 1
        wd = self.watchdog
        t0 = time.perf_counter()
        try:
            wd.arm()
            try:
                results = self.proc.process([msg], msg.timestamp)
            finally:
                wd.disarm()
        except CallHung:
            self._failed("hang", msg, kind, f"over {self.settings.budget_s} s of CPU")
            return
        except Exception as err:  # noqa: BLE001 - counted: the check is "0 exceptions"
            self._failed("exception", msg, kind, f"{type(err).__name__}: {err}")
            return
        self.max_call_s = max(self.max_call_s, time.perf_counter() - t0)
        n = sum(len(r.frames) for r in results)
        key = kind or "genuine"
        self.max_outputs = max(self.max_outputs, n)
        self.max_by_kind[key] = max(self.max_by_kind[key], n)
        if n > self.settings.max_outputs:
            self.over[key] += 1
        for r in results:
            self.cycles.add(r.t, r.frames, self.checker, kind)

    def close(self) -> None:
        self.watchdog.stop()
        self.proc.close()


def clean_run(config: Config, frames: list[can.Message]) -> Cycles:
    """The genuine drive alone, one frame per call, decoded the same way."""
    proc = FrameProcessor(config)
    proc.warm_up()
    cycles, checker = Cycles(), OutputChecker()
    try:
        for msg in frames:
            for r in proc.process([msg], msg.timestamp):
                cycles.add(r.t, r.frames, checker, None)
    finally:
        proc.close()
    return cycles


# --- the figures ------------------------------------------------------------------------------

def figures(driver: FuzzDriver, clean: Cycles, episodes: list[Episode], counts: Counter,
            settings: Settings, period: float) -> dict:
    """The report's numbers, overall and by kind (recovery: of the episodes whose clean
    window the run saw to its end)."""
    ok, err = oracle.ok_errors(driver.cycles, clean, period)
    kinds = np.array(oracle.labels(driver.cycles.arrays()[0], driver.cycles.kind, episodes) or [""])
    end = clean.t[-1] if clean.t else -math.inf
    done = [ep for ep in episodes if ep.t2 <= end]
    rec = oracle.recoveries(driver.cycles, clean, done, settings.tol)
    by_kind = {}
    for kind in (*KINDS, "genuine"):
        rows = kinds == kind if ok.size else np.zeros(0, bool)
        k_ok, k_err = ok[rows], err[rows]
        on = k_err[k_ok]
        k_rec = [r for r, ep in zip(rec, done, strict=True) if ep.kind == kind]
        by_kind[kind] = {
            "events": counts.get(kind, 0), "episodes": len(k_rec),
            "exceptions": driver.exceptions.get(kind, 0), "hangs": driver.hangs.get(kind, 0),
            "max_outputs_per_call": driver.max_by_kind.get(kind, 0),
            "ok_corner_cycles": int(k_ok.sum()),
            "worst_ok_error_m_s": oracle.worst(on.tolist()),
            "ok_over_tol": int((on > settings.tol).sum()),
            "ok_unmatched": int(np.isinf(on).sum()),
            "recovery_s": oracle.worst(k_rec), "not_recovered": sum(map(math.isinf, k_rec))}
    on = err[ok]
    return {"ok_corner_cycles": int(ok.sum()), "worst_ok_error_m_s": oracle.worst(on.tolist()),
            "ok_over_tol": int((on > settings.tol).sum()),
            "ok_unmatched": int(np.isinf(on).sum()), "recovery_s": oracle.worst(rec),
            "not_recovered": sum(map(math.isinf, rec)), "by_kind": by_kind}


def failed_checks(r: dict, s: Settings) -> list[str]:
    """The names of the checks that fail, each with its figure."""
    out = []
    if r["frames"] < s.frames:
        out.append(f"frames ({r['frames']} < {s.frames})")
    for name in ("exceptions", "hangs", "invalid_outputs"):
        if r[name]:
            out.append(f"{name} ({r[name]})")
    if r["max_outputs_per_call"] > s.max_outputs:
        out.append(f"outputs_per_call (max {r['max_outputs_per_call']} > {s.max_outputs})")
    worst = r["worst_ok_error_m_s"] or 0.0
    if worst > s.tol or r["ok_unmatched"]:
        out.append(f"ok_error (worst {worst} m/s > {s.tol}, {r['ok_over_tol']} corner-cycles "
                   f"over, {r['ok_unmatched']} OK without a clean cycle)")
    if (r["recovery_s"] or 0.0) > s.recovery_limit or r["not_recovered"]:
        out.append(f"recovery (worst {r['recovery_s']} s of the windows that recovered, limit "
                   f"{s.recovery_limit} s; {r['not_recovered']} window(s) not back within "
                   f"their {s.clean_s} s)")
    return out


# --- the run ----------------------------------------------------------------------------------

def drive_duration(s: Settings) -> float:
    """Seconds of drive that hold ``s.frames`` fed frames, with a margin."""
    mean = sum(RATES.values()) / len(RATES)
    per_s = GENUINE_RATE * (1.0 + mean * s.garbage_s / (s.garbage_s + s.clean_s))
    return s.lead_s + 1.2 * s.frames / per_s + 2.0 * (s.garbage_s + s.clean_s)


def _fuzz_loop(items, driver: FuzzDriver, settings: Settings,
               progress: Callable[[FuzzDriver, float], None] | None
               ) -> tuple[list[can.Message], float]:
    """Feed the stream up to ``settings.frames`` calls; the clean run's frames and the time."""
    clean_frames: list[can.Message] = []
    t0 = time.perf_counter()
    every = settings.progress_every if progress else 0
    for target, msg, kind in items:
        if driver.calls >= settings.frames:
            break
        if target != "f":
            clean_frames.append(msg)
        if target != "c":
            driver.feed(msg, kind)
            if every and driver.calls % every == 0:
                progress(driver, time.perf_counter() - t0)
    return clean_frames, time.perf_counter() - t0


def run_fuzz(settings: Settings, config: Config | None = None,
             progress: Callable[[FuzzDriver, float], None] | None = None) -> dict:
    """One fuzz run; the report (module docstring), ``failed`` naming the checks that fail."""
    config = config if config is not None else load_config(None)
    wall0 = time.perf_counter()
    genuine = simulate(settings.scenario, drive_duration(settings), config, settings.seed).frames
    rng = np.random.default_rng([settings.seed, 11])
    episodes = schedule(genuine[0].timestamp, genuine[-1].timestamp, settings.garbage_s,
                        settings.clean_s, settings.lead_s, rng)
    counts: Counter = Counter()
    checker = OutputChecker()
    driver = FuzzDriver(config, settings, checker)
    was = gc.isenabled()
    gc.disable()  # millions of short-lived frames, freed by reference counting
    try:
        items = stream(genuine, episodes, Forger(Codec(), rng), counts)
        clean_frames, fuzz_s = _fuzz_loop(items, driver, settings, progress)
        clean = clean_run(config, clean_frames)
    finally:
        driver.close()
        if was:
            gc.enable()
    t_end = clean_frames[-1].timestamp
    report = {"frames": driver.calls, "calls": driver.calls, "seed": settings.seed,
              "scenario": settings.scenario, "drive_s": round(t_end - genuine[0].timestamp, 3),
              "exceptions": sum(driver.exceptions.values()), "hangs": sum(driver.hangs.values()),
              "restarts": driver.restarts, "max_outputs_per_call": driver.max_outputs,
              "calls_over_max_outputs": sum(driver.over.values()),
              "max_call_ms": round(driver.max_call_s * 1e3, 2),
              "output_frames": checker.frames, "invalid_outputs": sum(checker.reasons.values()),
              "invalid_by_reason": dict(sorted(checker.reasons.items()))}
    report.update(figures(driver, clean, episodes, counts, settings,
                          config.estimator.sample_time))
    report.update(examples=driver.examples + checker.examples, processor=driver.proc.stats,
                  duration_s=round(time.perf_counter() - wall0, 1),
                  frames_per_s=round(driver.calls / fuzz_s) if fuzz_s > 0 else None,
                  settings=asdict(settings))
    report["failed"] = failed_checks(report, settings)
    return report


def _progress(driver: FuzzDriver, elapsed: float) -> None:
    print(f"vdyn fuzz: {driver.calls} frames, {elapsed:.0f} s "
          f"({driver.calls / max(elapsed, 1e-9):.0f} frames/s), exceptions "
          f"{sum(driver.exceptions.values())}, hangs {sum(driver.hangs.values())}, "
          f"max outputs per call {driver.max_outputs}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vdyn.hil.fuzz", description=__doc__.split("\n")[0])
    d = Settings()
    p.add_argument("--frames", type=int, default=d.frames, help="frames fed (one per call)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--scenario", default=d.scenario, help="the genuine drive (vdyn simulate)")
    p.add_argument("--config", help="TOML configuration of the processor")
    p.add_argument("--budget", type=float, default=d.budget_s, help="CPU s one call may take")
    p.add_argument("--garbage", type=float, default=d.garbage_s, help="garbage window, s")
    p.add_argument("--clean", type=float, default=d.clean_s, help="clean window after it, s")
    p.add_argument("--progress-every", type=int, default=d.progress_every)
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = p.parse_args(argv)
    s = Settings(frames=args.frames, seed=args.seed, scenario=args.scenario,
                 budget_s=args.budget, garbage_s=args.garbage, clean_s=args.clean,
                 progress_every=args.progress_every)
    try:
        report = run_fuzz(s, load_config(args.config), _progress)
    except VdynError as err:
        print(f"vdyn fuzz: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report), flush=True)
    print(f"vdyn fuzz: {report['frames']} frames in {report['duration_s']} s "
          f"({report['frames_per_s']} frames/s fuzzed)", file=sys.stderr)
    if report["failed"]:
        print("vdyn fuzz: FAILED: " + "; ".join(report["failed"]), file=sys.stderr)
        return 1
    print("vdyn fuzz: every check passed", file=sys.stderr)
    return 0


__all__ = ["Settings", "run_fuzz", "main", "Watchdog", "CallHung", "OutputChecker", "CHECKS"]

if __name__ == "__main__":
    sys.exit(main())
