"""A frame's timestamp is data, not a clock (cycle formation rules 5 and 7): NaN, inf,
far-future and backward stamps cost that frame only, counted as ``timestamp``, whatever the
batching; no call returns more than a bounded number of cycles; in the live mode cycles without
input follow ``now``, never a frame's stamp. Each test compares against the same stream without
the bad frames (the oracle: they must be as if they had never come)."""

import math

import can
import pytest

P = 0.004


def _payload(results):
    return [(r.t, bytes(m.data)) for r in results for m in r.frames]


def _per_call(bus, frames, proc=None):
    """The daemon's pattern: one frame per call, ``now`` = its stamp; the most cycles one call
    returned."""
    proc = proc or bus.make_processor()
    out, most = [], 0
    for m in frames:
        res = proc.process([m], m.timestamp)
        most = max(most, len(res))
        out += res
    return out + proc.flush(), proc, most


def _replace(bus, frames, k, stamps):
    """``frames`` with frames k, k+1, ... restamped to ``stamps`` (and the same without them)."""
    bad = list(frames)
    for j, t in enumerate(stamps):
        bad[k + j] = bus.copy_msg(frames[k + j], timestamp=t)
    return bad, frames[:k] + frames[k + len(stamps):]


@pytest.mark.parametrize("stamp", [math.nan, math.inf, -math.inf, 1e300, -1e300])
def test_a_stamp_that_is_no_time_costs_that_frame(bus, clean_run, stamp):
    """Today a NaN stamp makes process() never return (clock NaN, cycles forever)."""
    frames = clean_run.frames[:1500]
    bad, dropped = _replace(bus, frames, 700, [stamp])
    reference, _ = bus.run_all(dropped)
    got, proc, most = _per_call(bus, bad)
    assert proc.stats["rejected"]["timestamp"] == 1
    assert _payload(got) == _payload(reference)
    assert most <= 2
    for chunk in (0, 2048, 7):
        again, _ = bus.run_all(bad, chunk=chunk)
        assert _payload(again) == _payload(reference)


@pytest.mark.parametrize("offset", [5.0, 0.5, 0.05, -0.5, -5.0, 1000.0])
def test_two_frames_off_the_stream_cost_those_frames(bus, clean_run, offset):
    """Today two frames stamped 5 s ahead, fed one per call, make one call return 250 cycles
    (1 250 frames) and reset the filters."""
    frames = clean_run.frames[:1500]
    k = 700
    bad, dropped = _replace(bus, frames, k, [frames[k].timestamp + offset,
                                             frames[k + 1].timestamp + offset])
    reference, _ = bus.run_all(dropped)
    got, proc, most = _per_call(bus, bad)
    assert most <= 2, most
    assert proc.stats["rejected"]["timestamp"] == 2
    assert proc.stats["gap_resets"] == 0 and proc.stats["time_steps"] == 0
    assert _payload(got) == _payload(reference)


def test_wild_frames_between_the_genuine_ones_cost_only_themselves(bus, clean_run):
    """Every 50th frame stamped +3 s .. -3 s, NaN or +1e9 s: the genuine stream goes on."""
    frames = clean_run.frames[:3000]
    wild = [3.0, -3.0, math.nan, 1e9, 0.2, -0.2]
    bad, dropped = list(frames), []
    n = 0
    for i, m in enumerate(frames):
        if i > 100 and i % 50 == 0:
            bad[i] = bus.copy_msg(m, timestamp=m.timestamp + wild[n % len(wild)])
            n += 1
        else:
            dropped.append(m)
    reference, _ = bus.run_all(dropped)
    got, proc, most = _per_call(bus, bad)
    assert proc.stats["rejected"]["timestamp"] == n
    assert most <= 2
    assert _payload(got) == _payload(reference)
    batched, _ = bus.run_all(bad, chunk=2048)
    assert _payload(batched) == _payload(reference)


def test_live_mode_never_fills_cycles_up_to_a_frame_stamp(bus, clean_run):
    """``follow_now`` (the daemon): a confirmed step of the sender's clock 0.5 s ahead while
    ``now`` (the monotonic clock) moves on 4 ms per frame period: no call returns more than 2
    cycles; the stream is followed at its new time."""
    frames = [m for m in clean_run.frames if m.timestamp < 1.0]
    ahead = [bus.copy_msg(m, timestamp=m.timestamp + 0.5)
             for m in clean_run.frames if 1.0 <= m.timestamp < 2.0]
    proc = bus.make_processor()
    proc.follow_now = True
    most, out = 0, []
    for m in frames + ahead:
        now = m.timestamp if m.timestamp < 1.0 else m.timestamp - 0.5  # the monotonic clock
        res = proc.process([m], now)
        most = max(most, len(res))
        out += res
    assert most <= 2
    assert not any(r.synthetic for r in out)  # nothing opened without its IMU
    assert out[-1].t > 2.4  # the new time is followed
    # the same frames in replay mode: the 0.5 s silence is filled (rule 4), once
    replay, _ = bus.run_all(frames + ahead)
    assert sum(r.synthetic for r in replay) >= 120


def test_now_that_is_no_time_is_ignored(bus, clean_run):
    frames = clean_run.frames[:1000]
    proc = bus.make_processor()
    got = proc.process(frames, frames[-1].timestamp)
    for now in (math.nan, math.inf, 1e300):
        assert proc.process([], now) == []
    assert proc.process([], frames[-1].timestamp + 0.02)  # time still moves on
    assert len(got) > 100


