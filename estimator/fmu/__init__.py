"""An FMU as the observer's prediction model (paper section 4: "Modelica and FMI").

A quarter-car model exported by any FMI tool as an FMI 2.0 (or 3.0) **Model Exchange** FMU
replaces the native model of the SR-UKF: RK4, sigma points, health rules and the bank stay the
same; only the right-hand side and the outputs come from the FMU. Selected by
``[estimator] model = "fmu"`` and ``fmu = PATH`` (relative to the configuration file).

- :mod:`~vdyn.estimator.fmu.contract`: the variable names such an FMU must have;
- :mod:`~vdyn.estimator.fmu.loader`: :func:`open_fmu`, the checks at load (-> ``FmuError``);
- :mod:`~vdyn.estimator.fmu.instances`: :func:`open_models` (one instance per corner, the one
  way vdyn opens an FMU as its model) and :func:`close_models`;
- :mod:`~vdyn.estimator.fmu.model`: :class:`FmuModel`, the ``PredictionModel`` on FMPy's
  low-level API (:mod:`~vdyn.estimator.fmu.fmi`: its raw calls; ``model3``: the FMI 3 set-up);
- :mod:`~vdyn.estimator.fmu.tempdirs`: the extraction folders, removed on close and at exit;
- :mod:`~vdyn.estimator.fmu.build`: the shipped quarter car (``src/*.c``) built into an FMU
  (``vdyn fmu build -o PATH``; ``build3`` and ``shipped``: its FMI 3 description, its data);
- :mod:`~vdyn.estimator.fmu.benchmark`: ``vdyn bench --only fmu``.

The package itself imports nothing: FMPy loads only when an FMU is opened.

Example
-------
>>> from vdyn.estimator.fmu.instances import close_models, open_models
>>> models = open_models(config.estimator.fmu, config.corners)  # 4 FmuModel, FL FR RL RR
>>> bank = EstimatorBank(config.estimator, config.corners, backend="numpy", models=models)
>>> close_models(models)                           # the instances and the extracted folder

``EstimatorBank`` opens (and, in :meth:`~vdyn.estimator.bank.EstimatorBank.close`, closes) the
models itself when ``config.model == "fmu"``; ``config.fmu`` is then the path as
:func:`vdyn.config.load_config` resolved it, used as it is.
"""
