"""The gRPC client against a live in-process gRPC server (real PlanService, random-init
planner), compared with the HTTP path on the same cloud."""
import asyncio
import threading

import numpy as np
import pytest

pytest.importorskip("grpc")
pytest.importorskip("grpc_health")

from fastapi.testclient import TestClient  # noqa: E402

from client import GraspServiceError, PlanResult  # noqa: E402
from client.grpc_client import GrpcGraspClient  # noqa: E402
from client.schemas import GraspRequest, GraspResponse  # noqa: E402
from model.planner import Planner  # noqa: E402
from service.app import create_app  # noqa: E402
from service.core import PlanService  # noqa: E402
from service.grpc_server import SERVICE_NAME, start_grpc  # noqa: E402
from service.metrics import Metrics  # noqa: E402
from service.settings import Settings  # noqa: E402


class LoopThread:
    """An asyncio loop in a daemon thread: the gRPC aio server lives on it."""

    def __init__(self):
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

    def run(self, coro, timeout=120.0):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def close(self):
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)
        self.loop.close()


@pytest.fixture(scope="module")
def planner():
    return Planner.random_init("compact", seed=0)


@pytest.fixture(scope="module")
def settings():
    return Settings(random_init="compact", grpc_port=0, max_queue=8, max_batch=4,
                    batch_wait_ms=2.0)


@pytest.fixture(scope="module")
def cloud():
    """A partial view of a 4 cm radius, 10 cm tall cylinder (the visible half)."""
    rng = np.random.default_rng(0)
    theta = rng.uniform(-np.pi / 2, np.pi / 2, 1500)
    z = rng.uniform(0.0, 0.10, 1500)
    pts = np.c_[0.04 * np.cos(theta), 0.04 * np.sin(theta), z]
    return (pts + rng.normal(scale=5e-4, size=pts.shape)).astype(np.float32)


@pytest.fixture(scope="module")
def loop():
    lt = LoopThread()
    yield lt
    lt.close()


def _serve(loop, settings, planner):
    async def start():
        svc = PlanService(settings, {"igsf": planner}, Metrics())
        await svc.start()
        return svc, await start_grpc(svc, "127.0.0.1", 0)

    svc, server = loop.run(start())

    async def stop():
        await server.stop(grace=1.0)
        await svc.stop()

    return f"127.0.0.1:{server.bound_port}", lambda: loop.run(stop())


@pytest.fixture(scope="module")
def target(loop, settings, planner):
    addr, stop = _serve(loop, settings, planner)
    yield addr
    stop()


@pytest.fixture(scope="module")
def keyed_target(loop, settings, planner):
    addr, stop = _serve(loop, settings.model_copy(update={"api_key": "s3cret"}), planner)
    yield addr
    stop()


def test_plan_matches_the_http_path(target, settings, planner, cloud):
    with GrpcGraspClient(target) as c:
        got = c.plan(cloud, "handover", num_grasps=5, mode="random")
    body = {"points_b64": GraspRequest.encode_points(cloud), "task": "handover",
            "num_grasps": 5, "mode": "random"}
    with TestClient(create_app(settings, planners={"igsf": planner})) as http:
        r = http.post("/v1/grasp", json=body)
    assert r.status_code == 200, r.text
    want = PlanResult(GraspResponse.model_validate(r.json()))

    assert isinstance(got, PlanResult) and isinstance(got.response, GraspResponse)
    assert len(got) == len(want) == 5
    # float32 on the gRPC wire, float64 JSON over HTTP.
    np.testing.assert_allclose(got.poses, want.poses, atol=1e-6)
    np.testing.assert_allclose(got.base_transforms(), want.base_transforms(), atol=1e-6)
    for name in ("widths", "openings", "stability", "affordance", "scores", "contact_angles"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), atol=1e-5)
    assert (want.contact_angles > 0).any()
    for g, w in zip(got.response.grasps, want.response.grasps, strict=True):
        assert (g.refined, g.collision_free, g.inside) == (w.refined, w.collision_free, w.inside)
    q = got.poses[:, 3:]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    assert (q[:, 0] >= 0).all()
    assert got.response.task == "handover" and got.response.model == want.response.model
    assert got.response.timing_ms.total > 0
    ga, wa = got.response.affordance, want.response.affordance
    np.testing.assert_allclose(ga.points, wa.points, atol=1e-6)
    np.testing.assert_allclose(ga.task, wa.task, atol=1e-6)
    assert ga.regions == {}  # per-region maps do not travel over gRPC


