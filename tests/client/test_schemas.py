import base64

import numpy as np
import pytest
from pydantic import ValidationError

from contract.schemas import GraspRequest


def cloud(n=100, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)).astype(np.float32)


def test_base64_round_trip_is_exact():
    pts = cloud()
    req = GraspRequest(points_b64=GraspRequest.encode_points(pts), task="pour")
    np.testing.assert_array_equal(req.cloud(), pts)


def test_json_points_match_base64():
    pts = cloud()
    a = GraspRequest(points=pts.tolist(), task="lift").cloud()
    b = GraspRequest(points_b64=GraspRequest.encode_points(pts), task="lift").cloud()
    np.testing.assert_array_equal(a, b)


def test_exactly_one_cloud_field():
    with pytest.raises(ValidationError, match="exactly one"):
        GraspRequest(task="pour")
    with pytest.raises(ValidationError, match="exactly one"):
        GraspRequest(points=[[0, 0, 0]], points_b64="AAAA", task="pour")


@pytest.mark.parametrize("n", [0, -3, 101])
def test_num_grasps_range(n):
    with pytest.raises(ValidationError, match="num_grasps"):
        GraspRequest(points=[[0, 0, 0]], task="pour", num_grasps=n)


def test_bad_clouds_say_why():
    with pytest.raises(ValueError, match="multiple of 12"):
        GraspRequest(points_b64=base64.b64encode(b"x" * 13).decode(), task="pour").cloud()
    with pytest.raises(ValueError, match="not valid base64"):
        GraspRequest(points_b64="@@@", task="pour").cloud()
    with pytest.raises(ValueError, match="at least 64"):
        GraspRequest(points=cloud(10).tolist(), task="pour").cloud()
    bad = cloud()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        GraspRequest(points_b64=GraspRequest.encode_points(bad), task="pour").cloud()
    with pytest.raises(ValueError, match=r"points\[1\] has 2 values"):
        GraspRequest(points=[[0, 0, 0], [1, 2]] + [[0, 0, 0]] * 70, task="pour").cloud()


def test_unknown_fields_rejected():
    with pytest.raises(ValidationError, match="extra"):
        GraspRequest(points=[[0, 0, 0]], task="pour", colour="red")


def test_coordinates_beyond_a_kilometre_rejected():
    pts = cloud()
    pts[0, 0] = 5e4
    with pytest.raises(ValueError, match="send metres"):
        GraspRequest(points_b64=GraspRequest.encode_points(pts), task="pour").cloud()


def test_schema_says_exactly_one_cloud_field():
    schema = GraspRequest.model_json_schema()
    assert schema["oneOf"] == [{"required": ["points"]}, {"required": ["points_b64"]}]
    assert schema["properties"]["points"]["items"]["minItems"] == 3
