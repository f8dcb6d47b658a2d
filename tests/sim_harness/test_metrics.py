"""docs/design.md §7's metrics on hand-made cases and rows."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_harness.metrics import (
    TaskTable,
    inside_hull,
    pair_table,
    pose_sq_error,
    summarize,
    target_distance,
    task_aligned,
)


def test_task_table_reads_the_ontology_and_falls_back(tmp_path):
    t = TaskTable.load()  # model/ontology.json, or docs/design.md §4's table
    assert set(t.names) >= {"pour", "handover", "drink", "lift", "grasp"}
    # First present wins: a pitcher (spout and rim) pours at the spout, a mug at the rim.
    assert t.targets("pour", ["handle", "rim", "spout", "body", "base"]) == ["spout"]
    assert t.targets("pour", ["handle", "rim", "body", "base"]) == ["rim"]
    assert t.targets("handover", ["rim", "body", "base"]) == ["body"]
    assert t.targets("drink", ["spout", "body", "base"]) == []  # a bottle has no rim
    # "grasp" counts every present part but the base.
    assert t.targets("grasp", ["handle", "rim", "body", "base"]) == ["handle", "body", "rim"]
    with pytest.raises(ValueError, match="unknown task"):
        t.targets("juggle", ["body"])
    own = tmp_path / "onto.json"
    own.write_text(json.dumps({"tasks": {"carry": {"targets": ["handle", "body"]}}}))
    assert TaskTable.load(own).targets("carry", ["body", "base"]) == ["body"]
    own.write_text(json.dumps({"tasks": {"carry": {"targets": ["lid"]}}}))
    with pytest.raises(ValueError, match="unknown regions"):
        TaskTable.load(own)


def test_task_aligned_needs_both_fingers_on_a_target():
    assert task_aligned(["handle", "handle"], ["handle"])
    assert not task_aligned(["handle", "body"], ["handle"])
    assert not task_aligned(["handle", None], ["handle"])  # one finger on air
    assert task_aligned(["rim", "body"], ["handle", "body", "rim"])
    assert not task_aligned(["rim", "rim"], [])  # no target on the object


def test_inside_hull_of_a_cube():
    from scipy.spatial import ConvexHull

    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 0.1
    hull = ConvexHull(cube).equations
    assert inside_hull([0.05, 0.05, 0.05], hull)
    assert inside_hull([0.0999, 0.001, 0.05], hull)
    # On the boundary to within the 2 mm tolerance (a rim grasp) counts; beyond it not.
    assert inside_hull([0.05, 0.05, 0.1015], hull)
    assert not inside_hull([0.05, 0.05, 0.1025], hull)
    assert not inside_hull([0.05, 0.05, 0.1001], hull, tol=0.0)
    assert not inside_hull([-0.01, 0.05, 0.05], hull)
    assert not inside_hull([np.nan, 0.05, 0.05], hull)


def test_pose_error_uses_stable_task_aligned_ground_truth_only():
    # Region indices: handle 0, rim 1, spout 2, body 3, base 4.
    centres = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    regions = np.array([[3, 3], [0, 3], [0, 0]])
    assert pose_sq_error([0.0, 0.0, 0.0], centres, regions, ["handle"]) == pytest.approx(0.01)
    assert pose_sq_error([0.0, 0.18, 0.0], centres, regions, ["handle"]) == pytest.approx(0.0004)
    assert pose_sq_error([0.0, 0.0, 0.0], centres, regions, ["spout"]) is None
    assert pose_sq_error([0.0, 0.0, 0.0], None, None, ["body"]) is None


def test_target_distance_to_the_nearest_target_centroid():
    cents = {"handle": np.array([0.05, 0, 0.05]), "body": np.array([0, 0, 0.05])}
    assert target_distance([0.05, 0.0, 0.08], cents, ["handle"]) == pytest.approx(0.03)
    assert target_distance([0.0, 0.0, 0.0], cents, ["handle", "body"]) == pytest.approx(0.05)
    assert target_distance([0.0, 0.0, 0.0], cents, ["rim"]) is None


def row(
    obj,
    task,
    trial,
    success,
    ta,
    inside=True,
    valid=True,
    sq=None,
    dist=None,
    targets=("body",),
    method="igsf",
    status="ok",
):
    return {
        "key": f"{method}|{obj}|{task}|{trial}",
        "status": status,
        "method": method,
        "object": obj,
        "task": task,
        "trial": trial,
        "category": "cup",
        "flags": {
            "success": success,
            "task_aligned": ta,
            "inside": inside,
            "kinematic_valid": valid,
            "pose_sq_error": sq,
            "target_distance": dist,
            "targets": list(targets),
        },
    }


def hand_rows():
    """Two pairs of 4 trials: (a, lift) 3/4 held, (b, lift) 1/4 held; one error row."""
    return [
        row("a", "lift", 0, True, True, sq=0.0004, dist=0.005),
        row("a", "lift", 1, True, False, sq=0.0016, dist=0.02),
        row("a", "lift", 2, True, True, sq=None, dist=0.04),
        row("a", "lift", 3, False, False, inside=False, valid=False, sq=0.09, dist=0.001),
        row("b", "lift", 0, True, True, sq=0.01, dist=0.2),
        row("b", "lift", 1, False, False),
        row("b", "lift", 2, False, False),
        row("b", "lift", 3, False, True, valid=False),
        row("b", "lift", 4, True, True, status="error"),
    ]


def test_pair_table_on_hand_made_rows():
    t = pair_table(hand_rows())
    a, b = t[("a", "lift")], t[("b", "lift")]
    assert (a["trials"], b["trials"]) == (4, 4)  # the error row is left out
    assert a["gsr"] == 75.0 and b["gsr"] == 25.0
    assert a["ta"] == 50.0 and b["ta"] == 50.0
    assert a["inside"] == 75.0 and b["inside"] == 100.0
    assert a["kinematic_validity"] == 75.0 and b["kinematic_validity"] == 75.0
    # Pose MSE over successful trials with a ground truth: (0.0004 + 0.0016) / 2.
    assert a["pose_mse"] == pytest.approx(0.001) and b["pose_mse"] == pytest.approx(0.01)
    # Precision over successful trials: distances 0.005, 0.02, 0.04 for a; 0.2 for b.
    assert a["precision"] == pytest.approx({0.01: 100 / 3, 0.03: 200 / 3, 0.05: 100.0, 0.10: 100.0})
    assert b["precision"] == pytest.approx({0.01: 0.0, 0.03: 0.0, 0.05: 0.0, 0.10: 0.0})


def test_summary_is_mean_and_std_over_pairs():
    s = summarize(hand_rows())
    assert s["trials"] == 8 and s["errors"] == 1 and s["pairs"] == 2
    assert s["gsr"] == pytest.approx(50.0)
    assert s["gsr_std"] == pytest.approx(np.std([75.0, 25.0], ddof=1))
    assert s["ta"] == pytest.approx(50.0) and s["ta_std"] == 0.0
    assert s["pose_mse"] == pytest.approx((0.001 + 0.01) / 2)
    assert s["precision"]["0.03"] == pytest.approx((200 / 3 + 0) / 2)
    assert s["per_task"]["lift"]["gsr"] == pytest.approx(50.0)


def test_pairs_without_a_target_region_have_no_ta():
    rows = [row("bottle", "drink", i, True, False, targets=()) for i in range(3)]
    t = pair_table(rows)[("bottle", "drink")]
    assert t["gsr"] == 100.0 and math.isnan(t["ta"])
    assert math.isnan(summarize(rows)["ta"])


def test_paper_ta_is_the_gripper_mesh_meeting_target_faces(cylinder_folder):
    """The paper's TA on a hand-made pair: the 5 cm cylinder (rim = its top 1 cm) and the
    Panda hand approaching from the side, closed to the cylinder's width at two heights."""
    from model.data.mesh import LabelledObject
    from model.geometry import grasp_frame
    from model.gripper import PandaHand
    from sim_harness.metrics import gripper_meets_regions

    obj, hand = LabelledObject.load(cylinder_folder), PandaHand()

    def pose(z):
        t = np.eye(4)
        t[:3, :3] = grasp_frame(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        t[:3, 3] = [0.0, 0.0, z]
        return t

    width = 0.05  # the cylinder's diameter: the fingers rest on its wall
    # Pads at the rim band: they meet rim faces; mid-wall: body faces only.
    assert gripper_meets_regions(hand, pose(0.095), width, obj, ["rim"])
    assert not gripper_meets_regions(hand, pose(0.05), width, obj, ["rim"])
    assert gripper_meets_regions(hand, pose(0.05), width, obj, ["body"])
    # Open wider than the object, the fingers meet nothing.
    assert not gripper_meets_regions(hand, pose(0.05), 0.075, obj, ["body"])
    # No target region: never aligned.
    assert not gripper_meets_regions(hand, pose(0.095), width, obj, [])
