# One command sets up and runs the main job; another sets up and runs the tests.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup demo test test-quick bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

setup: $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test]'

demo: setup
	$(BIN)/fcfca plan scenarios/formations/outfield_swap.toml
	$(BIN)/fcfca plan scenarios/formations/six_missile_swap.toml

test: setup
	$(BIN)/python -m pytest -q

test-quick: setup
	$(BIN)/python -m pytest -q -m "not e2e"

bench: setup
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_sitl.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .hypothesis
