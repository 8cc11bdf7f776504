"""Where vdyn finds an FMU (the path in the configuration, resolved once against the file's
folder) and what it leaves behind: the folder each opened FMU is extracted into is gone after
``close``, after a normal exit and after the gateway's SIGTERM stop (which ends in os._exit)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
from live_conftest import VDYN, child_env, wait_for
from vdyn.estimator.bank import EstimatorBank
from vdyn.estimator.fmu import tempdirs
from vdyn.estimator.fmu.instances import close_models, open_models
from vdyn.estimator.fmu.loader import open_fmu
from vdyn.estimator.fmu.model import FmuModel
from vdyn.estimator.params import VehicleParams

from vdyn.config import load_config
from vdyn.errors import FmuError


def _extracted(folder: Path) -> list[Path]:
    return sorted(folder.glob(f"{tempdirs.PREFIX}*"))


@pytest.fixture()
def tmpdir_here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private temporary directory for this process's FMU extractions."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def _config_in_subfolder(root: Path, fmu_line: str) -> Path:
    (root / "cfg").mkdir()
    (root / "cfg" / "gw.toml").write_text(f'[estimator]\nmodel = "fmu"\n{fmu_line}\n')
    return Path("cfg/gw.toml")


def test_relative_fmu_is_found_next_to_a_config_in_a_subfolder(
        fmu2: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    conf = _config_in_subfolder(tmp_path, 'fmu = "q.fmu"')
    (tmp_path / "cfg" / "q.fmu").write_bytes(fmu2.read_bytes())
    config = load_config(conf)
    assert Path(config.estimator.fmu) == Path("cfg/q.fmu")
    bank = EstimatorBank(config.estimator, config.corners)
    try:
        assert all(isinstance(f.model, FmuModel) for f in bank._filters)
        assert {f.model.spec.path for f in bank._filters} == {Path("cfg/q.fmu")}
        out = bank.step(np.zeros((4, 3)), np.ones((4, 3), dtype=bool), 10.0, np.zeros(4))
        assert np.all(np.isfinite(out.x))
    finally:
        bank.close()


def test_missing_fmu_names_the_resolved_path_once(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    config = load_config(_config_in_subfolder(tmp_path, 'fmu = "missing.fmu"'))
    with pytest.raises(FmuError) as info:
        EstimatorBank(config.estimator, config.corners)
    message = str(info.value)
    assert message == f"{Path('cfg/missing.fmu')}: no such FMU file"
    assert message.count("missing.fmu") == 1


def test_absolute_and_home_paths_are_kept(tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    conf = tmp_path / "gw.toml"
    conf.write_text('[estimator]\nmodel = "fmu"\nfmu = "/opt/vdyn/q.fmu"\n')
    assert load_config(conf).estimator.fmu == "/opt/vdyn/q.fmu"
    conf.write_text('[estimator]\nmodel = "fmu"\nfmu = "~/q.fmu"\n')
    assert load_config(conf).estimator.fmu == str(tmp_path / "home" / "q.fmu")


def test_close_removes_the_extracted_folder(fmu2: Path, fmu3: Path, tmpdir_here: Path) -> None:
    models = open_models(fmu2, [VehicleParams()] * 4)
    other = open_models(fmu3, [VehicleParams()])
    assert len(_extracted(tmpdir_here)) == 2
    assert models[0].spec.unzipdir.parent == tmpdir_here
    close_models(models)
    assert _extracted(tmpdir_here) == [other[0].spec.unzipdir]
    close_models(other)
    assert _extracted(tmpdir_here) == []


def test_bank_close_removes_what_the_bank_opened(fmu2: Path, tmp_path: Path,
                                                 tmpdir_here: Path) -> None:
    conf = tmp_path / "gw.toml"
    conf.write_text(f'[estimator]\nmodel = "fmu"\nfmu = "{fmu2}"\n')
    config = load_config(conf)
    bank = EstimatorBank(config.estimator, config.corners)
    assert len(_extracted(tmpdir_here)) == 1
    bank.close()
    bank.close()
    assert _extracted(tmpdir_here) == []
    given = open_models(fmu2, config.corners)  # models passed in stay the caller's
    EstimatorBank(config.estimator, config.corners, models=given).close()
    assert len(_extracted(tmpdir_here)) == 1
    close_models(given)


def test_an_fmu_refused_after_extraction_leaves_nothing(fmu2: Path, tmp_path: Path,
                                                        tmpdir_here: Path) -> None:
    import zipfile

    bare = tmp_path / "nobin.fmu"
    with zipfile.ZipFile(fmu2) as src, zipfile.ZipFile(bare, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    with pytest.raises(FmuError, match="no binary for this platform"):
        open_fmu(bare)
    assert _extracted(tmpdir_here) == []


def test_a_process_that_exits_without_closing_leaves_nothing(fmu2: Path, tmp_path: Path) -> None:
    folder = tmp_path / "tmp"
    folder.mkdir()
    code = ("import sys; from vdyn.estimator.fmu.instances import open_models; "
            "from vdyn.estimator.params import VehicleParams; "
            "ms = open_models(sys.argv[1], [VehicleParams()] * 4); "
            "print(ms[0].spec.unzipdir)")
    env = {**child_env(), "TMPDIR": str(folder)}
    out = subprocess.run([sys.executable, "-c", code, str(fmu2)], capture_output=True,
                         text=True, env=env, check=True).stdout.strip()
    assert Path(out).parent == folder          # it was extracted there ...
    assert _extracted(folder) == []            # ... and removed at exit


def test_gateway_stopped_by_sigterm_leaves_no_extracted_fmu(fmu2: Path, tmp_path: Path,
                                                            procs) -> None:
    folder = tmp_path / "tmp"
    folder.mkdir()
    conf = tmp_path / "gw.toml"
    conf.write_text('[can]\ninterface = "virtual"\nchannel = "fmu-tempdirs"\n'
                    '[zenoh]\nenabled = false\n'
                    f'[estimator]\nmodel = "fmu"\nfmu = "{fmu2}"\n')
    proc = procs.start([VDYN, "gateway", "--config", str(conf)],
                       env={**child_env(), "TMPDIR": str(folder)})
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr))
    reader.start()
    assert wait_for(lambda: any("ready" in ln for ln in lines), 300.0), lines
    assert len(_extracted(folder)) == 1        # the FMU of the running service
    assert procs.stop(proc, timeout=30.0) == 0  # SIGTERM to its PID; the clean stop path
    reader.join(10)
    assert any("stopped:" in ln for ln in lines), lines
    assert _extracted(folder) == []


def test_fmu_check_leaves_nothing(fmu2: Path, tmpdir_here: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    from vdyn.cli import main

    assert main(["fmu", "check", str(fmu2)]) == 0
    assert "fits the vdyn contract" in capsys.readouterr().out
    assert _extracted(tmpdir_here) == []
