"""Every FMU that cannot serve as the model ends with a clear FmuError naming the file and what
is wrong. The broken FMUs are made from the good one."""

from __future__ import annotations

import re
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest
from vdyn.estimator.bank import EstimatorBank
from vdyn.estimator.fmu.loader import open_fmu
from vdyn.estimator.fmu.model import FmuModel
from vdyn.estimator.params import VehicleParams

from vdyn.cli import main
from vdyn.config import config_from_dict
from vdyn.errors import FmuError

FMI1_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="1.0" modelName="QuarterCar" modelIdentifier="QuarterCar"
  guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}" numberOfContinuousStates="1"
  numberOfEventIndicators="0">
  <ModelVariables>
    <ScalarVariable name="x_b" valueReference="0"><Real start="0"/></ScalarVariable>
  </ModelVariables>
</fmiModelDescription>
"""


def rewrite(src: Path, dst: Path, xml: Callable[[str], str] | None = None,
            keep: Callable[[str], bool] = lambda name: True) -> Path:
    """A copy of the FMU ``src`` with modelDescription.xml edited and some members dropped."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            if not keep(name):
                continue
            data = zin.read(name)
            if name == "modelDescription.xml" and xml is not None:
                data = xml(data.decode()).encode()
            zout.writestr(name, data)
    return dst


def rename_variable(old: str, new: str) -> Callable[[str], str]:
    return lambda s: s.replace(f'name="{old}"', f'name="{new}"', 1)


def expect(path: Path, *fragments: str) -> FmuError:
    with pytest.raises(FmuError) as info:
        open_fmu(path)
    msg = str(info.value)
    assert str(path) in msg
    for f in fragments:
        assert f in msg, msg
    return info.value


def test_missing_file(tmp_path: Path) -> None:
    expect(tmp_path / "nope.fmu", "no such FMU file")


def test_not_a_zip(tmp_path: Path) -> None:
    path = tmp_path / "model.fmu"
    path.write_text("this is not an FMU\n")
    expect(path, "not an FMU", "not a zip archive")


def test_zip_without_model_description(fmu2: Path, tmp_path: Path) -> None:
    path = rewrite(fmu2, tmp_path / "bare.fmu", keep=lambda n: n != "modelDescription.xml")
    expect(path, "not an FMU", "no modelDescription.xml")


