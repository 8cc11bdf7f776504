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
        if k % 19 == 5:  # a full CAN FD frame, without bit-rate switch
            out.append(can.Message(timestamp=t, arbitration_id=0x322, is_fd=True,
                                   data=bytes(range(64)), channel=0))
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


# --- CAN FD in BLF, cut logs ------------------------------------------------------------------

def _fd_mix(n=3000, seed=0):
    """Classic and CAN FD frames (64 bytes, with and without bit-rate switch) mixed at random."""
    import random

    rnd = random.Random(seed)
    out = []
    for k in range(n):
        fd = rnd.random() < 0.3
        out.append(can.Message(timestamp=1.0 + 0.001 * k, arbitration_id=0x100 + k % 5,
                               is_extended_id=False, is_fd=fd, bitrate_switch=fd and k % 2 == 1,
                               data=rnd.randbytes(64 if fd else 8), channel=0))
    return out


@pytest.mark.parametrize("container", [1000, 4096, 128 * 1024])
def test_blf_with_can_fd_is_read_as_python_can_reads_it(tmp_path, container):
    """A valid BLF of CAN FD and classic frames (python-can's BLFWriter, several container
    sizes, so objects straddle container ends in every way): read_log gives exactly what
    can.BLFReader gives. The fast reader used to lose its place in the next container after
    python-can's parser had taken over (Could not find next object)."""
    path = tmp_path / "fd.blf"
    frames = _fd_mix(3000 if container < 8192 else 20000)
    with can.BLFWriter(str(path), max_container_size=container) as w:
        for m in frames:
            w.on_message_received(m)
    theirs = list(can.BLFReader(str(path)))
    assert len(theirs) == len(frames) and any(m.is_fd and len(m.data) == 64 for m in theirs)
    _same(list(read_log(path)), theirs)


def _write_full(path, frames):
    w = can.Logger(str(path)) if path.suffix == ".csv" else open_writer(path)
    for m in frames:
        w.on_message_received(m)
    w.stop()


def _frames(n=1500):
    return [can.Message(timestamp=0.004 * k, arbitration_id=0x100 + k % 5, is_extended_id=False,
                        data=bytes([k % 256, 7, 0, 0, 1, 2]), channel=0) for k in range(n)]


def _read_cut(path):
    from vdyn.errors import LogTruncatedError

    ends = []
    got = list(read_log(path, on_truncated=ends.append))
    got2 = []
    with pytest.raises(LogTruncatedError, match=f"{path.name}: truncated log") as err:
        for m in read_log(path):  # without a callback: an error after the whole frames
            got2.append(m)
    assert len(got2) == len(got) and ends == [err.value.truncation]
    return got, ends[0]


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv"])
def test_text_log_cut_mid_line(tmp_path, suffix):
    """A text log cut in the middle of a line: the whole lines are read (the same frames as
    python-can reads from the file cut at that line's start), the cut line is not, and the cut
    is reported with the file, the byte offset, the frame count and the last good time."""
    full = tmp_path / f"full{suffix}"
    _write_full(full, _frames())
    data = full.read_bytes()
    line_start = data.rindex(b"\n", 0, len(data) // 2) + 1
    cut_at = line_start + 20  # inside a frame line
    assert data[line_start:cut_at].count(b"\n") == 0
    cut, whole = tmp_path / f"cut{suffix}", tmp_path / f"whole{suffix}"
    cut.write_bytes(data[:cut_at])
    whole.write_bytes(data[:line_start])
    got, t = _read_cut(cut)
    theirs = list(read_log(whole, on_truncated=lambda t: None))
    if suffix != ".log":
        ref = list(can.LogReader(str(whole)))
        _same(theirs, ref)
    _same(got, theirs)
    assert 0 < len(got) < 1500
    assert (t.path, t.whole_bytes, t.size, t.frames) == (str(cut), line_start, cut_at, len(got))
    assert t.last_time == got[-1].timestamp and "last line is cut" in t.why
    assert f"byte {line_start} of {cut_at}" in t.message()


def test_asc_without_end_of_its_trigger_block_is_cut(tmp_path):
    """An .asc cut at a line end (every line whole) but before "End TriggerBlock"."""
    full = tmp_path / "full.asc"
    _write_full(full, _frames())
    data = full.read_bytes()
    k = data.rindex(b"\n", 0, len(data) // 2) + 1
    cut = tmp_path / "cut.asc"
    cut.write_bytes(data[:k])
    got, t = _read_cut(cut)
    _same(got, list(can.LogReader(str(cut))))
    assert "End TriggerBlock" in t.why and t.frames == len(got) > 0


def _blf(tmp_path, n=6000):
    path = tmp_path / "full.blf"
    with can.BLFWriter(str(path), max_container_size=16384) as w:
        for m in _frames(n):
            w.on_message_received(m)
    return path


@pytest.mark.parametrize("where", ["half", "header", "container end"])
def test_blf_cut_is_read_as_far_as_it_goes_and_reported(tmp_path, where):
    """A .blf cut in half, inside an object header, or exactly at the end of a container
    (every object whole: only the file header's size tells): the same frames as
    can.BLFReader reads from the cut file (python-can stops there without a word; inside an
    object header it raises struct.error: then from the whole part), and a Truncation naming
    the file and where it ends."""
    import struct

    full = _blf(tmp_path)
    data = full.read_bytes()
    ends = [144]  # the containers' ends, from their object headers
    while ends[-1] < len(data):
        size = struct.unpack_from("<L", data, ends[-1] + 8)[0]
        ends.append(ends[-1] + size + size % 4)
    assert len(ends) > 4 and ends[-1] == len(data)
    cut_at = {"half": len(data) // 2, "header": ends[2] + 9, "container end": ends[2]}[where]
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[:cut_at])
    got, t = _read_cut(cut)
    ref = cut
    if where == "header":  # python-can ends with struct.error there: its reading of the rest
        ref = tmp_path / "whole.blf"
        ref.write_bytes(data[:ends[2]])
    _same(got, list(can.BLFReader(str(ref))))
    assert 0 < len(got) < 6000 and t.frames == len(got) and t.last_time == got[-1].timestamp
    assert t.size == cut_at and t.whole_bytes <= cut_at and t.path == str(cut)
    if where != "half":
        assert t.whole_bytes == ends[2]


def test_blf_never_closed_by_its_writer_is_cut(tmp_path):
    """A BLF whose writer never completed the file header (size 144, no objects counted)."""
    import struct

    full = _blf(tmp_path)
    data = bytearray(full.read_bytes())
    struct.pack_into("<QQLL", data, 16, 144, 144, 0, 0)  # what BLFWriter writes at its start
    full.write_bytes(bytes(data))
    got, t = _read_cut(full)
    assert len(got) == 6000 and "never completed" in t.why


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".csv"])
def test_whole_logs_are_not_cut(tmp_path, suffix):
    path = tmp_path / f"w{suffix}"
    _write_full(path, _frames(50))
    assert len(list(read_log(path))) == 50  # no LogTruncatedError
