"""Clock discontinuities in the frame stream (cycle formation rule 5): one corrupt timestamp
costs one frame; a real step (logs joined, a pause) is followed, forward or back."""

import numpy as np
from vdyn.gateway.processor import CornerStatus


def _payload(results):
    return [(r.t, bytes(m.data)) for r in results for m in r.frames]


def test_one_frame_with_a_wild_timestamp_costs_that_frame_only(bus, clean_run):
    frames = clean_run.frames[:1500]
    clean, _ = bus.run_all(frames)
    for offset in (+1000.0, -1000.0, +5.0):
        k = 700  # a wheel or IMU frame in the middle of the run
        bad = frames[:k] + [bus.copy_msg(frames[k], timestamp=frames[k].timestamp + offset)] \
            + frames[k + 1:]
        dropped = frames[:k] + frames[k + 1:]
        results, proc = bus.run_all(bad)
        reference, _ = bus.run_all(dropped)
        assert proc.stats["rejected"].get("timestamp") == 1, offset
        assert _payload(results) == _payload(reference), offset  # as if it had never come
        assert len(results) >= len(clean) - 1
        for chunk in (7, 701):  # the batching does not matter, even around the held frame
            again, _ = bus.run_all(bad, chunk=chunk)
            assert _payload(again) == _payload(results)


def test_logs_joined_with_the_clock_going_back_are_followed(bus, clean_run):
    first = [m for m in clean_run.frames if m.timestamp < 1.5]
    second = [m for m in clean_run.frames if m.timestamp < 2.5]  # starts again at t = 0
    results, proc = bus.run_all(first + second)
    assert proc.stats["time_steps"] == 1
    assert proc.stats["rejected"].get("timestamp", 0) == 0
    t, status = bus.statuses(results)
    restart = int(np.argmax(np.diff(t) < 0)) + 1  # the first cycle of the second log
    assert abs(t[restart] - second[0].timestamp) < 0.004
    later = t[restart:]
    assert len(later) >= 600  # about 2.5 s of cycles in the second log, nothing stalls
    st = status[restart:]
    assert (st[later < 0.2] == CornerStatus.INVALID).all()  # the filters start over
    assert (st[later > 1.2] == CornerStatus.OK).all()
    assert all(len(r.frames) == 5 for r in results)


def test_a_pause_in_the_log_is_a_silence(bus, clean_run):
    frames = [m for m in clean_run.frames if m.timestamp < 1.0]
    later = [bus.copy_msg(m, timestamp=m.timestamp + 10.0)
             for m in clean_run.frames if m.timestamp >= 1.0]
    results, proc = bus.run_all(frames + later)
    assert proc.stats["gap_resets"] == 1 and proc.stats["time_steps"] == 0
    assert proc.stats["rejected"].get("timestamp", 0) == 0
    t, status = bus.statuses(results)
    assert (status[t > 12.6] == CornerStatus.OK).all()
