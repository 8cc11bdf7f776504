"""The status values vdyn sends (docs/design.md §2, dbc/vdyn.dbc): one definition for the frame
processor, Zenoh monitoring (docs/design.md §6), the dashboard and the lab's scoring."""

from __future__ import annotations

from enum import IntEnum


class CornerStatus(IntEnum):
    """``Status`` of VDYN_FL..RR (the DBC's value table), also the ``status`` of the Zenoh keys.

    OK: all measurements used; DEGRADED: some measurement missing or rejected, the filter runs on
    the rest; INVALID: not enough to estimate, or the filter was reset and has not re-converged.
    The service health (``<prefix>/status``) uses the same names.
    """

    OK = 0
    DEGRADED = 1
    INVALID = 2


class Mode(IntEnum):
    """``Mode`` of VDYN_STATUS."""

    STARTUP = 0  # a filter is converging (start, or after a reset)
    NORMAL = 1
    DEGRADED = 2  # some corner not OK
    LIMP = 3  # no body IMU: the cycle is paced by time and the wheel frames


__all__ = ["CornerStatus", "Mode"]
