"""The genuine stream survives injected frames.

Stale-counter replays, a counter flood and a sender restart through the frame processor fed one
frame per call (as the daemon does), against the clean run; a second sender on vdyn's output
identifiers through the processor, ``vdyn replay``, and the gateway on a ``virtual`` bus with
Zenoh (docs/bus.md, "Injected frames" and "Foreign outputs"). VDYN_STATUS is decoded with
cantools (the independent oracle).
"""

from __future__ import annotations

import json
import subprocess
import threading
import time

import can
import cantools
import numpy as np
import pytest
import zenoh
from live_conftest import VDYN, child_env, free_port, wait_for
from vdyn.gateway.checks import CONTEST_HOLD
from vdyn.gateway.codec import Codec
from vdyn.gateway.daemon import Gateway
from vdyn.gateway.processor import FrameProcessor
from vdyn.gateway.publisher import zenoh_config
from vdyn.gateway.synthetic import generate

from vdyn.config import Config, ZenohConfig, config_from_dict

CODEC = Codec()
DB = cantools.database.load_file(str(CODEC.path), strict=True)
SENSOR_IDS = {CODEC.layout(n).frame_id for n in ("BODY_IMU", "WHEEL_FL", "WHEEL_FR", "WHEEL_RL",
                                                 "WHEEL_RR", "OBSTACLE", "VEHICLE_SPEED")}
STATUS_ID = CODEC.layout("VDYN_STATUS").frame_id
FL_ID = CODEC.layout("WHEEL_FL").frame_id
T0, T1 = 1.0, 1.5          # the attack
OK, DEGRADED, INVALID = 0, 1, 2


@pytest.fixture(scope="module")
def stream():
    return generate(3.0, seed=3)


def _copy(m: can.Message, t: float) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=m.arbitration_id, is_extended_id=False,
                       dlc=m.dlc, data=bytearray(m.data))


def _per_frame(frames, **kw):
    """Results of a fresh processor fed one frame per call (the daemon's pattern)."""
    proc = FrameProcessor(Config(), **kw)
    proc.warm_up()
    out = []
    for m in frames:
        out += proc.process([m], m.timestamp)
    return out + proc.flush(), proc


@pytest.fixture(scope="module")
def clean(stream):
    return _per_frame(stream.frames)[0]


def _replayed(frames, offset: float, age: float = 0.5, ids=SENSOR_IDS):
    """After every genuine frame of ``ids`` in [T0, T1), at +``offset``, the frame of the same
    message ``age`` earlier (valid CRC, its old counter: 125 frames = 5 counter steps back)."""
    history: dict[int, list[can.Message]] = {}
    out = []
    for m in frames:
        out.append(m)
        history.setdefault(m.arbitration_id, []).append(m)
        if T0 <= m.timestamp < T1 and m.arbitration_id in ids:
            old = [h for h in history[m.arbitration_id] if h.timestamp <= m.timestamp - age]
            out.append(_copy(old[-1], m.timestamp + offset))
    return sorted(out, key=lambda m: m.timestamp)


def _compare(results, clean, corners=range(4)):
    """Per-window arrays aligned with the clean run: statuses, clean statuses, |d body_vel|."""
    assert [r.t for r in results] == [r.t for r in clean]   # not one cycle more or less
    t = np.array([r.t for r in clean])
    st = np.array([r.status for r in results])[:, list(corners)]
    ref = np.array([r.status for r in clean])[:, list(corners)]
    err = np.abs(np.array([r.body_vel for r in results]) - np.array([r.body_vel for r in clean]))
    return t, st, ref, err[:, list(corners)]


@pytest.mark.parametrize("offset", [5e-5, 2e-3], ids=["after-each-frame", "mid-period"])
def test_stale_replay_between_the_genuine_frames(stream, clean, offset):
    """Before the counter rules of gateway/checks.py: 96.8 % of corner-cycles INVALID during the
    attack, 0.50 m/s body velocity error, and the mid-period IMU replays opened 123 extra
    cycles."""
    results, proc = _per_frame(_replayed(stream.frames, offset))
    t, st, ref, err = _compare(results, clean)
    during = (t >= T0 + 0.004) & (t < T1)
    assert np.all(st[during] == np.where(ref[during] == INVALID, INVALID, DEGRADED))
    assert err.max() < 1e-9                            # the genuine frames were used, all of them
    after = t >= T1 + 0.1                              # recover_cycles later: as if nothing
    assert np.array_equal(st[after], ref[after])
    rejected = proc.stats["rejected"]
    assert rejected["sequence"] + rejected["repeated"] == sum(1 for m in stream.frames
                                       if T0 <= m.timestamp < T1 and m.arbitration_id in SENSOR_IDS)
    assert "hysteresis" not in rejected and "late" not in rejected


