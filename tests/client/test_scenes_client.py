"""The client side of scenes (issue 21): a cloud from a depth image with the pixel of
each point, and `up` / `target` / `approach` from Python and from `igsf-client plan`."""
import functools
import json

import httpx
import numpy as np
import pytest

from client import GraspClient, cli
from client.http import scene_fields
from client.io import cloud_from_depth, load_cloud, write_ply
from client.schemas import GraspRequest
from contract.scene import decode_mask, encode_mask

K = np.array([[280.0, 0.0, 159.5], [0.0, 280.0, 119.5], [0.0, 0.0, 1.0]])


def rendered_plane_and_box():
    """A depth image (uint16 mm) of a wall 1 m away and a 10 cm cube face at 0.8 m in
    its middle, the true points of each pixel, and the cube's instance mask."""
    h, w = 240, 320
    rows, cols = np.mgrid[0:h, 0:w]
    z = np.full((h, w), 1.0)
    cube = (np.abs((cols - K[0, 2]) / K[0, 0] * 0.8) < 0.05) & \
           (np.abs((rows - K[1, 2]) / K[1, 1] * 0.8) < 0.05)
    z[cube] = 0.8
    z[0, :5] = 0.0  # no return
    truth = np.stack([(cols - K[0, 2]) / K[0, 0] * z, (rows - K[1, 2]) / K[1, 1] * z, z], -1)
    return np.round(z * 1000).astype(np.uint16), truth, cube


def test_depth_image_back_projects_with_the_intrinsics():
    depth, truth, cube = rendered_plane_and_box()
    dc = cloud_from_depth(depth, K, depth_scale=0.001, mask=cube)
    assert len(dc.points) == depth.size - 5
    r, c = dc.pixels.T
    np.testing.assert_allclose(dc.points, truth[r, c], atol=1e-6)
    assert (dc.index[0, :5] == -1).all()
    np.testing.assert_array_equal(dc.index[r, c], np.arange(len(dc.points)))
    # the instance mask's pixels are the target, and they are the cube's points
    assert len(dc.target) == cube.sum()
    np.testing.assert_allclose(dc.points[dc.target, 2], 0.8, atol=1e-6)


def test_stride_and_pixel_box():
    depth, truth, cube = rendered_plane_and_box()
    rows, cols = np.nonzero(cube)
    box = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    dc = cloud_from_depth(depth, K, depth_scale=0.001, box=box, stride=2)
    assert (dc.pixels % 2 == 0).all()
    assert len(dc.points) == ((depth[::2, ::2] > 0).sum())
    np.testing.assert_allclose(dc.points[dc.target, 2], 0.8, atol=1e-6)
    full = cloud_from_depth(depth, K, depth_scale=0.001, mask=cube, stride=2)
    np.testing.assert_array_equal(full.target, dc.target)


def test_depth_input_is_checked():
    with pytest.raises(ValueError, match="K"):
        cloud_from_depth(np.ones((4, 4)), np.eye(2))
    with pytest.raises(ValueError, match="depth"):
        cloud_from_depth(np.ones(4), K)
    with pytest.raises(ValueError, match="mask"):
        cloud_from_depth(np.ones((4, 4)), K, mask=np.ones((3, 3), bool))


def test_scene_fields_take_arrays_or_contract_dicts():
    mask = np.zeros(100, bool)
    mask[:70] = True
    f = scene_fields(100, up=np.array([0, -1, 0]), target=mask, approach=([0, 0, 1], 60))
    assert f["up"] == [0.0, -1.0, 0.0]
    np.testing.assert_array_equal(decode_mask(f["target"]["mask_b64"]), mask)
    assert f["approach"] == {"direction": [0.0, 0.0, 1.0], "max_angle_deg": 60.0}
    assert scene_fields(100, target=np.arange(70))["target"] == {"indices": list(range(70))}
    assert scene_fields(100, target={"box": {"center": [0] * 3, "size": [1] * 3}})["target"]
    assert scene_fields(100) == {}
    with pytest.raises(ValueError, match="one value per point"):
        scene_fields(100, target=np.ones(99, bool))


class Echo:
    def __init__(self):
        self.bodies = []

    def __call__(self, request):
        self.bodies.append(json.loads(request.content))
        return httpx.Response(200, json={
            "grasps": [], "task": "handover", "frame": {"up": [0, 0, 1], "up_source": "given"},
            "model": {"name": "m", "version": "1", "sha256": "0" * 16},
            "timing_ms": {"preprocess": 0, "inference": 0, "refine": 0, "total": 0}})


