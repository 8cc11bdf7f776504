"""FMI 3.0 Model Exchange set-up of an :class:`~vdyn.estimator.fmu.model.FmuModel`: FMPy's
FMU3Model instantiates and initialises the instance, then the same raw per-call path as FMI 2
(:class:`~vdyn.estimator.fmu.fmi.RawCalls`) takes over."""

from __future__ import annotations

from fmpy.fmi3 import FMU3Model
from vdyn.estimator.fmu.fmi import FmuLog, N, P, RawCalls, raw_function, set_parameters
from vdyn.estimator.fmu.loader import FmuSpec
from vdyn.estimator.params import VehicleParams


def instantiate3(spec: FmuSpec, params: VehicleParams, name: str,
                 log: FmuLog) -> tuple[FMU3Model, RawCalls]:
    """Instantiate ``spec`` as instance ``name``, set ``params``, initialise, enter continuous
    time mode; returns FMPy's FMU3Model and the instance's raw calls."""
    fmu = FMU3Model(guid=spec.guid, unzipDirectory=str(spec.unzipdir),
                    modelIdentifier=spec.model_identifier, instanceName=name)
    fmu.instantiate(logMessage=lambda env, status, category, message:
                    log(env, b"", status, category, message))
    try:
        set_parameters(spec, params, fmu.setFloat64, fmu.setInt32)
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        while fmu.updateDiscreteStates()[0]:
            pass
        fmu.enterContinuousTimeMode()
        calls = RawCalls(
            component=fmu.component, fmi3=True,
            set_states=raw_function(fmu.dll, "fmi3SetContinuousStates", [P, P, N]),
            get_derivatives=raw_function(fmu.dll, "fmi3GetContinuousStateDerivatives", [P, P, N]),
            set_real=raw_function(fmu.dll, "fmi3SetFloat64", [P, P, N, P, N]),
            get_real=raw_function(fmu.dll, "fmi3GetFloat64", [P, P, N, P, N]))
    except Exception:
        fmu.freeInstance()
        raise
    return fmu, calls


__all__ = ["instantiate3"]
