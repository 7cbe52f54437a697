# Every target works from a fresh clone: the ones that need the environment build it first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup test test-fast test-slow test-slurm demo bench figure1 clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch is pinned in pyproject (2.13.0, the CPU build); an unpinned torch pulls CUDA.
	$(BIN)/pip install --quiet -e ".[test]"
	touch $(STAMP)

setup: $(STAMP)  ## virtual environment with the package and test extras

test: $(STAMP)  ## the test suite CI runs: lint, then every test but the long learning checks
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -m "not slow" -q

test-fast: $(STAMP)  ## the quick tests for the edit-run loop (under a minute; `heavy` and `slow` skipped)
	$(BIN)/python -m pytest -m "not slow and not heavy" -q

test-slow: $(STAMP)  ## the long learning checks too
	$(BIN)/python -m pytest -q

test-slurm: $(STAMP)  ## a single-node Slurm here (root: installs slurm-wlm, munge) and a toy grid on it with a cancelled job
	$(BIN)/python -c "import dask_jobqueue" 2>/dev/null || $(BIN)/pip install --quiet -e ".[dask]"
	bash scripts/test_slurm.sh

demo: $(STAMP)  ## the demo grid on both cores (about 6 minutes): results/demo/demo.png and the comparison
	$(BIN)/harness figure demo --workers 2 --eval-every 2k --eval-episodes 5 --yes
	$(BIN)/harness compare results/demo --out results/demo

figure1: $(STAMP)  ## the paper's Figure 1 (350 runs: a cluster job; see docs/cluster.md); options: ARGS="..."
	$(BIN)/harness figure figure1 $(ARGS)

bench: $(STAMP)  ## benchmark scripts (not tests): env steps/s
	$(BIN)/python benchmarks/bench_envs.py

clean:  ## remove the virtual environment and build leftovers
	rm -rf $(VENV) *.egg-info .pytest_cache
