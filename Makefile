# Set-up is automatic: every target below bootstraps the virtual environment
# (.venv) and the engine (Debian's liggghts + Open MPI) on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
LGH := $(VENV)/bin/lgh
OUT ?= runs

.PHONY: test test-all demo bench engine test-tools venv clean golden warm-kernels kernel-variants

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

# What only the tests need: Slurm (slurm-wlm) and munge for the slurm tests'
# one-node cluster on localhost, and Chromium to screenshot report.html
# headless (without them, and not root, those tests skip and say why).
test-tools:
	@# Slurm and munge for the slurm-marked tests (a one-node cluster on localhost);
	@# without root a missing Slurm is no error: those tests skip and say why.
	@if command -v sbatch >/dev/null && command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v munged >/dev/null; then \
	  echo "engine: $$(slurmd -V) (Slurm, for the slurm tests)"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  echo "engine: installing slurm-wlm munge from Debian"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null; \
	  slurmd -V; \
	else \
	  echo "engine: Slurm is missing and this is not root: the slurm tests will be skipped ('sudo apt-get install -y slurm-wlm munge' runs them)"; \
	fi
	@if command -v chromium >/dev/null; then \
	  echo "engine: $$(chromium --version 2>/dev/null)"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  echo "engine: installing chromium from Debian (headless screenshots of report.html)"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	    || echo "engine: could not install chromium; the report screenshot test will be skipped" >&2; \
	else \
	  echo "engine: chromium is missing and this is not root: the report screenshot test will be skipped ('sudo apt-get install -y chromium' to run it)" >&2; \
	fi

# Unit tests plus small real-engine tests (serial, mpirun -np 2, a one-node Slurm),
# after compiling the reference solver's kernels they need, one process a core at once.
test: venv engine test-tools warm-kernels
	$(PY) -m pytest -q

# Everything, including the slow validation tier.
test-all: venv engine test-tools warm-kernels
	$(PY) -m pytest -q -m ""

# The test suite's kernel variants (tests/kernel_variants.json) into numba's cache,
# one process a core (at most 8); a fresh clone otherwise compiles them one by one.
warm-kernels: venv
	$(PY) tests/warm_kernels.py

# List the suite's kernel variants anew (after a change to the tests or the solver's
# features): the whole suite, each warm-up recording its feature set.
kernel-variants: venv engine test-tools
	rm -f $(abspath $(OUT))/kernel-variants.log && mkdir -p $(OUT)
	REFERENCE_SOLVER_VARIANT_LOG=$(abspath $(OUT))/kernel-variants.log $(PY) -m pytest -q
	$(PY) tests/warm_kernels.py --record $(OUT)/kernel-variants.log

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
