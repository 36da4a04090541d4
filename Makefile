# dvstear: `make demo` and `make test` each do the whole setup first (scripts/setup.sh).
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test test-quick lint format bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/dvstear demo

test: setup
	$(PY) -m pytest -n 2 $(PYTEST_ARGS)

test-quick: setup
	$(PY) -m pytest -n 2 -m "not slow" $(PYTEST_ARGS)

lint: setup
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks
	$(VENV)/bin/mypy

format: setup
	$(VENV)/bin/ruff format src tests benchmarks
	$(VENV)/bin/ruff check --fix src tests benchmarks

bench: setup
	$(PY) benchmarks/bench_kinematics.py
	$(PY) benchmarks/bench_sim.py
	$(PY) benchmarks/bench_calibration.py
	$(PY) benchmarks/bench_recording.py
	$(PY) benchmarks/bench_composite.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache src/*.egg-info
