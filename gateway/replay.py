"""``vdyn replay INPUT -o OUTPUT [--config FILE] [--all]``: the frame processor over a log.

The same :class:`~vdyn.gateway.processor.FrameProcessor` as the live service, fed from a file in
chunks, as fast as it goes. ``now`` is the newest frame's time and the latency 0, so the output
depends on nothing but the log and the configuration: two runs are bit-identical. At the end the
open cycle is processed (:meth:`FrameProcessor.flush`). Output frames carry their cycle's
BODY_IMU time on the input's clock; ``--all`` interleaves the input frames by time.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
from vdyn.gateway.logio import open_writer, read_log
from vdyn.gateway.processor import FrameProcessor, finish, new_state, prepare

from vdyn.config import Config, load_config
from vdyn.errors import LogFormatError, VdynError

CHUNK = 2048  # frames per process() call (the result does not depend on it)


@dataclass
class ReplaySummary:
    """What a replay did: the processor's counters plus the log span (s) and wall time (s)."""

    stats: dict
    log_span: float
    wall: float
    cpu: float = 0.0  # CPU time (s) of this process over the same span

    def lines(self) -> list[str]:
        s = self.stats
        rej = ", ".join(f"{k} {v}" for k, v in s["rejected"].items()) or "none"
        speed = self.log_span / self.wall if self.wall > 0 else float("inf")
        return [f"cycles {s['cycles']} ({s['cycles_without_imu']} without BODY_IMU), "
                f"frames in {s['frames_in']}, out {s['frames_out']}",
                f"rejected {s['rejected_total']}: {rej}",
                f"filter resets {s['resets']} (+{s['gap_resets']} after silences), "
                f"superseded {s['superseded']}, ignored {s['ignored']}, "
                f"clock steps {s.get('time_steps', 0)}",
                f"{self.log_span:.1f} s of log in {self.wall:.2f} s ({speed:.0f}x real time)"]


def _chunks(frames: Iterable[can.Message], size: int) -> Iterator[list[can.Message]]:
    chunk: list[can.Message] = []
    for msg in frames:
        chunk.append(msg)
        if len(chunk) >= size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


