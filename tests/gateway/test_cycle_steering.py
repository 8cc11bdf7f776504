"""Only frames that pass their checks steer cycle formation (rule 6): a frame with a bad
CRC, a wrong DLC or a foreign format opens, closes and binds nothing, fed one frame per call as
the daemon does or 2 048 per call as ``vdyn replay`` does; messages are keyed by (identifier,
extended). The oracle is the same stream without the bad frames."""

import can
import pytest
from vdyn.gateway.codec import Codec

CODEC = Codec()

WHEELS = ("WHEEL_FL", "WHEEL_FR", "WHEEL_RL", "WHEEL_RR")


def _corners(results):
    """Per cycle: its time, the estimates VDYN_FL..RR carry and VDYN_STATUS.Missing (what was
    bound). The corner status is not compared: a rejected frame on a corner's input makes it
    DEGRADED (the injection rule, processor step 5), with the same estimates."""
    return [(r.t, r.body_vel.tolist(), r.wheel_vel.tolist(), r.tire_force.tolist(),
             int(CODEC.decode(r.frames[4])["Missing"])) for r in results]


def _payload(results):
    return [(r.t, [bytes(m.data) for m in r.frames]) for r in results]


def _per_call(bus, frames):
    proc = bus.make_processor()
    out = []
    for m in frames:
        out += proc.process([m], m.timestamp)
    return out + proc.flush(), proc


def _after_each_imu(bus, frames, make):
    """``frames`` with, right after each BODY_IMU, ``make(genuine wheel frame, t)`` for each of
    the four wheels of that period (stamped 10 us after the IMU, before the genuine ones)."""
    imu = bus.id["BODY_IMU"]
    wheel_ids = {bus.id[w] for w in WHEELS}
    out, n = [], 0
    for i, m in enumerate(frames):
        out.append(m)
        if m.arbitration_id != imu:
            continue
        wheels = [w for w in frames[i + 1:i + 6] if w.arbitration_id in wheel_ids]
        for k, w in enumerate(wheels):
            out.append(make(w, m.timestamp + 1e-5 * (k + 1)))
            n += 1
    return out, n


def _bad_crc(bus):
    def make(w, t):
        data = bytearray(w.data)
        data[0] ^= 0x5A
        return bus.copy_msg(w, timestamp=t, data=data)
    return make


def _short(bus):
    return lambda w, t: bus.copy_msg(w, timestamp=t, data=bytearray(w.data[:-1]))


def _remote(bus):
    return lambda w, t: can.Message(timestamp=t, arbitration_id=w.arbitration_id,
                                    is_extended_id=False, is_remote_frame=True, dlc=w.dlc)


def _fd(bus):
    return lambda w, t: can.Message(timestamp=t, arbitration_id=w.arbitration_id,
                                    is_extended_id=False, is_fd=True, data=bytearray(w.data))


def _error(bus):
    return lambda w, t: can.Message(timestamp=t, arbitration_id=w.arbitration_id,
                                    is_extended_id=False, is_error_frame=True, dlc=0)


@pytest.mark.parametrize(("make", "cause"), [(_bad_crc, "crc"), (_short, "dlc"),
                                             (_remote, "format"), (_fd, "format"),
                                             (_error, "format")])
def test_bad_frames_on_the_wheel_ids_bind_nothing(bus, clean_run, make, cause):
    """Today the bad frames close each cycle early (every wheel 'arrived'), the genuine wheel
    frames are dropped as late: 100 % DEGRADED fed one frame per call."""
    frames = clean_run.frames[:3000]
    bad, n = _after_each_imu(bus, frames, make(bus))
    reference, _ = bus.run_all(frames)
    got, proc = _per_call(bus, bad)
    assert proc.stats["rejected"][cause] == n
    assert proc.stats["rejected"].get("late", 0) == 0
    assert _corners(got) == _corners(reference)
    batched, proc2 = bus.run_all(bad, chunk=2048)
    assert _payload(batched) == _payload(got)  # the batching does not matter
    assert proc2.stats == proc.stats
    # they are still reported: VDYN_STATUS.Rejected has the wheel bits
    rejected = [int(bus.codec.decode(r.frames[4])["Rejected"]) for r in got[10:]]
    assert all(b & 0b1111 == 0b1111 for b in rejected)


def test_29_bit_frames_with_vdyns_numbers_are_another_ecus(bus, clean_run):
    """A 29-bit frame 0x100..0x110 is not BODY_IMU/WHEEL_*/...: ignored, counted as foreign, the
    output the same as without them. Today they are bad frames of vdyn's messages (format),
    whose hysteresis makes the genuine frames unusable: 97 % of corner-cycles INVALID."""
    frames = clean_run.frames[:3000]
    ours = {bus.id[n] for n in ("BODY_IMU", *WHEELS, "OBSTACLE", "VEHICLE_SPEED", "VDYN_FL")}
    mixed, n = [], 0
    for m in frames:
        mixed.append(m)
        if m.arbitration_id in ours:
            mixed.append(can.Message(timestamp=m.timestamp + 1e-6, arbitration_id=m.arbitration_id,
                                     is_extended_id=True, data=bytearray(m.data)))
            n += 1
    reference, ref_proc = bus.run_all(frames)
    got, proc = _per_call(bus, mixed)
    assert proc.stats["foreign"] == n
    assert proc.stats["rejected"] == ref_proc.stats["rejected"]
    assert _payload(got) == _payload(reference)


def test_bad_frames_are_no_sign_of_life(bus, clean_run):
    """The sensors stop at 1 s; 2 s of bad-CRC copies of their frames follow (a babbling node):
    the cycles go on without input up to max_gap (1 s) after the last good frame and stop, as
    in a silence. Today the bad frames keep the cycles filling to the end (2 s more)."""
    good = [m for m in clean_run.frames if m.timestamp < 1.0]
    babble = []
    for m in clean_run.frames:
        if 1.0 <= m.timestamp < 3.0:
            data = bytearray(m.data)
            data[0] ^= 0x33
            babble.append(bus.copy_msg(m, data=data))
    got, proc = _per_call(bus, good + babble)
    t = [r.t for r in got]
    assert max(t) <= good[-1].timestamp + 1.0 + 1e-9
    assert proc.stats["rejected"]["crc"] == len(babble)
    batched, _ = bus.run_all(good + babble, chunk=2048)
    assert _payload(batched) == _payload(got)
