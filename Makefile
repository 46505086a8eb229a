# Two commands do everything on a fresh machine (Python 3.11 with pip):
#   make run    optimise the default character (思) and write its outputs under outputs/
#   make test   run the test suite
# Both create .venv when missing and install the package with torch pinned to the
# CPU build (pip install torch==2.13.0), once per change of pyproject.toml.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
TORCH  := torch==2.13.0

.PHONY: setup run test bench lint fetch clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e '.[test,bench,dataset,cluster]'
	@touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(BIN)/python scripts/optimize.py char=思

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check torchcalli scripts tests benchmarks
	$(BIN)/ruff format --check torchcalli scripts tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_simulator.py
	$(BIN)/python benchmarks/bench_optimize.py

fetch: $(STAMP)
	$(BIN)/python -m torchcalli.chars fetch

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache
