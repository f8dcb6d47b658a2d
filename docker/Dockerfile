# syntax=docker/dockerfile:1
# The IGSF grasp service on CPU, and (target `harness`) the simulation harness.
#
#   docker build -f docker/Dockerfile -t igsf:cpu .                           # from the repo root
#   docker run --rm -p 8000:8000 -p 50051:50051 igsf:cpu
#   docker build -f docker/Dockerfile --target harness -t igsf-harness:cpu .
#
# Stages: base (Python 3.11 and the igsf user) -> builder (a venv with the pinned
# dependencies) -> harness-builder (+ the sim extra) -> harness; the last stage, `service`,
# is the default target: the builder's venv, the code and the shipped weights, no
# compilers, no pip cache. Every IGSF_* setting (README, "Configuration") can be set
# with `docker run -e`.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm
# torch==2.13.0 (constraints.txt) matches PyTorch's 2.13.0+cpu wheel on this index, which
# pip prefers to PyPI's CUDA build: the image carries no CUDA libraries.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu

FROM ${PYTHON_IMAGE} AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    MPLBACKEND=Agg
# IGSF_UID: match your own uid (`id -u`) so that bind-mounted result folders are writable.
ARG IGSF_UID=1000
RUN useradd --uid "${IGSF_UID}" --user-group --create-home --shell /usr/sbin/nologin igsf
WORKDIR /app

FROM base AS builder
ARG TORCH_INDEX
RUN python -m venv /opt/venv
COPY pyproject.toml constraints.txt README.md ./
# CI's install (the Makefile's `pip install -c constraints.txt -e '.[...]'`) with the extra
# the service needs. Empty packages stand in for the code so that this layer, torch and all,
# is rebuilt only when the pins change; the editable install maps model/, service/, ...
# to /app, where the later stages put the real code.
RUN --mount=type=cache,target=/root/.cache/pip \
    mkdir -p model service client contract sim_harness \
    && touch model/__init__.py service/__init__.py client/__init__.py contract/__init__.py \
       sim_harness/__init__.py \
    && python -m pip install --upgrade pip \
    && python -m pip install --extra-index-url "${TORCH_INDEX}" -c constraints.txt -e '.[serve]'

FROM builder AS harness-builder
ARG TORCH_INDEX
RUN --mount=type=cache,target=/root/.cache/pip \
    python -m pip install --extra-index-url "${TORCH_INDEX}" -c constraints.txt -e '.[serve,sim]'

# igsf-harness: PyBullet trials against a running service (docker/compose.yaml, profile
# `harness`). Test objects are generated into /objects when missing; results go to /results.
FROM base AS harness
COPY --from=harness-builder /opt/venv /opt/venv
COPY model/ model/
COPY service/ service/
COPY client/ client/
COPY contract/ contract/
COPY sim_harness/ sim_harness/
RUN python -m compileall -q model service client contract sim_harness \
    && mkdir -p /objects /results \
    && chown igsf:igsf /objects /results
ENV IGSF_TEST_OBJECTS=/objects
USER igsf
ENTRYPOINT ["igsf-harness"]
CMD ["--help"]

FROM base AS service
COPY --from=builder /opt/venv /opt/venv
COPY model/ model/
COPY service/ service/
COPY client/ client/
COPY contract/ contract/
COPY examples/ examples/
# The weights are served from /app/model/weights/igsf_compact.safetensors (the default of
# IGSF_WEIGHTS); a build without them would give an image that stops at start.
RUN python -m compileall -q model service client contract \
    && for f in igsf_compact.safetensors igsf_compact.json igsf_crop_judge.safetensors igsf_crop_judge.json \
                igsf_crop_judge_harness.safetensors igsf_crop_judge_harness.json \
                reach_panda.safetensors reach_panda.json; do \
         test -f "model/weights/$f" || { echo "model/weights/$f is missing" >&2; exit 1; }; \
       done
# 0.0.0.0: reachable through the published ports. The planner runs in IGSF_WORKERS
# processes of IGSF_TORCH_THREADS threads each; one thread per process and one process
# per CPU you give the container is fastest (docker run --cpus N -e IGSF_WORKERS=N).
ENV IGSF_HOST=0.0.0.0 \
    IGSF_PORT=8000 \
    IGSF_GRPC_PORT=50051 \
    IGSF_DEVICE=cpu \
    IGSF_WORKERS=2 \
    IGSF_TORCH_THREADS=1
EXPOSE 8000 50051
USER igsf
# Liveness: uvicorn answers only once the lifespan has loaded the weights.
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('IGSF_PORT', '8000'), timeout=4)"]
# Arguments after the image name go to `igsf serve` (e.g. --log-level debug); change ports
# with IGSF_PORT / IGSF_GRPC_PORT so that the health check follows.
ENTRYPOINT ["igsf", "serve"]
