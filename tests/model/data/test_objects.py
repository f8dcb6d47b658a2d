"""Procedural objects: geometry, labels, determinism, splits, folders and previews."""

from __future__ import annotations

import numpy as np
import pytest

from model.data.mesh import LabelledObject
from model.data.objects import (
    EXPECTED_REGIONS,
    MAX_MASS,
    TEST_SEED_START,
    TEST_SET,
    TRAIN_SEEDS,
    ObjectSpec,
    build,
    make_object,
    split_specs,
)
from model.data.preview import gripper_lines, render_preview
from model.data.regions import CATEGORIES, REGION_INDEX
from model.geometry import HAND_DEPTH, MAX_OPENING

OPEN = ("mug", "cup", "bowl", "pitcher", "glass", "jar", "vase", "container")
CLOSED = ("bottle", "teapot")

#: Plausible bounding boxes (m): (min extents, max extents) over all seeds.
EXTENTS = {
    "mug": ((0.09, 0.07, 0.08), (0.16, 0.11, 0.12)),
    "bottle": ((0.05, 0.05, 0.17), (0.09, 0.09, 0.31)),
    "cup": ((0.06, 0.06, 0.08), (0.095, 0.095, 0.125)),
    "bowl": ((0.12, 0.12, 0.04), (0.21, 0.21, 0.10)),
    "pitcher": ((0.14, 0.10, 0.16), (0.23, 0.16, 0.27)),
    "teapot": ((0.18, 0.12, 0.11), (0.32, 0.19, 0.19)),
    "glass": ((0.06, 0.06, 0.12), (0.095, 0.095, 0.21)),
    "jar": ((0.07, 0.07, 0.08), (0.115, 0.115, 0.165)),
    "vase": ((0.09, 0.09, 0.18), (0.145, 0.145, 0.31)),
    "container": ((0.15, 0.08, 0.06), (0.29, 0.22, 0.13)),
}


@pytest.fixture(scope="module")
def objects() -> dict[str, list[LabelledObject]]:
    return {c: [make_object(c, s) for s in (0, 1)] for c in CATEGORIES}


def centroids(obj: LabelledObject, region: str) -> np.ndarray:
    return obj.mesh.triangles_center[obj.face_regions == REGION_INDEX[region]]


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_category_is_one_labelled_watertight_solid_on_the_table(objects, category):
    for obj in objects[category]:
        mesh = obj.mesh
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume > 0
        assert mesh.body_count == 1  # handles and spouts are fused on, not floating
        assert mesh.bounds[0, 2] == 0.0
        assert tuple(obj.regions) == EXPECTED_REGIONS[category]
        assert 2_000 <= len(mesh.faces) <= 20_000
        # The body axis is the z axis: the base is centred on it.
        assert np.allclose(centroids(obj, "base")[:, :2].mean(0), 0, atol=2e-3)
        lo, hi = (np.array(e) for e in EXTENTS[category])
        assert np.all(mesh.extents >= lo) and np.all(mesh.extents <= hi), mesh.extents
        assert 0 < obj.mass <= MAX_MASS
        assert 0.4 <= obj.friction <= 1.0
        assert obj.name == f"{category}_{obj.seed:06d}"
        assert obj.category == category


def test_same_seed_same_object_different_seed_different_object(objects):
    for category in CATEGORIES:
        first, other = objects[category]
        again = make_object(category, 0)
        assert np.array_equal(first.mesh.vertices, again.mesh.vertices)
        assert np.array_equal(first.mesh.faces, again.mesh.faces)
        assert np.array_equal(first.face_regions, again.face_regions)
        assert (first.mass, first.friction) == (again.mass, again.friction)
        assert first.mesh.vertices.shape != other.mesh.vertices.shape or not np.allclose(
            first.mesh.vertices, other.mesh.vertices
        )
    # The category is part of the seed: seed 0 is a different draw in every category.
    assert make_object("mug", 0).friction != make_object("cup", 0).friction