@contextlib.contextmanager
def _no_cyclic_gc() -> Iterator[None]:
    """The replay loop makes millions of short-lived objects freed by reference counting; the
    cyclic collector's passes over them cost 10-15 % and find nothing, so it pauses."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def replay(input_path: str | Path, output_path: str | Path, config: Config,
           copy_input: bool = False, backend: str | None = None,
           progress: Callable[[float, int], None] | None = None) -> ReplaySummary:
    """Replay ``input_path`` through the processor into ``output_path`` (format by suffix)."""
    with _no_cyclic_gc():
        return _replay(input_path, output_path, config, copy_input, backend, progress)


def _replay(input_path: str | Path, output_path: str | Path, config: Config,
            copy_input: bool, backend: str | None,
            progress: Callable[[float, int], None] | None) -> ReplaySummary:
    frames = read_log(input_path)
    first = next(frames)  # raises LogFormatError for an empty/non-CAN file before writing
    proc = FrameProcessor(config, backend=backend)
    proc.warm_up()
    writer = open_writer(output_path)
    t_start = first.timestamp
    t_last = t_start
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    pending: list[can.Message] = []  # input frames not yet written (--all)
    try:
        for chunk in _chunks(_prepend(first, frames), CHUNK):
            t_last = chunk[-1].timestamp if chunk[-1].timestamp > t_last else t_last
            results = proc.process(chunk, t_last)
            if copy_input:
                pending.extend(chunk)
                pending = _write_merged(writer, pending, results)
            else:
                for r in results:
                    for m in r.frames:
                        writer.on_message_received(m)
            if progress is not None:
                progress(t_last - t_start, proc.stats["cycles"])
        results = proc.flush()
        if copy_input:
            _write_merged(writer, pending, results, final=True)
        else:
            for r in results:
                for m in r.frames:
                    writer.on_message_received(m)
    finally:
        writer.stop()
    return ReplaySummary(proc.stats, t_last - t_start, time.perf_counter() - wall0,
                         time.process_time() - cpu0)


# --- two processes: reading + checks + cycle formation | estimation + encoding + writing ----

BATCH = 512  # cycles per message between the two processes


def _assemble(input_path: str, config: Config, conn) -> None:
    """Child process: read the log, check the frames, form the cycles (the processor's
    :class:`~vdyn.gateway.cycle.Assembler`, exactly as :func:`~vdyn.gateway.processor.process`
    drives
    it), :func:`~vdyn.gateway.processor.prepare` them and send them in order; then the counters, or
    the error. The parent finishes them (:func:`~vdyn.gateway.processor.finish`: bank, frames)."""
    gc.disable()  # a short-lived process of short-lived objects (see _no_cyclic_gc)
    try:
        state = new_state(config, backend="numpy")  # the bank is not stepped here
        asm = state.assembler
        batch: list = []
        n_in = 0
        for msg in read_log(input_path):
            n_in += 1
            for cyc in asm.feed(msg):
                batch.append(prepare(state, cyc))
            if len(batch) >= BATCH:
                conn.send(("cycles", batch, msg.timestamp))
                batch = []
        batch.extend(prepare(state, cyc) for cyc in asm.flush())
        conn.send(("cycles", batch, asm.clock))
        conn.send(("end", (n_in, asm.counts, asm.stats), None))
    except (KeyboardInterrupt, BrokenPipeError):
        pass  # the parent stops too (Ctrl-C reaches the whole process group) or has stopped
    except VdynError as err:
        conn.send(("error", err, None))
    except Exception as err:  # noqa: BLE001 - reported, never a traceback on the console
        conn.send(("error", LogFormatError(f"{input_path}: {type(err).__name__}: {err}"),
                   None))
    finally:
        conn.close()


def replay_parallel(input_path: str | Path, output_path: str | Path, config: Config,
                    backend: str | None = None,
                    progress: Callable[[float, int], None] | None = None) -> ReplaySummary:
    """:func:`replay` on two cores (without ``--all``): the same steps in the same order, so the
    output is bit-identical to the one-process run (tested)."""
    with _no_cyclic_gc():
        return _replay_parallel(input_path, output_path, config, backend, progress)


def _replay_parallel(input_path: str | Path, output_path: str | Path, config: Config,
                     backend: str | None,
                     progress: Callable[[float, int], None] | None) -> ReplaySummary:
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_assemble, args=(str(input_path), config, send), daemon=True)
    child.start()
    send.close()
    writer = None
    try:
        state = new_state(config, backend=backend)
        state.bank.warm_up()
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        t_first = None
        t_last = 0.0
        while True:
            try:
                kind, payload, t = recv.recv()
            except EOFError:
                raise LogFormatError(f"{input_path}: the reader stopped unexpectedly") from None
            if kind == "error":
                raise payload
            if kind == "end":
                n_in, counts, stats = payload
                break
            if writer is None:
                writer = open_writer(output_path)
            for prep in payload:
                if t_first is None:
                    t_first = prep.t
                for m in finish(state, prep, 0.0).frames:
                    writer.on_message_received(m)
            t_last = max(t_last, t)
            if progress is not None and t_first is not None:
                progress(t_last - t_first, state.counters["cycles"])
        if writer is None:
            writer = open_writer(output_path)
    except BaseException:
        child.terminate()  # it may be blocked on a full pipe: do not wait for it
        raise
    finally:
        if writer is not None:
            writer.stop()
        child.join(timeout=10)
        if child.is_alive():
            child.terminate()
            child.join()
    state.counters["frames_in"] = n_in
    state.assembler.counts.update(counts)
    state.assembler.stats.update(stats)
    span = t_last - (t_first if t_first is not None else t_last)
    return ReplaySummary(state.stats, span, time.perf_counter() - wall0,
                         time.process_time() - cpu0)


def _prepend(first: can.Message, rest: Iterator[can.Message]) -> Iterator[can.Message]:
    yield first
    yield from rest


def _write_merged(writer, pending: list[can.Message], results, final: bool = False
                  ) -> list[can.Message]:
    """Write the input frames up to each cycle's time, then its frames; keep the rest."""
    k = 0
    for r in results:
        while k < len(pending) and pending[k].timestamp <= r.t:
            writer.on_message_received(pending[k])
            k += 1
        for m in r.frames:
            writer.on_message_received(m)
    if final:
        for m in pending[k:]:
            writer.on_message_received(m)
        return []
    return pending[k:]


def _progress_printer() -> Callable[[float, int], None]:
    last = [time.monotonic()]

    def show(log_time: float, cycles: int) -> None:
        now = time.monotonic()
        if now - last[0] >= 1.0:
            last[0] = now
            print(f"vdyn replay: {log_time:8.1f} s of log, {cycles} cycles", file=sys.stderr,
                  flush=True)

    return show


def default_jobs() -> int:
    """2 on a multi-core machine, else 1 (the output is the same). Measured with ``vdyn bench``:
    with a free core two processes are faster; on a loaded machine they are as fast as one."""
    return 2 if (os.cpu_count() or 1) >= 2 else 1


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    jobs = args.jobs if args.jobs else default_jobs()
    if jobs >= 2 and not args.all:
        summary = replay_parallel(args.input, args.output, config, backend=args.backend,
                                  progress=_progress_printer())
    else:
        summary = replay(args.input, args.output, config, copy_input=args.all,
                         backend=args.backend, progress=_progress_printer())
    print(f"vdyn replay: {args.input} -> {args.output}")
    for line in summary.lines():
        print(f"  {line}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="process a CAN log as the gateway would, as fast as it goes")
    p.add_argument("input", help="CAN log (.asc .blf .log .csv .trc, .mf4 with asammdf)")
    p.add_argument("-o", "--output", required=True,
                   help="log of the frames vdyn sends; format from the suffix")
    p.add_argument("--config", default=None, help="TOML configuration (default: built-in)")
    p.add_argument("--all", action="store_true", help="also copy the input frames")
    p.add_argument("--backend", choices=("numba", "numpy"), default=None,
                   help="estimator bank backend (default: numba when available)")
    p.add_argument("--jobs", type=int, choices=(1, 2), default=0,
                   help="1: one process; 2: read+check+cycles and estimate+write in two "
                        "processes (same output; default 2 on a multi-core machine)")
    p.set_defaults(func=run)


__all__ = ["replay", "replay_parallel", "default_jobs", "ReplaySummary", "register", "run"]
