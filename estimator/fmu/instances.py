"""The FMU as the four corners' prediction models: one FMI instance per corner, and their end.

:func:`open_models` is the one way vdyn opens an FMU as its model (the bank with
``[estimator] model = "fmu"``, the FMU benchmark); the path it gets is used as it is (the
configuration resolved it, :func:`vdyn.config.load_config`). :func:`close_models` frees the
instances and deletes the FMU's extraction folder (:mod:`~vdyn.estimator.fmu.tempdirs`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from vdyn.estimator.fmu import tempdirs
from vdyn.estimator.fmu.loader import open_fmu
from vdyn.estimator.fmu.model import FmuModel
from vdyn.estimator.params import CORNERS, VehicleParams

from vdyn.errors import FmuError


def open_models(path: str | Path, corners: Sequence[VehicleParams]) -> list[FmuModel]:
    """One :class:`FmuModel` per corner (instance names FL FR RL RR) of the FMU at ``path``."""
    spec = open_fmu(path)
    models: list[FmuModel] = []
    try:
        if spec.once_per_process and len(corners) > 1:
            raise FmuError(f"{spec.path}: the FMU can be instantiated only once per process "
                           f"(canBeInstantiatedOnlyOncePerProcess); vdyn needs one instance per "
                           f"corner ({len(corners)})")
        names = CORNERS if len(corners) == len(CORNERS) else [f"corner{k}" for k in
                                                              range(len(corners))]
        for p, name in zip(corners, names, strict=True):
            models.append(FmuModel(spec, p, name))
    except BaseException:
        close_models(models)
        tempdirs.remove(spec.unzipdir)
        raise
    return models


def close_models(models: Sequence[FmuModel]) -> None:
    """Free the FMU instances of ``models`` and delete the folders their FMUs were extracted
    into (:mod:`~vdyn.estimator.fmu.tempdirs`); the models are unusable afterwards."""
    try:
        for m in models:
            m.close()
    finally:
        for unzipdir in {m.spec.unzipdir for m in models}:
            tempdirs.remove(unzipdir)


__all__ = ["close_models", "open_models"]
