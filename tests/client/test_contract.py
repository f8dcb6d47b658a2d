"""The contract package: the wire encoding, the exact ``points_b64`` pattern, and the
server-limited request models with the JSON schema they state."""
import base64
import re

import numpy as np
import pytest
from pydantic import ValidationError

from contract import GraspOptions, GraspRequest
from contract.limits import MAX_COORD, MIN_POINTS, MODES, ServerLimits, modes_for
from contract.wire import (
    CloudError, b64_points_pattern, check_cloud, points_from_b64, points_from_bytes,
    points_to_b64, points_to_bytes,
)

LIMITS = ServerLimits(tasks=("pour", "lift"),
                      models={"igsf": MODES, "agnostic": modes_for(False)},
                      default_model="igsf", max_points=500)
Hosted = GraspRequest.for_server(LIMITS)


def cloud(n=100, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32)


def test_bytes_and_base64_round_trip_exactly():
    pts = cloud()
    raw = points_to_bytes(pts)
    assert len(raw) == 12 * len(pts)
    back = points_from_bytes(raw)
    np.testing.assert_array_equal(back, pts)
    assert back.dtype == np.float32 and back.flags.writeable
    np.testing.assert_array_equal(points_from_b64(points_to_b64(pts)), pts)
    with pytest.raises(CloudError, match="not a multiple of 12"):
        points_from_bytes(b"x" * 13)
    with pytest.raises(CloudError, match="shape"):
        points_to_bytes(np.zeros((4, 2)))


def test_check_cloud_says_why():
    assert check_cloud(cloud(), 500) is not None
    with pytest.raises(CloudError, match="at least 64"):
        check_cloud(cloud(10))
    with pytest.raises(CloudError, match="the limit is 50"):
        check_cloud(cloud(64), 50)
    bad = cloud()
    bad[2, 2] = np.inf
    with pytest.raises(CloudError, match="NaN or Inf"):
        check_cloud(bad)
    bad[2, 2] = -1000.5
    with pytest.raises(CloudError, match="send metres"):
        check_cloud(bad)


def _values(rng, n):
    """Float32 values on both sides of every edge the pattern draws."""
    edges = np.array([0.0, -0.0, 1e-40, 511.99997, 512.0, -512.0, 999.99994, 1000.0, -1000.0,
                      1000.0001, -1000.0001, 1024.0, 3e38, np.inf, -np.inf, np.nan], np.float32)
    picks = rng.choice(edges, n)
    uniform = rng.uniform(-1100, 1100, n).astype(np.float32)
    return np.where(rng.random(n) < 0.5, picks, uniform)


def test_the_base64_pattern_accepts_exactly_what_the_service_accepts():
    rx = re.compile(b64_points_pattern(1))
    rng = np.random.default_rng(0)
    for _ in range(3000):
        for raw in (rng.integers(0, 256, 12, dtype=np.uint8).tobytes(),
                    _values(rng, 3).astype("<f4").tobytes()):
            v = np.frombuffer(raw, "<f4")
            accepted = bool(np.isfinite(v).all() and np.abs(v).max() <= MAX_COORD)
            assert bool(rx.fullmatch(base64.b64encode(raw).decode())) == accepted, v


def test_the_base64_pattern_counts_points():
    rx = re.compile(b64_points_pattern())
    assert rx.fullmatch(points_to_b64(cloud(MIN_POINTS)))
    assert not rx.fullmatch(points_to_b64(cloud(MIN_POINTS - 1)))
    assert not rx.fullmatch(points_to_b64(cloud(MIN_POINTS)) + "AAAA")  # not whole points
    assert not rx.fullmatch(points_to_b64(cloud(MIN_POINTS)) + "\n")


