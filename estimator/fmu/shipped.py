"""What both ``modelDescription.xml`` renderings of the shipped quarter car share: the package
data (``src/``: C sources, templates, ``QuarterCar.mo``), the default state order, the SI units
of the variables, and the version written into the description.

Both :mod:`~vdyn.estimator.fmu.build` (FMI 2.0, the zip) and :mod:`~vdyn.estimator.fmu.build3`
(FMI 3.0) import from here, so neither imports the other's module back.
"""

from __future__ import annotations

from importlib import resources
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

# package data (src/*.c, *.h, *.xml, QuarterCar.mo), inside the wheel
SRC = Path(str(resources.files("vdyn.estimator.fmu") / "src"))
MODEL_SOURCES = ("quarter_car.h", "quarter_car.c")
WRAPPERS = {2: "fmi2_quarter_car.c", 3: "fmi3_quarter_car.c"}
DEFAULT_ORDER = (0, 1, 2, 3, 4)

# SI base-unit exponents of the units the variables use
UNITS_SI = {"m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2},
            "N": {"kg": 1, "m": 1, "s": -2}, "kg": {"kg": 1}, "N/m": {"kg": 1, "s": -2},
            "N.s/m": {"kg": 1, "s": -1}, "1/m": {"m": -1}, "1": {}}


def vdyn_version() -> str:
    """The installed vdyn's version (the FMU's ``version`` attribute)."""
    try:
        return version("vdyn")
    except PackageNotFoundError:  # a source tree on sys.path, not installed
        return "0+unknown"


def unit_xml(name: str, exponents: dict[str, int]) -> str:
    """One ``<Unit>`` of the UnitDefinitions, by its SI base-unit exponents."""
    base = " ".join(f'{k}="{v}"' for k, v in exponents.items())
    return f'    <Unit name="{name}"><BaseUnit {base}/></Unit>' if base else \
        f'    <Unit name="{name}"/>'


def units_xml() -> str:
    """The UnitDefinitions block of both descriptions."""
    return "\n".join(unit_xml(u, e) for u, e in UNITS_SI.items())


__all__ = ["DEFAULT_ORDER", "MODEL_SOURCES", "SRC", "UNITS_SI", "WRAPPERS", "unit_xml",
           "units_xml", "vdyn_version"]
