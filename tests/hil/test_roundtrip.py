"""simulate -> log file -> vdyn replay -> log file -> R^2 against the truth: the user's path."""

import can
import numpy as np
import pytest
from vdyn.gateway.codec import Codec
from vdyn.hil import runner
from vdyn.hil.evaluate import tuned_noise
from vdyn.hil.metrics import r2_mean
from vdyn.hil.simulate import simulate, write_log

from vdyn.cli import main
from vdyn.config import load_config


def test_simulate_replay_round_trip(tmp_path):
    cfg_path = tmp_path / "srukf.toml"
    q = ", ".join(f"{v:.9g}" for v in tuned_noise("srukf"))
    cfg_path.write_text(f'[estimator]\nkind = "srukf"\nprocess_noise = [{q}]\n')
    config = load_config(cfg_path)
    run = simulate("iso-b-20", 5.0, config, seed=12)
    log_in, log_out = tmp_path / "in.asc", tmp_path / "out.blf"
    write_log(run.frames, log_in)
    assert main(["replay", str(log_in), "-o", str(log_out), "--config", str(cfg_path)]) == 0
    codec = Codec()
    ids = {codec.layout(f"VDYN_{c}").frame_id: i for i, c in enumerate(("FL", "FR", "RL", "RR"))}
    n = run.t.size
    est = np.full((n, 4), np.nan)
    imu_t = {round(m.timestamp / 0.004): m.timestamp for m in run.frames
             if m.arbitration_id == codec.layout("BODY_IMU").frame_id}
    for msg in can.LogReader(str(log_out)):
        c = ids.get(msg.arbitration_id)
        if c is None:
            continue
        k = round(msg.timestamp / 0.004)
        assert msg.timestamp == pytest.approx(imu_t[k], abs=2e-6)  # the cycle's IMU time
        est[k, c] = codec.decode(msg)["TireForce"]
    assert np.isnan(est).sum() <= 8  # every cycle answered (the last may be cut)
    ok = ~np.isnan(est).any(axis=1)
    ok[: int(runner.SKIP / 0.004)] = False
    replayed = r2_mean(run.truth.tire_force[ok], est[ok])
    direct = runner.score(run, runner.run_processor(run, config))["tire_force"]
    assert replayed == pytest.approx(direct, abs=0.005) and replayed > 0.9
