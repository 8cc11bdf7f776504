"""The rig's bookkeeping: VDYN frames to cycles, R² against the truth, and `vdyn rig` on a bus.

The mapping is checked against frames encoded with the Codec at known cycle instants (an
independent construction); the scoring against hil.metrics.r2 computed directly.
"""

from __future__ import annotations

import subprocess
import uuid

import can
import numpy as np
import pytest
from live_conftest import VDYN, child_env, start_broker
from vdyn.estimator.params import CORNERS
from vdyn.gateway.codec import Codec
from vdyn.hil.children import free_port
from vdyn.hil.metrics import r2
from vdyn.hil.rig import SIGNALS, collect, percentiles, score
from vdyn.hil.simulate import simulate

from vdyn.cli import build_parser, main

DT = 0.004
CODEC = Codec()


def _frames(n: int, base: float, skip: set[tuple[int, int]] = frozenset()):
    """VDYN_xx frames of n cycles stamped base + k*DT (+ a little jitter), values k-dependent."""
    codec = Codec()
    rng = np.random.default_rng(1)
    frames, truth = [], {s: np.zeros((n, 4)) for s in SIGNALS}
    for k in range(n):
        t = base + k * DT + rng.uniform(0, 0.0004)
        for c, name in enumerate(CORNERS):
            vals = {"BodyVel": 0.1 * np.sin(k / 7 + c), "WheelVel": 0.5 * np.cos(k / 5 + c),
                    "TireForce": 2400 + 300 * np.sin(k / 3 + c), "Status": (k + c) % 3}
            for s, key in zip(SIGNALS, ("BodyVel", "WheelVel", "TireForce"), strict=True):
                truth[s][k, c] = vals[key]
            if (k, c) not in skip:
                frames.append(codec.encode(f"VDYN_{name}", vals, k % 15, t))
        status = {s.name: 0 for s in codec.layout("VDYN_STATUS").signals}  # every signal
        status.update({"Mode": 1, "CycleCounter": k, "ProcTime": 100 + k})
        frames.append(codec.encode("VDYN_STATUS", status, k % 15, t))
    return frames, truth


def test_collect_maps_frames_to_their_cycles():
    frames, truth = _frames(50, base=1.7e9, skip={(10, 2), (11, 0)})
    est = collect(frames, 1.7e9, 50, DT, arrivals=list(range(len(frames))))
    assert est.received == 50 * 4 - 2
    assert not est.answered[10] and not est.answered[11] and est.answered.sum() == 48
    assert est.status[10, 2] == -1 and est.status[12, 1] == (12 + 1) % 3
    np.testing.assert_allclose(est.values["tire_force"][20], truth["tire_force"][20], atol=1.0)
    np.testing.assert_allclose(est.values["body_vel"][30], truth["body_vel"][30], atol=1e-3)
    assert est.latency_us == [100.0 + k for k in range(50)]
    np.testing.assert_array_equal(est.latency_at, 100.0 + np.arange(50))
    assert np.isfinite(est.answer_time).all()


def test_frames_outside_the_run_are_ignored():
    frames, _ = _frames(20, base=100.0)
    est = collect(frames, 100.0 + 10 * DT, 5, DT)       # cycles 10..14 of the stream
    assert est.received == 5 * 4 and est.answered.all()
    assert len(est.latency_us) == 5


def test_score_is_r2_over_answered_cycles_after_skip():
    n = 400
    t = np.arange(n) * DT
    rng = np.random.default_rng(2)
    truth = {s: rng.normal(size=(n, 4)) for s in SIGNALS}
    values = {s: truth[s] + 0.3 * rng.normal(size=(n, 4)) for s in SIGNALS}
    status = np.zeros((n, 4), dtype=int)
    status[300:310, 1] = -1                                 # not answered: left out
    from vdyn.hil.rig import Estimates
    est = Estimates(values, status, [], 4 * n, np.zeros(n))
    got = score(truth, t, est, skip=0.2)
    rows = (t >= 0.2) & np.all(status >= 0, axis=1)
    for s in SIGNALS:
        for c in range(4):
            assert got[s][c] == pytest.approx(r2(truth[s][rows, c], values[s][rows, c]))


def test_missed_cycles_are_the_services_unanswered_cycles_and_overruns():
    from vdyn.hil.rig import deadlines

    late = np.array([0.0, 0.0041, 0.001, 0.0, 0.0])            # the rig stalled one send
    response = np.array([0.001, np.nan, 0.0045, 0.002, 0.001])   # one answer late on the bus
    answered = np.array([True, False, True, True, False])      # the last: three frames only
    res = deadlines(late, response, answered, [300.0, 4100.0, 3999.0, 4000.5], DT)
    assert res == {"missed_cycles": 4, "unanswered": 2, "gateway_overruns": 2,
                   "missed_sends": 1, "late_answers": 1,
                   "missed_while_rig_held": 1}                  # cycle 1, sent 4.1 ms late


def test_missed_cycles_next_to_a_held_rig_are_told_apart():
    """A cycle missed within two cycles of a send the rig made over a quarter period late
    counts as missed while the machine held the rig; one farther away does not."""
    from vdyn.hil.rig import deadlines, rig_held

    n = 20
    late = np.full(n, 0.0001)
    late[5] = 0.0015                                   # held 1.5 ms: over a quarter period
    late[15] = 0.0009                                  # 0.9 ms: under it
    assert np.flatnonzero(rig_held(late, DT)).tolist() == [3, 4, 5, 6, 7]
    answered = np.ones(n, dtype=bool)
    answered[[7, 8]] = False                           # 7 next to the held send, 8 not
    latency_at = np.full(n, 200.0)
    latency_at[[4, 15]] = 4095.0                       # overruns: 4 next to it, 15 not
    latency_at[10] = np.nan                            # no VDYN_STATUS for cycle 10
    res = deadlines(late, np.full(n, 0.001), answered, list(np.nan_to_num(latency_at)), DT,
                    latency_at)
    assert res["missed_cycles"] == 4 and res["missed_while_rig_held"] == 2


