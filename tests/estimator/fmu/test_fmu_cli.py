"""``vdyn fmu build`` / ``vdyn fmu check`` and the ``fmu`` section of ``vdyn bench``."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from fmpy.validation import validate_fmu
from vdyn.estimator.fmu.build import build_fmu
from vdyn.estimator.fmu.loader import open_fmu

from vdyn.cli import main
from vdyn.errors import FmuError


@pytest.mark.parametrize("version", [2, 3])
def test_vdyn_fmu_build_and_check(tmp_path: Path, version: int,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / f"qc{version}.fmu"
    assert main(["fmu", "build", "-o", str(out), "--fmi-version", str(version)]) == 0
    assert validate_fmu(str(out)) == []
    assert open_fmu(out).fmi_version == version
    assert main(["fmu", "check", str(out)]) == 0
    assert "fits the vdyn contract" in capsys.readouterr().out


def test_build_is_reproducible(tmp_path: Path, fmu2: Path) -> None:
    again = build_fmu(tmp_path / "again.fmu")
    assert open_fmu(again).guid == open_fmu(fmu2).guid
    other = build_fmu(tmp_path / "other.fmu", state_order=(1, 0, 2, 3, 4))
    assert open_fmu(other).guid != open_fmu(fmu2).guid


def test_build_refuses_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(FmuError, match="FMI version must be 2 or 3"):
        build_fmu(tmp_path / "x.fmu", fmi_version=1)
    with pytest.raises(FmuError, match="not a permutation"):
        build_fmu(tmp_path / "x.fmu", state_order=(0, 0, 1, 2, 3))


@pytest.mark.slow
def test_bench_section(capsys: pytest.CaptureFixture[str]) -> None:
    from vdyn.estimator.fmu.benchmark import run

    out = run(argparse.Namespace(quick=True))
    fmu = out["fmu_srukf"]
    assert fmu["cycles"] == 300
    assert 0 < fmu["cycle_us_median"] <= fmu["cycle_us_p99"]
    assert fmu["ratio_to_native_numpy"] > 0
    assert out["fmu_baseline_numpy_srukf"]["cycle_us_median"] > 0


def test_build_into_an_unwritable_place(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(FmuError, match="cannot write the FMU"):
        build_fmu(blocker / "qc.fmu")