def test_splits_are_disjoint_and_the_test_set_is_fixed():
    test = split_specs("test")
    assert test == list(TEST_SET) and len(test) == 50
    assert {c: sum(s.category == c for s in test) for c in CATEGORIES} == {c: 5 for c in CATEGORIES}
    assert test[0] == ObjectSpec("mug_1000000", "mug", 1_000_000)
    assert test[1].name == "bottle_1000000"
    assert test[-1].name == "container_1000004"
    assert len({s.name for s in test}) == 50
    assert split_specs("test", 10) == test[:10]

    train = split_specs("train", 35)
    assert [s.category for s in train[:10]] == list(CATEGORIES)
    assert train[0] == ObjectSpec("mug_000000", "mug", 0)
    assert train[12] == ObjectSpec("cup_000001", "cup", 1)
    assert max(s.seed for s in train) < TEST_SEED_START <= min(s.seed for s in test)
    assert not {s.name for s in train} & {s.name for s in test}
    assert build(train[3]).name == "bowl_000000"


def test_validation_split_is_fixed_balanced_and_disjoint_from_train_and_test():
    val = split_specs("val")
    assert len({s.name for s in val}) == 50
    assert [s.category for s in split_specs("val", 10)] == list(CATEGORIES)
    assert val[0] == ObjectSpec("mug_2000000", "mug", 2_000_000)
    test = {s.name for s in split_specs("test")}
    assert not {s.name for s in val} & test
    assert min(s.seed for s in val) > max(TRAIN_SEEDS - 1, max(s.seed for s in TEST_SET))
    assert build(val[1]).name == "bottle_2000000"


def test_a_category_filter_keeps_the_same_objects_of_those_categories():
    full = split_specs("train", 60)
    hard = split_specs("train", 60, ["teapot", "vase"])
    assert hard == [s for s in full if s.category in ("teapot", "vase")]
    assert [s.name for s in hard[:4]] == ["teapot_000000", "vase_000000", "teapot_000001",
                                          "vase_000001"]
    assert len(hard) == 12
    assert split_specs("test", None, ["mug"]) == [s for s in TEST_SET if s.category == "mug"]
    with pytest.raises(ValueError, match=r"unknown categories \['spoon'\]; known categories"):
        split_specs("train", 10, ["mug", "spoon"])
    with pytest.raises(ValueError, match="unknown categories"):
        split_specs("val", None, [])


def test_start_makes_the_later_objects_of_a_larger_split_under_their_names():
    full = split_specs("train", 70)
    assert split_specs("train", 70, start=40) == full[40:]
    new_hard = split_specs("train", 70, ["teapot", "vase"], start=40)
    assert new_hard == [s for s in full[40:] if s.category in ("teapot", "vase")]
    assert {s.seed for s in new_hard} == set(range(4, 7))
    assert split_specs("test", None, start=50) == []
    with pytest.raises(ValueError, match=r"start must be in \[0, 70\]"):
        split_specs("train", 70, start=71)
    with pytest.raises(ValueError, match="start must be"):
        split_specs("val", None, start=-1)


def test_bad_arguments_say_what_is_known():
    with pytest.raises(ValueError, match="known categories: mug, bottle"):
        make_object("spoon", 0)
    with pytest.raises(ValueError, match="non-negative"):
        make_object("mug", -1)
    with pytest.raises(ValueError, match="known splits"):
        split_specs("validation", 3)
    with pytest.raises(ValueError, match="count"):
        split_specs("val", 51)
    with pytest.raises(ValueError, match="count"):
        split_specs("train")
    with pytest.raises(ValueError, match="count"):
        split_specs("test", 51)


@pytest.mark.parametrize("category", ["mug", "pitcher", "glass", "container"])
def test_object_folder_round_trip(objects, tmp_path, category):
    obj = objects[category][0]
    back = LabelledObject.load(obj.save(tmp_path / obj.name))
    assert back.mesh.is_watertight
    assert np.array_equal(
        np.bincount(back.face_regions, minlength=5), np.bincount(obj.face_regions, minlength=5)
    )
    assert abs(back.mesh.volume - obj.mesh.volume) <= 1e-6 * obj.mesh.volume
    assert (back.name, back.category, back.seed) == (obj.name, obj.category, obj.seed)
    assert (back.mass, back.friction) == (obj.mass, obj.friction)


