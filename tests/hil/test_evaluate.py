"""vdyn eval and the two estimator paths (frames through the processor vs sensor values)."""

import json

import numpy as np
import pytest

from hil import runner
from hil.evaluate import PAPER_TABLE2, PAPER_TABLE4, tuned_noise
from hil.simulate import simulate
from vdyn.cli import main
from vdyn.config import load_config


def test_processor_path_and_bank_path_agree():
    config = runner.estimator_config(load_config(None), "srukf", tuned_noise("srukf"))
    run = simulate("iso-c-15", 6.0, config, seed=9)
    via_frames = runner.score(run, runner.run_processor(run, config))
    via_bank = runner.score(run, runner.run_bank(run, config))
    for key in runner.QUANTITIES:
        assert via_frames[key] == pytest.approx(via_bank[key], abs=0.01), key
    assert via_frames["tire_force"] > 0.9  # and the estimates are real


def test_estimates_are_aligned_to_the_truth():
    """A one-cycle shift of the estimates must cost R^2: the alignment matters."""
    config = runner.estimator_config(load_config(None), "srukf", tuned_noise("srukf"))
    run = simulate("iso-b-20", 4.0, config, seed=8)
    est = runner.run_processor(run, config)
    shifted = runner.Estimates(*(np.roll(est[q], 3, axis=0) for q in runner.QUANTITIES))
    assert runner.score(run, shifted)["wheel_vel"] < runner.score(run, est)["wheel_vel"] - 0.02


def test_eval_json_shape_on_a_short_run(capsys, tmp_path):
    assert main(["eval", "--json", "--duration", "3", "--plots", str(tmp_path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"table2", "table4"}
    assert set(doc["table2"]) == set(PAPER_TABLE2)
    assert set(doc["table4"]) == set(PAPER_TABLE4)
    for row in doc["table2"].values():
        assert set(row) == {"body_vel", "wheel_vel", "tire_force", "tire_force_sweep"}
        assert all(np.isfinite(v) and v <= 1.0 for v in row.values())
    for row in doc["table4"].values():
        assert set(row) == {"body_vel", "wheel_vel", "tire_force"}
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "fig5_sweep_tire_force.png", "fig6_obstacle.png", "table2_road.png"]
