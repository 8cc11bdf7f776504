"""Input checks: every cause, the E2E counter state machine, hysteresis, range, stuck, timeout."""

from collections import Counter

import can
import pytest
from vdyn.gateway.checks import CONTEST_HOLD, RESYNC_FRAMES, FrameStatus, MessageChecker
from vdyn.gateway.codec import Codec

from vdyn.config import ChecksConfig

CODEC = Codec()
WHEEL = CODEC.layout("WHEEL_FL")


def checker(**cfg):
    counts = Counter()
    return MessageChecker(WHEEL, CODEC, ChecksConfig(**cfg), counts), counts


def frame(counter, t=0.0, accel=1.0, defl=0.01):
    return CODEC.encode("WHEEL_FL", {"Accel": accel, "DamperDefl": defl}, counter, t)


def feed(chk, counters, t0=0.0, dt=0.004, **kw):
    return [chk.check(frame(c, t0 + k * dt, accel=0.1 * k, **kw), t0 + k * dt)
            for k, c in enumerate(counters)]


def test_sequence_initial_ok_wrap_and_lost_frames():
    chk, counts = checker()
    got = feed(chk, [13, 14, 0, 1, 3, 4])
    assert got == [FrameStatus.INITIAL, FrameStatus.OK, FrameStatus.OK, FrameStatus.OK,
                   FrameStatus.OK_SOME_LOST, FrameStatus.OK]
    assert counts == {"initial": 1}
    assert chk.values == pytest.approx((0.5, 0.01))


def test_repeated_counter_is_not_fresh():
    """The same frame again (a duplicating gateway) is REPEATED and no evidence of anything."""
    chk, counts = checker()
    feed(chk, [1])
    assert chk.check(frame(2, 0.004), 0.004) == FrameStatus.OK
    assert chk.check(frame(2, 0.0041), 0.0041) == FrameStatus.REPEATED
    assert chk.check(frame(3, 0.008), 0.008) == FrameStatus.OK
    assert counts["repeated"] == 1 and chk.contests == 0


def test_the_same_counter_with_other_data_contests_the_message():
    """Two payloads with one counter: two senders, and E2E cannot tell which frame was the
    genuine one. The message is contested for CONTEST_HOLD cycle times after the evidence: its
    frames move the sequence on but are CONTESTED (data not used); then OK again. (Before: the
    other payload was only REPEATED and the frames around it used.)"""
    chk, counts = checker()
    feed(chk, [1, 2])
    assert chk.check(frame(2, 0.0045, accel=9.0), 0.0045) == FrameStatus.REPEATED
    assert chk.contested(0.0045) and chk.contests == 1
    hold = CONTEST_HOLD * WHEEL.cycle_time
    times = ((3, 0.008), (4, 0.012), (5, 0.0045 + hold + 1e-4))
    got = [chk.check(frame(c, t), t) for c, t in times]
    assert got == [FrameStatus.CONTESTED, FrameStatus.CONTESTED, FrameStatus.OK]
    assert counts["contested"] == 2


def test_a_frame_just_behind_the_sequence_contests_the_message():
    """A frame one counter behind the accepted one: the sequence ran ahead of a sender (the
    frame that moved it may be forged): contested. Far behind (a stale replay) costs only
    itself."""
    chk, _ = checker()
    feed(chk, [1, 2, 3])
    assert chk.check(frame(12, 0.0085), 0.0085) == FrameStatus.WRONG_SEQUENCE  # 6 behind
    assert not chk.contested(0.0085)
    assert chk.check(frame(2, 0.009), 0.009) == FrameStatus.WRONG_SEQUENCE  # 1 behind
    assert chk.contested(0.009)
    assert chk.check(frame(4, 0.012), 0.012) == FrameStatus.CONTESTED


def test_frames_of_a_wrong_format_do_not_make_the_message_unhealthy():
    """RTR and FD frames on the identifier are other nodes' frames: counted (``format``), but
    not in the bad-frame hysteresis, so the genuine frames stay in use. (Before: five of them
    made the message unhealthy and its genuine frames were dropped.)"""
    chk, counts = checker(max_bad_frames=3)
    feed(chk, [1, 2])
    for k in range(5):
        t = 0.0081 + k * 1e-4
        remote = can.Message(timestamp=t, arbitration_id=WHEEL.frame_id, is_extended_id=False,
                             is_remote_frame=True, dlc=WHEEL.length)
        fd = can.Message(timestamp=t, arbitration_id=WHEEL.frame_id, is_extended_id=False,
                         is_fd=True, data=bytes(frame(3).data).ljust(12, b"\0"))
        assert chk.check(remote, t) == chk.check(fd, t) == FrameStatus.WRONG_FORMAT
    assert chk.healthy
    assert chk.check(frame(3, 0.012), 0.012) == FrameStatus.OK
    assert counts["format"] == 10 and "hysteresis" not in counts


