"""The real app (lifespan, batcher, planner) through Starlette's TestClient."""
import base64
import threading

import numpy as np
import pytest
from fastapi.testclient import TestClient

from contract import GraspRequest, GraspResponse
from service.app import create_app


@pytest.fixture
def client(settings, planner):
    with TestClient(create_app(settings, planners={"igsf": planner})) as c:
        yield c


def body(cloud, task="lift", **kw):
    return {"points_b64": GraspRequest.encode_points(cloud), "task": task, **kw}


def test_contract_fields_and_types(client, mug_cloud):
    r = client.post("/v1/grasp", json=body(mug_cloud, "handover", num_grasps=5, mode="random"))
    assert r.status_code == 200, r.text
    resp = GraspResponse.model_validate(r.json())
    assert len(resp.grasps) == 5
    for g in resp.grasps:
        q = np.asarray(g.pose[3:])
        assert np.isclose(np.linalg.norm(q), 1, atol=1e-6) and q[0] >= 0
        t = np.asarray(g.base_transform)
        assert t.shape == (4, 4)
        # The base sits 0.1034 m behind the grasp centre along the approach axis.
        np.testing.assert_allclose(t[:3, 3] + 0.1034 * t[:3, 2], g.pose[:3], atol=1e-5)
    assert resp.task == "handover" and resp.model.sha256
    assert resp.affordance is not None
    n = len(resp.affordance.points)
    assert len(resp.affordance.task) == n and set(resp.affordance.regions) == {
        "handle", "rim", "spout", "body", "base"}
    assert resp.timing_ms.total > 0


def test_grasp_alias_and_json_points_give_the_same_answer(client, mug_cloud):
    a = client.post("/grasp", json=body(mug_cloud, mode="random", num_grasps=3)).json()
    b = client.post("/v1/grasp", json={"points": mug_cloud.tolist(), "task": "lift",
                                       "mode": "random", "num_grasps": 3}).json()
    assert [g["pose"] for g in a["grasps"]] == [g["pose"] for g in b["grasps"]]


def test_same_input_same_output(client, mug_cloud):
    runs = [client.post("/v1/grasp", json=body(mug_cloud, "drink")).json() for _ in range(2)]
    assert runs[0]["grasps"] == runs[1]["grasps"]
    assert runs[0]["affordance"] == runs[1]["affordance"]


@pytest.mark.parametrize("payload, fragment", [
    ({"points": [[0, 0, 0]] * 10, "task": "lift"}, "at least 64"),
    ({"points": [[0, 0]] * 70, "task": "lift"}, "expected 3"),
    ({"points_b64": base64.b64encode(b"abcd" * 5).decode(), "task": "lift"}, "multiple of 12"),
    ({"points_b64": "%%%", "task": "lift"}, "base64"),
    ({"task": "lift"}, "exactly one"),
    ({"points": [[0, 0, 0]] * 70, "task": "fly"}, "known tasks: pour, handover"),
    ({"points": [[0, 0, 0]] * 70, "task": "lift", "num_grasps": 0}, "num_grasps"),
    ({"points": [[0, 0, 0]] * 70, "task": "lift", "num_grasps": 101}, "num_grasps"),
    ({"points": [[0, 0, 0]] * 70, "task": "lift", "mode": "magic"}, "unknown mode"),
    ({"points": [[0, 0, 0]] * 70, "task": "lift", "model": "nope"}, "hosted models: igsf"),
    ({"points": [[0, 0, 0]] * 70, "task": 3}, "task"),
])
def test_bad_input_is_422_with_a_reason(client, payload, fragment):
    r = client.post("/v1/grasp", json=payload)
    assert r.status_code == 422
    assert fragment in r.json()["detail"]


def test_nan_cloud_is_422(client, mug_cloud):
    bad = mug_cloud.copy()
    bad[5] = np.nan
    r = client.post("/v1/grasp", json=body(bad))
    assert r.status_code == 422 and "NaN" in r.json()["detail"]


def test_too_many_points_is_422(client):
    big = np.random.default_rng(0).normal(size=(60_000, 3)).astype(np.float32)
    r = client.post("/v1/grasp", json=body(big))
    # base64 of 60k points is 960 kB, under the body limit: the point limit answers.
    assert r.status_code == 422 and "limit is 50000" in r.json()["detail"]


