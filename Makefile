# Every target bootstraps .venv from the pinned constraints by itself.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DATA ?= data
WORKERS ?= 2

.PHONY: setup demo test test-fast lint data-test data-train clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[sim,serve,train,dev]'
	touch $(STAMP)

setup: $(STAMP)

## The main job until the service lands: generate a few test objects, label one, render a preview.
demo: $(STAMP)
	$(BIN)/igsf-data demo --out $(DATA)/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m 'not slow'

lint: $(STAMP)
	$(BIN)/ruff check model service client sim_harness tests

## The 50 fixed test objects, labelled and rendered.
data-test: $(STAMP)
	$(BIN)/igsf-data all --split test --out $(DATA)/test --workers $(WORKERS)

## The training set (see README for sizes and timings).
data-train: $(STAMP)
	$(BIN)/igsf-data all --split train --count 300 --out $(DATA)/train --workers $(WORKERS)

clean:
	rm -rf $(VENV) .pytest_cache
