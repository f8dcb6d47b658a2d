"""Scenes and frames (issue 21): a cloud sent tilted with its `up` plans as the upright
one does; a target in a scene plans on its points with the rest as obstacles; the
support plane and `up` estimated from a table; the approach cone."""
import numpy as np
import pytest

from contract.scene import box_mask, encode_mask, select_target
from model.geometry import pose_to_matrix, rotation_angle_between
from model.gripper import PandaHand
from model.pipeline.frame import APPROACH_STEPS, estimate_up, rotation_to_z
from model.planner import Planner

WEIGHTS = "model/weights/igsf_compact.safetensors"


@pytest.fixture(scope="module")
def planner():
    from pathlib import Path

    return Planner.from_weights(Path(__file__).resolve().parents[2] / WEIGHTS)


@pytest.fixture(scope="module")
def mug():
    """A partial view of the first test mug, object frame (z up, standing on z = 0)."""
    from model.data.objects import build, split_specs
    from model.data.views import DEFAULT_INTRINSICS, random_camera, render_view

    obj = build(split_specs("test")[0])
    rng = np.random.default_rng(0)
    cam = random_camera(rng, target=(0.0, 0.0, 0.05))
    return render_view(obj, cam, DEFAULT_INTRINSICS, rng=rng).points.astype(np.float32)


def table(half=0.2, step=0.005, z=0.0):
    g = np.arange(-half, half + 1e-9, step)
    xx, yy = np.meshgrid(g, g)
    return np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)], 1).astype(np.float32)


