# Two commands set everything up on a fresh machine (Python >= 3.11 with venv):
#   make demo   creates .venv, installs toolpuppet, runs the embedded demo (no hardware)
#   make test   creates .venv, installs toolpuppet with its test extras, runs the test suite
# The live loop's hot path is pure Python, so the interpreter's build matters: a distribution's
# CPython (Debian's /usr/bin/python3, built with PGO and LTO) runs it ~1.5x faster than a plain
# source build such as pyenv's default. It is used when it is >= 3.11 and can make a venv, else
# python3 from PATH; PYTHON=/path/to/python3 overrides.
SYSTEM_PYTHON := /usr/bin/python3
PYTHON ?= $(shell $(SYSTEM_PYTHON) -c 'import sys, ensurepip, venv; sys.exit(sys.version_info < (3, 11))' \
	2>/dev/null && echo $(SYSTEM_PYTHON) || echo python3)
VENV ?= .venv
BIN := $(VENV)/bin
# setuptools ends every editable install of this layout (package-dir mappings, installed through its
# meta-path finder, the one strategy that makes `toolpuppet.*` importable and nothing else) with an
# "Editable installation" notice, and pip prints a build backend's warnings even with --quiet. No
# pyproject setting or setuptools version drops it, so pip runs with a filter for that notice's text
# alone; every other warning still shows.
PIP := PYTHONWARNINGS="$${PYTHONWARNINGS:+$$PYTHONWARNINGS,}ignore:Editable installation." $(BIN)/python -m pip

.PHONY: demo test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(PIP) install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(PIP) install --quiet -e ".[test]"
	# the Khronos glTF validator for tests/test_export_*.py, and three.js, three-vrm(-animation) and
	# puppeteer-core (which downloads no browser; it drives Debian's chromium) for
	# tests/test_browser_vrm.py; those tests skip when npm or chromium is absent
	-command -v npm >/dev/null 2>&1 && npm install --silent --no-audit --no-fund --prefix $(VENV)/node \
		gltf-validator@2.0.0-dev.3.10 three@0.180.0 @pixiv/three-vrm@3.5.5 @pixiv/three-vrm-animation@3.5.5 \
		puppeteer-core@24.43.1
	touch $(VENV)/.installed $@

demo: $(VENV)/.installed
	$(BIN)/toolpuppet demo

test: $(VENV)/.installed-test
	$(BIN)/python tests/run_by_file.py

bench: $(VENV)/.installed-test
	$(PIP) install --quiet -e ".[bench]"
	$(BIN)/python bench/bench.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
