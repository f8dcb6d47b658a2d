"""The task ontology: data file, validation, task maps (model/ontology.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from model.data.regions import REGIONS
from model.ontology import Ontology

# docs/design.md §4, "target regions, in order of preference"
DESIGN_TABLE = {
    "pour": ("spout", "rim"),
    "handover": ("handle", "body"),
    "drink": ("rim",),
    "lift": ("body",),
    "grasp": ("handle", "body", "rim", "spout"),
}


def _probs(**mass: float) -> np.ndarray:
    """(10, R) probabilities: each region gets its share of 10 one-hot points."""
    rows = []
    for r, share in mass.items():
        rows += [REGIONS.index(r)] * int(round(share * 10))
    p = np.zeros((10, len(REGIONS)))
    p[np.arange(len(rows)), rows] = 1.0
    return p


def test_default_ontology_matches_design_table():
    onto = Ontology.load()
    assert onto.tasks == tuple(DESIGN_TABLE)
    for task, targets in DESIGN_TABLE.items():
        assert onto.targets(task) == targets
    assert onto.spec("grasp").mode == "any"
    assert all(onto.spec(t).mode == "first_present" for t in DESIGN_TABLE if t != "grasp")


def test_unknown_task_lists_known_tasks():
    onto = Ontology.load()
    with pytest.raises(ValueError) as e:
        onto.targets("juggle")
    msg = str(e.value)
    assert "juggle" in msg and all(t in msg for t in DESIGN_TABLE)
    with pytest.raises(ValueError, match="known tasks"):
        onto.task_map(np.zeros((3, len(REGIONS))), "juggle")


def test_task_map_sums_target_probabilities_numpy_and_torch():
    onto = Ontology.load()
    p = np.random.default_rng(0).dirichlet(np.ones(len(REGIONS)), size=(2, 7))  # (2, 7, R)
    i = {r: REGIONS.index(r) for r in REGIONS}
    np.testing.assert_allclose(onto.task_map(p, "pour"), p[..., i["spout"]] + p[..., i["rim"]])
    np.testing.assert_allclose(onto.task_map(p, "lift"), p[..., i["body"]])
    grasp = onto.task_map(p, "grasp")
    np.testing.assert_allclose(grasp, 1.0 - p[..., i["base"]])
    t = torch.from_numpy(p)
    out = onto.task_map(t, "handover")
    assert isinstance(out, torch.Tensor) and out.shape == (2, 7)
    np.testing.assert_allclose(out.numpy(), p[..., i["handle"]] + p[..., i["body"]])
    with pytest.raises(ValueError, match="channels"):
        onto.task_map(np.zeros((3, 4)), "pour")


def test_first_present_region_wins():
    onto = Ontology.load()
    pitcher = _probs(spout=0.2, rim=0.2, body=0.4, handle=0.2)
    bowl = _probs(rim=0.3, body=0.5, base=0.2)
    assert onto.preferred_regions("pour", pitcher) == ("spout",)
    assert onto.preferred_regions("pour", bowl) == ("rim",)
    assert onto.preferred_regions("handover", pitcher) == ("handle",)
    assert onto.preferred_regions("handover", bowl) == ("body",)
    assert onto.preferred_regions("grasp", pitcher) == ("handle", "body", "rim", "spout")
    assert onto.preferred_regions("grasp", bowl) == ("body", "rim")
    # restricted map: a bowl poured by its rim only
    m = onto.task_map(bowl, "pour", present_regions=onto.present_regions(bowl))
    np.testing.assert_allclose(m, bowl[:, REGIONS.index("rim")])


def test_no_target_present_falls_back_to_all_targets():
    onto = Ontology.load()
    plate = _probs(body=0.6, base=0.4)
    assert onto.preferred_regions("pour", plate) == ("spout", "rim")
    assert onto.select_targets("drink", []) == ("rim",)


def test_present_regions_threshold():
    p = np.zeros((100, len(REGIONS)))
    p[:, REGIONS.index("body")] = 0.99
    p[:, REGIONS.index("rim")] = 0.01
    assert Ontology.present_regions(p, threshold=0.02) == ("body",)
    assert Ontology.present_regions(p, threshold=0.005) == ("rim", "body")


def test_custom_ontology_file(tmp_path):
    path = tmp_path / "onto.json"
    path.write_text(json.dumps({"tasks": {"stir": ["handle"],
                                          "carry": {"targets": ["base", "body"], "mode": "any"}}}))
    onto = Ontology.load(path)
    assert onto.tasks == ("stir", "carry")
    assert onto.targets("carry") == ("base", "body")
    assert onto.spec("stir").mode == "first_present"


@pytest.mark.parametrize(
    "tasks, match",
    [
        ({"pour": ["lid"]}, "unknown region 'lid'"),
        ({"pour": []}, "non-empty list"),
        ({"pour": ["rim", "rim"]}, "twice"),
        ({"pour": {"targets": ["rim"], "mode": "sometimes"}}, "unknown mode"),
        ({"pour": {"targets": ["rim"], "weight": 2}}, "unknown key"),
        ({}, "no tasks"),
    ],
)
def test_invalid_ontology_rejected(tmp_path, tasks, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"tasks": tasks}))
    with pytest.raises(ValueError, match=match):
        Ontology.load(path)


def test_unknown_region_error_lists_known_regions(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"tasks": {"pour": ["lid"]}}))
    with pytest.raises(ValueError) as e:
        Ontology.load(path)
    assert all(r in str(e.value) for r in REGIONS)


def test_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        Ontology.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        Ontology.load(bad)


def test_refine_params_from_the_file(tmp_path):
    refine = pytest.importorskip("model.refine")
    onto = Ontology.load()
    assert onto.refine_params("pour") == refine.RefineParams()
    path = tmp_path / "onto.json"
    path.write_text(json.dumps({"refine_defaults": {"threshold": 0.4},
                                "tasks": {"drink": {"targets": ["rim"], "refine": {"step": 0.01}},
                                          "lift": ["body"]}}))
    onto = Ontology.load(path)
    assert onto.refine_params("drink").step == 0.01
    assert onto.refine_params("drink").threshold == 0.4
    assert onto.refine_params("lift").step == refine.RefineParams().step
    path.write_text(json.dumps({"tasks": {"drink": {"targets": ["rim"], "refine": {"stepp": 1}}}}))
    with pytest.raises(ValueError, match="stepp"):
        Ontology.load(path)
