"""The frame processor: cycle formation, four VDYN frames per cycle, statuses under faults."""

import numpy as np
import pytest
from vdyn.gateway.processor import CornerStatus, Mode

P = 0.004


def _names(bus, result):
    return [bus.codec.by_id[m.arbitration_id].name for m in result.frames]


def test_every_cycle_yields_four_corners_and_status_at_the_imu_time(bus, clean_run):
    results, proc = bus.run_all(clean_run.frames)
    assert len(results) == len(clean_run.t)
    imu_times = [m.timestamp for m in clean_run.frames if m.arbitration_id == bus.id["BODY_IMU"]]
    assert [r.t for r in results] == imu_times
    for r in results:
        assert _names(bus, r) == ["VDYN_FL", "VDYN_FR", "VDYN_RL", "VDYN_RR", "VDYN_STATUS"]
        assert all(m.timestamp == r.t for m in r.frames)
    st = proc.stats
    assert st["cycles"] == len(results) and st["frames_out"] == 5 * len(results)
    assert st["frames_in"] == len(clean_run.frames)
    assert st["rejected"] == {"initial": 7}  # one per input message at the start


def test_startup_invalid_then_ok_and_estimates_track_truth(bus, clean_run):
    results, _ = bus.run_all(clean_run.frames)
    t, status = bus.statuses(results)
    # not converged yet: the covariance starts from the safe factor (≈ 0.26 s here)
    assert (status[t < 0.2] == CornerStatus.INVALID).all()
    assert (status[t > 0.6] == CornerStatus.OK).all()
    assert results[-1].mode == Mode.NORMAL and results[0].mode == Mode.STARTUP
    est = np.array([r.wheel_vel for r in results])[t > 1.0]
    true = clean_run.wheel_vel[t > 1.0]
    r2 = 1 - np.sum((est - true) ** 2, axis=0) / np.sum((true - true.mean(0)) ** 2, axis=0)
    assert (r2 > 0.8).all()


def test_decoded_output_matches_the_results(bus, clean_run):
    results, _ = bus.run_all(clean_run.frames[:600])
    for r in results[-6:-1]:  # the last one is cut off mid-cycle
        for c, m in enumerate(r.frames[:4]):
            d = bus.codec.decode(m)
            assert d["Status"] == r.status[c]
            assert d["BodyVel"] == pytest.approx(np.clip(r.body_vel[c], -2, 2), abs=6e-4)
            assert d["TireForce"] == pytest.approx(np.clip(r.tire_force[c], 0, 16000), abs=0.6)
        s = bus.codec.decode(r.frames[4])
        assert s["CycleCounter"] == results.index(r) and s["Missing"] == 0


def test_batching_does_not_change_the_output(bus, clean_run):
    frames = clean_run.frames[:1500]
    a, _ = bus.run_all(frames)
    b, _ = bus.run_all(frames, chunk=7)
    assert [bytes(m.data) for r in a for m in r.frames] == [
        bytes(m.data) for r in b for m in r.frames]


def test_corner_body_acceleration_uses_roll_and_pitch(bus):
    """zdd_i = zdd_imu + (y_i - y_imu) phidd - (x_i - x_imu) thetadd (paper eq. 4, docs/design.md
    §3), read where the bank gets it: the y of the prepared cycles (row = corner: acc_b...)."""
    proc = bus.make_processor({"vehicle": {"geometry": {"imu_position": [0.3, 0.1, 0.0]}},
                               "checks": {"rate_filter_tau": 1e-6}})
    frames = []
    for k in range(20):  # roll rate ramps at 2 rad/s^2, pitch rate at -1 rad/s^2
        t = k * P
        frames.append(bus.codec.encode("BODY_IMU", {"AccelZ": 1.0, "RollRate": 2.0 * t,
                                                    "PitchRate": -1.0 * t}, k, t))
    prepared = proc.prepare(frames, frames[-1].timestamp) + proc.prepare_flush()
    assert len(prepared) == 20
    y = prepared[-1].y[0::3]
    g = proc.config.geometry
    for c, name in enumerate(("FL", "FR", "RL", "RR")):
        x_i, y_i = g.corner_position(name)
        assert y[c] == pytest.approx(1.0 + (y_i - 0.1) * 2.0 - (x_i - 0.3) * -1.0, abs=0.02)


