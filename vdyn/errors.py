"""The exception tree of vdyn.

::

    VdynError
     +-- ConfigError          a bad configuration file or key (exit code 2)
     +-- EstimatorError       estimator/: model, parameters, filters
     |    +-- FmuError        estimator/fmu: an FMU that cannot serve as the model
     +-- GatewayError         gateway/: bus, codec, service
     |    +-- DbcError        the DBC file does not fit the bus contract
     |    +-- EncodeError     a value the codec cannot put in a frame (not finite, missing)
     |    +-- LogFormatError  an input that is not a CAN log python-can reads
     |    |    +-- LogTruncatedError  a log cut before its end (frames read up to the cut)
     |    +-- BrokerError     ``vdyn broker`` cannot start (port taken, python-can-remote missing)
     +-- HilError             hil/: the simulated world
 +-- MissingExtraError    a command needs an optional extra that is not installed (exit code 2)

Messages name the file, key or signal they are about, in cantools' style:
``gateway.toml: key "estimator.kind" must be one of ...``. In the 4 ms hot path a bad
frame is a counted status, never an exception.
"""

from __future__ import annotations


class VdynError(Exception):
    """Root of every error vdyn raises on purpose."""


class ConfigError(VdynError, ValueError):
    """A configuration value or key is wrong; ``key`` is its dotted name (``vehicle.body_mass``)."""

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


class EstimatorError(VdynError):
    """Raised by estimator/."""


class FmuError(EstimatorError):
    """An FMU that cannot serve as the prediction model (wrong kind, version, variables...)."""


class GatewayError(VdynError):
    """Raised by gateway/."""


class DbcError(GatewayError):
    """The DBC file does not satisfy the bus contract (docs/design.md §2)."""


class EncodeError(GatewayError):
    """A value that cannot be encoded into a frame (not finite, or a signal missing)."""


class LogFormatError(GatewayError):
    """An input file that is not a CAN log python-can can read."""


class LogTruncatedError(LogFormatError):
    """A CAN log cut before its end; ``truncation`` (a ``vdyn.gateway.logfiles.Truncation``)
    says where. Raised after the whole frames were read."""

    def __init__(self, message: str, truncation: object = None) -> None:
        super().__init__(message)
        self.truncation = truncation


class BrokerError(GatewayError):
    """The broker cannot start (port taken, python-can-remote missing)."""


class HilError(VdynError):
    """Raised by hil/."""


class MissingExtraError(VdynError, ImportError):
    """A command needs an optional part of vdyn (an extra) that is not installed.

    Raised by :func:`vdyn.extras.require` with the one line a user needs:
    ``vdyn bench needs the "bench" extra: pip install "vdyn[bench]" (no module named 'filterpy')``.
    """