def test_jump_is_believed_after_the_confirming_frames():
    """A sender restart (a new sequence, continued): rejected until RESYNC_FRAMES frames of it
    came with none of the old sequence in between, then used. (Before these rules one frame
    moved the sequence: [7, 8] were WRONG_SEQUENCE, OK.)"""
    chk, counts = checker(max_delta_counter=2)
    got = feed(chk, [1, 2, 7, 8, 9, 10])
    assert RESYNC_FRAMES == 3
    assert got[2:] == [FrameStatus.WRONG_SEQUENCE, FrameStatus.WRONG_SEQUENCE,
                       FrameStatus.OK_SOME_LOST, FrameStatus.OK]
    assert counts["sequence"] == 2 and chk.resyncs == 1
    assert chk.values == pytest.approx((0.5, 0.01))  # frame 10 is the one used


def test_restart_with_a_lost_frame_and_a_wrap_is_accepted():
    chk, counts = checker(max_delta_counter=2)
    got = feed(chk, [5, 6, 13, 0, 1])   # 13 -> 0 wraps (15 is invalid), 0 -> 1
    assert got[-1] == FrameStatus.OK_SOME_LOST and counts["sequence"] == 2
    chk2, _ = checker(max_delta_counter=2)
    got = feed(chk2, [5, 6, 12, 14, 1])  # steps of 2 inside the new sequence confirm it too
    assert got[-1] == FrameStatus.OK_SOME_LOST


def test_replayed_frames_between_the_genuine_ones_cost_only_themselves():
    """Old frames (valid CRC, their old counters) after every genuine frame: each is rejected
    by itself, every genuine frame is used (before these rules the genuine ones were rejected as
    ``sequence`` from the first replayed frame on and the message went unhealthy)."""
    chk, counts = checker()
    genuine = [k % 15 for k in range(3, 60)]
    got = []
    for k, c in enumerate(genuine):
        t = 0.004 * k
        got.append(chk.check(frame(c, t, accel=0.1 * k, defl=1e-4 * k), t))
        if k >= 1:
            stale = frame((c - 5) % 15, t + 1e-4, accel=-9.0 - k)  # replayed from 20 ms before
            assert chk.check(stale, t + 1e-4) == FrameStatus.WRONG_SEQUENCE
    assert got[0] == FrameStatus.INITIAL and set(got[1:]) == {FrameStatus.OK}
    assert counts == {"initial": 1, "sequence": len(genuine) - 1}
    assert chk.healthy and chk.resyncs == 0 and chk.values[0] == pytest.approx(0.1 * 56)


def test_a_flood_of_one_frame_does_not_break_the_genuine_sequence():
    """One captured frame repeated ten times a cycle: rejected (``repeated``/``sequence``), the
    message stays healthy and every genuine frame is used, also where the flood's counter is
    the next one of the sequence (a payload refused once is refused again: REFUSED_MEMORY)."""
    chk, counts = checker()
    flood = frame(9, 0.0, accel=-50.0)
    used = stolen = 0
    for k in range(150):
        t = 0.004 * k
        if chk.check(frame(k % 15, t, accel=0.1), t) in (FrameStatus.OK, FrameStatus.OK_SOME_LOST):
            used += 1
        for j in range(10):
            if chk.check(flood, t + 3e-4 * (j + 1)) in (FrameStatus.OK, FrameStatus.OK_SOME_LOST):
                stolen += 1
    assert chk.healthy and counts["hysteresis"] == 0
    assert used == 150 - 1 and stolen == 0
    assert counts["repeated"] + counts["sequence"] == 1500


def test_a_refused_payload_is_refused_again_when_its_counter_fits():
    """A copy of a frame refused off-sequence, coming again within ``timeout`` where its
    counter fits, is refused too (``repeated``); the genuine frame with that counter is used."""
    chk, counts = checker()
    feed(chk, [1, 2, 3])
    copy = frame(6, 0.0101, accel=7.0)
    assert chk.check(copy, 0.0101) == FrameStatus.WRONG_SEQUENCE   # 3 -> 6: off-sequence
    feed(chk, [4, 5], t0=0.012)
    assert chk.check(copy, 0.0165) == FrameStatus.REPEATED        # 5 -> 6 would fit
    assert chk.check(frame(6, 0.02, accel=0.3), 0.02) == FrameStatus.OK
    assert counts == {"initial": 1, "sequence": 1, "repeated": 1}
    chk.restart()                                                  # the stream starts over
    assert chk.check(copy, 1.0) == FrameStatus.INITIAL


