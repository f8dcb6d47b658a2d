"""Gripper descriptions and the grippers built from them: validation with readable
errors; the Panda through the new path is the old class; a box gripper's collision,
closing-region and width checks; the planner drops grasps wider than the gripper opens
and moves base_transform by the gripper's own offset."""
from __future__ import annotations

import json
from copy import copy

import numpy as np
import pytest
import trimesh
from pydantic import ValidationError

from contract.gripper import (
    GripperDescription, GripperFileError, builtin_grippers, load_gripper_file,
    request_gripper,
)
from model.geometry import random_rotations
from model.gripper import BoxGripper, MeshGripper, PandaHand, build_gripper

BOX = dict(name="small", max_opening=0.04, finger_length=0.05, finger_width=0.02,
           finger_thickness=0.01, palm=[0.08, 0.04, 0.03], base_to_centre=0.06)


def _poses(rng, n, spread=0.05):
    t = np.tile(np.eye(4), (n, 1, 1))
    t[:, :3, :3] = random_rotations(n, rng)
    t[:, :3, 3] = rng.uniform(-spread, spread, (n, 3))
    return t


# ------------------------------------------------------------------ descriptions
def test_builtins_ship_panda_and_the_2f85():
    g = builtin_grippers()
    assert {"panda", "robotiq_2f85"} <= set(g)
    assert g["robotiq_2f85"].max_opening == 0.085 and g["robotiq_2f85"].source
    assert g["panda"].base_to_centre == 0.1034 and g["panda"].mesh == "franka_panda"


@pytest.mark.parametrize("field, value, fragment", [
    ("finger_width", -0.01, "greater than 0"),
    ("max_opening", 0.0, "greater than 0"),
    ("finger_length", float("nan"), "finite"),
    ("palm", [0.08, 0.0, 0.03], "palm edge"),
    ("base_to_centre", 0.02, "palm"),          # the palm would reach past the centre
    ("finger_length", 0.01, "do not reach"),   # the tips stop short of the centre
    ("name", "a b", "letters"),
])
def test_a_bad_description_says_which_field(field, value, fragment):
    with pytest.raises(ValidationError, match=fragment):
        GripperDescription(**{**BOX, field: value})


def test_a_request_borne_description_is_one_line_and_has_no_mesh():
    with pytest.raises(ValueError, match=r"^finger_thickness: Input should be greater than 0$"):
        request_gripper({**BOX, "finger_thickness": -0.001})
    with pytest.raises(ValueError, match="mesh"):
        request_gripper({**BOX, "mesh": "/etc"})
    assert request_gripper(BOX).max_opening == 0.04


def test_gripper_files(tmp_path):
    good = tmp_path / "g.json"
    good.write_text(json.dumps({"grippers": [BOX]}))
    assert load_gripper_file(good)["small"].finger_length == 0.05
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{**BOX, "palm": [0.08, -0.04, 0.03]}]))
    with pytest.raises(GripperFileError, match=r"bad.json, gripper 'small': palm: .*palm edge"):
        load_gripper_file(bad)
    twice = tmp_path / "twice.json"
    twice.write_text(json.dumps([BOX, BOX]))
    with pytest.raises(GripperFileError, match="twice"):
        load_gripper_file(twice)
    nomesh = tmp_path / "m.json"
    nomesh.write_text(json.dumps([{**BOX, "mesh": "nowhere"}]))
    with pytest.raises(GripperFileError, match="lacks palm.obj"):
        load_gripper_file(nomesh)
    (tmp_path / "x.json").write_text("{")
    with pytest.raises(GripperFileError, match="not JSON"):
        load_gripper_file(tmp_path / "x.json")