def test_processor_and_simulated_runs_form_the_same_corner_accelerations(bus, clean_run):
    """The frame processor (per cycle, from the frames) and vdyn.hil's corner_body_accel (per
    sample array: the path of ``vdyn tune`` that bypasses the bus) give the same corner
    accelerations for the same IMU values, with the default rate filter of both."""
    from vdyn.hil.sensors import SensorValues, corner_body_accel

    proc = bus.make_processor({"vehicle": {"geometry": {"imu_position": [0.3, -0.2, 0.1]}}})
    frames = clean_run.frames
    prepared = proc.prepare(frames, frames[-1].timestamp) + proc.prepare_flush()
    imu = [bus.codec.decode(m) for m in frames if m.arbitration_id == bus.id["BODY_IMU"]]
    assert len(prepared) == len(imu)
    imu, prepared = imu[1:], prepared[1:]  # the first BODY_IMU is rejected ("initial")
    n = len(imu)
    zeros = np.zeros((n, 4))
    sv = SensorValues(t=np.arange(n) * P, wheel_accel=zeros, damper_defl=zeros,
                      imu_accel=np.array([d["AccelZ"] for d in imu]),
                      roll_rate=np.array([d["RollRate"] for d in imu]),
                      pitch_rate=np.array([d["PitchRate"] for d in imu]),
                      speed=np.zeros(n), obstacle_vel=zeros)
    sim = corner_body_accel(sv, proc.config.geometry, P)
    live = np.array([p.y[0::3] for p in prepared])
    np.testing.assert_array_equal(live, sim)
    lever = live - sv.imu_accel[:, None]
    assert np.std(lever[:, 0] - lever[:, 2]) > 0.01  # front and rear differ: pitch is used


def test_corner_status_is_the_dbc_value_table():
    """CornerStatus, the one definition of the statuses, names the values as dbc/vdyn.dbc."""
    import cantools
    from vdyn.gateway.codec import DEFAULT_DBC
    from vdyn.gateway.status import CornerStatus

    db = cantools.database.load_file(str(DEFAULT_DBC))
    choices = db.get_message_by_name("VDYN_FL").get_signal_by_name("Status").choices
    assert {int(k): str(v) for k, v in choices.items()} == {s.value: s.name
                                                             for s in CornerStatus}


def _drop(frames, ident, t0, t1):
    return [m for m in frames if not (m.arbitration_id == ident and t0 <= m.timestamp < t1)]


def test_one_corner_stops_for_half_a_second(bus, clean_run):
    frames = _drop(clean_run.frames, bus.id["WHEEL_RL"], 1.0, 1.5)
    results, _ = bus.run_all(frames)
    t, status = bus.statuses(results)
    during = (t >= 1.0 + 3 * P - 1e-9) & (t < 1.5)
    assert (status[during, 2] != CornerStatus.OK).all()
    assert (status[(t > 1.02) & (t < 1.5), 2] == CornerStatus.INVALID).all()  # timed out
    others = (t > 0.6)
    assert (status[others][:, [0, 1, 3]] == CornerStatus.OK).all()
    assert (status[t >= 1.5 + 0.25, 2] == CornerStatus.OK).all()
    missing = [bus.codec.decode(r.frames[4])["Missing"] for r in results if 1.1 < r.t < 1.4]
    assert all(m == 1 << 2 for m in missing)


def test_imu_stops_then_recovers(bus, clean_run):
    frames = _drop(clean_run.frames, bus.id["BODY_IMU"], 1.0, 1.5)
    results, proc = bus.run_all(frames)
    t, status = bus.statuses(results)
    assert np.allclose(np.diff(t), P, atol=2e-4)  # the grid goes on without the IMU
    during = (t >= 1.0 + 3 * P - 1e-9) & (t < 1.5)
    assert during.sum() >= 120
    assert np.isin(status[during], (CornerStatus.DEGRADED, CornerStatus.INVALID)).all()
    assert all(r.mode == Mode.LIMP for r in results if 1.0 <= r.t < 1.5)
    assert (status[t >= 1.75] == CornerStatus.OK).all()
    assert proc.stats["cycles_without_imu"] == during.sum() + (t[(t >= 1.0) & ~during]
                                                                < 1.5).sum()