def test_a_server_model_limits_task_model_mode_and_size():
    pts = cloud().tolist()
    assert Hosted(points=pts, task="lift", model="agnostic", mode="random").hosted_model == \
        "agnostic"
    assert Hosted(points=pts, task="lift").hosted_model == "igsf"
    for kw, fragment in (({"task": "fly"}, "known tasks: pour, lift"),
                         ({"task": "pour", "model": "x"}, "hosted models: agnostic, igsf"),
                         ({"task": "pour", "model": "agnostic", "mode": "affordance_only"},
                          "modes of model 'agnostic': igsf, igsf_paper, stability_only, random"),
                         ({"task": "pour", "mode": "magic"}, "modes of model 'igsf'")):
        with pytest.raises(ValidationError, match=re.escape(fragment)):
            Hosted(points=pts, **kw)
    with pytest.raises(ValidationError, match="the limit is 500"):
        Hosted(points=cloud(501).tolist(), task="pour")
    # The plain model knows no server: any task, any model, the fixed modes.
    GraspRequest(points=pts, task="fly", model="x")
    with pytest.raises(ValidationError, match="unknown mode 'magic'; modes: igsf"):
        GraspRequest(points=pts, task="pour", mode="magic")


def test_types_are_strict_as_the_schema_says():
    pts = cloud().tolist()
    assert Hosted(points=pts, task="pour", num_grasps=5.0).num_grasps == 5  # a JSON integer
    for kw in ({"num_grasps": 5.5}, {"num_grasps": True}, {"refine": 1},
               {"return_affordance": "yes"}, {"task": 3}):
        with pytest.raises(ValidationError):
            Hosted(points=pts, **{"task": "pour", **kw})
    with pytest.raises(ValidationError):
        Hosted(points=[["1", "2", "3"]] * 70, task="pour")
    with pytest.raises(ValidationError, match="exactly one"):
        Hosted.model_validate({"points": None, "points_b64": points_to_b64(cloud()),
                               "task": "pour"})
    with pytest.raises(ValidationError, match="null"):
        Hosted.model_validate({"points_b64": None, "task": "pour"})


def test_the_json_points_bound_is_checked_before_rounding_to_float32():
    pts = cloud()
    rows = pts.tolist()
    rows[0][0] = 1000.00001  # float32(1000.00001) == 1000.0, within the bound
    with pytest.raises(ValidationError, match="send metres"):
        GraspRequest(points=rows, task="pour")


def test_the_schema_states_the_server_limits():
    schema = Hosted.model_json_schema()
    props = schema["properties"]
    assert props["task"]["enum"] == ["pour", "lift"]
    assert props["model"]["anyOf"][0]["enum"] == ["igsf", "agnostic"]
    assert props["mode"]["anyOf"][0]["enum"] == list(MODES)
    assert props["points"]["minItems"] == MIN_POINTS and props["points"]["maxItems"] == 500
    assert props["points_b64"]["minLength"] == 16 * MIN_POINTS
    assert props["points_b64"]["maxLength"] == 16 * 500
    assert props["points_b64"]["pattern"] == b64_points_pattern()
    assert "default" not in props["points"] and "default" not in props["points_b64"]
    (rule,) = schema["allOf"]  # the task-agnostic model offers fewer modes
    assert rule["if"] == {"required": ["model"], "properties": {"model": {"const": "agnostic"}}}
    assert rule["then"]["properties"]["mode"]["anyOf"][0]["enum"] == list(modes_for(False))
    plain = GraspRequest.model_json_schema()["properties"]
    assert "enum" not in plain["task"] and "maxItems" not in plain["points"]


def test_options_validate_the_fields_without_a_cloud():
    Options = GraspOptions.for_server(LIMITS)
    assert Options(task="pour", num_grasps=3).num_grasps == 3
    with pytest.raises(ValidationError, match="num_grasps"):
        Options(task="pour", num_grasps=-3)
    with pytest.raises(ValidationError, match="extra"):
        Options(task="pour", points=[])


def test_server_limits_refuse_an_unknown_default():
    with pytest.raises(ValueError, match="default model"):
        ServerLimits(tasks=("pour",), models={"a": MODES}, default_model="b")
