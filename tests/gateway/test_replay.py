"""vdyn replay: formats, one clock, bit-identical runs, a golden replay, clean CLI errors."""

import math
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from vdyn.gateway.codec import Codec
from vdyn.gateway.logio import open_writer, read_log
from vdyn.gateway.replay import replay
from vdyn.gateway.synthetic import generate

from vdyn.cli import main
from vdyn.config import Config, load_config

DATA = Path(__file__).resolve().parent.parent / "data"
GOLDEN_IN = DATA / "golden_input.log"
GOLDEN_OUT = DATA / "golden_output.log"
GOLDEN_CONFIG = DATA / "golden_config.toml"
CODEC = Codec()


def _write(path, frames):
    w = open_writer(path)
    for m in frames:
        w.on_message_received(m)
    w.stop()


def _golden_frames():
    """1.2 s with faults: RL silent 0.7..0.8 s, a few CRC errors, a repeated counter."""
    frames = []
    rl = CODEC.layout("WHEEL_RL").frame_id
    for k, m in enumerate(generate(1.2, seed=5).frames):
        if m.arbitration_id == rl and 0.7 <= m.timestamp < 0.8:
            continue
        if k % 397 == 100:
            m = can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                            is_extended_id=False, data=bytearray(m.data))
            m.data[-1] ^= 0x04
        frames.append(m)
        if k == 1000:
            frames.append(m)  # a replayed frame
    return frames