def test_counter_flood_on_one_wheel(stream, clean):
    """One captured WHEEL_FL frame repeated ten times a period for 0.5 s (valid CRC, one
    counter): FL DEGRADED, never INVALID because of it, the other corners untouched, and the
    estimate is the clean one: the captured frame, refused once, is refused also where its
    counter fits the sequence. Before the counter rules of gateway/checks.py: the flood made
    WHEEL_FL unhealthy and FL INVALID throughout."""
    captured = next(m for m in stream.frames if m.arbitration_id == FL_ID and m.timestamp > 0.6)
    frames = list(stream.frames)
    for k in range(125):
        t = T0 + 0.004 * k
        frames += [_copy(captured, t + 3e-4 * (j + 1)) for j in range(10)]
    results, proc = _per_frame(sorted(frames, key=lambda m: m.timestamp))
    t, st, ref, err = _compare(results, clean)
    during = (t >= T0 + 0.004) & (t < T1)
    fl, others = st[:, 0], st[:, 1:]
    assert np.all(fl[during] == np.where(ref[during, 0] == INVALID, INVALID, DEGRADED))
    assert np.array_equal(others, ref[:, 1:])
    assert np.abs(err[:, 1:]).max() < 1e-9
    assert err.max() < 1e-9
    assert np.array_equal(st[t >= T1 + 0.1], ref[t >= T1 + 0.1])
    assert proc.stats["rejected"].get("hysteresis", 0) == 0


def test_genuine_sender_restart_is_accepted_after_the_confirming_frames(stream, clean):
    """WHEEL_FL restarts at 1.6 s without a silence (its counter jumps by 7 and goes on from
    there): its first RESYNC_FRAMES - 1 = 2 frames are refused (``sequence``; VDYN_STATUS
    Missing/Rejected bit 0 in those two cycles only), the third is used, and the statuses and
    estimates come back to the clean run's. Before those rules one frame moved
    the sequence (one refused)."""
    restart = 1.6
    frames = []
    for m in stream.frames:
        if m.arbitration_id == FL_ID and m.timestamp >= restart:
            counter = ((m.data[1] & 0x0F) + 7) % 15
            values = {k: v for k, v in CODEC.decode(m).items() if k not in ("CRC", "Counter")}
            m = CODEC.encode("WHEEL_FL", values, counter, m.timestamp)
        frames.append(m)
    results, proc = _per_frame(frames)
    t, st, ref, err = _compare(results, clean)
    assert proc.stats["rejected"]["sequence"] == 2
    assert proc.state.assembler.by_index[0].resyncs == 1
    status = [DB.decode_message(STATUS_ID, bytes(r.frames[4].data)) for r in results]
    late = [(r.t, s) for r, s in zip(results, status, strict=True) if r.t > 0.1]  # after start
    assert [round(t, 3) for t, s in late if s["Missing"] & 1] == [restart, restart + 0.004]
    assert [round(t, 3) for t, s in late if s["Rejected"] & 1] == [restart, restart + 0.004]
    assert np.all(st[(t >= restart) & (t < restart + 0.04), 0] != OK)
    assert np.array_equal(st[t >= restart + 0.3], ref[t >= restart + 0.3])
    assert err[t >= restart + 0.3].max() < 0.01             # two samples lost, recovered


FORGED_ACCEL = 48.0  # m/s^2: in the DBC range, far from the drive's wheel accelerations


def _forged(frames, offset: float, ahead: int):
    """After (offset > 0) or before (offset < 0) every genuine WHEEL_FL frame in [T0, T1), a
    forged one: correct E2E CRC, the genuine counter + ``ahead`` (what E2E accepts), Accel
    FORGED_ACCEL."""
    out = []
    for m in frames:
        out.append(m)
        if m.arbitration_id == FL_ID and T0 <= m.timestamp < T1:
            counter = ((m.data[1] & 0x0F) + ahead) % 15
            out.append(CODEC.encode("WHEEL_FL", {"Accel": FORGED_ACCEL, "DamperDefl": 0.0},
                                    counter, m.timestamp + offset))
    return sorted(out, key=lambda m: m.timestamp)


