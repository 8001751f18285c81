# Two commands for a fresh machine with only python3 and make:
#   make demo   set up .venv and run the main job (the paper's experiment)
#   make test   set up .venv and run the whole test suite
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test

demo: $(STAMP)
	$(PY) -m benchmarks.compare_two_stage --json out/compare_two_stage.json --plots out/plots --html out/compare_two_stage.html

test: $(STAMP)
	$(PY) -m pytest

$(PY):
	$(PYTHON) -m venv $(VENV)

# Reinstall when the dependency list changes.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --disable-pip-version-check -q -e ".[dev]"
	touch $(STAMP)