def test_rim_is_at_the_top_and_base_at_the_bottom(objects):
    for category in CATEGORIES:
        for obj in objects[category]:
            top = obj.mesh.bounds[1, 2]
            base = centroids(obj, "base")[:, 2]
            assert base.max() < 0.015
            if category in OPEN:
                rim = centroids(obj, "rim")[:, 2]
                assert rim.min() > top - 0.025
                assert rim.mean() > centroids(obj, "body")[:, 2].mean()


def test_handles_and_spouts_are_where_they_belong(objects):
    for obj in objects["mug"] + objects["pitcher"] + objects["teapot"]:
        body_radius = np.linalg.norm(centroids(obj, "body")[:, :2], axis=1).max()
        handle = centroids(obj, "handle")
        assert handle[:, 0].min() > 0  # handles on +x
        assert np.median(np.linalg.norm(handle[:, :2], axis=1)) > body_radius
    for obj in objects["pitcher"] + objects["teapot"]:
        assert centroids(obj, "spout")[:, 0].mean() < 0  # spouts opposite the handle
    for obj in objects["bottle"] + objects["vase"]:
        spout, body = centroids(obj, "spout"), centroids(obj, "body")
        assert spout[:, 2].min() > body[:, 2].mean()  # the neck is on top
        assert (
            np.linalg.norm(spout[:, :2], axis=1).max() < np.linalg.norm(body[:, :2], axis=1).max()
        )
    for obj in objects["glass"]:  # the stem, between the foot and the bowl
        stem = centroids(obj, "handle")
        assert np.linalg.norm(stem[:, :2], axis=1).max() < 0.01
        assert (
            centroids(obj, "base")[:, 2].max()
            < stem[:, 2].min()
            < stem[:, 2].max()
            < centroids(obj, "rim")[:, 2].min()
        )
    for obj in objects["container"]:  # one grip on each side
        grips = centroids(obj, "handle")
        assert (grips[:, 0] > 0).any() and (grips[:, 0] < 0).any()


@pytest.mark.parametrize("category", CATEGORIES)
def test_open_vessels_are_open_and_closed_ones_closed(objects, category):
    mesh = objects[category][0].mesh
    top = mesh.bounds[1, 2]
    hits, _, _ = mesh.ray.intersects_location(
        [[0.003, 0.002, top + 0.05]], [[0, 0, -1]], multiple_hits=False
    )
    assert len(hits) == 1
    if category in OPEN:
        assert hits[0, 2] < 0.6 * top  # straight down the axis to the inside floor
    else:
        assert hits[0, 2] > 0.9 * top  # a cap or a lid


def test_gripper_outline_follows_the_grasp_frame():
    lines = gripper_lines(np.eye(4))
    assert np.allclose(lines[0, 0], [0, 0, -HAND_DEPTH])
    assert np.allclose(sorted(lines[2:, 0, 0]), [-MAX_OPENING / 2, MAX_OPENING / 2])
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # approach along +x
    pose[:3, 3] = [0.1, 0, 0.05]
    moved = gripper_lines(pose)
    assert np.allclose(moved[0, 0], [0.1 - HAND_DEPTH, 0, 0.05])


def test_preview_writes_a_png(objects, tmp_path):
    grasp = np.eye(4)
    grasp[:3, 3] = [0.0, 0.0, 0.05]
    path = render_preview(
        [objects["mug"][0], objects["glass"][0]],
        tmp_path / "p.png",
        grasps=[grasp[None], None],
        columns=2,
    )
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    with pytest.raises(ValueError, match="one per object"):
        render_preview([objects["mug"][0]], tmp_path / "q.png", grasps=[])