def test_flags_reach_the_planner(target, cloud):
    with GrpcGraspClient(target) as c:
        got = c.plan(cloud, "pour", num_grasps=3, refine=False, return_affordance=False,
                     mode="random", model="igsf")
    assert len(got) == 3 and got.response.affordance is None
    assert not any(g.refined for g in got.response.grasps)


def test_bad_task_is_422_listing_the_known_tasks(target, planner, cloud):
    with GrpcGraspClient(target) as c, pytest.raises(GraspServiceError) as err:
        c.plan(cloud, "fly")
    assert err.value.status == 422 and err.value.grpc_code == "INVALID_ARGUMENT"
    assert str(err.value).startswith("gRPC INVALID_ARGUMENT: ")
    assert f"known tasks: {', '.join(planner.tasks)}" in err.value.detail


def test_bad_clouds_are_422_or_refused_locally(target, cloud):
    with GrpcGraspClient(target) as c:
        with pytest.raises(GraspServiceError) as err:
            c.plan(cloud[:10], "lift")
        assert err.value.status == 422 and "at least 64" in err.value.detail
        with pytest.raises(ValueError, match=r"\(M, 3\)"):
            c.plan(cloud[:, :2], "lift")
        with pytest.raises(ValueError, match="num_grasps"):
            c.plan(cloud, "lift", num_grasps=0)


def test_api_key(keyed_target, cloud):
    for key in (None, "wrong"):
        with GrpcGraspClient(keyed_target, api_key=key) as c, \
                pytest.raises(GraspServiceError) as err:
            c.plan(cloud, "lift", num_grasps=1, mode="random")
        assert err.value.status == 401 and "API key" in err.value.detail
    with GrpcGraspClient(keyed_target, api_key="s3cret") as c:
        assert len(c.plan(cloud, "lift", num_grasps=1, mode="random")) == 1


def test_health_is_serving(target):
    with GrpcGraspClient(target) as c:
        assert c.health() == "SERVING"
        assert c.health(SERVICE_NAME) == "SERVING"


def test_unreachable_server_is_503():
    with GrpcGraspClient("127.0.0.1:9", timeout=5, retries=0) as c, \
            pytest.raises(GraspServiceError) as err:
        c.health()
    assert err.value.status == 503


def test_scene_fields_travel_over_grpc(target, cloud):
    """up, a target (as a mask: raw bytes on the proto wire) and an approach cone reach
    the planner; the answer's frame comes back; a bad target is INVALID_ARGUMENT."""
    g = np.arange(-0.1, 0.1 + 1e-9, 0.01)
    xx, yy = np.meshgrid(g, g)
    scene = np.concatenate([cloud, np.c_[xx.ravel(), yy.ravel(), np.full(xx.size, -0.001)]
                            .astype(np.float32)])
    mask = np.zeros(len(scene), bool)
    mask[:len(cloud)] = True
    with GrpcGraspClient(target) as c:
        got = c.plan(scene, "handover", num_grasps=3, mode="random", up=[0, 0, 3],
                     target=mask, approach=([0, 0, -1], 180.0))
        assert got.response.frame.up_source == "given"
        np.testing.assert_allclose(got.up, [0, 0, 1], atol=1e-6)
        with pytest.raises(GraspServiceError, match="target.indices") as exc:
            c.plan(scene, "handover", target=np.array([0, 0] + list(range(2, 80))))
    assert exc.value.grpc_code == "INVALID_ARGUMENT"
