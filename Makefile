# One command sets up and runs the main job; another sets up and runs the tests.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup system-deps demo plan-demo test test-quick bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

setup: $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test,distributed]'

# The main job: the paper's two-UAV outfield swap, full stack (simulated PX4
# autopilots, one companion per UAV, the ground station recording a tlog).
# SPEEDUP=auto (default) measures the speedup this machine holds now (at most 4);
# SPEEDUP=2 forces one. out/outfield_swap/run.png (+ run.json) is the run's own
# figure, with its summary's numbers; the other PNGs are the ground station's view
# of the tlog (figures.json), both in flight seconds.
SPEEDUP ?= auto
demo: setup
	mkdir -p out/outfield_swap
	$(BIN)/fcfca scenario run scenarios/outfield_swap.toml --full-stack --speedup $(SPEEDUP) \
	  --tlog out/outfield_swap.tlog --plot out/outfield_swap/run.png
	$(BIN)/fcfca-gcs plot out/outfield_swap.tlog --out out/outfield_swap
	@echo "figures in out/outfield_swap/; replay with: .venv/bin/fcfca-gcs replay out/outfield_swap.tlog --speed 4"

plan-demo: setup
	$(BIN)/fcfca plan scenarios/formations/outfield_swap.toml
	$(BIN)/fcfca plan scenarios/formations/six_missile_swap.toml

# tmux: the ground station's terminal-session test drives a real terminal; chromium:
# the web-page tests drive Debian's headless Chromium through Playwright (which never
# downloads a browser of its own here).
system-deps:
	@missing=""; command -v tmux >/dev/null 2>&1 || missing="$$missing tmux"; \
	  [ -x /usr/bin/chromium ] || missing="$$missing chromium"; \
	  if [ -n "$$missing" ]; then \
	    if [ "$$(id -u)" = 0 ]; then apt-get update -qq && apt-get install -y -qq $$missing >/dev/null; \
	    else sudo apt-get update -qq && sudo apt-get install -y -qq $$missing >/dev/null; fi; fi

test: setup system-deps
	$(BIN)/python -m pytest -q

test-quick: setup system-deps
	$(BIN)/python -m pytest -q -m "not e2e"

bench: setup
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_sitl.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .hypothesis
