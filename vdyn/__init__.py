"""vdyn: model-based vertical dynamics estimation per wheel, served over CAN and Zenoh.

One import root with four layers, each importing only those below it (``tests/test_layers.py``)::

    vdyn.cli, vdyn.hil          the command and the simulated world
    vdyn.gateway                bus, codec, frame processor, service
    vdyn.config                 the configuration file
    vdyn.estimator              the numerics (model, filters, bank, FMU)
    vdyn.errors                 the exception tree

``vdyn.dbc`` holds the bus contract (``vdyn.dbc``) as package data.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vdyn")
except PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"
