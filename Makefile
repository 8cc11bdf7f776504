# vdyn: the two commands of the README.
#   make demo   broker + gateway + simulated vehicle on this machine
#   make test   virtualenv, install with test extras, pytest
# and what CI adds:
#   make hil          the live multi-process tests (broker, gateway, rig) apart
#   make lint         ruff over the tree (rules in pyproject.toml)
#   make wheel-smoke  the built wheel in a fresh venv, run from outside the checkout
#   make fuzz         the fuzz run: 10^6 frames, one per call, the figures as JSON
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: test hil demo venv clean bench eval lint wheel-smoke fuzz soak

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# the deterministic suite; the live multi-process tests (marker hil) run apart, in make hil
test: $(STAMP)
	$(PY) -m pytest -m "not hil" $(PYTEST_ARGS)

hil: $(STAMP)
	$(PY) -m pytest -m hil $(PYTEST_ARGS)

demo: $(STAMP)
	$(VENV)/bin/vdyn demo

bench: $(STAMP)
	$(VENV)/bin/vdyn bench --json

eval: $(STAMP)
	$(VENV)/bin/vdyn eval

lint: $(STAMP)
	$(VENV)/bin/ruff check .

wheel-smoke: $(STAMP)
	$(PY) .ci/wheel_smoke.py

# the fuzz run: 10^6 frames of garbage and a genuine drive, one frame per call (vdyn.hil.fuzz)
fuzz: $(STAMP)
	$(PY) -m vdyn.hil.fuzz --frames 1000000 --json

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

# the live lab for an hour: one gateway, the rig in 5-minute segments; RSS, missed cycles, latency
soak: $(STAMP)
	$(PY) -m vdyn.hil.soak --duration 3600 --segment 300 --json