def test_percentiles():
    assert percentiles([]) == {"p50": 0.0, "p99": 0.0, "max": 0.0}
    p = percentiles(list(range(101)))
    assert p["p50"] == 50.0 and p["max"] == 100.0 and p["p99"] == pytest.approx(99.0)


@pytest.mark.hil
def test_rig_without_a_gateway_fails_naming_the_cause(procs, tmp_path):
    _, url = start_broker(procs, free_port())
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f'[can]\ninterface = "remote"\nchannel = "{url}"\n'
                   'preserve_timestamps = true\n')
    proc = subprocess.run([VDYN, "rig", "iso-b-20", "--config", str(cfg), "--duration", "1.5",
                           "--json"], capture_output=True, text=True, env=child_env(),
                          timeout=300)
    assert proc.returncode == 2
    assert "gateway" in proc.stderr and "Traceback" not in proc.stderr


def _config(tmp_path, body: str):
    path = tmp_path / "rig.toml"
    path.write_text(body)
    return str(path)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err)
    return err[-1]


def test_a_bus_that_cannot_open_is_one_line_naming_it(tmp_path, capsys):
    """SocketCAN on an interface that does not exist (on this kernel: no SocketCAN at all): one
    line naming the interface, the channel and the cause, exit code 2 (not a traceback)."""
    cfg = _config(tmp_path, '[can]\ninterface = "socketcan"\nchannel = "vdynnone0"\n')
    assert main(["rig", "iso-b-20", "--config", cfg, "--duration", "0.3"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("vdyn rig: error: cannot open the bus")
    assert '"socketcan"' in line and '"vdynnone0"' in line
    assert line.split("): ", 1)[1]                      # the cause, e.g. [Errno 19] No such device


def test_a_remote_bus_on_a_closed_port_is_one_line_naming_it(tmp_path, capsys):
    pytest.importorskip("can_remote")
    url = f"ws://127.0.0.1:{free_port()}/"              # nobody listens there
    cfg = _config(tmp_path, f'[can]\ninterface = "remote"\nchannel = "{url}"\n')
    assert main(["rig", "iso-b-20", "--config", cfg, "--duration", "0.3"]) == 2
    line = _one_error_line(capsys)
    assert f'"remote", channel "{url}"' in line and "refused" in line.lower()


def test_rig_takes_the_fault_option_of_simulate(tmp_path, capsys):
    """`vdyn rig --fault` takes the spec of `vdyn simulate --fault` (the same option) and
    refuses an unknown target before anything is simulated or sent."""
    specs = ["drop:FL:0.1:0.2", "crc:*:0:1:0.5"]
    argv = [x for spec in specs for x in ("--fault", spec)]
    rig = build_parser("rig").parse_args(["rig", "iso-b-20", *argv])
    sim = build_parser("simulate").parse_args(["simulate", "iso-b-20", *argv])
    assert rig.fault == sim.fault == specs
    assert build_parser("rig").parse_args(["rig", "iso-b-20"]).fault == []
    cfg = _config(tmp_path, '[can]\ninterface = "virtual"\nchannel = "rig-fault-test"\n')
    assert main(["rig", "iso-b-20", "--config", cfg, "--fault", "drop:WHEEL_XX:0:1"]) == 2
    line = _one_error_line(capsys)
    assert '"drop:WHEEL_XX:0:1"' in line and "WHEEL_FL" in line and "BODY_IMU" in line


def test_a_rig_fault_reaches_the_frames_the_rig_sends(tmp_path, capsys):
    """`vdyn rig --fault drop:FL:0.1:0.2` on a python-can virtual bus, its frames received on
    another handle of that bus: WHEEL_FL is missing exactly in the fault's window, the rest is
    sent (no gateway answers, so the rig ends with exit code 2 naming the gateway)."""
    channel = f"rig-{uuid.uuid4().hex}"
    cfg = _config(tmp_path, f'[can]\ninterface = "virtual"\nchannel = "{channel}"\n'
                  'preserve_timestamps = true\n')              # the rig's stamps, as sent
    with can.Bus(interface="virtual", channel=channel) as rx:
        assert main(["rig", "iso-b-20", "--config", cfg, "--duration", "0.3", "--seed", "2",
                     "--fault", "drop:FL:0.1:0.2"]) == 2
        got = list(iter(lambda: rx.recv(0.2), None))
    assert "gateway" in _one_error_line(capsys)
    clean = simulate("iso-b-20", 0.3, seed=2)            # the same run without the fault
    assert len(got) == len(clean.frames) - 25
    base = got[0].timestamp
    fl = CODEC.layout("WHEEL_FL").frame_id
    t_fl = np.array([m.timestamp - base for m in got if m.arbitration_id == fl])
    assert t_fl.size == 76 - 25 and not np.any((t_fl >= 0.1 - 1e-6) & (t_fl < 0.2))
    assert sum(m.arbitration_id == CODEC.layout("WHEEL_FR").frame_id for m in got) == 76
