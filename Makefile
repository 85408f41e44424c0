# The entry points the README gives: `make quickstart` (the main job), `make test` (CI) and `make test-fast`.
# Both create .venv with the CPU build of torch first, so no CUDA build is ever pulled.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER := 0

.PHONY: setup quickstart test test-fast lint

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,bench,metaworld]'
	touch $@

# The quickstart sweep on the embedded default (in-process Ray on 127.0.0.1, MLflow in ./mlflow.db), then the
# report (figures and results table in report/quickstart/). Browse the runs: $(BIN)/geoadapt ui --experiment quickstart
quickstart: setup
	if [ -d sweep_runs/quickstart ]; then $(BIN)/geoadapt sweep resume sweep_runs/quickstart; \
	else $(BIN)/geoadapt sweep run sweeps/quickstart.yaml; fi
	$(BIN)/geoadapt report --experiment quickstart

# Test tiers (pyproject.toml; every test carries exactly one): exact, smoke, integration, learning.
# CI: ruff, then every tier but learning (which trains to success thresholds: $(BIN)/pytest -m learning) and golden
# (hashes recorded on one machine's CPU: $(BIN)/pytest -m golden, meaningful only there).
test: setup
	$(BIN)/ruff check geoadapt tests
	$(BIN)/pytest -m "not learning and not golden"

# The fast tiers alone (no Ray, no servers, no browser): hand-computed values and tiny-budget runs, on two
# worker processes (pytest-xdist; these tiers share no server or port, so their tests run in any order).
test-fast: setup
	$(BIN)/pytest -m "exact or smoke" -n 2

lint: setup
	$(BIN)/ruff check geoadapt tests
