# dvstear: `make demo` and `make test` each do the whole setup first (scripts/setup.sh).
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test test-quick lint format bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/dvstear demo

# One worker per core and one more: the real-time cases (ROS nodes, the recorder's signals, the
# Dask cluster) wait on the wall clock and on subprocesses a good part of their time, and the extra
# worker uses the core they leave idle (on 2 cores the CPU went from 88 % to 97 % busy; BENCHMARKS.md).
# No case depends on the machine's speed, so any count passes (make test PYTEST_WORKERS=1).
# loadgroup: tests that share an expensive session fixture (xdist_group) run on one worker.
# (at most 8: more would only add workers that each open their own twins and GL contexts)
PYTEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); echo $$(( n + 1 < 8 ? n + 1 : 8 )))

# PYTHONDONTWRITEBYTECODE cleared for the suite: each test module is rewritten by pytest (its
# asserts) and compiled in every worker and subprocess again otherwise (what is written stays in
# the checkout's __pycache__ folders, which git ignores)
test: setup
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -n $(PYTEST_WORKERS) --dist loadgroup $(PYTEST_ARGS)

test-quick: setup
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -n $(PYTEST_WORKERS) --dist loadgroup -m "not slow" $(PYTEST_ARGS)

lint: setup
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks
	$(VENV)/bin/mypy

format: setup
	$(VENV)/bin/ruff format src tests benchmarks
	$(VENV)/bin/ruff check --fix src tests benchmarks

bench: setup
	$(PY) benchmarks/bench_kinematics.py
	$(PY) benchmarks/bench_hot_paths.py
	$(PY) benchmarks/bench_sim.py
	$(PY) benchmarks/bench_calibration.py
	$(PY) benchmarks/bench_recording.py
	$(PY) benchmarks/bench_composite.py
	$(PY) benchmarks/bench_ros.py
	$(PY) benchmarks/bench_app.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache src/*.egg-info
