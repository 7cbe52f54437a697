# Every target works from a fresh clone: the ones that need the environment build it first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
# The exact versions CI tests, torch's pin among them; pyproject.toml has the ranges.
CONSTRAINTS := requirements/constraints.txt
EXTRAS := test,bench,dask,tensorboard,wandb
# A wheel index to take the pinned torch from first, e.g. PyTorch's CPU-only builds:
# make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu
TORCH_INDEX ?=

.PHONY: setup test test-fast test-slow test-slurm demo bench figure1 curated lock clean

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(if $(TORCH_INDEX),$(BIN)/pip install --quiet "$$(grep -m1 '^torch==' $(CONSTRAINTS))" --index-url $(TORCH_INDEX))
	$(BIN)/pip install --quiet -c $(CONSTRAINTS) -e ".[test]"
	touch $(STAMP)

setup: $(STAMP)  ## virtual environment with the package and test extras

test: $(STAMP)  ## the test suite CI runs: lint and format, then every test but the long learning checks
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -m "not slow" -q -n auto --maxprocesses 4

test-fast: $(STAMP)  ## the quick tests for the edit-run loop (under a minute; `heavy` and `slow` skipped)
	$(BIN)/python -m pytest -m "not slow and not heavy" -q -n auto --maxprocesses 4

test-slow: $(STAMP)  ## the long learning checks too
	$(BIN)/python -m pytest -q

test-slurm: $(STAMP)  ## a single-node Slurm here (root: installs slurm-wlm, munge) and a toy grid on it with a cancelled job
	$(BIN)/python -c "import dask_jobqueue" 2>/dev/null || $(BIN)/pip install --quiet -e ".[dask]"
	bash scripts/test_slurm.sh

demo: $(STAMP)  ## the demo grid on every core (under 3 minutes on 2 cores): results/demo/demo.png and the comparison
	$(BIN)/harness figure demo --yes
	$(BIN)/harness compare results/demo --out results/demo

figure1: $(STAMP)  ## the paper's Figure 1 (350 runs: a cluster job; see docs/cluster.md); options: ARGS="..."
	$(BIN)/harness figure figure1 $(ARGS)

curated: $(STAMP)  ## redraw every curated folder's tables and figures from its own runs (runs nothing)
	PATH=$(abspath $(BIN)):$$PATH bash scripts/redraw_curated.sh

bench: $(STAMP)  ## benchmark scripts (not tests): env steps/s
	$(BIN)/python benchmarks/bench_envs.py

lock:  ## $(CONSTRAINTS) anew: the newest releases pyproject's ranges admit (every extra), torch kept at its pin
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/pip install --quiet --upgrade pip
	.venv-lock/bin/pip install --quiet "$$(grep -m1 '^torch==' $(CONSTRAINTS))" -e ".[$(EXTRAS)]"
	{ sed -n '/^#/p' $(CONSTRAINTS); .venv-lock/bin/pip freeze --exclude-editable | sed -E 's/^(torch==[^+]*)[+].*/\1/'; } \
		> $(CONSTRAINTS).new
	mv $(CONSTRAINTS).new $(CONSTRAINTS)
	rm -rf .venv-lock

clean:  ## remove the virtual environment and build leftovers
	rm -rf $(VENV) .venv-lock *.egg-info .pytest_cache