def _fed_to_the_bank(frames):
    """The per-frame results and every (y, valid) the bank was stepped with."""
    proc = FrameProcessor(Config())
    proc.warm_up()
    seen = []
    step = proc.state.bank.step
    proc.state.bank.step = lambda y, v, s, x: seen.append((y.copy(), v.copy())) or step(y, v, s, x)
    out = []
    for m in frames:
        out += proc.process([m], m.timestamp)
    return out + proc.flush(), proc, seen


@pytest.mark.parametrize(("offset", "ahead"), [(1e-4, 1), (-5e-5, 0)],
                         ids=["next-counter-after", "same-counter-before"])
def test_valid_crc_forgeries_never_reach_the_estimate(stream, clean, offset, ahead):
    """A second sender on WHEEL_FL for 0.5 s, one forged frame per genuine one in the same
    cycle, with a counter E2E accepts: after the genuine frame with the next counter (the
    genuine one is then REPEATED), or just before it with the genuine counter. The frame that
    E2E took cannot be told from the genuine, so neither is used (two frames for one cycle; the
    same counter with another payload): the forged accelerations never reach the filter, FL is
    never OK during the attack, the other corners are the clean run's, and after the attack the
    genuine sequence is used again within a few cycles. Before (newest frame wins; the accepted
    counter decides): the forged Accel was fed to the filter in every cycle of the attack."""
    results, proc, seen = _fed_to_the_bank(_forged(stream.frames, offset, ahead))
    t, st, ref, err = _compare(results, clean)
    y = np.array([a for a, _ in seen])
    valid = np.array([v for _, v in seen])
    assert not np.any(valid[:, 0, 1] & (np.abs(y[:, 0, 1] - FORGED_ACCEL) < 1e-3))
    during = (t >= T0 + 0.004) & (t < T1 + 0.012)
    assert np.all(st[during, 0] != OK)
    assert np.array_equal(st[:, 1:], ref[:, 1:]) and err[:, 1:].max() < 1e-9
    used_fl = valid[:, 0, 1] & (t >= T1)
    assert used_fl.any() and t[used_fl][0] < T1 + 0.03  # the genuine sequence re-acquired
    assert proc.state.assembler.by_index[0].contests > 0
    assert proc.stats["rejected"]["contested"] > 0
    frames = _forged(stream.frames, offset, ahead)  # the same, 2 048 frames per call
    batched = FrameProcessor(Config())
    many = []
    for k in range(0, len(frames), 2048):
        many += batched.process(frames[k:k + 2048], frames[min(k + 2047, len(frames) - 1)]
                                .timestamp)
    many += batched.flush()
    assert [(r.t, [bytes(f.data) for f in r.frames]) for r in results] == \
        [(r.t, [bytes(f.data) for f in r.frames]) for r in many]


def test_a_forged_frame_after_a_contested_one_in_the_same_cycle_is_not_used(stream):
    """The hold of a contest ends between the genuine WHEEL_FL frame of a cycle (contested, its
    data not used) and a forged one with the next counter in the same cycle: the forged frame
    is the second in-sequence frame for that cycle, so it is not used either (and contests the
    message again). Without counting the contested frame as the cycle's frame the forged one
    was the only used frame of the cycle and reached the filter."""
    fl = [m for m in stream.frames if m.arbitration_id == FL_ID and m.timestamp > T0]
    hold = CONTEST_HOLD * CODEC.layout("WHEEL_FL").cycle_time
    g3 = fl[3]
    te = g3.timestamp - hold + 1e-5  # the contest ends 10 us after g3
    before = [m for m in fl if m.timestamp < te][-1]
    other = CODEC.encode("WHEEL_FL", {"Accel": 1.5, "DamperDefl": 0.0},
                         before.data[1] & 0x0F, te)  # the accepted counter, other data
    forged = CODEC.encode("WHEEL_FL", {"Accel": FORGED_ACCEL, "DamperDefl": 0.0},
                          ((g3.data[1] & 0x0F) + 1) % 15, g3.timestamp + 1e-4)
    frames = sorted([*stream.frames, other, forged], key=lambda m: m.timestamp)
    _, proc, seen = _fed_to_the_bank(frames)
    y = np.array([a for a, _ in seen])
    valid = np.array([v for _, v in seen])
    assert not np.any(valid[:, 0, 1] & (np.abs(y[:, 0, 1] - FORGED_ACCEL) < 1e-3))
    assert proc.state.assembler.stats["superseded"] == 1  # the two frames of g3's cycle