def test_plan_sends_up_target_approach():
    echo = Echo()
    pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    with GraspClient(transport=httpx.MockTransport(echo)) as c:
        res = c.plan(pts, "handover", up=[0, 0, 2], target=np.arange(80),
                     approach=([1, 0, 0], 45.0))
    sent = GraspRequest.model_validate(echo.bodies[-1])
    assert sent.up == [0.0, 0.0, 1.0] and len(sent.target_points()) == 80
    assert sent.approach.max_angle_deg == 45.0
    np.testing.assert_array_equal(res.up, [0, 0, 1])


def test_plan_sends_reach_from_a_transform_or_a_position():
    from model.geometry import random_rotations

    echo = Echo()
    pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    base = np.eye(4)
    base[:3, :3] = random_rotations(1, np.random.default_rng(3))[0]
    base[:3, 3] = [0.1, -0.2, 0.3]
    with GraspClient(transport=httpx.MockTransport(echo)) as c:
        c.plan(pts, "handover", reach=("panda", base))
        sent = GraspRequest.model_validate(echo.bodies[-1])
        np.testing.assert_allclose(sent.reach.base.matrix(), base, atol=1e-9)
        c.plan(pts, "handover", reach=("panda", [0.5, 0, 0]))
    assert echo.bodies[-1]["reach"] == {"robot": "panda", "base": {"position": [0.5, 0.0, 0.0]}}


@pytest.fixture
def echo_cli(monkeypatch):
    echo = Echo()
    monkeypatch.setattr(cli, "GraspClient",
                        functools.partial(GraspClient, transport=httpx.MockTransport(echo)))
    monkeypatch.delenv("IGSF_SERVER", raising=False)
    return echo


def test_cli_flags_become_the_fields(echo_cli, tmp_path):
    pts = np.random.default_rng(1).normal(scale=0.05, size=(200, 3)).astype(np.float32)
    pts[3] = np.nan  # dropped: the indices file counts the file's rows
    path = write_ply(tmp_path / "scene.ply", pts)
    idx = tmp_path / "mug.txt"
    idx.write_text(" ".join(str(i) for i in range(4, 104)))
    assert cli.main(["plan", str(path), "--task", "handover", "--up=0,-1,0",
                     "--target-indices", str(idx), "--approach", "0,0,1,60",
                     "--reach-base", "0.5,0,0"]) == 0
    body = echo_cli.bodies[-1]
    assert body["up"] == [0.0, -1.0, 0.0]
    assert body["target"] == {"indices": list(range(3, 103))}  # row 4 is point 3
    assert body["approach"] == {"direction": [0.0, 0.0, 1.0], "max_angle_deg": 60.0}
    assert body["reach"] == {"robot": "panda", "base": {"position": [0.5, 0.0, 0.0]}}
    assert cli.main(["plan", str(path), "--task", "handover",
                     "--target-box", "0,0,0,1,1,1,1,0,0,0"]) == 0
    assert echo_cli.bodies[-1]["target"] == {"box": {"center": [0.0] * 3, "size": [1.0] * 3,
                                                     "quat": [1.0, 0.0, 0.0, 0.0]}}
    cf = load_cloud(path)
    with pytest.raises(ValueError, match="dropped"):
        cf.indices_of_rows([3])


def test_cli_bad_target_flags_exit_2(echo_cli, tmp_path, capsys):
    path = write_ply(tmp_path / "c.ply", np.zeros((100, 3), np.float32) + np.arange(100)[:, None])
    idx = tmp_path / "i.txt"
    idx.write_text("1 2 500")
    assert cli.main(["plan", str(path), "--task", "handover", "--target-indices",
                     str(idx)]) == 2
    assert "--target-indices" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.main(["plan", str(path), "--task", "handover", "--approach", "0,0,1"])
    assert exc.value.code == 2


def test_the_mask_pattern_is_exactly_base64_of_zeros_and_ones():
    import base64
    import re

    from contract.schemas import MASK_PATTERN

    rng = np.random.default_rng(0)
    for n in range(0, 12):
        ok = encode_mask(rng.random(n) < 0.5)
        assert re.fullmatch(MASK_PATTERN, ok), ok
        bad = rng.integers(0, 256, n).astype(np.uint8)
        if n and bad.max() > 1:
            assert not re.fullmatch(MASK_PATTERN, base64.b64encode(bad.tobytes()).decode())