def test_two_interleaved_candidate_sequences_do_not_stop_a_resync():
    """The old sender is gone; two new sequences come interleaved (a restarted sender and a
    replay): the candidates are followed apart, so one of them is adopted."""
    chk, _ = checker()
    feed(chk, [1, 2, 3])
    got = []
    for k in range(4):
        got.append(chk.check(frame(8 + k, 0.02 + 0.004 * k), 0.02 + 0.004 * k))
        chk.check(frame(12 + k, 0.021 + 0.004 * k), 0.021 + 0.004 * k)
    assert got == [FrameStatus.WRONG_SEQUENCE, FrameStatus.WRONG_SEQUENCE,
                   FrameStatus.OK_SOME_LOST, FrameStatus.OK] and chk.resyncs == 1


def test_counter_15_is_invalid():
    chk, counts = checker()
    feed(chk, [1, 2])
    data = bytearray(frame(2).data)
    data[1] = (data[1] & 0xF0) | 0x0F
    from e2e.p01 import e2e_p01_protect
    e2e_p01_protect(data, WHEEL.frame_id, increment_counter=False)
    msg = can.Message(arbitration_id=WHEEL.frame_id, is_extended_id=False, data=data)
    # autosar-e2e's check already refuses counter 15; either way the frame is not used
    assert chk.check(msg, 0.01) in (FrameStatus.WRONG_CRC, FrameStatus.WRONG_SEQUENCE)
    assert chk.check(frame(3, 0.012), 0.012) == FrameStatus.OK


def test_crc_dlc_format():
    chk, counts = checker()
    feed(chk, [1, 2])
    bad = frame(3, 0.008)
    bad.data[3] ^= 0x10
    assert chk.check(bad, 0.008) == FrameStatus.WRONG_CRC
    short = can.Message(arbitration_id=WHEEL.frame_id, is_extended_id=False,
                        data=frame(3).data[:4])
    assert chk.check(short, 0.009) == FrameStatus.WRONG_DLC
    ext = can.Message(arbitration_id=WHEEL.frame_id, is_extended_id=True, data=frame(3).data)
    assert chk.check(ext, 0.009) == FrameStatus.WRONG_FORMAT
    remote = can.Message(arbitration_id=WHEEL.frame_id, is_extended_id=False,
                         is_remote_frame=True, dlc=5)
    assert chk.check(remote, 0.009) == FrameStatus.WRONG_FORMAT
    assert counts == {"initial": 1, "crc": 1, "dlc": 1, "format": 2}
    assert chk.check(frame(3, 0.01), 0.01) == FrameStatus.OK  # CRC errors do not break sequence


def test_hysteresis_like_opendbc():
    chk, counts = checker(max_bad_frames=3)
    feed(chk, [1, 2])
    for k in range(3):  # three bad frames in a row -> unhealthy
        bad = frame(3 + k, 0.01 + k * 0.004)
        bad.data[2] ^= 1
        chk.check(bad, 0.01 + k * 0.004)
    assert not chk.healthy
    got = feed(chk, [3, 4, 5, 6], t0=0.03)
    assert got == [FrameStatus.UNHEALTHY, FrameStatus.UNHEALTHY, FrameStatus.OK,
                   FrameStatus.OK]  # healthy again once the count is back at 0
    assert chk.healthy and counts["hysteresis"] == 2


def test_timeout_and_restart_after_silence():
    chk, _ = checker(timeout_factor=3.0)
    feed(chk, [1, 2, 3])
    assert not chk.timed_out(0.008 + 0.011)
    assert chk.timed_out(0.008 + 0.0121)
    # after the silence the counter starts over: the first frame is INITIAL whatever it is
    assert chk.check(frame(9, 0.1), 0.1) == FrameStatus.INITIAL
    assert chk.check(frame(10, 0.104), 0.104) == FrameStatus.OK


def test_plausibility_range_per_signal():
    chk, counts = checker()
    feed(chk, [1])
    assert chk.check(frame(2, 0.004, accel=201.0), 0.004) == FrameStatus.OK
    assert chk.signal_ok == (False, True)  # Accel beyond the DBC range, DamperDefl fine
    assert chk.check(frame(3, 0.008, defl=-0.16), 0.008) == FrameStatus.OK
    assert chk.signal_ok == (True, False)
    assert counts["range"] == 2


def test_stuck_sensor():
    chk, counts = checker(stuck_frames=10)
    statuses = [chk.check(frame(k % 15, k * 0.004, accel=2.0, defl=0.001 * k), k * 0.004)
                for k in range(1, 15)]
    assert all(s in (FrameStatus.OK, FrameStatus.INITIAL) for s in statuses)
    assert chk.signal_ok == (False, True)  # Accel stuck for 13 frames, DamperDefl moving
    assert counts["stuck"] == 14 - 10 - 0  # frames 11..14 of the same value
    chk.check(frame(0, 0.06, accel=2.1, defl=0.5e-3), 0.06)
    assert chk.signal_ok == (True, True)
