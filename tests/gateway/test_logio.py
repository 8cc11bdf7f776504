"""Log reading/writing: the fast paths give what python-can gives, on mixed content."""

import can
import pytest
from vdyn.gateway.logio import CandumpWriter, open_writer, read_log


def _mixed():
    out = []
    for k in range(40):
        t = 0.001 * k + 0.25
        out.append(can.Message(timestamp=t, arbitration_id=0x100 + k % 3, is_extended_id=False,
                               data=bytes(range(k % 9)), channel=0))
        if k % 7 == 0:
            out.append(can.Message(timestamp=t, arbitration_id=0x1ABCDE0 + k,
                                   is_extended_id=True, data=b"\x01\x02", channel=1,
                                   is_rx=False))
        if k % 11 == 0:
            out.append(can.Message(timestamp=t, arbitration_id=0x123, is_extended_id=False,
                                   is_remote_frame=True, dlc=4, channel=0))
        if k % 13 == 0:
            out.append(can.Message(timestamp=t, is_error_frame=True, channel=0))
        if k % 17 == 0:
            out.append(can.Message(timestamp=t, arbitration_id=0x321, is_fd=True,
                                   bitrate_switch=True, data=bytes(range(12)), channel=0))
    return out


def _fields(m):
    return (m.timestamp, m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data), m.channel,
            m.is_rx, m.is_remote_frame, m.is_error_frame, m.is_fd, m.bitrate_switch)


def _same(a, b):
    assert [_fields(x) for x in a] == [_fields(y) for y in b]
    for x, y in zip(a, b, strict=True):
        assert x.equals(y, timestamp_delta=0)


@pytest.mark.parametrize("writer", ["python-can", "vdyn"])
@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf"])
def test_fast_readers_equal_python_can(tmp_path, suffix, writer):
    """read_log (vdyn's fast readers) gives exactly the messages can.LogReader gives: classic
    frames, extended ids, remote, error and FD frames, both directions, two channels; on logs
    written by python-can and by vdyn's own writers."""
    path = tmp_path / f"mixed{suffix}"
    w = can.Logger(str(path)) if writer == "python-can" else open_writer(path)
    for m in _mixed():
        w.on_message_received(m)
    w.stop()
    if suffix == ".asc":
        with path.open("a") as f:
            f.write("// a comment line\n")
    theirs = list(can.LogReader(str(path)))
    assert {(m.is_extended_id, m.is_remote_frame, m.is_error_frame) for m in theirs} >= {
        (False, False, False), (True, False, False), (False, True, False)}
    assert any(m.is_error_frame for m in theirs)  # every format here carries error frames
    _same(list(read_log(path)), theirs)


def test_candump_writer_is_byte_identical_to_python_can(tmp_path):
    frames = _mixed()
    ours, theirs = tmp_path / "a.log", tmp_path / "b.log"
    w = CandumpWriter(ours)
    for m in frames:
        w.on_message_received(m)
    w.stop()
    with can.CanutilsLogWriter(str(theirs)) as ref:
        for m in frames:
            ref.on_message_received(m)
    assert ours.read_text() == theirs.read_text()


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".csv"])
@pytest.mark.parametrize("t0", [0.0041234, 1702450000.0041234])
def test_writers_keep_the_clock(tmp_path, suffix, t0):
    """What is written is what can.LogReader reads back, also for logs that start near 0."""
    path = tmp_path / f"c{suffix}"
    w = open_writer(path)
    times = [t0 + 0.004 * k for k in range(5)]
    for t in times:
        w.on_message_received(can.Message(timestamp=t, arbitration_id=0x200, data=b"12"))
    w.stop()
    back = [m.timestamp for m in can.LogReader(str(path))]
    assert back == pytest.approx(times, abs=2e-6, rel=0)
