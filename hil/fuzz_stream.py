"""The frame stream of the fuzz run (:mod:`vdyn.hil.fuzz`): a genuine drive with garbage in it.

The drive is cut into episodes: ``garbage_s`` of one kind of bad input mixed into the genuine
frames, then ``clean_s`` of the genuine frames alone (where recovery is measured). The kinds
come in shuffled rounds, so every kind appears once before any appears twice; ``mix`` draws a
kind per event. Per genuine frame in a garbage window, an *injecting* kind adds a Poisson
number of frames stamped between it and the next genuine frame; a *corrupting* kind alters the
genuine frame itself with a probability. :func:`stream` yields ``(target, msg, kind)``:
``target`` "b" (fed to the fuzz run and the clean run: a genuine frame as it was), "c" (the
clean run only: the genuine frame the fuzz run got altered or not at all) or "f" (the fuzz run
only: garbage, or the altered genuine frame), ``kind`` None for genuine frames.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import can
import numpy as np
from e2e.p01 import e2e_p01_protect
from vdyn.gateway.codec import COUNTER_MODULO, Codec

#: events per genuine frame in a garbage window (injecting kinds: mean number of frames added;
#: corrupting kinds: probability that the genuine frame is altered)
RATES = {
    "random": 3.0,      # random identifier (11/29-bit), DLC and data
    "vdyn_id": 2.0,     # random payload on vdyn's identifiers (inputs and outputs), CRC wrong
    "valid_crc": 1.0,   # random payload, correct E2E P01 CRC and a plausible counter
    "replay": 1.0,      # an older genuine frame again (valid CRC, stale counter)
    "format": 2.0,      # 29-bit copies of vdyn's identifiers, RTR, error and FD frames
    "duplicate": 0.5,   # the genuine frame twice
    "timestamp": 0.05,  # NaN, +-inf, far future, backwards: on a copy or on the frame itself
    "bitflip": 0.2,     # 1-3 bits of the genuine frame flipped
    "drop": 0.1,        # the genuine frame lost
    "reorder": 0.2,     # the genuine frame swapped with the next one
    "delay": 0.1,       # the genuine frame arrives (and is stamped) 0.5-20 ms later
}
#: the episode kinds: those above and "mix" (a kind drawn per genuine frame, at its rate)
KINDS = (*RATES, "mix")
INJECTING = frozenset({"random", "vdyn_id", "valid_crc", "replay", "format", "duplicate"})
MAX_DELAY = 0.020  # s, the largest delay of a "delay" event


@dataclass(frozen=True)
class Episode:
    """Garbage of ``kind`` in [t0, t1), then the genuine frames alone in [t1, t2)."""

    kind: str
    t0: float
    t1: float
    t2: float


def schedule(t_start: float, t_end: float, garbage_s: float, clean_s: float, lead_s: float,
             rng: np.random.Generator) -> list[Episode]:
    """Episodes from ``t_start + lead_s`` (the filters converge first) up to ``t_end``."""
    episodes: list[Episode] = []
    t = t_start + lead_s
    todo: list[str] = []
    while t + garbage_s + clean_s <= t_end:
        if not todo:
            todo = [KINDS[i] for i in rng.permutation(len(KINDS))]
        episodes.append(Episode(todo.pop(), t, t + garbage_s, t + garbage_s + clean_s))
        t += garbage_s + clean_s
    return episodes


def _message(t: float, frame_id: int, data: bytes | bytearray, *, extended: bool = False,
             dlc: int | None = None, **kw) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=frame_id, is_extended_id=extended,
                       data=bytearray(data), dlc=len(data) if dlc is None else dlc,
                       check=False, **kw)


def copy(m: can.Message, **changes) -> can.Message:
    kw = dict(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
              is_extended_id=m.is_extended_id, data=bytearray(m.data), dlc=m.dlc,
              is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame,
              is_fd=m.is_fd)
    kw.update(changes)
    return can.Message(check=False, **kw)


class Forger:
    """Makes the garbage frames; knows vdyn's identifiers and the genuine counters."""

    def __init__(self, codec: Codec, rng: np.random.Generator) -> None:
        self.rng = rng
        self.length = {m.frame_id: m.length for m in codec.layouts}
        self.inputs = [m.frame_id for m in codec.layouts if "VDYN" not in m.senders]
        self.outputs = [m.frame_id for m in codec.layouts if "VDYN" in m.senders]
        self.counter: dict[int, int] = {}  # newest genuine counter per identifier
        self.history: deque[can.Message] = deque(maxlen=256)  # the genuine frames, newest last
        self.counter_out = [0] * len(self.outputs)

    def saw(self, g: can.Message) -> None:
        self.counter[g.arbitration_id] = g.data[1] & 0x0F
        self.history.append(g)

    def _bytes(self, n: int) -> bytes:
        return self.rng.integers(0, 256, n, dtype=np.uint8).tobytes()

    def random(self, t: float, g: can.Message) -> can.Message:
        ext = self.rng.random() < 0.3
        frame_id = int(self.rng.integers(0, 1 << 29 if ext else 1 << 11))
        return _message(t, frame_id, self._bytes(int(self.rng.integers(0, 9))), extended=ext)

    def vdyn_id(self, t: float, g: can.Message) -> can.Message:
        frame_id = int(self.rng.choice(self.inputs + self.outputs))
        n = self.length[frame_id] if self.rng.random() < 0.8 else int(self.rng.integers(0, 9))
        data = bytearray(self._bytes(n))
        if n >= 2:  # a wrong CRC for sure (a random byte is right once in 256)
            fix = bytearray(data)
            e2e_p01_protect(fix, frame_id, increment_counter=False)
            if fix[0] == data[0]:
                data[0] ^= 0xFF
        return _message(t, frame_id, data)

    def valid_crc(self, t: float, g: can.Message) -> can.Message:
        rng = self.rng
        if rng.random() < 0.8:  # a sensor's identifier, a counter the checks could believe
            frame_id = int(rng.choice(self.inputs))
            counter = (self.counter.get(frame_id, 0) + int(rng.integers(0, 3))) % COUNTER_MODULO
        else:  # a second sender on one of vdyn's own output identifiers
            frame_id = int(rng.choice(self.outputs))
            counter = int(rng.integers(0, COUNTER_MODULO))
        data = bytearray(self._bytes(self.length[frame_id]))
        data[1] = (data[1] & 0xF0) | counter
        e2e_p01_protect(data, frame_id, increment_counter=False)
        return _message(t, frame_id, data)

    def replay(self, t: float, g: can.Message) -> can.Message:
        old = self.history[-int(self.rng.integers(1, len(self.history) + 1))]
        return copy(old, timestamp=t)

    def format(self, t: float, g: can.Message) -> can.Message:
        rng = self.rng
        what = int(rng.integers(0, 4))
        if what == 0:  # another ECU's 29-bit message numbered like one of vdyn's
            return copy(g, timestamp=t, is_extended_id=True)
        if what == 1:  # a remote frame
            return _message(t, g.arbitration_id, b"", dlc=g.dlc, is_remote_frame=True)
        if what == 2:  # an error frame
            return _message(t, 0, b"", is_error_frame=True)
        n = int(rng.choice([8, 12, 16, 24, 32, 48, 64]))  # CAN FD, the genuine data padded
        return _message(t, g.arbitration_id, bytes(g.data).ljust(n, b"\0"), is_fd=True,
                        bitrate_switch=bool(rng.random() < 0.5))

    def duplicate(self, t: float, g: can.Message) -> can.Message:
        return copy(g, timestamp=t)

    def bad_times(self, t: float) -> list[float]:
        """One bad stamp, or two 0.1 ms apart (a sender's clock off by seconds for two
        frames: the second confirms the first)."""
        rng = self.rng
        what = int(rng.integers(0, 7))
        if what < 3:
            return [(math.nan, math.inf, -math.inf)[what]]
        if what == 3:
            return [t + 10.0 ** rng.uniform(1.0, 6.0)]  # 10 s .. 11 days ahead
        if what == 4:
            return [t + rng.uniform(1.5, 6.0)]  # a few seconds ahead
        if what == 5:
            return [t - 10.0 ** rng.uniform(-2.0, 2.0)]  # 10 ms .. 100 s back
        ahead = t + rng.uniform(1.5, 6.0)
        return [ahead, ahead + 1e-4]

    def bitflip(self, g: can.Message) -> can.Message:
        data = bytearray(g.data)
        for _ in range(int(self.rng.integers(1, 4))):
            bit = int(self.rng.integers(0, 8 * len(data)))
            data[bit // 8] ^= 1 << bit % 8
        return copy(g, data=data)


def _alter(kind: str, g: can.Message, t_next: float, forger: Forger, held: list,
           seq: Iterator[int], tag: str) -> Iterator[tuple[str, can.Message, str | None]]:
    """A corrupting event on the genuine frame ``g``: what the two runs get (frames pushed on
    ``held`` reach the fuzz run at their release time)."""
    rng, t = forger.rng, g.timestamp
    if kind == "timestamp" and rng.random() < 0.5:  # copies with bad stamps
        yield "b", g, None
        for bad in forger.bad_times(t):
            yield "f", copy(g, timestamp=bad), tag
        return
    yield "c", g, None
    if kind == "timestamp":  # the genuine frame itself with a bad stamp (and a copy)
        for bad in forger.bad_times(t):
            yield "f", copy(g, timestamp=bad), tag
    elif kind == "bitflip":
        yield "f", forger.bitflip(g), tag
    elif kind == "reorder":  # out after the next genuine frame, with its own stamp
        heapq.heappush(held, (t_next, next(seq), g, tag))
    elif kind == "delay":  # out when it is due, stamped then
        late = t + float(rng.uniform(0.0005, MAX_DELAY))
        heapq.heappush(held, (late, next(seq), copy(g, timestamp=late), tag))
    # "drop": nothing reaches the fuzz run


def stream(genuine: Sequence[can.Message], episodes: Sequence[Episode], forger: Forger,
           counts: dict[str, int]) -> Iterator[tuple[str, can.Message, str | None]]:
    """The fuzz stream over ``genuine`` (module docstring); ``counts[kind]`` += events."""
    rng = forger.rng
    others = list(RATES)
    held: list[tuple[float, int, can.Message, str]] = []  # (release, seq, msg, kind): a heap
    seq = itertools.count()
    e = 0
    for j, g in enumerate(genuine):
        t = g.timestamp
        while held and held[0][0] < t:  # (a frame released at t comes after the one at t)
            _, _, msg, kind = heapq.heappop(held)
            yield "f", msg, kind
        forger.saw(g)
        while e < len(episodes) and t >= episodes[e].t1:
            e += 1
        ep = episodes[e] if e < len(episodes) and t >= episodes[e].t0 else None
        if ep is None:
            yield "b", g, None
            continue
        kind = ep.kind if ep.kind != "mix" else others[int(rng.integers(0, len(others)))]
        rate = RATES[kind]
        t_next = genuine[j + 1].timestamp if j + 1 < len(genuine) else t + 1e-4
        if kind in INJECTING:
            yield "b", g, None
            n = int(rng.poisson(rate))
            counts[ep.kind] += n
            make = getattr(forger, kind)
            for u in np.sort(rng.random(n)).tolist():
                yield "f", make(t + u * (t_next - t), g), ep.kind
            continue
        if rng.random() >= min(rate, 1.0):
            yield "b", g, None
            continue
        counts[ep.kind] += 1
        yield from _alter(kind, g, t_next, forger, held, seq, ep.kind)
    for _, _, msg, kind in sorted(held):
        yield "f", msg, kind


__all__ = ["Episode", "Forger", "KINDS", "RATES", "schedule", "stream", "copy"]