def test_unreadable_model_description(fmu2: Path, tmp_path: Path) -> None:
    path = rewrite(fmu2, tmp_path / "broken.fmu", xml=lambda s: s[: len(s) // 2])
    expect(path, "not an FMU", "modelDescription.xml is unreadable")


def test_co_simulation_only(fmu2: Path, tmp_path: Path) -> None:
    def cs_only(s: str) -> str:
        return re.sub(r"<ModelExchange.*?</ModelExchange>",
                      '<CoSimulation modelIdentifier="vdyn_quarter_car"/>', s, flags=re.S)

    path = rewrite(fmu2, tmp_path / "cs.fmu", xml=cs_only)
    expect(path, "Co-Simulation-only FMU", "needs a Model Exchange FMU")


def test_fmi_1_0(tmp_path: Path) -> None:
    path = tmp_path / "fmi1.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", FMI1_DESCRIPTION)
        zf.writestr("binaries/linux64/QuarterCar.so", b"")
    expect(path, "FMI version 1.0 is not supported", "FMI 2.0 or 3.0")


@pytest.mark.parametrize("old,new,fragments", [
    ("xd_o", "xd_obstacle", ('missing variable "xd_o"', "input")),
    ("z_d", "deflection", ('missing variable "z_d"', "output")),
    ("road_beta", "beta", ('missing variable "road_beta"', "parameter")),
    ("x_g", "x_road", ('missing continuous state "x_g"',)),
    ("n_points", "n", ('missing variable "n_points"',)),
    ("damper_force[1]", "damper_force_1", ('"damper_force[1]"',)),
])
def test_missing_variable(fmu2: Path, tmp_path: Path, old: str, new: str,
                          fragments: tuple[str, ...]) -> None:
    path = rewrite(fmu2, tmp_path / f"no_{new}.fmu", xml=rename_variable(old, new))
    expect(path, *fragments, 'README "Bring your own FMU"')


def test_wrong_causality(fmu2: Path, tmp_path: Path) -> None:
    def v_as_parameter(s: str) -> str:
        return s.replace('name="v" valueReference="10" causality="input"',
                         'name="v" valueReference="10" causality="parameter" '
                         'variability="fixed" initial="exact"', 1).replace(
            'causality="parameter" variability="fixed" initial="exact" variability="continuous"',
            'causality="parameter" variability="fixed" initial="exact"')

    path = rewrite(fmu2, tmp_path / "v_param.fmu", xml=v_as_parameter)
    expect(path, 'variable "v" must have causality "input", not "parameter"')


def test_missing_binary(fmu2: Path, tmp_path: Path) -> None:
    path = rewrite(fmu2, tmp_path / "nobin.fmu", keep=lambda n: not n.startswith("binaries/"))
    expect(path, "no binary for this platform", "binaries/linux64/vdyn_quarter_car.so",
           "holds no binaries")


def test_binary_for_another_platform_only(fmu2: Path, tmp_path: Path) -> None:
    path = tmp_path / "win.fmu"
    with zipfile.ZipFile(fmu2) as zin, zipfile.ZipFile(path, "w") as zout:
        for name in zin.namelist():
            data = zin.read(name)
            if name.startswith("binaries/linux64/"):
                name = "binaries/win64/vdyn_quarter_car.dll"
            zout.writestr(name, data)
    expect(path, "no binary for this platform", "binaries for win64")


def test_too_many_damper_points(fmu2: Path) -> None:
    v = tuple(float(k) for k in range(40))
    p = VehicleParams()
    for key in ("damper_velocity", "damper_force"):  # past the config's own check (2..32)
        object.__setattr__(p, key, v)
    with pytest.raises(FmuError, match="40 points, the FMU at most 32"):
        FmuModel(open_fmu(fmu2), p)


def test_guid_mismatch_fails_at_instantiation(fmu2: Path, tmp_path: Path) -> None:
    path = rewrite(fmu2, tmp_path / "guid.fmu",
                   xml=lambda s: re.sub(r'guid="\{[^}]*\}"',
                                        'guid="{00000000-0000-4000-8000-000000000000}"', s))
    with pytest.raises(FmuError, match="cannot instantiate the FMU.*does not match the binary"):
        FmuModel(open_fmu(path), VehicleParams(), "FL")


def test_bad_parameter_rejected_by_the_fmu(fmu2: Path, tmp_path: Path) -> None:
    """The FMU's own check at initialisation (a model that refuses its parameters)."""
    spec = open_fmu(fmu2)
    p = VehicleParams(damper_velocity=(0.0, 1.0), damper_force=(0.0, 1.0))
    object.__setattr__(p, "damper_velocity", (1.0, 0.0))  # past the config's own check
    with pytest.raises(FmuError, match="cannot instantiate.*damper_velocity must be strictly"):
        FmuModel(spec, p, "FL")


def test_config_path_and_cli_report_one_line(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "model.fmu"
    bad.write_bytes(b"PK\x05\x06" + bytes(18))  # an empty zip
    config = config_from_dict({"estimator": {"model": "fmu", "fmu": str(bad)}})
    with pytest.raises(FmuError, match="no modelDescription.xml"):
        EstimatorBank(config.estimator, config.corners)
    assert main(["fmu", "check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("vdyn fmu: error: ") and str(bad) in err


def test_a_closed_model_refuses_calls(fmu2: Path) -> None:
    m = FmuModel(open_fmu(fmu2), VehicleParams(), "FL")
    m.close()
    m.close()  # idempotent
    with pytest.raises(FmuError, match="instance FL is closed"):
        m.derivatives([0.0] * 5, 10.0, 0.0)


def test_a_binary_that_does_not_load(fmu2: Path, tmp_path: Path) -> None:
    path = tmp_path / "garbage.fmu"
    with zipfile.ZipFile(fmu2) as zin, zipfile.ZipFile(path, "w") as zout:
        for name in zin.namelist():
            data = b"\x7fELF garbage" if name.endswith(".so") else zin.read(name)
            zout.writestr(name, data)
    with pytest.raises(FmuError, match="cannot instantiate the FMU .*Failed to load"):
        FmuModel(open_fmu(path), VehicleParams(), "FL")


def test_once_per_process_fmu_cannot_serve_four_corners(fmu2: Path, tmp_path: Path) -> None:
    from vdyn.estimator.fmu.instances import open_models

    path = rewrite(fmu2, tmp_path / "once.fmu", xml=lambda s: s.replace(
        "<ModelExchange\n", '<ModelExchange canBeInstantiatedOnlyOncePerProcess="true"\n', 1))
    assert open_fmu(path).once_per_process
    with pytest.raises(FmuError, match="only once per process"):
        open_models(path, [VehicleParams()] * 4)
