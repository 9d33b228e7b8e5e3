# One entry point for a new user: `make repro` runs the pipeline, `make test` the tests.
# Both build the virtual environment first when it is missing or older than the lock.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
HOST ?= 127.0.0.1
PORT ?= 5000
# `make server`: the team's MLflow tracking server. BACKEND may be a PostgreSQL URL
# (postgresql+psycopg://user:password@host/db); artifacts are served from SERVER_DIR/artifacts.
SERVER_DIR ?= $(CURDIR)/mlserver
BACKEND ?= sqlite:///$(SERVER_DIR)/mlflow.db
SERVER_OPTS ?=  # more `mlflow server` options, e.g. --allowed-hosts for HOST=0.0.0.0
# DVC stages call `python` and `dvc`: the environment's, whether or not it is activated.
export PATH := $(CURDIR)/$(BIN):$(PATH)

.PHONY: setup repro holdout test lint ui server bench clean-env

setup: $(STAMP)

# torch is installed on its own first so that no other package can pull a CUDA build.
$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -r requirements.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

repro: setup
	$(BIN)/dvc repro

# After `make repro`, once per configuration: its models scored on simulated missions no choice has seen
# (holdout.* in conf/; a new holdout.seed for every new configuration, never tuned on).
holdout: setup
	$(BIN)/python -m pipeline.holdout

# Two pytest-xdist workers, a test file each at a time (a module's fixtures are built once); the
# tests that race processes on purpose run afterwards, alone.
test: setup
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not serial"
	$(BIN)/python -m pytest -q -m serial

# ruff's lint and format check, configured in pyproject.toml.
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

ui: setup
	$(BIN)/mlflow ui --backend-store-uri sqlite:///$(CURDIR)/mlflow.db \
		--default-artifact-root $(CURDIR)/mlartifacts --host $(HOST) --port $(PORT)

# Clients log to it with mlflow.tracking_uri=http://$(HOST):$(PORT); HOST=0.0.0.0 serves other machines.
server: setup
	mkdir -p $(SERVER_DIR)/artifacts
	$(BIN)/mlflow server --backend-store-uri $(BACKEND) --artifacts-destination $(SERVER_DIR)/artifacts \
		--host $(HOST) --port $(PORT) --workers 1 $(SERVER_OPTS)

# Training samples/s and ratio_of_matmul_peak, then each runtime's single-forecast latency (batch 1, one thread).
bench: setup
	$(BIN)/python benchmarks/speed.py
	$(BIN)/python benchmarks/export_latency.py

clean-env:
	rm -rf $(VENV)
