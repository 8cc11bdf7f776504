"""FMI 3.0 Model Exchange set-up of :class:`~vdyn.estimator.fmu.model.FmuModel` (FMPy's
FMU3Model for
instantiation and initialisation, then the same raw per-call path as FMI 2)."""

from __future__ import annotations

import ctypes
from typing import Any

from fmpy.fmi3 import FMU3Model

_P = ctypes.c_void_p
_N = ctypes.c_size_t


def instantiate3(model: Any) -> FMU3Model:
    """Instantiate, set the parameters, initialise and bind the raw FMI 3 functions of
    ``model`` (an FmuModel); returns FMPy's FMU3Model."""
    from vdyn.estimator.fmu.model import _raw

    s = model.spec
    fmu = FMU3Model(guid=s.guid, unzipDirectory=str(s.unzipdir),
                    modelIdentifier=s.model_identifier, instanceName=model.name)
    log = model.log
    fmu.instantiate(logMessage=lambda env, status, category, message:
                    log(env, b"", status, category, message))
    try:
        model._set_parameters(fmu.setFloat64, fmu.setInt32)
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        while fmu.updateDiscreteStates()[0]:
            pass
        fmu.enterContinuousTimeMode()
    except Exception:
        fmu.freeInstance()
        raise
    model._c = fmu.component
    model._fmi3 = True
    model._set_x = _raw(fmu.dll, "fmi3SetContinuousStates", [_P, _P, _N])
    model._get_der = _raw(fmu.dll, "fmi3GetContinuousStateDerivatives", [_P, _P, _N])
    model._set_real = _raw(fmu.dll, "fmi3SetFloat64", [_P, _P, _N, _P, _N])
    model._get_real = _raw(fmu.dll, "fmi3GetFloat64", [_P, _P, _N, _P, _N])
    return fmu