def test_body_over_limit_is_413(client):
    r = client.post("/v1/grasp", content=b"x" * 2_100_000,
                    headers={"content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["detail"]


def test_wrong_content_type_is_415(client):
    r = client.post("/v1/grasp", content=b"points=1", headers={"content-type": "text/plain"})
    assert r.status_code == 415


def test_malformed_json_is_422(client):
    r = client.post("/v1/grasp", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


@pytest.mark.parametrize("cloud, reason", [
    (np.zeros((100, 3), np.float32), "no extent"),
    (np.c_[np.linspace(0, 1, 100), np.zeros(100), np.zeros(100)].astype(np.float32), "line"),
    (np.c_[np.random.default_rng(1).random((300, 2)), np.zeros(300)].astype(np.float32), "flat"),
])
def test_degenerate_clouds_are_200_with_a_reason(client, cloud, reason):
    r = client.post("/v1/grasp", json=body(cloud))
    assert r.status_code == 200
    assert r.json()["grasps"] == [] and reason in r.json()["reason"]


def test_auth(settings, planner, mug_cloud):
    s = settings.model_copy(update={"api_key": "s3cret"})
    with TestClient(create_app(s, planners={"igsf": planner})) as c:
        assert c.post("/v1/grasp", json=body(mug_cloud)).status_code == 401
        assert c.post("/v1/grasp", json=body(mug_cloud),
                      headers={"x-api-key": "wrong"}).status_code == 401
        assert c.post("/v1/grasp", json=body(mug_cloud),
                      headers={"x-api-key": "s3cret"}).status_code == 200
        assert c.post("/v1/grasp", json=body(mug_cloud),
                      headers={"authorization": "Bearer s3cret"}).status_code == 200
        assert c.get("/v1/tasks").status_code == 401
        assert c.get("/healthz").status_code == 200  # probes stay open


def test_info_endpoints(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json()["status"] == "ready"
    tasks = client.get("/v1/tasks").json()["tasks"]
    assert tasks["pour"] == ["spout", "rim"] and tasks["handover"] == ["handle", "body"]
    models = client.get("/v1/models").json()
    assert models["default"] == "igsf" and "igsf" in models["models"]
    assert client.get("/v1/model").status_code == 404  # the hidden alias of /v1/models is gone


def test_metrics_count_requests(client, mug_cloud):
    client.post("/v1/grasp", json=body(mug_cloud, mode="random"))
    client.post("/v1/grasp", json={"task": "lift"})
    text = client.get("/metrics").text
    assert 'igsf_requests_total{route="/v1/grasp",status="200"}' in text
    assert 'igsf_requests_total{route="/v1/grasp",status="422"}' in text
    assert "igsf_batch_size_bucket" in text and "igsf_queue_depth" in text


def test_full_queue_is_503_with_retry_after(settings, planner, mug_cloud):
    gate = threading.Event()

    class Slow:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def warmup(self):
            pass

        def plan_batch(self, items):
            gate.wait(10)
            return self.inner.plan_batch(items)

    s = settings.model_copy(update={"max_queue": 1, "max_batch": 1})
    with TestClient(create_app(s, planners={"igsf": Slow(planner)})) as c:
        results = []
        t = threading.Thread(target=lambda: results.append(
            c.post("/v1/grasp", json=body(mug_cloud, mode="random"))))
        t.start()
        import time

        for _ in range(100):  # wait until the first request occupies the queue
            if 'igsf_queue_depth 1.0' in c.get("/metrics").text:
                break
            time.sleep(0.02)
        r = c.post("/v1/grasp", json=body(mug_cloud, mode="random"))
        gate.set()
        t.join(10)
    assert r.status_code == 503 and r.headers["retry-after"] == "1"
    assert results[0].status_code == 200


def test_undecodable_body_is_422(client):
    r = client.post("/v1/grasp", content=b"\xff\xfe\x00junk",
                    headers={"content-type": "application/json"})
    assert r.status_code == 422 and "JSON" in r.json()["detail"]


def test_undeclared_method_is_405_with_allow(client):
    r = client.request("TRACE", "/v1/tasks")
    assert r.status_code == 405 and "GET" in r.headers["allow"]


class _Broken:
    """The planner's metadata, with a plan_batch that fails like a bug would (or refuses
    the input like the planner's own checks do)."""

    def __init__(self, planner, exc):
        self.planner, self.exc = planner, exc

    def __getattr__(self, name):
        return getattr(self.planner, name)

    def plan_batch(self, items):
        return [self.exc for _ in items]


@pytest.mark.parametrize("exc, status, fragment", [
    (RuntimeError("boom"), 500, "planning failed: RuntimeError: boom"),
    (ValueError("points must have shape (M, 3)"), 422, "points must have shape"),
])
def test_a_planner_failure_is_json_with_a_reason(settings, planner, mug_cloud, exc, status,
                                                  fragment, caplog):
    app = create_app(settings, planners={"igsf": _Broken(planner, exc)})
    with TestClient(app) as c:
        r = c.post("/v1/grasp", json=body(mug_cloud))
        assert r.status_code == status
        assert r.headers["content-type"].startswith("application/json")
        assert fragment in r.json()["detail"]
        assert c.get("/readyz").status_code == 200  # one failed request, service still up
    if status == 500:
        assert "planning failed" in caplog.text


# ------------------------------------------------------------------ grippers
def test_grippers_are_listed_with_their_dimensions(client):
    r = client.get("/v1/grippers")
    assert r.status_code == 200
    body = r.json()
    assert body["default"] == "panda"
    g = body["grippers"]["robotiq_2f85"]
    assert g["max_opening"] == 0.085 and g["base_to_centre"] == 0.13 and len(g["palm"]) == 3
    assert body["grippers"]["panda"]["base_to_centre"] == 0.1034


def test_a_gripper_by_name_drives_base_transform(client, mug_cloud):
    r = client.post("/v1/grasp", json=body(mug_cloud, num_grasps=3, gripper="robotiq_2f85",
                                            return_affordance=False))
    assert r.status_code == 200, r.text
    res = GraspResponse.model_validate(r.json())
    assert res.gripper == "robotiq_2f85"
    for g in res.grasps:
        t = np.asarray(g.base_transform)
        np.testing.assert_allclose(t[:3, 3], np.asarray(g.pose[:3]) - 0.13 * t[:3, 2], atol=1e-5)
    r = client.post("/v1/grasp", json=body(mug_cloud, num_grasps=3, return_affordance=False))
    assert r.json()["gripper"] == "panda"


@pytest.mark.parametrize("gripper, fragment", [
    ("nope", "gripper: unknown gripper 'nope'; hosted grippers: panda, robotiq_2f85"),
    ({"name": "g", "max_opening": 0.05, "finger_length": 0.04, "finger_width": -0.02,
      "finger_thickness": 0.01, "palm": [0.1, 0.05, 0.03], "base_to_centre": 0.06},
     "gripper: finger_width: Input should be greater than 0"),
    ({"name": "g", "max_opening": 0.05, "finger_length": 0.04, "finger_width": 0.02,
      "finger_thickness": 0.01, "palm": [0.1, 0.05, 0.0], "base_to_centre": 0.06},
     "gripper: palm: every palm edge must be a finite size"),
])
def test_a_bad_gripper_is_422_naming_the_field(client, mug_cloud, gripper, fragment):
    r = client.post("/v1/grasp", json=body(mug_cloud, gripper=gripper))
    assert r.status_code == 422
    assert fragment in r.json()["detail"]


def test_an_inline_box_gripper_is_planned_for(client, mug_cloud):
    desc = {"name": "narrow", "max_opening": 0.03, "finger_length": 0.04,
            "finger_width": 0.02, "finger_thickness": 0.01, "palm": [0.06, 0.04, 0.03],
            "base_to_centre": 0.05}
    r = client.post("/v1/grasp", json=body(mug_cloud, gripper=desc, mode="random",
                                            num_grasps=4, return_affordance=False))
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["gripper"] == "narrow"
    assert all(g["width"] <= 0.03 for g in res["grasps"])
    assert all(0 < g["opening"] <= 0.03 for g in res["grasps"])  # the gripper's own ladder


def test_igsf_grippers_file(tmp_path, settings, planner):
    from service.settings import Settings

    good = tmp_path / "mine.json"
    good.write_text('[{"name": "mine", "max_opening": 0.05, "finger_length": 0.04, '
                    '"finger_width": 0.02, "finger_thickness": 0.01, '
                    '"palm": [0.1, 0.05, 0.03], "base_to_centre": 0.06}]')
    s = settings.model_copy(update={"grippers": good})
    with TestClient(create_app(s, planners={"igsf": planner})) as c:
        assert "mine" in c.get("/v1/grippers").json()["grippers"]
    bad = tmp_path / "bad.json"
    bad.write_text('[{"name": "bad", "max_opening": -0.05, "finger_length": 0.04, '
                   '"finger_width": 0.02, "finger_thickness": 0.01, '
                   '"palm": [0.1, 0.05, 0.03], "base_to_centre": 0.06}]')
    with pytest.raises(ValueError, match=r"gripper 'bad': max_opening: Input should be greater"):
        Settings(random_init="compact", grippers=bad)
    clash = tmp_path / "clash.json"
    clash.write_text(good.read_text().replace('"mine"', '"panda"'))
    with pytest.raises(ValueError, match="built-in gripper name"):
        Settings(random_init="compact", grippers=clash)