@pytest.fixture(scope="module")
def log_in(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "in.log"
    _write(path, generate(2.0, seed=2).frames)
    return path


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv"])
def test_output_on_the_input_clock_and_bit_identical(tmp_path, log_in, suffix):
    # the input in the tested format too, so reading both back uses the same reader
    src = tmp_path / f"in{suffix}"
    _write(src, read_log(log_in))
    a, b = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    sa = replay(src, a, Config())
    replay(src, b, Config())
    assert a.read_bytes() == b.read_bytes()
    imu = CODEC.layout("BODY_IMU").frame_id
    imu_times = [m.timestamp for m in can.LogReader(str(src)) if m.arbitration_id == imu]
    out = list(can.LogReader(str(a)))
    assert len(out) == 5 * len(imu_times) == sa.stats["frames_out"]
    out_times = sorted({m.timestamp for m in out})
    assert np.allclose(out_times, imu_times, atol=1e-6, rtol=0)


def test_all_copies_the_input_in_time_order(tmp_path, log_in):
    out = tmp_path / "all.log"
    s = replay(log_in, out, Config(), copy_input=True)
    frames = list(can.LogReader(str(out)))
    assert len(frames) == s.stats["frames_in"] + s.stats["frames_out"]
    t = [m.timestamp for m in frames]
    assert t == sorted(t)


def _golden_regenerate():
    _write(GOLDEN_IN, _golden_frames())
    replay(GOLDEN_IN, GOLDEN_OUT, load_config(GOLDEN_CONFIG))


def test_golden_replay(tmp_path):
    """A stored log through the processor against its stored reference output (openpilot's
    process_replay). Regenerate deliberately: VDYN_REGEN_GOLDEN=1 pytest -k golden."""
    if os.environ.get("VDYN_REGEN_GOLDEN") == "1":
        _golden_regenerate()
    out = tmp_path / "out.log"
    replay(GOLDEN_IN, out, load_config(GOLDEN_CONFIG))
    ref = list(can.LogReader(str(GOLDEN_OUT)))
    got = list(can.LogReader(str(out)))
    assert len(got) == len(ref)
    for a, b in zip(got, ref, strict=True):
        assert a.timestamp == b.timestamp and a.arbitration_id == b.arbitration_id
        da, db = CODEC.decode(a), CODEC.decode(b)
        for layout_sig in CODEC.by_id[a.arbitration_id].signals:
            name = layout_sig.name
            if name in ("BodyVel", "WheelVel", "TireForce"):  # 1 LSB for float rounding
                assert math.isclose(da[name], db[name], abs_tol=1.01 * layout_sig.scale)
            else:
                assert da[name] == db[name], (name, a)


def test_golden_log_exercises_the_faults(tmp_path):
    s = replay(GOLDEN_IN, tmp_path / "o.log", load_config(GOLDEN_CONFIG)).stats
    assert s["rejected"]["crc"] >= 5 and s["rejected"]["repeated"] == 1
    status = [CODEC.decode(m)["Status"] for m in can.LogReader(str(GOLDEN_OUT))
              if m.arbitration_id == CODEC.layout("VDYN_RL").frame_id]
    assert 2 in status[200:] and status[-1] == 0


def test_cli_summary(tmp_path, log_in, capsys):
    assert main(["replay", str(log_in), "-o", str(tmp_path / "o.blf")]) == 0
    out = capsys.readouterr().out
    assert "cycles 500" in out and "frames in 3100, out 2500" in out and "rejected" in out


@pytest.mark.parametrize("content, name, match", [
    (b"this is not a CAN log\n", "notes.asc", "notes.asc: not a CAN log"),
    (os.urandom(2000), "junk.blf", "junk.blf: not a CAN log"),
    (b"(1.0) can0 12G#zz\n", "bad.log", "bad.log:1: not a candump"),
    (b"", "empty.csv", "empty.csv: not a CAN log"),
])
def test_bad_log_is_a_clear_error(tmp_path, capsys, content, name, match):
    path = tmp_path / name
    path.write_bytes(content)
    assert main(["replay", str(path), "-o", str(tmp_path / "o.log")]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_missing_file_unknown_suffix_and_bad_config(tmp_path, log_in, capsys):
    assert main(["replay", str(tmp_path / "nope.log"), "-o", str(tmp_path / "o.log")]) == 2
    assert "nope.log: no such log file" in capsys.readouterr().err
    assert main(["replay", str(log_in), "-o", str(tmp_path / "o.xyz")]) == 2
    assert 'o.xyz: unknown output format ".xyz"' in capsys.readouterr().err
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[checks]\nrecover_cycles = 0\n")
    assert main(["replay", str(log_in), "-o", str(tmp_path / "o.log"), "--config",
                 str(cfg)]) == 2
    assert 'bad.toml: key "checks.recover_cycles" must be >= 1' in capsys.readouterr().err
    cfg.write_text("[checks]\nclose_after = 0.0039\n")
    assert main(["replay", str(log_in), "-o", str(tmp_path / "o.log"), "--config",
                 str(cfg)]) == 2
    assert 'bad.toml: keys "checks.close_after" + "checks.bind_early"' in capsys.readouterr().err


def test_cli_exit_code_in_a_real_process(tmp_path):
    bad = tmp_path / "x.asc"
    bad.write_text("hello\n")
    proc = subprocess.run([sys.executable, "-m", "vdyn", "replay", str(bad), "-o",
                           str(tmp_path / "o.log")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "x.asc: not a CAN log" in proc.stderr and "Traceback" not in proc.stderr


def test_two_process_replay_is_bit_identical_to_one(tmp_path):
    from vdyn.gateway.replay import replay_parallel

    a, b = tmp_path / "one.log", tmp_path / "two.log"
    s1 = replay(GOLDEN_IN, a, Config())
    s2 = replay_parallel(GOLDEN_IN, b, Config())
    assert a.read_bytes() == b.read_bytes()
    assert s1.stats == s2.stats


def test_two_process_replay_is_bit_identical_across_clock_steps(tmp_path):
    """Logs joined with the clock going back, a pause and one wild timestamp (cycle formation
    rule 5, where the order of frames and of time moving on matters): still the same bytes."""
    from vdyn.gateway.replay import replay_parallel

    frames = generate(3.0, seed=4).frames
    first = [m for m in frames if m.timestamp < 1.5]
    second = [m for m in frames if m.timestamp < 2.0]  # starts again at t = 0
    paused = [can.Message(timestamp=m.timestamp + 5.0, arbitration_id=m.arbitration_id,
                          is_extended_id=False, data=m.data) for m in frames[-2000:]]
    wild = can.Message(timestamp=paused[1000].timestamp + 300.0,
                       arbitration_id=paused[1000].arbitration_id, is_extended_id=False,
                       data=paused[1000].data)
    src = tmp_path / "joined.log"
    _write(src, first + second + paused[:1000] + [wild] + paused[1001:])
    a, b = tmp_path / "one.log", tmp_path / "two.log"
    s1 = replay(src, a, Config())
    s2 = replay_parallel(src, b, Config())
    assert s1.stats["time_steps"] == 1 and s1.stats["gap_resets"] >= 1
    assert s1.stats["rejected"]["timestamp"] == 1
    assert a.read_bytes() == b.read_bytes() and s1.stats == s2.stats


def test_two_process_replay_reports_bad_logs(tmp_path):
    from vdyn.gateway.replay import replay_parallel

    from vdyn.errors import LogFormatError

    bad = tmp_path / "bad.asc"
    bad.write_text("nothing here\n")
    with pytest.raises(LogFormatError, match="bad.asc: not a CAN log"):
        replay_parallel(bad, tmp_path / "o.log", Config())
    assert not (tmp_path / "o.log").exists()


def test_two_process_replay_config_error(tmp_path, log_in):
    import multiprocessing

    from vdyn.gateway.replay import replay_parallel

    from vdyn.config import config_from_dict
    from vdyn.errors import ConfigError

    bad = config_from_dict({"checks": {"close_after": 0.0039}}, "bad.toml")
    with pytest.raises(ConfigError, match="bad.toml"):
        replay_parallel(log_in, tmp_path / "o.log", bad)
    assert not multiprocessing.active_children()  # the reader process is gone
