"""`up`, `target`, `approach` and `reach` at the edge (issue 21): every bad one is a 422 naming
its field; the three target selections give the same answer; the answer's frame."""
import base64

import numpy as np
import pytest
from fastapi.testclient import TestClient

from contract import GraspRequest
from contract.limits import MIN_POINTS
from contract.scene import encode_mask
from service.app import create_app


@pytest.fixture(scope="module")
def client():
    from model.planner import Planner
    from service.settings import Settings

    settings = Settings(random_init="compact", grpc_port=0, max_queue=8, max_batch=4,
                        batch_wait_ms=2.0, max_points=50_000, max_body_bytes=4_000_000,
                        worker_mode="thread")
    with TestClient(create_app(settings, planners={"igsf": Planner.random_init(
            "compact", seed=0)})) as c:
        yield c


@pytest.fixture(scope="module")
def scene(mug_cloud):
    """The mug (rows first) on a 30 cm table at z = 0."""
    g = np.arange(-0.15, 0.15 + 1e-9, 0.006)
    xx, yy = np.meshgrid(g, g)
    tab = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1).astype(np.float32)
    return np.concatenate([mug_cloud, tab]), len(mug_cloud)


def body(cloud, **kw):
    return {"points_b64": GraspRequest.encode_points(cloud), "task": "handover",
            "num_grasps": 3, "return_affordance": False, **kw}


def mug_box(scene):
    pts, n = scene
    lo, hi = pts[:n].min(0), pts[:n].max(0)
    lo[2] = max(lo[2], 0.002)  # above the table
    return {"center": ((lo + hi) / 2).tolist(), "size": (hi - lo + 2e-4).tolist()}


def bad_cases(scene):
    pts, n = scene
    m = len(pts)
    ok_idx = list(range(n))
    return [
        ({"up": [0, 0, 0]}, "up"),
        ({"up": [0, 0]}, "up"),
        ({"target": {"indices": ok_idx[:-1] + [m]}}, "target.indices"),
        ({"target": {"indices": [-1] + ok_idx}}, "target.indices"),
        ({"target": {"indices": [0] + ok_idx}}, "target.indices"),
        ({"target": {"indices": ok_idx[:MIN_POINTS - 1]}}, "target.indices"),
        ({"target": {"mask_b64": encode_mask(np.ones(m - 1, bool))}}, "target.mask_b64"),
        ({"target": {"mask_b64": base64.b64encode(np.full(m, 2, np.uint8).tobytes()).decode()}},
         "target.mask_b64"),
        ({"target": {"mask_b64": "%%%"}}, "target.mask_b64"),
        ({"target": {"box": {"center": [5, 5, 5], "size": [0.1, 0.1, 0.1]}}}, "target.box"),
        ({"target": {"box": {"center": [0, 0, 0.05], "size": [0.1, 0.1, -1]}}},
         "target.box.size"),
        ({"target": {"box": {"center": [0, 0, 0.05], "size": [0.1, 0.1, 0.1],
                             "quat": [0, 0, 0, 0]}}}, "target.box.quat"),
        ({"target": {"box": {"center": [0.0, 0.0, 0.0005], "size": [0.001] * 3}}},
         "target.box"),  # a box with a point or two: fewer than the minimum
        ({"target": {"indices": ok_idx, "box": mug_box(scene)}}, "target"),
        ({"target": {}}, "target"),
        ({"approach": {"direction": [0, 0, 1], "max_angle_deg": 0}}, "approach.max_angle_deg"),
        ({"approach": {"direction": [0, 0, 1], "max_angle_deg": 180.5}},
         "approach.max_angle_deg"),
        ({"approach": {"direction": [0, 0, 0], "max_angle_deg": 30}}, "approach.direction"),
        ({"reach": {"robot": "ur5", "base": {"position": [0, 0, 0]}}}, "reach.robot"),
        ({"reach": {"robot": "panda"}}, "reach.base"),
        ({"reach": {"robot": "panda", "base": {"position": [0, 0]}}}, "reach.base.position"),
        ({"reach": {"robot": "panda", "base": {"position": [0, 0, 0], "quat": [0, 0, 0, 0]}}},
         "reach.base.quat"),
        ({"reach": {"robot": "panda", "base": {"position": [0, 0, 0]}, "arm": 1}}, "reach.arm"),
    ]


def test_every_bad_scene_field_is_a_422_naming_it(client, scene):
    pts, _ = scene
    for fields, name in bad_cases(scene):
        r = client.post("/v1/grasp", json=body(pts, **fields))
        assert r.status_code == 422, (fields, r.text)
        detail = r.json()["detail"]
        assert detail.startswith(name + ":") or f"; {name}:" in detail, (name, detail)


