"""The gateway shell: same frames out as the offline processor, sd_notify on a real socket,
signals, config errors (exit 2 naming the key)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import threading
import time

import can
import pytest
from live_conftest import VDYN, child_env, free_port, wait_for
from vdyn.gateway.daemon import Gateway
from vdyn.gateway.notify import Notifier
from vdyn.gateway.processor import FrameProcessor
from vdyn.hil.simulate import simulate

from vdyn.config import config_from_dict

STATUS_ID = 0x20F


@pytest.fixture(scope="module")
def sim():
    return simulate("iso-b-20", 2.0, config_from_dict({}), seed=3)


def _config(channel: str):
    return config_from_dict({"can": {"interface": "virtual", "channel": channel,
                                     "preserve_timestamps": True},
                             "zenoh": {"enabled": False}})


def _offline(config, frames):
    proc = FrameProcessor(config)
    out = []
    for msg in frames:
        for r in proc.process([msg], msg.timestamp):
            out += r.frames
    return out


class Running:
    """A Gateway in a thread on a virtual channel, and a sender/receiver bus on it."""

    def __init__(self, channel: str, notifier: Notifier | None = None,
                 zenoh: dict | None = None) -> None:
        self.config = _config(channel) if zenoh is None else config_from_dict(
            {"can": {"interface": "virtual", "channel": channel, "preserve_timestamps": True},
             "zenoh": zenoh})
        self.gateway = Gateway(self.config, notifier=notifier)
        self.summary: dict = {}
        self.thread = threading.Thread(target=lambda: self.summary.update(self.gateway.run()))
        self.peer = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    def __enter__(self) -> Running:
        self.thread.start()
        assert wait_for(lambda: self.gateway.bus is not None, 120.0)
        return self

    def __exit__(self, *exc: object) -> None:
        self.gateway.stop_event.set()
        self.thread.join(10.0)
        self.peer.shutdown()

    def drain(self, want: int, timeout: float = 30.0) -> list[can.Message]:
        got, end = [], time.monotonic() + timeout
        while len(got) < want and time.monotonic() < end:
            msg = self.peer.recv(0.1)
            if msg is not None:
                got.append(msg)
        return got


def test_live_output_equals_offline_processing(sim):
    base = 1000.0
    frames = [can.Message(timestamp=base + float(m.timestamp), arbitration_id=m.arbitration_id,
                          is_extended_id=False, dlc=m.dlc, data=m.data) for m in sim.frames]
    expected = _offline(_config("x"), frames)
    with Running("daemon-equal") as run:
        for msg in frames:                 # faster than real time: no timeout closes a cycle
            run.peer.send(msg)
        got = run.drain(len(expected))
    assert len(got) == len(expected) == 5 * len(sim.t)
    for a, b in zip(got, expected, strict=True):
        assert (a.arbitration_id, a.timestamp) == (b.arbitration_id, b.timestamp)
        if a.arbitration_id != STATUS_ID:   # VDYN_STATUS carries the measured latency
            assert bytes(a.data) == bytes(b.data)
    assert run.summary["cycles"] == len(sim.t)
    assert run.summary["latency_us"]["p50"] > 0
    assert run.summary["counters"]["frames_in"] == len(frames)


def test_zenoh_that_cannot_open_does_not_stop_the_can_path(sim):
    import zenoh
    from vdyn.gateway.publisher import zenoh_config

    from vdyn.config import ZenohConfig
    port = free_port()
    listen = [f"tcp/127.0.0.1:{port}"]
    squatter = zenoh.open(zenoh_config(ZenohConfig(listen=tuple(listen))))   # port taken
    frames = [can.Message(timestamp=50.0 + float(m.timestamp), arbitration_id=m.arbitration_id,
                          is_extended_id=False, dlc=m.dlc, data=m.data)
              for m in sim.frames[:600]]
    try:
        with Running("daemon-zenoh-down", zenoh={"listen": listen}) as run:
            for msg in frames:
                run.peer.send(msg)
            got = run.drain(5 * 100, timeout=30.0)
            assert run.gateway.pub._session is None          # noqa: SLF001 - it did fail
    finally:
        squatter.close()
    assert len(got) >= 5 * 100
    assert {m.arbitration_id for m in got} == {0x200, 0x201, 0x202, 0x203, 0x20F}


def test_sd_notify_ready_watchdog_stopping(sim, tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.05)
    notes: list[tuple[float, str]] = []

    def listen(stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                notes.append((time.monotonic(), sock.recv(4096).decode()))
            except TimeoutError:
                pass

    stop = threading.Event()
    listener = threading.Thread(target=listen, args=(stop,))
    listener.start()
    notifier = Notifier(environ={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"})
    try:
        with Running("daemon-notify", notifier) as run:
            assert wait_for(lambda: any("READY=1" in n for _, n in notes), 10.0)
            assert not any("WATCHDOG=1" in n for _, n in notes)   # no cycle yet: not healthy
            t0 = time.monotonic() + 0.1
            for k, cycle in enumerate(sim.cycle_frames[:250]):    # 1 s in real time
                delay = t0 + 0.004 * k - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                for m in cycle:
                    run.peer.send(can.Message(timestamp=5000.0 + float(m.timestamp),
                                              arbitration_id=m.arbitration_id,
                                              is_extended_id=False, dlc=m.dlc, data=m.data))
            t_end = time.monotonic()
            time.sleep(1.5)                                       # input gone: stale
        stopped = time.monotonic()
    finally:
        stop.set()
        listener.join()
        sock.close()
    texts = [n for _, n in notes]
    assert texts[0].startswith("READY=1") and "STATUS=" in texts[0]
    dogs = [t for t, n in notes if n == "WATCHDOG=1"]
    assert len(dogs) >= 5                                         # every ~50 ms while healthy
    late = [t for t in dogs if t > t_end + 0.5 + 0.2]             # stale_after = 0.5 s
    assert late == []
    assert any(n.startswith("STOPPING=1") for n in texts)
    assert stopped - t_end < 5.0


def _gateway_proc(tmp_path, text: str) -> subprocess.Popen[str]:
    cfg = tmp_path / "gw.toml"
    cfg.write_text(text)
    return subprocess.Popen([VDYN, "gateway", "--config", str(cfg), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=child_env())


@pytest.mark.parametrize("text, key", [
    ('[gateway]\npriority = 200\n', "gateway.priority"),
    ('[can]\ninterface = "nosuchbus"\nchannel = "x"\n', "can.interface"),
    ('[gateway]\nreconect_max = 1.0\n', "gateway.reconect_max"),
    ('[zenoh]\nmode = "broker"\n', "zenoh.mode"),
    ('[can]\ninterface = "remote"\nchannel = 5\n', 'table "can" is refused'),
])
def test_bad_config_exits_2_naming_the_key(tmp_path, text, key):
    proc = _gateway_proc(tmp_path, text)
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 2
    assert key in err and "Traceback" not in err


def test_sigterm_stops_within_a_second_with_a_summary(tmp_path):
    proc = _gateway_proc(tmp_path, '[can]\ninterface = "virtual"\nchannel = "sigterm"\n'
                                   '[zenoh]\nenabled = false\n')
    try:
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stderr))
        reader.start()
        assert wait_for(lambda: any("ready" in ln for ln in lines), 120.0), lines
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(5)
        elapsed = time.monotonic() - t0
        reader.join(5)
        out = proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert elapsed < 1.0
    assert any("stopped:" in ln for ln in lines)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["cycles"] == 0 and summary["reconnects"] == 0


def test_wild_stamps_cost_those_frames_live(sim):
    """A sender's stamps are data: NaN, +1000 s, two frames 5 s ahead, one 3 s back, in the
    stream the daemon receives (preserve_timestamps). The output is the offline processing of
    the stream without them, nothing more: no burst of cycles, no filter reset. Today the NaN
    frame makes the loop spin (clock NaN) and two frames 5 s ahead send 250 cycles at once."""
    import math

    base = 2000.0
    frames = [can.Message(timestamp=base + float(m.timestamp), arbitration_id=m.arbitration_id,
                          is_extended_id=False, dlc=m.dlc, data=m.data) for m in sim.frames]
    expected = _offline(_config("x"), frames)
    wild = {300: math.nan, 900: 1000.0, 1500: 5.0, 1501: 5.0, 2100: -3.0}
    sent = []
    for k, m in enumerate(frames):
        sent.append(m)
        if k in wild:
            t = math.nan if math.isnan(wild[k]) else m.timestamp + wild[k]
            sent.append(can.Message(timestamp=t, arbitration_id=m.arbitration_id,
                                    is_extended_id=False, dlc=m.dlc, data=m.data))
    with Running("daemon-wild") as run:
        for msg in sent:
            run.peer.send(msg)
        got = run.drain(len(expected))
        t0 = time.monotonic()
        extra = run.drain(10**6, timeout=0.5)  # the stream has stopped: cycles without input
        elapsed = time.monotonic() - t0
    assert len(got) == len(expected)
    # ... follow the monotonic clock, at most one cycle (5 frames) a period, never a burst
    assert len(extra) <= 5 * (elapsed / 0.004 + 3)
    assert all(m.timestamp > expected[-1].timestamp for m in extra)
    for a, b in zip(got, expected, strict=True):
        assert (a.arbitration_id, a.timestamp) == (b.arbitration_id, b.timestamp)
        if a.arbitration_id != STATUS_ID:
            assert bytes(a.data) == bytes(b.data)
    counters = run.summary["counters"]
    assert counters["rejected"]["timestamp"] == len(wild)
    assert counters["gap_resets"] == 0 and counters["time_steps"] == 0
