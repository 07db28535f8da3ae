# The two fresh-machine commands of README.md; each sets itself up in .venv first.
#   make demo   run the simulated mission on the built-in defaults
#   make test   run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out

.PHONY: demo test lint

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

# mypy follows no import hook, so it reads the packages through a tree of links laid out as
# they install (gammawatch.companion -> companion/, ...), made anew each run.
TYPECHECK := build/typecheck
lint: $(VENV)/.installed-test
	$(PY) -m ruff check gammawatch companion ground_station sitl tests
	rm -rf $(TYPECHECK) && mkdir -p $(TYPECHECK)/gammawatch
	for f in gammawatch/*; do ln -s "$$PWD/$$f" $(TYPECHECK)/gammawatch/; done
	for p in companion ground_station sitl; do ln -s "$$PWD/$$p" $(TYPECHECK)/gammawatch/$$p; done
	cd $(TYPECHECK) && $(abspath $(PY)) -m mypy --config-file $(CURDIR)/pyproject.toml -p gammawatch

# Two workers, each taking whole files (a file's missions share module fixtures), the heaviest
# missions all on one of them (tests/conftest.py): the missions mostly wait on real time. The
# slowest 30 are listed: what a loaded machine stretches shows first there.
test: lint
	$(PY) -m pytest -n 2 --dist loadgroup --durations=30