def random_up(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def top_pose(out):
    assert len(out), out.reason
    return pose_to_matrix(out.poses[:1])[0]


def assert_same_pose(a, b, mm=2.0, deg=2.0):
    assert np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1000 <= mm
    assert np.rad2deg(rotation_angle_between(a[None, :3, :3], b[None, :3, :3]))[0] <= deg


def test_rotation_to_z_takes_up_to_z():
    rng = np.random.default_rng(1)
    for u in [random_up(rng) for _ in range(20)] + [np.array([0, 0, -1.0]),
                                                      np.array([0, 0, 1.0])]:
        r = rotation_to_z(u)
        np.testing.assert_allclose(r @ u, [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_tilted_cloud_with_its_up_gives_the_upright_plan_back(planner, mug, seed):
    """The cloud tilted so that +z becomes `up` (a camera's frame needs no more: the
    gravity frame is the smallest turn of `up` onto +z), sent with `up`: the same top
    grasp, in the sent frame, within 2 mm and 2 degrees."""
    up = random_up(np.random.default_rng(seed))
    tilt = rotation_to_z(up).T  # z -> up
    ref = top_pose(planner.plan(mug, "handover", num_grasps=3))
    out = planner.plan((mug.astype(np.float64) @ tilt.T).astype(np.float32), "handover",
                       num_grasps=3, up=up * 3.0)
    assert out.up_source == "given"
    np.testing.assert_allclose(out.up, up, atol=1e-9)
    got = top_pose(out)
    back = np.eye(4)
    back[:3, :3] = tilt.T
    assert_same_pose(back @ got, ref)


def test_any_rotation_answers_in_the_sent_frame(planner, mug):
    """A rotation with a turn about `up` too: the answer is the gravity frame's plan
    mapped back into the frame the cloud came in."""
    from model.geometry import random_rotations

    rot = random_rotations(1, np.random.default_rng(5))[0]
    sent = (mug.astype(np.float64) @ rot.T).astype(np.float32)
    up = rot[:, 2]
    out = planner.plan(sent, "drink", num_grasps=3, up=up)
    g = rotation_to_z(up)
    upright = planner.plan((sent.astype(np.float64) @ g.T).astype(np.float32), "drink",
                           num_grasps=3)
    back = np.eye(4)
    back[:3, :3] = g.T
    assert_same_pose(top_pose(out), back @ top_pose(upright), mm=0.01, deg=0.01)
    np.testing.assert_allclose(out.points, (upright.points.astype(np.float64) @ g),
                               atol=1e-5)


def test_up_plus_z_is_the_plan_without_up(planner, mug):
    a = planner.plan(mug, "handover", num_grasps=4)
    b = planner.plan(mug, "handover", num_grasps=4, up=np.array([0.0, 0.0, 2.0]))
    np.testing.assert_array_equal(a.poses, b.poses)
    assert (a.up_source, b.up_source) == ("default", "given")


def blocker_scene(planner, mug):
    """The mug on a table, and a box placed on the way in of the mug-alone top grasp (its
    hand backed off 6 cm), kept 1 cm clear of the mug."""
    alone = planner.plan(mug, "handover", num_grasps=1)
    t = top_pose(alone)
    centre = t[:3, 3] - 0.06 * t[:3, 2]
    g = np.linspace(-0.03, 0.03, 13)
    box = np.array([(x, y, z) for x in g for y in g for z in g]) + centre
    d = np.linalg.norm(box[:, None] - mug[None].astype(np.float64), axis=2).min(1)
    box = box[(d > 0.01) & (box[:, 2] > 0.003)].astype(np.float32)
    assert len(box) > 50
    tab = table()
    scene = np.concatenate([mug, box, tab])
    return scene, np.arange(len(mug)), np.concatenate([box, tab]), t


def test_a_grasp_that_meets_a_neighbour_is_never_returned(planner, mug):
    scene, idx, obstacles, blocked = blocker_scene(planner, mug)
    hand = PandaHand()
    assert hand.collides_with_points(blocked[None], obstacles).any() or any(
        hand.collides_with_points(_back(blocked[None], d), obstacles).any()
        for d in APPROACH_STEPS)
    out = planner.plan(scene, "handover", num_grasps=5, target=idx, up=np.array([0, 0, 1.0]))
    assert len(out), out.reason
    poses = pose_to_matrix(out.poses)
    assert not hand.collides_with_points(poses, obstacles, width=0.08).any()
    for d in APPROACH_STEPS:
        assert not hand.collides_with_points(_back(poses, d), obstacles, width=0.08).any()
    # the points the network saw are the mug's
    assert np.abs(out.points[:, 2]).max() < 0.2 and out.points[:, 2].min() > 0.0


def _back(poses, d):
    p = poses.copy()
    p[:, :3, 3] -= d * p[:, :3, 2]
    return p


def test_box_mask_and_indices_select_the_same_target(planner, mug):
    scene, idx, _, _ = blocker_scene(planner, mug)
    lo, hi = mug.min(0), mug.max(0)
    mask = np.zeros(len(scene), bool)
    mask[idx] = True
    sel_i = select_target(scene, indices=idx.tolist())
    sel_m = select_target(scene, mask_b64=encode_mask(mask))
    box = {"center": ((lo + hi) / 2).tolist(), "size": (hi - lo + 1e-4).tolist()}
    in_box = box_mask(scene, **box)
    # the box holds the mug and, at most, points of the neighbour that reach into it
    assert in_box[idx].all()
    sel_b = select_target(scene, box=box)
    np.testing.assert_array_equal(sel_i, sel_m)
    if len(sel_b) == len(sel_i):
        np.testing.assert_array_equal(sel_i, sel_b)
    a = planner.plan(scene, "drink", num_grasps=3, target=sel_i)
    b = planner.plan(scene, "drink", num_grasps=3, target=sel_m)
    np.testing.assert_array_equal(a.poses, b.poses)


def test_up_estimated_from_the_table_within_two_degrees(planner, mug):
    rng = np.random.default_rng(3)
    scene = np.concatenate([mug, table()]).astype(np.float64)
    scene += rng.normal(scale=0.001, size=scene.shape)  # 1 mm sensor noise
    for _ in range(3):
        up = random_up(rng)
        tilt = rotation_to_z(up).T
        sent = (scene @ tilt.T).astype(np.float32)
        est = estimate_up(sent[len(mug):], sent[:len(mug)].mean(0))
        assert np.rad2deg(np.arccos(np.clip(est @ up, -1, 1))) < 2.0
    out = planner.plan(sent, "handover", num_grasps=3, target=np.arange(len(mug)))
    assert out.up_source == "estimated"
    assert np.rad2deg(np.arccos(np.clip(out.up @ up, -1, 1))) < 2.0
    assert len(out), out.reason


def test_the_approach_cone_keeps_only_grasps_inside_it(planner, mug):
    free = planner.plan(mug, "handover", num_grasps=10)
    z = pose_to_matrix(free.poses)[:, :3, 2]
    d = z[0]  # a cone of 30 degrees about the top grasp's approach
    out = planner.plan(mug, "handover", num_grasps=10, approach=(d * 2, 30.0))
    assert len(out)
    za = pose_to_matrix(out.poses)[:, :3, 2]
    assert (np.rad2deg(np.arccos(np.clip(za @ d, -1, 1))) <= 30.0 + 1e-6).all()
    wide = planner.plan(mug, "handover", num_grasps=10, approach=(d, 180.0))
    assert len(wide) == len(free)


def test_direct_callers_get_the_same_refusals(planner, mug):
    with pytest.raises(ValueError, match="up"):
        planner.plan(mug, "handover", up=np.zeros(3))
    with pytest.raises(ValueError, match="target.indices"):
        planner.plan(mug, "handover", target=np.array([len(mug)] * 70))
    with pytest.raises(ValueError, match="approach.max_angle_deg"):
        planner.plan(mug, "handover", approach=(np.array([0, 0, 1.0]), 0.0))


def test_facing_turns_the_direction_to_the_cloud_onto_plus_x():
    """``facing``: after it, the horizontal direction from the sent frame's origin to the
    centroid is +x, and up stays +z; a cloud centred on the origin keeps its heading."""
    from model.pipeline.frame import facing

    rng = np.random.default_rng(2)
    for _ in range(20):
        up = random_up(rng)
        c = rng.normal(size=3)
        r = facing(rotation_to_z(up), c)
        np.testing.assert_allclose(r @ up, [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        g = r @ c
        assert g[0] > 0 and abs(g[1]) < 1e-12
    base = rotation_to_z(np.array([0.0, 0.2, 1.0]))
    assert facing(base, np.array([0.01, -0.02, 0.03])) is base


def test_an_object_anywhere_around_the_origin_gets_the_same_grasps(planner, mug):
    """The same view of the mug 0.5 m from the frame's origin, at two headings around
    it (a robot's base frame, the object moved round it): the network sees it from the
    same side both times, so the grasps are the same, turned with it."""
    from model.geometry import matrix_to_pose

    def around(theta):
        c, s = np.cos(theta), np.sin(theta)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    placed = mug.astype(np.float64) + [0.5, 0.0, 0.0]
    outs = []
    for theta in (0.0, 2.0):
        rz = around(theta)
        out = planner.plan((placed @ rz.T).astype(np.float32), "handover", num_grasps=4)
        back = pose_to_matrix(out.poses)
        back[:, :3, :] = np.einsum("ij,kjl->kil", rz.T, back[:, :3, :])
        outs.append(matrix_to_pose(back))
    for a, b in zip(*outs, strict=True):
        assert_same_pose(pose_to_matrix(a), pose_to_matrix(b), mm=1.0, deg=1.0)


def test_facing_an_approach_turns_its_horizontal_part_onto_plus_x():
    """``facing_approach``: up stays +z and the direction's horizontal part becomes +x;
    a direction about vertical gives no heading."""
    from model.pipeline.frame import facing_approach

    rng = np.random.default_rng(3)
    for _ in range(20):
        up, d = random_up(rng), rng.normal(size=3)
        base = rotation_to_z(up)
        if np.hypot(*(base @ d / np.linalg.norm(d))[:2]) < 0.1:
            continue
        r = facing_approach(base, d)
        np.testing.assert_allclose(r @ up, [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        g = r @ d
        assert g[0] > 0 and abs(g[1]) < 1e-12
    assert facing_approach(np.eye(3), np.array([0.01, 0.0, -1.0])) is None


def test_the_same_approach_in_any_frame_gets_the_same_grasps(planner, mug):
    """The mug 0.5 m from a robot's base, sent in the base frame and in a camera's frame
    (any rotation and offset), each time with `up` and the same physical approach (a
    cone of 180°, which keeps every grasp): the network sees it from the approach's side
    both times, so the grasps are the same, mapped back. Without the approach the camera
    frame's cloud is seen from the camera (its frame's origin), and the grasps differ."""
    from model.geometry import random_rotations

    placed = mug.astype(np.float64) + [0.5, 0.1, 0.0]
    d = np.array([1.0, 0.2, -0.6])  # from the robot's side, tilted down
    ref = planner.plan(placed.astype(np.float32), "handover", num_grasps=4,
                       up=np.array([0.0, 0.0, 1.0]), approach=(d, 180.0))
    rot = random_rotations(1, np.random.default_rng(8))[0]
    shift = np.array([0.3, -0.2, 0.9])
    sent = (placed @ rot.T + shift).astype(np.float32)
    to_world = np.eye(4)
    to_world[:3, :3], to_world[:3, 3] = rot.T, -rot.T @ shift
    out = planner.plan(sent, "handover", num_grasps=4, up=rot[:, 2], approach=(rot @ d, 180.0))
    assert len(out) == len(ref) > 0
    for a, b in zip(pose_to_matrix(out.poses), pose_to_matrix(ref.poses), strict=True):
        assert_same_pose(to_world @ a, b, mm=1.0, deg=1.0)
    free = planner.plan(sent, "handover", num_grasps=4, up=rot[:, 2])
    assert not np.allclose(to_world @ top_pose(free), top_pose(ref), atol=1e-3)
