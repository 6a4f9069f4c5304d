# The README's first two commands: `make run` (the main job) and `make test` (the suite).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# Test processes (pytest-xdist): two keep both cores busy while a test waits on the wall
# clock (real-time runs, the VM); one file per process at a time (module fixtures run once),
# the longest files first (tests/conftest.py LONG_FIRST).
JOBS ?= 2
PYTEST_PAR := -n $(JOBS) --dist loadfile --no-loadscope-reorder

# The environment may set PYTHONDONTWRITEBYTECODE (this machine kind does): then no process
# writes .pyc files and every one compiles the project's ~90 modules again, 0.2 s of CPU per
# process (a drive, a sweep run, each of the suite's subprocesses). compileall writes them
# explicitly; when they are up to date it takes about 40 ms.
PYC := $(BIN)/python -m compileall -q rover_hil drivers firmware_sim tools

.PHONY: run test test-full lint format bench bench-quick test-vcan clean

run: $(STAMP)
	@$(PYC)
	$(BIN)/rover-hil drive --path straight

test: $(STAMP)
	@$(PYC)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -m "not full" $(PYTEST_PAR)

# The slow checks (full-length runs, statistics over seeds); CI runs them after `make test`.
test-full: $(STAMP)
	@$(PYC)
	$(BIN)/python -m pytest -m full $(PYTEST_PAR)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

# The performance suite (about 10 minutes; `make bench-quick` about 3): docs/PERFORMANCE.md.
bench: $(STAMP)
	@$(PYC)
	$(BIN)/python tools/bench_all.py

bench-quick: $(STAMP)
	@$(PYC)
	$(BIN)/python tools/bench_all.py --quick

test-vcan: $(STAMP)
	@$(PYC)
	$(BIN)/python -m pytest -m vcan -ra tests/

lint: $(STAMP)
	$(BIN)/ruff check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
