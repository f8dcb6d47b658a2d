"""Prometheus metrics of the service, on a registry of its own (one per app)."""
from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter("igsf_requests_total", "HTTP requests by route and status",
                                ["route", "status"], registry=self.registry)
        self.latency = Histogram("igsf_request_seconds", "Request latency by route", ["route"],
                                 buckets=LATENCY_BUCKETS, registry=self.registry)
        self.queue_depth = Gauge("igsf_queue_depth", "Plan requests waiting or in flight",
                                 registry=self.registry)
        self.batch_size = Histogram("igsf_batch_size", "Clouds per forward pass",
                                    buckets=(1, 2, 3, 4, 6, 8, 12, 16, 32),
                                    registry=self.registry)
        self.grasps = Counter("igsf_grasps_returned_total", "Grasps returned",
                              registry=self.registry)

    def render(self) -> bytes:
        return generate_latest(self.registry)