# ------------------------------------------------------------------ the Panda
def test_the_panda_through_its_description_is_the_old_hand():
    old, new = PandaHand(), build_gripper(builtin_grippers()["panda"])
    assert isinstance(new, PandaHand) and new.name == "panda"
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.3, 0.3, size=(300, 3))
    poses = _poses(rng, 200)
    widths = rng.uniform(0.0, 0.08, 200)
    hit = old.collides_with_points(poses, pts, width=widths)
    assert 0 < hit.sum() < len(hit)  # the poses test both outcomes
    np.testing.assert_array_equal(hit, new.collides_with_points(poses, pts, width=widths))
    np.testing.assert_array_equal(old.collides_with_points(poses, pts),
                                  new.collides_with_points(poses, pts))
    up = np.array([0.0, 0.6, 0.8])
    np.testing.assert_array_equal(old.lowest_along(poses, up), new.lowest_along(poses, up))
    np.testing.assert_array_equal(old.points_between_fingers(poses, pts, width=widths),
                                  new.points_between_fingers(poses, pts, width=widths))
    np.testing.assert_array_equal(old.outline(poses), new.outline(poses))
    np.testing.assert_array_equal(old.hull_vertices(0.05), new.hull_vertices(0.05))
    assert (new.max_opening, new.depth, new.pad_half_length) == (0.08, 0.1034, 0.01)


# ------------------------------------------------------------------ a box gripper
def test_box_gripper_geometry():
    g = BoxGripper(GripperDescription(**BOX))
    assert (g.max_opening, g.depth) == (0.04, 0.06)
    # fully open: the inner faces at ±0.02, the outer at ±0.03; the tips 0.02 past the centre
    left = g.part_meshes()["left_finger"].bounds
    np.testing.assert_allclose(left, [[0.02, -0.01, -0.03], [0.03, 0.01, 0.02]], atol=1e-12)
    assert g.hull_vertices()[:, 2].min() == pytest.approx(-0.06)
    assert g.finger_tip_z == pytest.approx(0.02) and g.pad_half_length == pytest.approx(0.02)
    # widths clip to its own opening
    np.testing.assert_allclose(g.outline(np.eye(4), width=0.07)[1, :, 0], [-0.02, 0.02])


def test_a_finger_box_inside_a_cloud_collides_and_the_gap_does_not():
    g = BoxGripper(GripperDescription(**BOX))
    rng = np.random.default_rng(0)
    pose = np.eye(4)
    in_finger = np.c_[rng.uniform(0.021, 0.029, 50), rng.uniform(-0.009, 0.009, 50),
                      rng.uniform(-0.02, 0.01, 50)]
    between = np.c_[rng.uniform(-0.015, 0.015, 50), rng.uniform(-0.009, 0.009, 50),
                    rng.uniform(-0.015, 0.015, 50)]
    assert g.collides_with_points(pose, in_finger)[0]
    assert g.collides_with_points(pose, -in_finger * [1, 1, -1] * [1, 1, -1])[0]  # mirror
    assert not g.collides_with_points(pose, between)[0]
    # the same points held between the pads at full opening, not at 1 cm
    assert g.points_between_fingers(pose, between).all()
    assert not g.points_between_fingers(pose, between, width=0.01).all()
    # the palm: a point 5 cm behind the centre, on the axis
    assert g.collides_with_points(pose, np.array([[0.0, 0.0, -0.05]]))[0]
    # the open hand clears a plane 3 mm under its tips, not one at the centre
    down = np.eye(4)
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach -z
    down[2, 3] = 0.05
    assert g.lowest_along(down, np.array([0.0, 0.0, 1.0]))[0] == pytest.approx(0.03)


def test_a_mesh_description_of_the_same_boxes_gives_the_same_answers(tmp_path):
    desc = GripperDescription(**BOX)
    box = BoxGripper(desc)
    base = np.eye(4)
    base[2, 3] = desc.base_to_centre  # the mesh files are in the base frame
    for name, part in (("palm.obj", box._hand), ("finger.obj", box._left0)):
        m = part.copy()
        m.apply_transform(base)
        m.export(tmp_path / name)
    mesh = MeshGripper(desc.model_copy(update={"mesh": str(tmp_path)}))
    rng = np.random.default_rng(1)
    pts = rng.normal(scale=0.03, size=(2000, 3))
    poses = _poses(rng, 100)
    np.testing.assert_array_equal(box.collides_with_points(poses, pts),
                                  mesh.collides_with_points(poses, pts))


