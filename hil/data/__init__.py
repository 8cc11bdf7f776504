"""Stored results of the simulated world: the tuned process noise per estimator kind
(``tuned_srukf.toml``, ``tuned_ekf.toml``, written by ``vdyn tune --store``)."""
