"""hil: the simulated world -- vehicle plant, roads, sensors, the rig on a live bus, the paper's
evaluation (R^2, Tables 2 and 4) and tuning. Nothing imports hil/."""
