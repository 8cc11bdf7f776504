"""vdyn's own bus contract, ``vdyn.dbc`` (package data: found with ``importlib.resources``)."""
