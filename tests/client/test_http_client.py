"""The client against a fake transport: what it sends, how it parses, how it retries."""
import asyncio
import json

import httpx
import numpy as np
import pytest

from client import AsyncGraspClient, GraspClient, GraspServiceError
from client.schemas import GraspRequest


def response_body(task="pour"):
    grasp = {
        "pose": [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0], "width": 0.05, "stability": 0.9,
        "affordance": 0.7, "score": 1.6, "refined": True, "collision_free": True,
        "inside": True,
        "base_transform": [[1, 0, 0, 0.1], [0, 1, 0, 0.2], [0, 0, 1, 0.3 - 0.1034], [0, 0, 0, 1]],
    }
    return {"grasps": [grasp, grasp], "affordance": None, "task": task,
            "model": {"name": "m", "version": "1", "sha256": "ab"},
            "timing_ms": {"preprocess": 1, "inference": 2, "refine": 3, "total": 6}}


def cloud():
    return np.random.default_rng(1).normal(size=(100, 3)).astype(np.float32)


def test_sends_base64_cloud_and_parses_arrays():
    seen = {}

    def handler(request: httpx.Request):
        seen["path"] = request.url.path
        seen["body"] = json.loads(request.content)
        seen["key"] = request.headers.get("x-api-key")
        return httpx.Response(200, json=response_body())

    pts = cloud()
    with GraspClient("http://svc", transport=httpx.MockTransport(handler), api_key="k") as c:
        res = c.plan(pts, "pour", num_grasps=2)
    assert seen["path"] == "/v1/grasp" and seen["key"] == "k"
    sent = GraspRequest.model_validate(seen["body"]).cloud()
    np.testing.assert_array_equal(sent, pts)
    assert res.poses.shape == (2, 7) and res.base_transforms().shape == (2, 4, 4)
    np.testing.assert_allclose(res.scores, [1.6, 1.6])


def test_retries_503_then_succeeds():
    calls = []

    def handler(request):
        calls.append(1)
        if len(calls) < 3:
            return httpx.Response(503, headers={"Retry-After": "0"}, json={"detail": "busy"})
        return httpx.Response(200, json=response_body())

    with GraspClient("http://svc", transport=httpx.MockTransport(handler), retries=3) as c:
        assert len(c.plan(cloud(), "pour")) == 2
    assert len(calls) == 3


def test_errors_carry_status_and_detail():
    def handler(request):
        return httpx.Response(422, json={"detail": "unknown task 'fly'; known tasks: pour"})

    with GraspClient("http://svc", transport=httpx.MockTransport(handler)) as c:
        with pytest.raises(GraspServiceError) as err:
            c.plan(cloud(), "fly")
    assert err.value.status == 422 and "known tasks" in err.value.detail


def test_rejects_wrong_shape_before_sending():
    with GraspClient("http://svc", transport=httpx.MockTransport(lambda r: None)) as c:
        with pytest.raises(ValueError, match=r"\(M, 3\)"):
            c.plan(np.zeros((10, 2)), "pour")


def test_async_client_matches_sync():
    def handler(request):
        return httpx.Response(200, json=response_body("lift"))

    async def go():
        async with AsyncGraspClient("http://svc", transport=httpx.MockTransport(handler)) as c:
            return await c.plan(cloud(), "lift")

    res = asyncio.run(go())
    assert res.response.task == "lift" and res.poses.shape == (2, 7)


def test_client_package_never_imports_torch():
    import subprocess
    import sys

    code = ("import sys, client, client.http, client.schemas, contract.schemas, contract.wire; "
            "sys.exit('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
