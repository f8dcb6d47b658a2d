"""igsf-eval's contact-level metrics (model/evaluate.py): the label judgement of a top
grasp (nearest labelled grasp, lifted level, both fingers on targets), their shares over
plan rows, the re-judgement of saved rows, and the contact stream's network metrics."""
import json

import numpy as np
import pytest

from model.data.regions import REGION_INDEX
from model.evaluate import (
    judge_top_grasp,
    nearest_labelled,
    paired_comparison,
    rejudge_plans,
    top1_label_metrics,
)

H, R, B = REGION_INDEX["handle"], REGION_INDEX["rim"], REGION_INDEX["body"]


def pose(x=0.0, y=0.0, z=0.0, yaw_deg=0.0):
    a = np.deg2rad(yaw_deg)
    t = np.eye(4)
    t[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    t[:3, 3] = [x, y, z]
    return t


def labels():
    """Four labelled grasps along x: 0 stable on the handle (both fingers), 1 stable
    straddling handle and body, 2 unstable on the handle, 3 stable on the rim."""
    centres = np.stack([pose(0.0), pose(0.1), pose(0.2), pose(0.3)])
    success = np.array([True, True, False, True])
    touched = np.array([[H, H], [H, B], [H, H], [R, R]])
    return centres, success, touched


def test_nearest_labelled_within_the_precision_neighbourhood():
    centres, _, _ = labels()
    assert nearest_labelled(pose(0.005), centres) == 0
    assert nearest_labelled(pose(0.095), centres) == 1
    assert nearest_labelled(pose(0.05), centres) is None  # 5 cm from both
    assert nearest_labelled(pose(0.0, yaw_deg=30), centres) is None  # turned too far
    assert nearest_labelled(pose(0.0, yaw_deg=180), centres) == 0  # the parallel-jaw twin
    # two within reach: the nearer by d / 2 cm + angle / 20 deg
    two = np.stack([pose(0.0, yaw_deg=15), pose(0.012)])
    assert nearest_labelled(pose(0.0), two) == 1   # 0.75 vs 0.6
    assert nearest_labelled(pose(0.0, yaw_deg=10), two) == 0  # 0.25 vs 0.6 + 0.5


@pytest.mark.parametrize("top, targets, want", [
    (pose(0.001), ["handle"], {"hit": 1.0, "labelled": 1.0, "lifted_level": 1.0,
                               "aligned_contact": 1.0}),
    # held and lifted, but one finger on the body: not aligned for a handle-only task ...
    (pose(0.101), ["handle"], {"hit": 1.0, "labelled": 1.0, "lifted_level": 1.0,
                               "aligned_contact": 0.0}),
    # ... aligned when the body counts too
    (pose(0.101), ["handle", "body"], {"hit": 1.0, "labelled": 1.0, "lifted_level": 1.0,
                                       "aligned_contact": 1.0}),
    # on the handle, but it did not lift level
    (pose(0.199), ["handle"], {"hit": 0.0, "labelled": 1.0, "lifted_level": 0.0,
                               "aligned_contact": 0.0}),
    (pose(0.3), ["rim"], {"hit": 1.0, "labelled": 1.0, "lifted_level": 1.0,
                          "aligned_contact": 1.0}),
    (pose(0.3), [R], {"hit": 1.0, "labelled": 1.0, "lifted_level": 1.0,
                      "aligned_contact": 1.0}),
    (pose(0.3), [], {"hit": 1.0, "labelled": 1.0, "lifted_level": 1.0,
                     "aligned_contact": 0.0}),
    # no label near: unjudged, a miss on every count
    (pose(0.5), ["rim"], {"hit": 0.0, "labelled": 0.0, "lifted_level": 0.0,
                          "aligned_contact": 0.0}),
    (None, ["rim"], {"hit": 0.0, "labelled": None, "lifted_level": 0.0,
                     "aligned_contact": 0.0}),
])
def test_judge_top_grasp_on_hand_made_labels(top, targets, want):
    centres, success, touched = labels()
    assert judge_top_grasp(top, centres, success, touched, targets) == want


def test_the_nearest_label_decides_not_any_label_nearby():
    # a stable handle grasp 1.5 cm away and an unstable one 0.2 cm away: the precision
    # counts the stable one, the lifted-level and contact shares the nearest
    centres = np.stack([pose(0.015), pose(0.002)])
    got = judge_top_grasp(pose(0.0), centres, np.array([True, False]),
                          np.array([[H, H], [H, H]]), ["handle"])
    assert got == {"hit": 1.0, "labelled": 1.0, "lifted_level": 0.0, "aligned_contact": 0.0}


def test_labels_that_cannot_say_give_none():
    centres, success, touched = labels()
    old = judge_top_grasp(pose(0.0), centres, success, None, ["handle"], shared_rule=False)
    assert old == {"hit": 1.0, "labelled": 1.0, "lifted_level": None, "aligned_contact": None}
    # touched regions recorded, success under an older rule: contact judged, level not
    mixed = judge_top_grasp(pose(0.0), centres, success, touched, ["handle"],
                            shared_rule=False)
    assert mixed["lifted_level"] is None and mixed["aligned_contact"] == 1.0


def row(obj, task, hit, lifted, contact, category="mug"):
    return {"object": obj, "category": category, "seed": 0, "view": 0, "task": task,
            "hit": hit, "labelled": 1.0, "lifted_level": lifted, "aligned_contact": contact}


def test_top1_label_metrics_share_the_contact_outcomes_per_task():
    rows = [row("a", "handover", 1.0, 1.0, 1.0), row("b", "handover", 1.0, 1.0, 0.0),
            row("a", "drink", 1.0, 0.0, 0.0), row("b", "drink", 0.0, 0.0, 0.0),
            row("c", "drink", 1.0, 1.0, 1.0)]
    m = top1_label_metrics(rows)
    assert m["top1_lifted_level"] == pytest.approx(3 / 5)
    assert m["top1_contact_task_alignment"] == {"handover": 0.5, "drink": pytest.approx(1 / 3)}
    assert m["top1_contact_task_alignment_mean"] == pytest.approx((0.5 + 1 / 3) / 2)
    # rows of older labels (None) count nowhere; without any, the keys stay away
    m = top1_label_metrics(rows + [row("d", "drink", 1.0, None, None)])
    assert m["top1_contact_task_alignment"]["drink"] == pytest.approx(1 / 3)
    assert m["top1_precision"] == pytest.approx(5 / 6)
    old = [{k: v for k, v in r.items() if k not in ("lifted_level", "aligned_contact")}
           for r in rows]
    assert set(top1_label_metrics(old)) == {"top1_precision", "top1_precision_per_category",
                                            "top1_unlabelled_share", "top1_precision_labelled"}


def test_paired_comparison_pairs_the_contact_outcomes():
    a = [row("a", "drink", 1.0, 1.0, 1.0), row("b", "drink", 1.0, 1.0, 1.0)]
    b = [row("a", "drink", 1.0, 1.0, 0.0), row("b", "drink", 1.0, 0.0, 0.0)]
    cmp = paired_comparison(a, b)
    assert cmp["aligned_contact"]["a_only"] == 2 and cmp["lifted_level"]["a_only"] == 1
    b[0]["aligned_contact"] = None  # labels without touched regions: not compared
    assert "aligned_contact" not in paired_comparison(a, b)


# ---- on the tiny generated set (labelled by the real pipeline) ------------------------
@pytest.fixture(scope="module")
def planner():
    from model.planner import Planner

    return Planner.random_init("compact", seed=0)


def _by_hand(planner, folder, task, top):
    from model.data.acronym import read_acronym_h5
    from model.data.mesh import LabelledObject

    gs = read_acronym_h5(folder / "grasps.h5")
    targets = planner.ontology.select_targets(task, LabelledObject.load(folder).regions)
    j = nearest_labelled(top, gs.centres)
    if j is None:
        return 0.0, 0.0
    ok = bool(gs.success[j])
    return float(ok), float(ok and all(r >= 0 and REGION_INDEX_NAMES[r] in targets
                                       for r in gs.touched_regions[j]))


REGION_INDEX_NAMES = {i: n for n, i in REGION_INDEX.items()}


def test_planner_rows_carry_the_contact_outcomes_and_rejudge_reproduces_them(
        planner, tiny_data, tmp_path):
    import shutil

    from model.data.acronym import read_acronym_h5, write_acronym_h5
    from model.data.dataset import object_folders
    from model.evaluate import evaluate_planner, main

    from .test_evaluate import _FixedPlanner

    folders = object_folders(tiny_data)
    grasps = []
    for f in folders:  # per object: a stable label, then an unstable one
        gs = read_acronym_h5(f / "grasps.h5")
        assert "held" in gs.extras and gs.touched_regions is not None
        grasps += [gs.centres[gs.success][0], gs.centres[~gs.success][0]]
    fixed = _FixedPlanner(planner, grasps)
    fixed.tasks = ["lift", "grasp"]
    rows = []
    r = evaluate_planner(fixed, folders, views_per_object=1, progress=False, plans=rows)
    assert len(rows) == 2 * len(folders)
    for row_, g, f in zip(rows, grasps, np.repeat(folders, 2), strict=True):
        assert (row_["lifted_level"], row_["aligned_contact"]) == _by_hand(
            planner, f, row_["task"], g)
        assert row_["lifted_level_verified"] is None and row_["held"] is None
    assert r["top1_lifted_level"] == pytest.approx(np.mean([x["lifted_level"] for x in rows]))
    for task in ("lift", "grasp"):
        assert r["top1_contact_task_alignment"][task] == pytest.approx(
            np.mean([x["aligned_contact"] for x in rows if x["task"] == task]))
    assert rejudge_plans(rows, folders) == rows

    # The same objects labelled before the shared rule (no held, no touched regions):
    # the rows say they cannot judge, and the report leaves the shares out.
    old = []
    for f in folders:
        dst = tmp_path / "old" / f.name
        shutil.copytree(f, dst)
        gs = read_acronym_h5(dst / "grasps.h5")
        extras = {k: v for k, v in gs.extras.items()
                  if k in ("widths", "contacts", "contact_regions")}
        write_acronym_h5(dst / "grasps.h5", gs.transforms_base, gs.success.astype(np.int64),
                         object_file=gs.object_file, scale=gs.scale, mass=gs.mass,
                         friction=gs.friction, extras=extras)
        old.append(dst)
    again = rejudge_plans(rows, old)
    assert all(x["lifted_level"] is None and x["aligned_contact"] is None for x in again)
    assert [x["hit"] for x in again] == [x["hit"] for x in rows]
    assert "top1_contact_task_alignment" not in top1_label_metrics(again)

    # igsf-eval --rejudge: the saved rows against the old labels, and back
    plans = tmp_path / "plans.jsonl"
    plans.write_text("".join(json.dumps(x) + "\n" for x in again))
    out, back = tmp_path / "r.json", tmp_path / "back.jsonl"
    assert main(["--rejudge", str(plans), "--data", str(tiny_data), "--out", str(out),
                 "--plans-out", str(back)]) == 0
    report = json.loads(out.read_text())
    assert report["plans"] == len(rows)
    assert report["top1_contact_task_alignment"] == pytest.approx(r["top1_contact_task_alignment"])
    assert [json.loads(x) for x in back.read_text().splitlines()] == rows
    assert main(["--rejudge", str(tmp_path / "missing.jsonl"), "--data", str(tiny_data)]) == 2


def test_verified_top_grasps_report_held_and_lifted_level_apart(planner, tiny_data):
    from model.data.acronym import read_acronym_h5
    from model.data.dataset import object_folders
    from model.evaluate import evaluate_planner

    from .test_evaluate import _FixedPlanner

    folders = object_folders(tiny_data)
    grasps = []
    for f in folders:
        gs = read_acronym_h5(f / "grasps.h5")
        grasps.append(gs.centres[gs.success][0])
    rows = []
    r = evaluate_planner(_FixedPlanner(planner, grasps), folders, views_per_object=1,
                         progress=False, verify=True, plans=rows)
    for key in ("held", "lifted_level_verified", "aligned_contact_verified"):
        assert all(x[key] in (0.0, 1.0) for x in rows), key
    # lifted level implies held; contact alignment implies lifted level
    assert all(x["held"] >= x["lifted_level_verified"] >= x["aligned_contact_verified"]
               for x in rows)
    assert r["top1_held"] >= r["top1_lifted_level_verified"]
    assert set(r["top1_contact_task_alignment_verified"]) == {"lift"}


def test_network_metrics_of_the_contact_stream(tiny_data):
    import torch

    from model.config import get_config
    from model.data.dataset import GraspViewDataset
    from model.evaluate import evaluate_network
    from model.igsf import IGSF

    torch.manual_seed(0)
    net = IGSF(get_config("compact-contact"))
    ds = GraspViewDataset(tiny_data, net.cfg.encoder.num_points, augment=False)
    r = evaluate_network(net, ds, max_views=4, batch_size=2)
    assert r["contact_grasps"] > 0
    assert 0.0 <= r["contact_pair_accuracy"] <= r["contact_finger_accuracy"] <= 1.0
    plain = evaluate_network(IGSF(get_config("compact")), ds, max_views=2, batch_size=2)
    assert "contact_grasps" not in plain
