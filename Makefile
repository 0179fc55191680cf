# The two commands of the README, plus the ones a maintainer uses.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# dvc.yaml runs `python -m stages.X`: that must be the project's interpreter
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: install run test test-scenarios bench lint ui mlflow-server retrain

# the MLflow tracking server (make mlflow-server); a team server overrides these, e.g.
# make mlflow-server MLFLOW_BACKEND=postgresql://mlflow@db/mlflow MLFLOW_ARTIFACTS=s3://bucket/mlflow
MLFLOW_HOST ?= 127.0.0.1
MLFLOW_PORT ?= 5000
MLFLOW_BACKEND ?= sqlite:///mlflow.db
MLFLOW_ARTIFACTS ?= ./mlartifacts
MLFLOW_WORKERS ?= 2

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# every install goes through constraints.txt: it pins torch to the CPU build (see there)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## make run: the whole pipeline on the built-in synthetic proving ground
run: $(STAMP)
	$(BIN)/dvc repro

## make test: unit tests plus one end-to-end smoke run of the DAG on the tiny profile, a test
## file per worker (PYTEST_WORKERS, one per core here); then, alone, the PostgreSQL tests, whose
## kill of a worker inside a trial must not race the other worker's load
PYTEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadfile -m "not postgres and not scenario"
	$(BIN)/pytest -m "postgres and not scenario"

## make test-scenarios: the end-to-end scenarios beyond the smoke run, each a DAG run or more
## (the scheduled retrain's next weeks, a user's own campaign, a busy core, a kill -9); CI runs
## them after make test
test-scenarios: $(STAMP)
	$(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadfile -m "scenario and not postgres"

## make bench: the benchmark scripts; figures in reports/bench.json
bench: $(STAMP)
	$(BIN)/python -m bench

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

## make retrain: pull (with the run cache), refresh the data, repro, regression gate, push,
## commit on a branch (see ops/retrain.sh for its settings): DVC_REMOTE=s3://bucket/prefix
## (DVC_REMOTE_ENDPOINT=http://... for an S3-compatible store) or DVC_REMOTE=/some/dir,
## DATA_REFRESH='dvc update data/raw/fleet.dvc'
retrain: $(STAMP)
	DVC=$(BIN)/dvc bash ops/retrain.sh

## make ui: the MLflow UI on the embedded SQLite store the pipeline writes by default
ui: | $(STAMP)
	$(BIN)/mlflow ui --backend-store-uri sqlite:///mlflow.db --host $(MLFLOW_HOST) --port $(MLFLOW_PORT)

## make mlflow-server: a tracking server that parallel workers log through
## (MLFLOW_TRACKING_URI=http://$(MLFLOW_HOST):$(MLFLOW_PORT) on the workers)
mlflow-server: | $(STAMP)
	$(BIN)/mlflow server --backend-store-uri $(MLFLOW_BACKEND) \
		--artifacts-destination $(MLFLOW_ARTIFACTS) --serve-artifacts \
		--host $(MLFLOW_HOST) --port $(MLFLOW_PORT) --workers $(MLFLOW_WORKERS)
