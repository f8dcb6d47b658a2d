# The service on an NVIDIA GPU (needs the NVIDIA Container Toolkit); layered over compose.yaml:
#
#   docker compose -f docker/compose.yaml -f docker/compose.cuda.yaml up --build -d
#   docker compose -f docker/compose.yaml -f docker/compose.cuda.yaml --profile harness run --rm harness
services:
  igsf:
    build:
      dockerfile: docker/Dockerfile.cuda
    image: igsf:cuda
    environment:
      IGSF_DEVICE: cuda
    healthcheck:
      start_period: 120s
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]
