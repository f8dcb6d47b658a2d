# Every target bootstraps .venv from the pinned constraints by itself.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DATA ?= data
WORKERS ?= 2

.PHONY: setup serve demo test test-fast lint fuzz bench protocol openapi proto data-test data-test-dense data-val data-train train finetune clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[sim,serve,train,ros,ray,dev]'
	touch $(STAMP)

setup: $(STAMP)

HOST ?= 127.0.0.1
PORT ?= 8000
GRPC_PORT ?= 50051

## The main job: the HTTP + gRPC service with the shipped weights.
serve: $(STAMP)
	$(BIN)/igsf serve --host $(HOST) --port $(PORT) --grpc-port $(GRPC_PORT)

## Generate a few test objects, label them, render a preview PNG.
demo: $(STAMP)
	$(BIN)/igsf-data demo --out $(DATA)/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m 'not slow'

lint: $(STAMP)
	$(BIN)/ruff check model service client sim_harness tests benchmarks contract

## Labels under the shared success rule (model/data/success.py), 1,000 candidates per object
## and 16 views (the shipped v3 weights learned 600-candidate labels of the old rule).
## The 50 fixed test objects, labelled and rendered (about 20 min with 2 workers at ~40 s per object).
data-test: $(STAMP)
	$(BIN)/igsf-data all --split test --out $(DATA)/test --workers $(WORKERS) --views 16 --candidates 1000

## The same 50 test objects and views with 2,000 label candidates each (1,909 labelled
## grasps per object on average; ACRONYM has 2,000), as in
## experiments/2026-12-17_label_density/ (79 min with 2 workers here).
data-test-dense: $(STAMP)
	$(BIN)/igsf-data all --split test --out $(DATA)/test_dense --workers $(WORKERS) --views 16 --candidates 2000

## 50 validation objects (5 per category; the planner's settings are chosen on these).
data-val: $(STAMP)
	$(BIN)/igsf-data all --split val --count 50 --out $(DATA)/val --workers $(WORKERS) --views 16 --candidates 1000

## The training set: 400 objects (labels of version 5: about 2.2 h with 2 workers; 112 objects took 37 min).
data-train: $(STAMP)
	$(BIN)/igsf-data all --split train --count 400 --out $(DATA)/train --workers $(WORKERS) --views 16 --candidates 1000

## The long contract fuzz (schemathesis, about 1,200 requests) against a live server.
fuzz: $(STAMP)
	$(BIN)/python benchmarks/fuzz.py --max-examples 400

## Benchmarks: planner latency and HTTP load (results in benchmarks/results/).
bench: $(STAMP)
	$(BIN)/python benchmarks/planner_latency.py --weights model/weights/igsf_compact.safetensors
	$(BIN)/python benchmarks/load.py --clients 1,8 --seconds 30

## The simulation protocol (igsf + task_agnostic x10 trials, the rest x2) and its report in reports/.
protocol: $(STAMP)
	BIN=$(BIN) benchmarks/protocol.sh

## Optional (not in test/CI): IGSF vs Contact-GraspNet latency, one process, own .venv-cgn (first build ~15 min: torch-cluster from source).
CGN_VENV := .venv-cgn
$(CGN_VENV)/.installed: pyproject.toml constraints.txt constraints-cgn.txt
	test -x $(CGN_VENV)/bin/python || $(PY) -m venv $(CGN_VENV)
	$(CGN_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(CGN_VENV)/bin/python -m pip install --quiet -c constraints.txt -c constraints-cgn.txt -e . \
		setuptools wheel pyyaml pytest pybullet torch-geometric meshcat importlib-resources
	MAX_JOBS=1 FORCE_ONLY_CPU=1 nice -n 19 $(CGN_VENV)/bin/python -m pip install --quiet \
		--no-build-isolation -c constraints.txt -c constraints-cgn.txt torch-cluster
	$(CGN_VENV)/bin/python -m pip install --quiet --no-deps -c constraints-cgn.txt cgn-pytorch
	touch $@

.PHONY: bench-cgn
bench-cgn: $(CGN_VENV)/.installed
	nice -n 19 $(CGN_VENV)/bin/python benchmarks/cgn_compare.py

## Regenerate openapi.json from the app (a test fails when it is stale).
openapi: $(STAMP)
	$(BIN)/python -m service.openapi openapi.json

## Regenerate the gRPC stubs from contract/proto/igsf.proto.
proto: $(STAMP)
	$(BIN)/python -m grpc_tools.protoc -I . --python_out=. --grpc_python_out=. --pyi_out=. contract/proto/igsf.proto

## Train the shipped compact model in three stages (each resumable; see
## model/weights/igsf_compact.md): the base run, the grasp-set fine-tune from its
## checkpoint, and a short one after the set offsets were anchored at each member's
## contact (the shipped file is runs/compact_set3/igsf_compact.safetensors).
train: $(STAMP)
	$(BIN)/igsf-train --config compact --data $(DATA)/train --val $(DATA)/test --out runs/compact \
		--name igsf_compact --batch-size 16 --threads 1 --steps 3718

finetune: $(STAMP)
	$(BIN)/igsf-train --config compact --data $(DATA)/train --val $(DATA)/test --out runs/compact_set \
		--name igsf_compact --init-from runs/compact/checkpoint.pt --steps 2000 --batch-size 16 \
		--lr 1e-4 --lr-final 1e-5 --rotation-lr-scale 10 --threads 2
	$(BIN)/igsf-train --config compact --data $(DATA)/train --val $(DATA)/test --out runs/compact_set3 \
		--name igsf_compact --init-from runs/compact_set/checkpoint.pt --steps 800 --batch-size 16 \
		--lr 1e-4 --lr-final 1e-5 --threads 2

clean:
	rm -rf $(VENV) .pytest_cache

## Docker (docker/, README "Docker"); needs no .venv. The GPU image:
##   make docker-build DOCKERFILE=docker/Dockerfile.cuda IMAGE=igsf:cuda
##   make docker-run IMAGE=igsf:cuda DOCKER_RUN_FLAGS='--gpus all'
DOCKER ?= docker
DOCKERFILE ?= docker/Dockerfile
IMAGE ?= igsf:cpu
DOCKER_RUN_FLAGS ?=

.PHONY: docker-build docker-run

docker-build:
	$(DOCKER) build -f $(DOCKERFILE) -t $(IMAGE) .

docker-run:
	$(DOCKER) run --rm -p $(PORT):8000 -p $(GRPC_PORT):50051 $(DOCKER_RUN_FLAGS) $(IMAGE)