def test_proctime_saturation_sets_overrun_and_is_counted(bus, clean_run):
    """VDYN_STATUS.ProcTime has 12 bits (4 095 us): a longer time is sent saturated, with
    Overrun set (also with a 10 ms period, where 4.2 ms is no overrun of the period), and
    counted. Today Overrun stays 0 and nothing is counted."""
    frames = [m for m in bus.generate(1.0, seed=2, period=0.01).frames]
    proc = bus.make_processor({"estimator": {"sample_time": 0.01}})
    prepared = proc.prepare(frames, frames[-1].timestamp)
    assert len(prepared) > 50
    for latency, proc_time, overrun in ((4200.0, 4095, 1), (math.inf, 4095, 1),
                                        (4095.0, 4095, 0), (3000.0, 3000, 0)):
        (res,) = proc.finish(prepared[:1], latency)
        prepared = prepared[1:]
        status = bus.codec.decode(res.frames[4])
        assert (status["ProcTime"], status["Overrun"]) == (proc_time, overrun), latency
    assert proc.stats["proctime_saturated"] == 2


def test_frames_of_another_clock_do_not_drive_the_cycles(bus, clean_run):
    """A second sender whose clock is 0.3 s ahead, every 10th frame followed by one of its:
    its frames cost themselves, the genuine stream is processed as without them (today each
    moves the clock 0.3 s on: cycles filled, the genuine frames handled at the wrong time)."""
    frames = clean_run.frames[:2000]
    other = [can.Message(timestamp=m.timestamp + 0.3, arbitration_id=0x555,
                         is_extended_id=False, data=bytearray(8)) for m in frames[::10]]
    mixed = []
    for i, m in enumerate(frames):
        mixed.append(m)
        if i % 10 == 0:
            mixed.append(other[i // 10])
    reference, _ = bus.run_all(frames)
    got, proc, most = _per_call(bus, mixed)
    assert proc.stats["rejected"]["timestamp"] == len(other)
    assert _payload(got) == _payload(reference) and most <= 2


def _candump(path, frames):
    """A candump log written as is (the writers of vdyn keep time monotonic; a log from
    elsewhere need not): ``(nan)`` and ``(1001.2)`` stay in the file."""
    with open(path, "w") as f:
        for m in frames:
            stamp = "nan" if math.isnan(m.timestamp) else f"{m.timestamp:.6f}"
            f.write(f"({stamp}) vcan0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}\n")


def test_replay_one_and_two_processes_agree_on_wild_stamps(bus, tmp_path):
    """``vdyn replay --jobs 1`` and ``--jobs 2`` with a frame stamped +1000 s and one NaN: the
    same bytes as each other and as the log without those two frames. Today --jobs 1 with one
    frame +1000 s fabricates 9 491 cycles and resets the filters 37 times."""
    from vdyn.gateway.replay import replay, replay_parallel

    from vdyn.config import Config

    frames = bus.generate(12.0, seed=6).frames  # several 2 048-frame chunks
    k1, k2 = 2047, 9000  # k1 ends the first chunk (replay.CHUNK): it was its `now`
    bad = list(frames)
    bad[k1] = bus.copy_msg(frames[k1], timestamp=frames[k1].timestamp + 1000.0)
    bad[k2] = bus.copy_msg(frames[k2], timestamp=math.nan)
    src, clean = tmp_path / "wild.log", tmp_path / "clean.log"
    _candump(src, bad)
    _candump(clean, [m for i, m in enumerate(frames) if i not in (k1, k2)])
    one, two, ref = tmp_path / "one.log", tmp_path / "two.log", tmp_path / "ref.log"
    s1 = replay(src, one, Config())
    s2 = replay_parallel(src, two, Config())
    s0 = replay(clean, ref, Config())
    assert s1.stats["rejected"]["timestamp"] == 2 and s1.stats == s2.stats
    assert s1.stats["gap_resets"] == 0 and s1.stats["time_steps"] == 0
    assert s1.stats["cycles"] == s0.stats["cycles"]
    assert one.read_bytes() == two.read_bytes() == ref.read_bytes()


def test_a_stall_of_the_input_costs_its_samples_not_a_restart(bus, clean_run):
    """Live (``follow_now``): the input stalls for 24 ms (a transport or scheduling stall) while
    the daemon's clock moves on, then the delayed frames come in a burst, behind ``now``. They
    are late (rule 3), not a step back of the sender's clock: no restart, no filter reset, and
    a second after the stall the estimates are the offline run's again."""
    frames = [m for m in clean_run.frames if m.timestamp < 3.0]
    t0, t1 = 1.5, 1.524
    proc = bus.make_processor()
    proc.follow_now = True
    out, stalled = [], [f for f in frames if t0 <= f.timestamp < t1]
    for m in [m for m in frames if not t0 <= m.timestamp < t1]:
        if t1 <= m.timestamp and stalled:
            now = t0                           # the daemon wakes every ms during the stall
            while now < t1 + 0.001:
                out += proc.process([], now)
                now += 0.001
            for f in stalled:
                out += proc.process([f], t1 + 0.001)   # the delayed frames, behind now
            stalled = []
        out += proc.process([m], m.timestamp)
    assert proc.state.assembler.stats["time_steps"] == 0
    assert not any(bus.codec.decode(r.frames[4])["ResetMask"] for r in out if r.t > 1.0)
    offline, _ = bus.run_all(frames)
    ref = {round(r.t, 6): r for r in offline}
    after = [r for r in out if r.t > 2.6 and round(r.t, 6) in ref]
    assert len(after) > 50
    for r in after:
        assert abs(r.body_vel - ref[round(r.t, 6)].body_vel).max() < 0.02
