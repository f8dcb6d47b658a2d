# The service, and (profile `harness`) the simulation benchmark against it. From the repo root:
#
#   docker compose -f docker/compose.yaml up --build -d                  # HTTP :8000, gRPC :50051
#   docker compose -f docker/compose.yaml --profile harness run --rm harness
#   docker compose -f docker/compose.yaml --profile harness run --rm harness \
#       run --server http://igsf:8000 --method random --count 2 --trials 1 --mode floating \
#       --out /results/smoke                                            # a quick one
#   docker compose -f docker/compose.yaml down
#
# On a GPU workstation add docker/compose.cuda.yaml (see there). Results land in
# docker/results/ (build with IGSF_UID=$(id -u) if your uid is not 1000, so that the
# harness may write there); the generated test objects are kept in the volume `objects`.
name: igsf

services:
  igsf:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        IGSF_UID: ${IGSF_UID:-1000}
    image: igsf:cpu
    ports:
      - "8000:8000"
      - "50051:50051"
    environment:
      IGSF_WORKERS: ${IGSF_WORKERS:-2}
      IGSF_TORCH_THREADS: ${IGSF_TORCH_THREADS:-1}
      IGSF_API_KEY: ${IGSF_API_KEY:-}
    # The image's HEALTHCHECK, repeated so that `depends_on: service_healthy` reads it here.
    healthcheck:
      test: ["CMD", "python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('IGSF_PORT', '8000'), timeout=4)"]
      interval: 15s
      timeout: 5s
      start_period: 60s
      retries: 3
    restart: unless-stopped

  harness:
    profiles: [harness]
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: harness
      args:
        IGSF_UID: ${IGSF_UID:-1000}
    image: igsf-harness:cpu
    depends_on:
      igsf:
        condition: service_healthy
    # The protocol (docs/design.md §7): the 50 test objects, five tasks, ten trials each, the arm;
    # resumable, so the same command again picks up where it stopped. An empty --api-key
    # sends none.
    command:
      - run
      - --server
      - http://igsf:8000
      - --method
      - igsf
      - --cache
      - /objects
      - --workers
      - "2"
      - --out
      - /results/igsf
      - --report
      - --api-key
      - ${IGSF_API_KEY:-}
    volumes:
      - ./results:/results
      - objects:/objects

volumes:
  objects:
