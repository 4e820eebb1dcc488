# Set-up is automatic: every target below bootstraps the virtual environment
# (.venv) and the engine (Debian's liggghts + Open MPI) on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
LGH := $(VENV)/bin/lgh
OUT ?= runs

.PHONY: test test-all demo bench engine venv clean golden

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

# LIGGGHTS-PUBLIC 3.8.0 and Open MPI from Debian's packages, when missing.
engine:
	@if command -v liggghts >/dev/null && command -v mpirun >/dev/null && [ -d /usr/share/doc/liggghts/examples ]; then \
	  echo "engine: $$(liggghts -h | head -n 1)"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  echo "engine: installing liggghts liggghts-doc openmpi-bin from Debian"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liggghts liggghts-doc openmpi-bin >/dev/null; \
	  liggghts -h | head -n 1; \
	else \
	  echo "engine: liggghts is missing and this is not root: run 'sudo apt-get install -y liggghts liggghts-doc openmpi-bin', then retry" >&2; \
	  exit 1; \
	fi

# Unit tests plus small real-engine tests (serial and mpirun -np 2).
test: venv engine
	$(PY) -m pytest -q

# Everything, including the slow validation tier.
test-all: venv engine
	$(PY) -m pytest -q -m ""

# The main job: a small hopper discharge on both engines, with its report.
demo: venv engine
	$(LGH) demo cases/hopper_small.toml --out $(OUT)/demo

bench: venv engine
	$(PY) benchmarks/run_all.py

# Regenerate the golden decks under tests/golden (explicit, never automatic).
golden: venv
	$(PY) tests/make_golden.py

clean:
	rm -rf $(OUT) .pytest_cache
