"""Planner and network validation metrics on a tiny generated set."""
import numpy as np
import pytest

from model.data.acronym import read_acronym_h5
from model.data.dataset import GraspViewDataset, object_folders
from model.data.mesh import LabelledObject
from model.data.regions import REGIONS
from model.evaluate import evaluate_network, evaluate_planner
from model.planner import Planner


@pytest.fixture(scope="module")
def planner():
    return Planner.random_init("compact", seed=0)


def test_planner_metrics_are_shares_and_the_ceiling_follows_the_labels(planner, tiny_data):
    folders = object_folders(tiny_data)
    r = evaluate_planner(planner, folders, views_per_object=1, tasks=["lift", "drink"],
                         progress=False)
    assert r["plans"] == 2 * len(folders)
    for key in ("top1_precision", "top1_task_alignment_mean",
                "top1_task_alignment_visible_mean"):
        assert 0.0 <= r[key] <= 1.0, key
    # The ceiling, by hand: an object counts when one stable grasp touches only targets.
    for task in ("lift", "drink"):
        want = []
        for f in folders:
            gs = read_acronym_h5(f / "grasps.h5")
            targets = planner.ontology.select_targets(task, LabelledObject.load(f).regions)
            idx = [REGIONS.index(t) for t in targets]
            touched = gs.touched_regions[gs.success]
            want.append(bool(idx) and bool(np.isin(touched, idx).all(1).any()))
        assert r["top1_task_alignment_ceiling"][task] == pytest.approx(np.mean(want))


def test_network_metrics(planner, tiny_data):
    ds = GraspViewDataset(tiny_data, planner.num_points, augment=False)
    r = evaluate_network(planner.net, ds, max_views=4, batch_size=2)
    assert r["views"] == 4
    assert 0.0 <= r["region_miou"] <= 1.0 and 0.0 <= r["grasp_coverage"] <= 1.0
    assert 0.0 < r["stability_positive_share"] < 1.0
