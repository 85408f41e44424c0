# The entry points the README gives: `make quickstart` (the main job), `make test` (CI) and `make test-fast`.
# Both create .venv with the CPU build of torch first (TORCH_INDEX below), so no CUDA build is ever pulled.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER := 0

# torch comes from PyTorch's CPU wheel index, never from PyPI (whose Linux wheel is the CUDA build, several GB).
# TORCH_INDEX= (empty) installs from the default indexes instead: a GPU machine's choice.
TORCH_VERSION ?= 2.13.0
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
# How long the CPU index may take to answer before setup falls back to the configured indexes (seconds).
TORCH_INDEX_TIMEOUT ?= 5

.PHONY: setup quickstart test test-fast lint

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	@if [ -z "$(TORCH_INDEX)" ]; then \
	  echo "setup: torch==$(TORCH_VERSION) from the default indexes (TORCH_INDEX is empty: this may be a CUDA build)"; \
	  $(BIN)/pip install --quiet torch==$(TORCH_VERSION); \
	elif $(BIN)/python -c "import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=float(sys.argv[2]))" \
	    "$(TORCH_INDEX)/torch/" "$(TORCH_INDEX_TIMEOUT)" 2>/dev/null; then \
	  echo "setup: torch==$(TORCH_VERSION) from the CPU wheel index $(TORCH_INDEX)"; \
	  $(BIN)/pip install --quiet torch==$(TORCH_VERSION) --index-url $(TORCH_INDEX); \
	else \
	  echo "setup: $(TORCH_INDEX) cannot be reached; torch==$(TORCH_VERSION)+cpu from the configured indexes instead"; \
	  $(BIN)/pip install --quiet torch==$(TORCH_VERSION)+cpu || { \
	    echo "setup: no CPU build of torch $(TORCH_VERSION) on the configured indexes either; nothing CUDA was downloaded." \
	         "Point TORCH_INDEX at a mirror of the CPU index, or set TORCH_INDEX= to take the default build."; exit 1; }; \
	fi
	$(BIN)/pip install --quiet -e '.[test,bench,metaworld,data]'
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
