"""An FMU as the observer's prediction model (paper section 4: "Modelica and FMI").

A quarter-car model exported by any FMI tool as an FMI 2.0 (or 3.0) **Model Exchange** FMU
replaces the native model of the SR-UKF: RK4, sigma points, health rules and the bank stay the
same; only the right-hand side and the outputs come from the FMU. Selected by
``[estimator] model = "fmu"`` and ``fmu = PATH`` (relative to the configuration file).

- :mod:`~vdyn.estimator.fmu.contract`: the variable names such an FMU must have;
- :mod:`~vdyn.estimator.fmu.loader`: :func:`open_fmu`, the checks at load (-> ``FmuError``);
- :mod:`~vdyn.estimator.fmu.model`: :class:`FmuModel`, the ``PredictionModel`` on FMPy's
  low-level API;
- :mod:`~vdyn.estimator.fmu.build`: the shipped quarter car (``src/*.c``) built into an FMU
  (``vdyn fmu build -o PATH``);
- :mod:`~vdyn.estimator.fmu.benchmark`: ``vdyn bench --only fmu``.

Example
-------
>>> models = load_models(config)                  # 4 FmuModel, FL FR RL RR
>>> bank = EstimatorBank(config.estimator, config.corners, backend="numpy", models=models)
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vdyn.estimator.params import CORNERS, VehicleParams


def resolve_path(fmu: str, source: str | None = None) -> Path:
    """The FMU path of the configuration: a relative path is taken relative to the directory of
    the configuration file ``source`` (when it is a file), else to the working directory."""
    path = Path(fmu).expanduser()
    if not path.is_absolute() and source and Path(source).is_file():
        path = Path(source).parent / path
    return path


def open_models(path: str | Path, corners: Sequence[VehicleParams]) -> list[Any]:
    """One :class:`FmuModel` per corner (instance names FL FR RL RR) of the FMU at ``path``."""
    from vdyn.estimator.fmu.loader import open_fmu
    from vdyn.estimator.fmu.model import FmuModel

    spec = open_fmu(path)
    if spec.once_per_process and len(corners) > 1:
        from vdyn.errors import FmuError

        raise FmuError(f"{spec.path}: the FMU can be instantiated only once per process "
                       f"(canBeInstantiatedOnlyOncePerProcess); vdyn needs one instance per "
                       f"corner ({len(corners)})")
    names = CORNERS if len(corners) == len(CORNERS) else [f"corner{k}" for k in
                                                          range(len(corners))]
    return [FmuModel(spec, p, name) for p, name in zip(corners, names, strict=True)]


def load_models(config: Any) -> list[Any] | None:
    """The four FMU-backed models when ``config.estimator.model == "fmu"``, else None (the bank
    then uses its native model). ``config`` is a :class:`vdyn.config.Config`."""
    est = config.estimator
    if est.model != "fmu":
        return None
    return open_models(resolve_path(est.fmu, getattr(config, "source", None)), config.corners)


__all__ = ["load_models", "open_models", "resolve_path"]
