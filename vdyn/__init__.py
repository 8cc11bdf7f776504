"""vdyn: model-based vertical dynamics estimation per wheel, served over CAN and Zenoh.

The distribution holds four packages: ``vdyn`` (command line, configuration, errors),
``estimator`` (the numerics), ``gateway`` (bus and service) and ``hil`` (the simulated world).
"""

__version__ = "0.1.0"