def test_non_finite_up_is_a_422(client, scene):
    text = '{"points_b64": "%s", "task": "handover", "up": [0, NaN, 1]}' % (
        GraspRequest.encode_points(scene[0]))
    r = client.post("/v1/grasp", content=text, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "up" in r.json()["detail"], r.text


def test_box_mask_and_indices_give_the_same_answer(client, scene):
    pts, n = scene
    mask = np.zeros(len(pts), bool)
    mask[:n] = True
    answers = [client.post("/v1/grasp", json=body(pts, up=[0, 0, 1], target=t)).json()
               for t in ({"indices": list(range(n))}, {"mask_b64": encode_mask(mask)},
                         {"box": mug_box(scene)})]
    assert all("grasps" in a for a in answers), answers
    assert answers[0]["grasps"] == answers[1]["grasps"] == answers[2]["grasps"]
    assert answers[0]["frame"] == {"up": [0.0, 0.0, 1.0], "up_source": "given"}


def test_the_frame_says_which_up(client, scene):
    pts, n = scene
    plain = client.post("/v1/grasp", json=body(pts[:n])).json()
    assert plain["frame"] == {"up": [0.0, 0.0, 1.0], "up_source": "default"}
    est = client.post("/v1/grasp", json=body(pts, target={"indices": list(range(n))})).json()
    assert est["frame"]["up_source"] == "estimated"
    assert np.rad2deg(np.arccos(min(1.0, est["frame"]["up"][2]))) < 2.0
    given = client.post("/v1/grasp", json=body(pts[:n], up=[0, 0, 5])).json()
    assert given["frame"] == {"up": [0.0, 0.0, 1.0], "up_source": "given"}
    assert given["grasps"] == plain["grasps"]


def test_reach_keeps_grasps_the_arm_reaches(mug_cloud):
    """The shipped weights, the mug 0.55 m in front of a Panda's base: without `reach`
    some top grasps are out of the arm's reach, with it none is; with the base 3 m away
    nothing is reached, and the answer says why."""
    from pathlib import Path

    from model.geometry import pose_to_matrix
    from model.planner import Planner
    from model.reach import robot_model
    from service.settings import Settings

    weights = Path(__file__).resolve().parents[2] / "model/weights/igsf_compact.safetensors"
    settings = Settings(grpc_port=0, worker_mode="thread")
    shifted = mug_cloud + np.float32([0.55, 0.0, 0.0])
    reached = robot_model("panda").reachable

    def poses(r):
        assert r.status_code == 200, r.text
        return pose_to_matrix(np.array([g["pose"] for g in r.json()["grasps"]]).reshape(-1, 7))

    with TestClient(create_app(settings, planners={"igsf": Planner.from_weights(weights)})) as c:
        near = {"robot": "panda", "base": {"position": [0, 0, 0]}}
        assert not reached(poses(c.post("/v1/grasp", json=body(shifted, num_grasps=10)))).all()
        got = poses(c.post("/v1/grasp", json=body(shifted, num_grasps=10, reach=near)))
        assert len(got) == 10 and reached(got).all()
        far = {"robot": "panda", "base": {"position": [-2.5, 0, 0], "quat": [1, 0, 0, 0]}}
        r = c.post("/v1/grasp", json=body(shifted, reach=far))
        assert len(poses(r)) == 0 and r.json()["reason"], r.text


def test_grpc_takes_the_same_fields(scene):
    """The proto request's up, target, approach and reach, validated like HTTP's."""
    from contract.limits import MODES, ServerLimits
    from contract.proto import igsf_pb2
    from contract.schemas import GraspOptions
    from service.errors import ApiError
    from service.grpc_server import request_from_proto

    pts, n = scene

    class Svc:  # what request_from_proto reads of a PlanService
        limits = ServerLimits(tasks=("handover",), models={"igsf": MODES},
                              default_model="igsf")
        options_model = GraspOptions.for_server(limits)

    msg = igsf_pb2.PlanRequest(points_f32=pts.astype("<f4").tobytes(), task="handover")
    msg.up.extend([0, 0, 2])
    msg.target.mask = np.r_[np.ones(n), np.zeros(len(pts) - n)].astype(np.uint8).tobytes()
    msg.approach.direction.extend([0, 0, -1])
    msg.approach.max_angle_deg = 45
    opts, cloud, target = request_from_proto(msg, Svc)
    assert opts.up == [0.0, 0.0, 1.0] and opts.approach.max_angle_deg == 45
    assert opts.reach is None
    msg.reach.robot = "panda"
    msg.reach.base_position.extend([0.1, 0.2, 0.3])
    opts, _, _ = request_from_proto(msg, Svc)
    assert opts.reach.robot == "panda" and opts.reach.base.position == [0.1, 0.2, 0.3]
    assert opts.reach.base.quat is None
    msg.reach.base_quat.extend([0, 0, 0, 2])
    opts, _, _ = request_from_proto(msg, Svc)
    assert opts.reach.base.quat == [0.0, 0.0, 0.0, 1.0]
    msg.reach.robot = "ur5"
    with pytest.raises(ApiError, match="reach.robot"):
        request_from_proto(msg, Svc)
    msg.ClearField("reach")
    np.testing.assert_array_equal(target, np.arange(n))
    msg.target.mask = b"\x01" * 3
    with pytest.raises(ApiError, match="target.mask_b64"):
        request_from_proto(msg, Svc)
    msg.target.indices.values.extend([0, 0])
    with pytest.raises(ApiError, match="target.indices"):
        request_from_proto(msg, Svc)


def test_indices_as_integral_floats_and_huge_ones(client, scene):
    pts, n = scene
    r = client.post("/v1/grasp", json=body(pts, target={"indices": [float(i) for i in range(n)]}))
    assert r.status_code == 200, r.text
    r = client.post("/v1/grasp", json=body(pts, target={"indices": [10**30] + list(range(70))}))
    assert r.status_code == 422 and r.json()["detail"].startswith("target.indices:"), r.text
