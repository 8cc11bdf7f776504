"""``vdyn replay`` with ``[estimator] model = "fmu"`` sends the frames the native model sends."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

replay_mod = pytest.importorskip("vdyn.gateway.replay")  # the bus helper's; runs once it lands
simulate_mod = pytest.importorskip("vdyn.hil.simulate")

from vdyn.cli import main  # noqa: E402
from vdyn.config import load_config  # noqa: E402


def read(path: Path) -> list[tuple[float, int, bytes]]:
    return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["srukf", "srukf_xo"])
def test_replay_fmu_equals_native(fmu2: Path, tmp_path: Path, kind: str) -> None:
    run = simulate_mod.simulate("bump-both-8", duration=4.0, seed=3)
    log = tmp_path / "input.log"
    simulate_mod.write_log(run.frames, log)
    (tmp_path / "qc.fmu").write_bytes(fmu2.read_bytes())
    native_toml = tmp_path / "native.toml"
    native_toml.write_text(f'[estimator]\nkind = "{kind}"\n')
    fmu_toml = tmp_path / "fmu.toml"
    fmu_toml.write_text(f'[estimator]\nkind = "{kind}"\nmodel = "fmu"\nfmu = "qc.fmu"\n')

    out_native = tmp_path / "native.log"
    replay_mod.replay(log, out_native, load_config(native_toml), backend="numpy")
    out_fmu = tmp_path / "fmu.log"
    assert main(["replay", str(log), "-o", str(out_fmu), "--config", str(fmu_toml)]) == 0

    native, fmu = read(out_native), read(out_fmu)
    assert len(native) > 900 * 5  # ~4 s of 4 ms cycles, 5 frames each
    assert fmu == native


def test_replay_loads_the_configured_fmu(fmu2: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """The replay's processor evaluates the FMU (not the native model), and a bad FMU in the
    configuration stops the replay with the FMU's error (exit 2, one line)."""
    from vdyn.estimator.fmu.model import FmuModel
    from vdyn.gateway.processor import FrameProcessor

    (tmp_path / "qc.fmu").write_bytes(fmu2.read_bytes())
    good = tmp_path / "good.toml"
    good.write_text('[estimator]\nmodel = "fmu"\nfmu = "qc.fmu"\n')
    proc = FrameProcessor(load_config(good))
    assert all(isinstance(f.model, FmuModel) for f in proc.state.bank._filters)

    run = simulate_mod.simulate("bump-both-8", duration=0.5, seed=3)
    log = tmp_path / "input.log"
    simulate_mod.write_log(run.frames, log)
    (tmp_path / "bad.fmu").write_text("not an FMU")
    bad = tmp_path / "bad.toml"
    bad.write_text('[estimator]\nmodel = "fmu"\nfmu = "bad.fmu"\n')
    assert main(["replay", str(log), "-o", str(tmp_path / "out.log"), "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'bad.fmu'}: not an FMU (not a zip archive)" in err
