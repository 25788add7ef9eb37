# rehabplan: `make demo` and `make test` work on a fresh clone with nothing installed.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The physics is vectorised over small matrices; multi-threaded BLAS only adds overhead there.
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1

.PHONY: demo lint test test-fast bench sweep fixtures clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,cohort,opensim,ros,app]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/rehabplan demo --out demo-output

# ruff (lint and format check) on the whole tree, mypy on src/ (its files are set in pyproject)
lint: $(STAMP)
	$(BIN)/ruff check src tests scripts benchmarks
	$(BIN)/ruff format --check src tests scripts benchmarks
	$(BIN)/mypy

# every tier; CI runs this (.ci/run) and shows the 15 slowest tests
test: lint
	$(BIN)/python -m pytest -q --durations=15

# the unit tier only: no design fixtures, no closed-loop runs (under 2 minutes)
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" --durations=15

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do $(BIN)/python $$f || exit 1; done

# the online corrector's perturbations over seeds 0-9 on the demo program and the quick design
# (issue 18's criterion; about 5 min of CPU per program, not in CI)
sweep: $(STAMP)
	REHABPLAN_SWEEP=1 $(BIN)/python -m pytest -q tests/test_online.py -k over_seeds_0_to_9

fixtures: $(STAMP)
	$(BIN)/python scripts/make_opensim_fixtures.py
	$(BIN)/python scripts/make_opensim_so_jr_fixtures.py
	$(BIN)/python scripts/make_force_design_fixtures.py

clean:
	rm -rf $(VENV) demo-output build *.egg-info src/*.egg-info
