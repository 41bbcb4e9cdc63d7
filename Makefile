# The few commands a newcomer needs. Everything runs in .venv, made on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup demo test lint bench clean

$(BIN)/safeplan: pyproject.toml
	$(PY) -m venv $(VENV)
	# torch first, pinned: the CPU build on this machine's disk (a bare `torch` pulls CUDA)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[test]"
	touch $@

setup: $(BIN)/safeplan ## make the venv and install safeplan with its test tools

demo: setup ## the main job on its embedded default: the paper's experiments, reduced grid
	$(BIN)/safeplan reproduce --quick --out results/quick

test: setup ## lint, then every test, the slow ones included (what CI runs)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	# two processes, one per core; a file's tests stay together (module fixtures once)
	$(BIN)/python -m pytest -n 2 --dist loadfile

bench: setup ## speed benchmarks; results go to benchmarks/results/
	$(BIN)/pip install --quiet -e ".[bench]"
	$(BIN)/python benchmarks/sim_throughput.py
	$(BIN)/python benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