def test_box_gripper_against_a_mesh():
    g = BoxGripper(GripperDescription(**BOX))
    block = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    around = np.eye(4)  # the block sits between the open fingers
    into = np.eye(4)
    into[0, 3] = 0.025  # the block's centre in the +x finger
    hits = g.collides_with_mesh(np.stack([around, into]), block)
    assert hits.tolist() == [False, True]


# ------------------------------------------------------------------ the planner
@pytest.fixture(scope="module")
def planner():
    from model.planner import Planner

    return Planner.from_weights("model/weights/igsf_compact.safetensors")


@pytest.fixture(scope="module")
def cloud():
    from model.data.objects import build, split_specs
    from model.data.views import DEFAULT_INTRINSICS, random_camera, render_view

    obj = build(split_specs("test")[0])
    rng = np.random.default_rng(0)
    view = render_view(obj, random_camera(rng, target=(0.0, 0.0, 0.05)), DEFAULT_INTRINSICS,
                       rng=rng)
    return view.points.astype(np.float32)


def test_no_grasp_wider_than_the_gripper_opens(planner, cloud):
    from model.pipeline.network import run_network
    from model.pipeline.preprocess import prepare
    from model.plan_types import PlanItem

    narrow = GripperDescription(**{**BOX, "max_opening": 0.03})
    prep = prepare(cloud, planner.num_points, 0.0)
    net = run_network(planner.net, [prep], device=planner.device,
                      num_queries=planner.num_queries)[0]
    # the shipped network's widths are a few mm: make every other candidate 5 cm wide
    net.widths = np.where(np.arange(len(net.widths)) % 2 == 0, 0.05, net.widths)
    item = PlanItem(points=cloud, task="lift", num_grasps=20, gripper=narrow)
    out = planner.plan_stages(item, prep, net)
    assert len(out) > 0 and (out.widths <= 0.03).all()
    wide = planner.plan_stages(PlanItem(points=cloud, task="lift", num_grasps=20), prep, net)
    assert (wide.widths > 0.03).any()  # the Panda takes them
    net.widths = np.full(len(net.widths), 0.05)
    # the shipped card pools the affordance baseline's grasps, sized to the part: those
    # that fit are the answer; without them there is none
    pooled = planner.plan_stages(item, prep, net)
    assert (pooled.widths <= 0.03).all()
    field_only = copy(planner)
    field_only.pool_affordance = False
    none = field_only.plan_stages(item, prep, net)
    assert len(none) == 0 and "max_opening" in none.reason
    rnd = planner.plan(cloud, "lift", num_grasps=5, mode="random", gripper=narrow)
    assert len(rnd) == 5 and (rnd.widths <= 0.03).all()


def test_base_transform_uses_the_grippers_offset(planner, cloud):
    out = planner.plan(cloud, "handover", num_grasps=5, gripper="robotiq_2f85")
    assert len(out) > 0
    z = out.base_transforms[:, :3, 2]
    np.testing.assert_allclose(out.base_transforms[:, :3, 3],
                               out.poses[:, :3] - 0.13 * z, atol=1e-9)
    panda = planner.plan(cloud, "handover", num_grasps=5, gripper="panda")
    default = planner.plan(cloud, "handover", num_grasps=5)
    np.testing.assert_array_equal(panda.poses, default.poses)
    np.testing.assert_allclose(panda.base_transforms[:, :3, 3],
                               panda.poses[:, :3] - 0.1034 * panda.base_transforms[:, :3, 2],
                               atol=1e-9)


def test_an_unknown_gripper_is_refused_by_name(planner, cloud):
    with pytest.raises(ValueError, match=r"gripper: unknown gripper 'nope'.*robotiq_2f85"):
        planner.plan(cloud, "lift", gripper="nope")
