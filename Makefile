# Two commands set everything up on a fresh machine (Python >= 3.11 with venv):
#   make demo   creates .venv, installs toolpuppet, runs the embedded demo (no hardware)
#   make test   creates .venv, installs toolpuppet with its test extras, runs the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test]"
	# the Khronos glTF validator for tests/test_export_gltf.py (skipped there when npm is absent)
	-command -v npm >/dev/null 2>&1 && npm install --silent --no-audit --no-fund --prefix $(VENV)/node gltf-validator@2.0.0-dev.3.10
	touch $(VENV)/.installed $@

demo: $(VENV)/.installed
	$(BIN)/toolpuppet demo

test: $(VENV)/.installed-test
	$(BIN)/python tests/run_by_file.py

bench: $(VENV)/.installed-test
	$(BIN)/python -m pip install --quiet -e ".[bench]"
	$(BIN)/python bench/bench.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