def test_crc_errors_on_one_percent_of_frames(bus, clean_run):
    rng = np.random.default_rng(7)
    frames = []
    corrupted = 0
    for m in clean_run.frames:
        if m.timestamp > 0.1 and rng.random() < 0.01:
            m = bus.copy_msg(m)
            m.data[-1] ^= 1 << int(rng.integers(8))
            corrupted += 1
        frames.append(m)
    clean, _ = bus.run_all(clean_run.frames)
    noisy, proc = bus.run_all(frames)
    assert proc.stats["rejected"]["crc"] == corrupted
    t = np.array([r.t for r in clean])
    late = t > 1.0
    for name in ("body_vel", "wheel_vel"):
        a = np.array([getattr(r, name) for r in clean])[late]
        b = np.array([getattr(r, name) for r in noisy])[late]
        true = getattr(clean_run, name)[late]
        err_clean = np.sqrt(np.mean((a - true) ** 2))  # the noise level of the estimate
        assert np.sqrt(np.mean((b - true) ** 2)) < 1.15 * err_clean
        assert np.percentile(np.abs(a - b), 99) < 3 * err_clean  # single lost samples only


def test_speed_held_then_fallback(bus, clean_run):
    speed_id = bus.id["VEHICLE_SPEED"]
    frames = [m for m in clean_run.frames if not (m.arbitration_id == speed_id
                                                  and m.timestamp >= 1.0)]
    results, _ = bus.run_all(frames, {"checks": {"speed_hold": 0.3}})
    flags = {round(r.t, 3): bus.codec.decode(r.frames[4])["SpeedFallback"] for r in results}
    assert flags[1.2] == 0 and flags[1.4] == 1
    t, status = bus.statuses(results)
    assert (status[(t > 1.31)] == CornerStatus.DEGRADED).all()
    assert (status[(t > 0.6) & (t < 1.25)] == CornerStatus.OK).all()


def test_late_wheel_frame_is_dropped(bus, clean_run):
    """FL of cycle k arrives 3.2 ms after its IMU: cycle k closed at +3 ms without it; the frame
    is older than the next IMU by more than bind_early, so it is dropped as late."""
    frames = list(clean_run.frames[:2400])
    fl = bus.id["WHEEL_FL"]
    k = next(i for i, m in enumerate(frames) if m.arbitration_id == fl and m.timestamp > 1.0)
    late = bus.copy_msg(frames.pop(k))
    t_imu = late.timestamp - 1e-4
    late.timestamp = t_imu + 0.0032
    j = next(i for i, m in enumerate(frames) if m.timestamp > late.timestamp)
    frames.insert(j, late)
    results, proc = bus.run_all(frames)
    n_imu = sum(m.arbitration_id == bus.id["BODY_IMU"] for m in frames)
    assert len(results) == n_imu and all(len(r.frames) == 5 for r in results)
    assert proc.stats["rejected"]["late"] == 1
    own = next(r for r in results if abs(r.t - t_imu) < 1e-9)
    assert bus.codec.decode(own.frames[4])["Missing"] == 1  # its own cycle lacked FL
    after = results[results.index(own) + 1]
    assert bus.codec.decode(after.frames[4])["Missing"] == 0  # the next cycle has its own FL
    assert own.status[0] == CornerStatus.DEGRADED and own.status[1] == CornerStatus.OK


@pytest.mark.parametrize("kind", ["srukf", "srukf_xo", "ekf"])
def test_every_estimator_kind_runs_and_converges(bus, clean_run, kind):
    results, proc = bus.run_all(clean_run.frames[:4000], {"estimator": {"kind": kind}})
    t, status = bus.statuses(results[:-1])  # the last cycle is cut off
    assert (status[t > 0.7] == CornerStatus.OK).all()
    assert proc.stats["resets"] == 0


