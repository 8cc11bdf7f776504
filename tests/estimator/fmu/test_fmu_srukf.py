"""The FMU-backed SR-UKF and bank give the native model's estimates (<= 1e-9 over
>= 1000 steps of a simulated road)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from vdyn.estimator import quarter_car as qc
from vdyn.estimator.bank import EstimatorBank
from vdyn.estimator.fmu.instances import close_models, open_models
from vdyn.estimator.model import NativeModel
from vdyn.estimator.params import EstimatorConfig, VehicleParams
from vdyn.estimator.srukf import SRUKF

from vdyn.config import config_from_dict, load_config

N_STEPS = 1500
TOL = 1e-9


@pytest.mark.parametrize("xo", [False, True], ids=["srukf", "srukf_xo"])
def test_fmu_srukf_equals_native_over_a_road(fmu2: Path, xo: bool, corner_road) -> None:
    p = VehicleParams()
    cfg = EstimatorConfig(kind="srukf_xo" if xo else "srukf")
    truth, ys, obstacle = corner_road(p, N_STEPS, seed=7)
    (fmu_model,) = open_models(fmu2, [p])
    try:
        native, fmu = SRUKF(NativeModel(p), cfg), SRUKF(fmu_model, cfg)
        valid = np.ones(3, dtype=bool)
        dx = ds = 0.0
        est = []
        for k in range(N_STEPS):
            u = obstacle[k] if xo else 0.0
            native.step(ys[k], valid, 15.0, u)
            fmu.step(ys[k], valid, 15.0, u)
            dx = max(dx, float(np.max(np.abs(native.x - fmu.x))))
            ds = max(ds, float(np.max(np.abs(native.S_x - fmu.S_x))))
            assert native.ok and fmu.ok
            est.append(fmu.x.copy())
        assert dx <= TOL and ds <= TOL
        # and the filter works: the body and wheel velocities track the truth
        est = np.array(est)[200:]
        for i in (qc.XD_B, qc.XD_W):
            r = np.corrcoef(est[:, i], truth[200:, i])[0, 1]
            assert r > 0.8, (i, r)
    finally:
        fmu_model.close()


def test_bank_with_fmu_models_equals_native_bank(fmu2: Path, tmp_path: Path, corner_road) -> None:
    """The configuration path: [estimator] model = "fmu", fmu = PATH (relative to the file)."""
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "qc.fmu").write_bytes(fmu2.read_bytes())
    doc = {"estimator": {"kind": "srukf_xo", "model": "fmu", "fmu": "models/qc.fmu"},
           "vehicle": {"FR": {"body_mass": 210.0}, "RL": {"spring_stiffness": 24000.0}}}
    conf = tmp_path / "vdyn.toml"
    conf.write_text('[estimator]\nkind = "srukf_xo"\nmodel = "fmu"\nfmu = "models/qc.fmu"\n'
                    '[vehicle.FR]\nbody_mass = 210.0\n[vehicle.RL]\nspring_stiffness = 24000.0\n')
    config = load_config(conf)
    models = open_models(config.estimator.fmu, config.corners)
    assert len(models) == 4
    native_cfg = config_from_dict({**doc, "estimator": {"kind": "srukf_xo"}})
    fmu_bank = EstimatorBank(config.estimator, config.corners, backend="numpy", models=models)
    native_bank = EstimatorBank(native_cfg.estimator, native_cfg.corners, backend="numpy")
    runs = [corner_road(p, 1000, seed=11 + c) for c, p in enumerate(config.corners)]
    ys = np.stack([r[1] for r in runs], axis=1)
    obstacle = np.stack([r[2] for r in runs], axis=1)
    valid = np.ones((4, 3), dtype=bool)
    valid_drop = valid.copy()
    valid_drop[2, 1] = False  # a missing sensor now and then
    worst = 0.0
    try:
        for k in range(1000):
            v = valid_drop if k % 97 == 0 else valid
            a = fmu_bank.step(ys[k], v, 15.0, obstacle[k])
            b = native_bank.step(ys[k], v, 15.0, obstacle[k])
            for name in ("x", "std", "tire_force", "nis"):
                worst = max(worst, float(np.max(np.abs(getattr(a, name) - getattr(b, name)))))
            np.testing.assert_array_equal(a.reset, b.reset)
        assert worst <= TOL
    finally:
        close_models(models)


def test_config_file_selects_the_fmu_in_the_bank(fmu2: Path, tmp_path: Path) -> None:
    """load_config resolves ``fmu`` against the file's folder; the bank loads the four FMU
    instances itself when given no models (the hook the frame processor relies on)."""
    from vdyn.estimator.fmu.model import FmuModel

    from vdyn.config import load_config

    (tmp_path / "qc.fmu").write_bytes(fmu2.read_bytes())
    conf = tmp_path / "vdyn.toml"
    conf.write_text('[estimator]\nmodel = "fmu"\nfmu = "qc.fmu"\n')
    config = load_config(conf)
    assert Path(config.estimator.fmu) == tmp_path / "qc.fmu"
    bank = EstimatorBank(config.estimator, config.corners, backend="numba")
    assert bank.backend == "numpy"
    assert all(isinstance(f.model, FmuModel) for f in bank._filters)
    out = bank.step(np.zeros((4, 3)), np.ones((4, 3), dtype=bool), 10.0, np.zeros(4))
    assert np.all(np.isfinite(out.x))
