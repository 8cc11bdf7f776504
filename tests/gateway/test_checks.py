"""Input checks: every cause, the E2E counter state machine, hysteresis, range, stuck, timeout."""

from collections import Counter

import can
import pytest
from vdyn.gateway.checks import FrameStatus, MessageChecker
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
    chk, counts = checker()
    got = feed(chk, [1, 2, 2, 3])
    assert got[2] == FrameStatus.REPEATED and got[3] == FrameStatus.OK
    assert counts["repeated"] == 1


def test_jump_is_wrong_sequence_then_resyncs():
    chk, counts = checker(max_delta_counter=2)
    got = feed(chk, [1, 2, 7, 8])
    assert got[2] == FrameStatus.WRONG_SEQUENCE and got[3] == FrameStatus.OK
    assert counts["sequence"] == 1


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
