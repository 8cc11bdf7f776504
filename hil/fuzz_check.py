"""The oracle of the fuzz run (:mod:`vdyn.hil.fuzz`): output frames checked against the DBC
with cantools and autosar-e2e (not vdyn's codec), the corner outputs of a run as CAN carries
them, and the comparison with the clean run (the error of OK corner-cycles, the recovery after
each garbage window)."""

from __future__ import annotations

import math
from collections import Counter

import can
import cantools
import numpy as np
from e2e.p01 import e2e_p01_check
from vdyn.gateway.codec import COUNTER_MODULO, DEFAULT_DBC
from vdyn.hil.fuzz_stream import Episode

CORNER_IDS = (0x200, 0x201, 0x202, 0x203)  # VDYN_FL..RR (docs/design.md §2)
#: a corner value at one of these DBC limits was clipped: not OK; TireForce 0 is a
#: wheel off the ground, not a clip
CLIPPED = {"BodyVel": (True, True), "WheelVel": (True, True), "TireForce": (False, True)}


class OutputChecker:
    """Every output frame against the DBC with cantools and autosar-e2e (independent of vdyn's
    codec); invalid ones counted by reason, the first few kept."""

    def __init__(self, dbc: str = str(DEFAULT_DBC)) -> None:
        db = cantools.database.load_file(dbc)
        self.db = db
        self.msgs = {m.frame_id: (m.length, [(s.name, s.minimum, s.maximum) for s in m.signals])
                     for m in db.messages if "VDYN" in m.senders}
        self.counter: dict[int, int] = {}
        self.reasons: Counter = Counter()
        self.examples: list[dict] = []
        self.frames = 0

    def restart(self) -> None:
        """A new processor: its counters start over."""
        self.counter.clear()

    def _bad(self, reason: str, msg: can.Message, kind: str | None) -> None:
        self.reasons[reason] += 1
        if len(self.examples) < 5:
            self.examples.append({"reason": reason, "kind": kind, "frame": describe(msg)})

    def check(self, msg: can.Message, kind: str | None = None) -> dict | None:
        """The decoded signals of a valid frame (None, and counted, when it is not valid;
        what still decodes of an invalid frame is returned as well)."""
        self.frames += 1
        spec = self.msgs.get(msg.arbitration_id)
        if spec is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame \
                or msg.is_fd:
            self._bad("identifier/format", msg, kind)
            return None
        length, signals = spec
        data = bytearray(msg.data)
        if msg.dlc != length or len(data) != length:
            self._bad("dlc", msg, kind)
            return None
        ok = True
        if not e2e_p01_check(data, msg.arbitration_id):
            self._bad("crc", msg, kind)
            ok = False
        counter = data[1] & 0x0F
        last = self.counter.get(msg.arbitration_id)
        self.counter[msg.arbitration_id] = counter
        if last is not None and counter != (last + 1) % COUNTER_MODULO:
            self._bad("counter", msg, kind)
            ok = False
        values = self.db.decode_message(msg.arbitration_id, bytes(data), decode_choices=False)
        for name, lo, hi in signals:
            if not lo <= values[name] <= hi:
                self._bad(f"range {name}", msg, kind)
                ok = False
        if not math.isfinite(msg.timestamp):
            self._bad("timestamp", msg, kind)
            ok = False
        if values.get("Status") == 0 and self._clipped(values, signals):
            self._bad("OK but clipped", msg, kind)
            ok = False
        return values if ok else values | {"_invalid": True}

    @staticmethod
    def _clipped(values: dict, signals: list) -> bool:
        for name, lo, hi in signals:
            low, high = CLIPPED.get(name, (False, False))
            if (low and values[name] <= lo) or (high and values[name] >= hi):
                return True
        return False


def describe(msg: can.Message) -> str:
    flags = "".join(f for f, on in ((" ext", msg.is_extended_id), (" rtr", msg.is_remote_frame),
                                    (" err", msg.is_error_frame), (" fd", msg.is_fd)) if on)
    return (f"t={float(msg.timestamp)!r} id=0x{msg.arbitration_id:x}{flags} dlc={msg.dlc} "
            f"data={bytes(msg.data).hex()}")