def _vdyn_fl(t: float, counter: int = 3) -> can.Message:
    return CODEC.encode("VDYN_FL", {"Status": 0, "BodyVel": 0.5, "WheelVel": 0.2,
                                    "TireForce": 2400.0}, counter, t)


def _foreign_flags(results):
    return [(r.t, DB.decode_message(STATUS_ID, bytes(r.frames[4].data))["ForeignOutput"])
            for r in results]


def test_foreign_output_frame_sets_the_next_status_and_is_counted(stream):
    """A VDYN_FL frame in the input (another sender on vdyn's output identifier): counted, and
    ForeignOutput = 1 in the next VDYN_STATUS only (cantools decodes it)."""
    frames = [m for m in stream.frames if m.timestamp < 0.4]
    frames.append(_vdyn_fl(0.2021))
    frames.sort(key=lambda m: m.timestamp)
    results, proc = _per_frame(frames)
    flags = _foreign_flags(results)
    assert [t for t, f in flags if f] == [pytest.approx(0.204)]
    assert proc.stats["foreign_outputs"] == {"VDYN_FL": 1}
    # a 29-bit frame with the same number is another ECU's message, not vdyn's
    ext = _copy(_vdyn_fl(0.3021), 0.3021)
    ext.is_extended_id = True
    results, proc = _per_frame(sorted([*frames, ext], key=lambda m: m.timestamp))
    assert sum(f for _, f in _foreign_flags(results)) == 1
    # replay's processor counts them but reports no bus fault (the log's VDYN_* are recorded)
    results, proc = _per_frame(frames, report_foreign=False)
    assert not any(f for _, f in _foreign_flags(results))
    assert proc.stats["foreign_outputs"] == {"VDYN_FL": 1}


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_replay_of_a_log_with_vdyn_frames_counts_them_in_the_summary(stream, tmp_path, jobs):
    """`vdyn replay` of a log recorded on a car running vdyn: the VDYN_* frames are counted in
    the summary ("foreign outputs"), no VDYN_STATUS of the output has ForeignOutput set."""
    frames = [m for m in stream.frames if m.timestamp < 0.5]
    frames += [_vdyn_fl(0.1021 + 0.004 * k, k % 15) for k in range(50)]
    frames.sort(key=lambda m: m.timestamp)
    log, out = tmp_path / "car.asc", tmp_path / "out.asc"
    with can.ASCWriter(str(log)) as writer:
        for m in frames:
            writer.on_message_received(m)
    run = subprocess.run([VDYN, "replay", str(log), "-o", str(out), "--jobs", jobs],
                         capture_output=True, text=True, env=child_env(), timeout=600)
    assert run.returncode == 0, run.stderr
    text = run.stdout + run.stderr
    assert "foreign outputs (VDYN_* frames in the input): VDYN_FL 50" in text
    status = [DB.decode_message(STATUS_ID, bytes(m.data)) for m in can.LogReader(str(out))
              if m.arbitration_id == STATUS_ID]
    assert len(status) > 100 and not any(s["ForeignOutput"] for s in status)


# --- the gateway on a virtual bus, with Zenoh -----------------------------------------------

class _Live:
    """A Gateway in a thread on a ``virtual`` channel with Zenoh on a free loopback port, a
    peer bus on the channel and a Zenoh subscriber to the status key."""

    def __init__(self, channel: str, can_extra: dict | None = None,
                 interface: str = "virtual") -> None:
        port = free_port()
        self.prefix = f"vdyn/inj{port}"
        self.config = config_from_dict({
            "can": {"interface": interface, "channel": channel, "preserve_timestamps": True,
                    **(can_extra or {})},
            "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "key_prefix": self.prefix},
            "gateway": {"status_period": 0.05}})
        self.gateway = Gateway(self.config)
        self.thread = threading.Thread(target=self.gateway.run)
        self.peer = can.Bus(interface=interface, channel=channel, preserve_timestamps=True)
        self.port = port
        self.docs: list[dict] = []

    def __enter__(self) -> _Live:
        self.thread.start()
        assert wait_for(lambda: self.gateway.bus is not None, 120.0)
        assert wait_for(lambda: getattr(self.gateway.pub, "_thread", None) is not None, 30.0)
        cfg = zenoh_config(ZenohConfig(listen=(), connect=(f"tcp/127.0.0.1:{self.port}",)))
        self.session = zenoh.open(cfg)
        self.sub = self.session.declare_subscriber(
            f"{self.prefix}/status", lambda s: self.docs.append(json.loads(s.payload.to_bytes())))
        return self

    def __exit__(self, *exc: object) -> None:
        self.gateway.stop_event.set()
        self.thread.join(10.0)
        self.sub.undeclare()
        self.session.close()
        self.peer.shutdown()

    def statuses(self, want: int) -> list[dict]:
        got, end = [], time.monotonic() + 60.0
        while len(got) < want and time.monotonic() < end:
            msg = self.peer.recv(0.1)
            if msg is not None and msg.arbitration_id == STATUS_ID:
                got.append(DB.decode_message(STATUS_ID, bytes(msg.data)))
        return got