def test_obstacle_frame_feeds_xd_o_for_srukf_xo_only(bus, clean_run):
    seen = {}
    for kind in ("srukf", "srukf_xo"):
        proc = bus.make_processor({"estimator": {"kind": kind}})
        calls = []
        step = proc.state.bank.step
        proc.state.bank.step = lambda y, v, s, x, c=calls, f=step: c.append(np.array(x)) or f(
            y, v, s, x)
        frames = clean_run.frames[:3000]
        proc.process(frames, frames[-1].timestamp)
        seen[kind] = np.array(calls)
    obs = [bus.codec.decode(m) for m in clean_run.frames[:3000]
           if m.arbitration_id == bus.id["OBSTACLE"]]
    assert not seen["srukf"].any()
    # cycle k gets the obstacle frame of period k (the first one is INITIAL, not used)
    got = seen["srukf_xo"][5:50, 0]
    want = np.array([o["Vel_FL"] for o in obs])[5:50]
    assert np.allclose(got, want, atol=1e-9) and np.abs(want).max() > 0.01


def test_missing_obstacle_degrades_srukf_xo(bus, clean_run):
    frames = _drop(clean_run.frames, bus.id["OBSTACLE"], 1.0, 1.2)
    results, _ = bus.run_all(frames, {"estimator": {"kind": "srukf_xo"}})
    t, status = bus.statuses(results)
    assert (status[(t > 1.01) & (t < 1.2)] == CornerStatus.DEGRADED).all()
    assert (status[(t > 1.3)] == CornerStatus.OK).all()
    bits = [bus.codec.decode(r.frames[4])["Missing"] for r in results if 1.0 <= r.t < 1.2]
    assert all(b == 1 << 6 for b in bits)


def test_time_alone_moves_the_cycles_on(bus, clean_run):
    """The live shell calls process([], now) when nothing comes: cycles go on at the period,
    corners go INVALID once their frames time out, and after max_gap of silence it stops."""
    frames = [m for m in clean_run.frames if m.timestamp < 1.0]
    proc = bus.make_processor()
    res = proc.process(frames, frames[-1].timestamp)
    last = res[-1].t
    more = []
    for k in range(1, 400):  # 1.6 s of polling every 4 ms, no frames
        more += proc.process([], last + 0.004 * k)
    t = np.array([r.t for r in more])
    assert np.allclose(np.diff(t), P) and all(r.synthetic for r in more)
    assert t[-1] <= frames[-1].timestamp + 1.0 + 1e-9  # max_gap
    status = np.array([r.status for r in more])
    assert (status[t > last + 0.02] == CornerStatus.INVALID).all()
    assert all(len(r.frames) == 5 for r in more)


def test_long_silence_resets_the_filters(bus, clean_run):
    shift = 3.0
    frames = [m for m in clean_run.frames if m.timestamp < 1.0]
    later = [bus.copy_msg(m, timestamp=m.timestamp + shift)
             for m in clean_run.frames if m.timestamp >= 1.0]
    results, proc = bus.run_all(frames + later)
    assert proc.stats["gap_resets"] == 1
    t, status = bus.statuses(results)
    after = (t > 1.0 + shift) & (t < 1.2 + shift)
    assert (status[after] == CornerStatus.INVALID).all()  # re-converging (covariance: ≈ 0.26 s)
    assert (status[t > 1.6 + shift] == CornerStatus.OK).all()


def test_own_frames_do_not_keep_the_cycles_alive(bus, clean_run):
    """vdyn's own outputs looped back (or unknown ids) move time on but are no sensor: after
    max_gap without a sensor frame the cycles stop, whatever else is on the bus."""
    frames = [m for m in clean_run.frames if m.timestamp < 0.5]
    echo = [bus.codec.encode("VDYN_FL", {"Status": 0, "BodyVel": 0.0, "WheelVel": 0.0,
                                         "TireForce": 3000.0}, k, 0.5 + 0.004 * k)
            for k in range(500)]  # 2 s of own frames only
    results, proc = bus.run_all(frames + echo)
    t = np.array([r.t for r in results])
    assert t[-1] <= frames[-1].timestamp + 1.0 + 1e-9
    assert proc.stats["ignored"] == 500
    alone, _ = bus.run_all(echo)
    assert alone == []
