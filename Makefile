# vdyn: the two commands of the README.
#   make demo   broker + gateway + simulated vehicle on this machine
#   make test   virtualenv, install with test extras, pytest
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: test demo venv clean bench eval lint

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

demo: $(STAMP)
	$(VENV)/bin/vdyn demo

bench: $(STAMP)
	$(VENV)/bin/vdyn bench --json

eval: $(STAMP)
	$(VENV)/bin/vdyn eval

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