def _send(live: _Live, frames) -> None:
    for m in frames:
        live.peer.send(_copy(m, 7000.0 + m.timestamp))


def test_gateway_reports_a_second_sender_on_can_and_zenoh(stream):
    cycles = [m for m in stream.frames if m.timestamp < 0.8]
    with _Live("inj-foreign") as live:
        assert wait_for(lambda: live.docs, 10.0)          # the subscriber is connected
        _send(live, [m for m in cycles if m.timestamp < 0.4])
        before = live.statuses(100)
        live.peer.send(_vdyn_fl(7000.3999))               # another node sends VDYN_FL
        _send(live, [m for m in cycles if m.timestamp >= 0.4])
        after = live.statuses(100)
        assert wait_for(lambda: live.docs[-1]["foreign_outputs"] == {"VDYN_FL": 1}, 10.0)
    assert len(before) == 100 and not any(s["ForeignOutput"] for s in before)
    assert len(after) == 100 and [s["ForeignOutput"] for s in after][:2] == [1, 0]
    assert sum(s["ForeignOutput"] for s in after) == 1
    assert live.docs[-1]["counters"]["foreign_outputs"] == {"VDYN_FL": 1}


@pytest.fixture()
def broker():
    """``vdyn broker``'s server on a free port (python-can-remote over ``virtual``)."""
    from vdyn.gateway.broker import make_server, url_of
    server = make_server(0, channel=f"inj-broker-{free_port()}")
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05},
                              daemon=True)
    thread.start()
    try:
        yield url_of(server)
    finally:
        server.shutdown()
        server.server_close()


@pytest.mark.parametrize("interface", ["virtual", "remote"])
def test_gateway_that_hears_its_own_frames_reports_nothing(stream, interface, request):
    """``receive_own_messages``: the gateway's own frames come back to it (``virtual``: with
    ``is_rx`` False; ``remote``, the lab broker: with ``is_rx`` True, as byte-identical copies);
    they are not a second sender (its echo filter), so nothing is reported on CAN or Zenoh."""
    channel = request.getfixturevalue("broker") if interface == "remote" else "inj-own"
    with _Live(channel, {"receive_own_messages": True}, interface) as live:
        assert wait_for(lambda: live.docs, 10.0)
        _send(live, [m for m in stream.frames if m.timestamp < 0.8])
        got = live.statuses(200)
        n = len(live.docs)
        assert wait_for(lambda: len(live.docs) > n, 10.0)   # a status after the cycles
    assert not any(s["ForeignOutput"] for s in got) and len(got) == 200
    assert live.docs[-1]["foreign_outputs"] == {} and live.docs[-1]["cycles"] >= 200


def test_echo_filter_knows_its_own_frames():
    """Own frames come back with is_rx False (SocketCAN, virtual) or, through python-can-remote,
    as byte-identical copies (is_rx is not carried over the websocket); anything else on an
    output identifier is foreign, a 29-bit frame of that number is not vdyn's at all."""
    from vdyn.gateway.foreign import EchoFilter
    echo = EchoFilter()
    sent = _vdyn_fl(1.0, counter=4)
    echo.sent(sent)
    back = _copy(sent, 1.0001)
    assert echo.own(back)                         # byte-identical: its own, once
    assert not echo.own(_copy(sent, 1.0002))      # the same bytes a second time: another sender
    other = _vdyn_fl(1.0, counter=5)
    assert not echo.own(other)
    other.is_rx = False
    assert echo.own(other)                        # the interface says it was sent here
    ext = _copy(sent, 1.0)
    ext.is_extended_id = True
    echo.sent(sent)
    assert not echo.own(ext)
    assert not echo.own(stream_frame := CODEC.encode("WHEEL_FL", {"Accel": 0.0,
                                                                  "DamperDefl": 0.0}, 1, 1.0))
    assert stream_frame.arbitration_id == FL_ID