class Cycles:
    """The corner outputs of a run: per cycle t, Status (4) and BodyVel (4), as CAN carries
    them (decoded by :class:`OutputChecker`); a corner whose frame is invalid reads -1."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.status: list[list[int]] = []
        self.body: list[list[float]] = []
        self.kind: list[str | None] = []  # the kind of the frame whose call closed the cycle

    def add(self, t: float, frames: list[can.Message], checker: OutputChecker,
            kind: str | None) -> None:
        status, body = [-1] * 4, [math.nan] * 4
        for msg in frames:
            values = checker.check(msg, kind)
            if msg.arbitration_id in CORNER_IDS and values is not None:
                c = msg.arbitration_id - CORNER_IDS[0]
                status[c] = -1 if "_invalid" in values else int(values["Status"])
                body[c] = float(values["BodyVel"])
        self.t.append(t)
        self.status.append(status)
        self.body.append(body)
        self.kind.append(kind)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.array(self.t, dtype=float), np.array(self.status, dtype=int).reshape(-1, 4),
                np.array(self.body, dtype=float).reshape(-1, 4))



def labels(t: np.ndarray, closers: list[str | None], episodes: list[Episode]) -> list[str]:
    """Per cycle: the kind of the episode (garbage window + clean window) it falls in, else the
    kind of the frame whose call closed it (``genuine`` for a genuine frame)."""
    t0 = np.array([e.t0 for e in episodes] or [math.inf])
    t2 = np.array([e.t2 for e in episodes] or [math.inf])
    tt = np.where(np.isfinite(t), t, -math.inf)
    i = np.searchsorted(t0, tt, side="right") - 1
    inside = (i >= 0) & (tt < t2[np.maximum(i, 0)])
    return [episodes[k].kind if ok else (c or "genuine")
            for k, ok, c in zip(i.tolist(), inside.tolist(), closers, strict=True)]


def ok_errors(fuzz: Cycles, clean: Cycles, period: float):
    """Per fuzz cycle and corner: OK or not, and |BodyVel - clean| at the nearest clean cycle
    (inf where no clean cycle lies within half a period)."""
    ft, fs, fb = fuzz.arrays()
    ct, _, cb = clean.arrays()
    if ft.size == 0 or ct.size < 2:
        return np.zeros((ft.size, 4), bool), np.full((ft.size, 4), math.inf)
    right = np.clip(np.searchsorted(ct, np.nan_to_num(ft, nan=math.inf)), 1, ct.size - 1)
    left = right - 1
    with np.errstate(invalid="ignore"):
        pick = np.where(np.abs(ft - ct[left]) <= np.abs(ft - ct[right]), left, right)
        matched = np.abs(ft - ct[pick]) <= period / 2
    err = np.abs(fb - cb[pick])
    err[~matched] = math.inf
    return fs == 0, err


def recoveries(fuzz: Cycles, clean: Cycles, episodes: list[Episode], tol: float) -> list[float]:
    """Per episode: the time from the end of its garbage until the cycles are the clean run's
    (the same Status, BodyVel within ``tol``, every corner) for the rest of its clean window;
    inf when they never are."""
    ft, fs, fb = fuzz.arrays()
    ct, cs, cb = clean.arrays()
    at = {t: k for k, t in enumerate(ft.tolist())}  # the last fuzz cycle at each instant
    out = []
    for ep in episodes:
        sel = np.nonzero((ct >= ep.t1) & (ct < ep.t2))[0]
        good = np.zeros(sel.size, bool)
        for n, k in enumerate(sel.tolist()):
            j = at.get(ct[k])
            good[n] = j is not None and bool((fs[j] == cs[k]).all()) and \
                bool((np.abs(fb[j] - cb[k]) <= tol).all())
        bad = np.nonzero(~good)[0]
        if bad.size == 0:
            out.append(0.0)
        elif bad[-1] == sel.size - 1:
            out.append(math.inf)
        else:
            out.append(float(ct[sel[bad[-1] + 1]] - ep.t1))
    return out


def worst(values: list[float]) -> float | None:
    finite = [v for v in values if math.isfinite(v)]
    return round(max(finite), 4) if finite else None


__all__ = ["OutputChecker", "Cycles", "describe", "ok_errors", "recoveries", "labels",
           "worst", "CORNER_IDS"]
