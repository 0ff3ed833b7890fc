# kinect-eval: every target that needs the environment creates it when it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-long test-faults check bench bench-scaling reproduce-paper reproduce-cohort robustness clean constraints

# constraints.txt pins the versions the tests ran with (make constraints rewrites it).
# setuptools prints an "Editable installation" notice for every editable install of a project
# whose packages live in several folders (kinect_eval/, cli/, protocols/); it is information,
# not a problem, and is silenced here so that a clean install prints nothing.
$(STAMP): pyproject.toml constraints.txt
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

test-long: $(STAMP)
	$(BIN)/python -m pytest -m long

# The faults tier (docs/run.md, "What survives what"): real runs killed at random instants,
# interrupted, out of room, run twice at once, resumed, on read-only inputs.
test-faults: $(STAMP)
	$(BIN)/python -m pytest -m faults tests/faults

check: $(STAMP)
	$(BIN)/ruff check kinect_eval cli tests bench
	$(BIN)/mypy

# make bench also installs the optional "bench" extra (biorbd, for the side-by-side)
BENCH_STAMP := $(VENV)/.bench-installed
$(BENCH_STAMP): $(STAMP)
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/pip install -q -c constraints.txt -e '.[dev,bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python bench/run_bench.py --out reports/bench.json

bench-scaling: $(STAMP)
	$(BIN)/python bench/scaling.py --out reports/bench.json

reproduce-paper: $(STAMP)
	$(BIN)/python -m kinect_eval.cli.main reproduce-paper --out reports/paper --work build/paper-session

constraints: $(STAMP)
	( echo "# Versions the test suite ran with (pip freeze of the project's .venv, minus the project"; \
	  echo "# itself), Python $$($(BIN)/python -c 'import platform; print(platform.python_version())'). make install installs within these pins (pip -c);"; \
	  echo "# run.json records whether the installed versions match them. Regenerate: make constraints."; \
	  $(BIN)/pip freeze --exclude-editable | grep -vi '^kinect.eval\|^-e \|@ file' ) > constraints.txt

JOBS ?= 2
robustness: $(STAMP)
	$(BIN)/python -m kinect_eval.cli.main robustness --protocol colombel2020 --seeds 5 --baseline-seeds 20 --jobs $(JOBS) --out reports/robustness --force

# A 12-subject simulated cohort, evaluated with the between-subject statistics (docs/cohort.md).
# Short trials by default (2 repetitions of each of the 4 tasks instead of the protocol's 10) so
# that it takes minutes on 2 cores, with the true clock offsets in the manifests (on trials that
# short most estimated offsets are untrustworthy: docs/cohort.md); COHORT_SIM= (empty) simulates
# the full protocol and estimates the offsets, as reproduce-paper does.
COHORT_SUBJECTS ?= 12
COHORT_SIM ?= --repetitions 2 --true-offsets
reproduce-cohort: $(STAMP)
	$(BIN)/python -m kinect_eval.cli.main simulate build/cohort --protocol colombel2020 \
	  --subjects $(COHORT_SUBJECTS) --seed 0 $(COHORT_SIM) --force
	$(BIN)/python -m kinect_eval.cli.main cohort build/cohort --out reports/cohort --jobs $(JOBS) \
	  --force

clean:
	rm -rf build .pytest_cache .mypy_cache .ruff_cache
