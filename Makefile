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

demo: $(VENV)/.installed-plot
	mkdir -p $(OUT)
	$(PY) -m sitl paper --scenario fig5 --controller all --json $(OUT)/fig5.json --plot $(OUT)/fig5.png

test: $(VENV)/.installed-test
	$(PY) -m pytest
