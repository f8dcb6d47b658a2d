import numpy as np
import pytest

from model.planner import Planner
from service.settings import Settings


@pytest.fixture(scope="session")
def planner():
    """A small random-init planner: real network, real refinement, untrained weights."""
    return Planner.random_init("compact", seed=0)


@pytest.fixture
def settings():
    return Settings(random_init="compact", grpc_port=0, max_queue=8, max_batch=4,
                    batch_wait_ms=2.0, max_points=50_000, max_body_bytes=2_000_000,
                    worker_mode="thread")


@pytest.fixture(scope="session")
def mug_cloud():
    """A partial view of the first test mug (object frame, z up)."""
    from model.data.objects import build, split_specs
    from model.data.views import random_camera, render_view, DEFAULT_INTRINSICS

    obj = build(split_specs("test")[0])
    rng = np.random.default_rng(0)
    cam = random_camera(rng, target=(0.0, 0.0, 0.05))
    view = render_view(obj, cam, DEFAULT_INTRINSICS, rng=rng)
    return view.points.astype(np.float32)
