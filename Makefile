# The two fresh-machine commands of README.md; each sets itself up in .venv first.
#   make demo   run the simulated mission on the built-in defaults
#   make test   run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out

.PHONY: demo test

# One stamp per set of extras, redone when pyproject.toml changes.
$(VENV)/.installed-%: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[$*]"
	touch $@

# Three drones, a ground station and the built-in vehicles as separate processes for four
# minutes: every drone flies, lands on its pad, charges and takes off again.
demo: $(VENV)/.installed-plot
	mkdir -p $(OUT)
	$(PY) -m gammawatch.sitl demo --duration 240 --json $(OUT)/demo.json

test: $(VENV)/.installed-test
	$(PY) -m pytest
