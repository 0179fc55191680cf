# The two commands of the README, plus the ones a maintainer uses.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test bench lint ui retrain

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

## make test: unit tests plus one end-to-end smoke run of the DAG on a tiny profile
test: $(STAMP)
	$(BIN)/pytest

## make bench: the benchmark scripts; figures in reports/bench.json
bench: $(STAMP)
	$(BIN)/python -m bench

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

## make retrain: pull, repro, regression gate, push, commit on a branch (see ops/retrain.sh);
## DVC_REMOTE=/some/dir uses a local directory as the remote
retrain: $(STAMP)
	DVC=$(BIN)/dvc bash ops/retrain.sh

## make ui: the MLflow UI on the embedded SQLite store
ui: $(STAMP)
	$(BIN)/mlflow ui --backend-store-uri sqlite:///mlflow.db --port 5000
