import os
import pickle

import numpy as np
import pytest

from model.data.affordancenet import (
    AFFORDANCES,
    load_affordancenet,
    load_pickle,
    y_up_to_z_up,
)
from model.data.regions import NO_REGION, REGION_INDEX

N = 16


def record(cls, scores, partial=False, column=False):
    """One record in 3D AffordanceNet's layout, every affordance labelled."""
    rng = np.random.default_rng(0)
    label = {a: np.zeros(N) for a in AFFORDANCES}
    for name, s in scores.items():
        label[name] = np.asarray(s, dtype=float)
    if column:
        label = {k: v.reshape(-1, 1) for k, v in label.items()}
    data = {"coordinate": rng.normal(size=(N, 3)), "label": label}
    rec = {"shape_id": f"{cls.lower()}_1", "semantic class": cls,
           "affordance": sorted(scores)}
    if partial:
        rec["partial"] = {"0": data, "1": data}
    else:
        rec["full_shape"] = data
    return rec


def scores_for_mug():
    grasp = np.zeros(N)
    grasp[:4] = 0.9
    wrap = np.zeros(N)
    wrap[4:8] = 0.7
    wrap[0] = 0.95  # beats the handle score on point 0
    pour = np.zeros(N)
    pour[8:10] = 0.6
    contain = np.zeros(N)
    contain[10:12] = 0.55
    contain[12] = 0.4  # below the threshold
    lift = np.zeros(N)
    lift[13] = 1.0  # an ignored affordance
    return {"grasp": grasp, "wrap_grasp": wrap, "pourable": pour, "contain": contain,
            "lift": lift}


def test_maps_affordances_to_regions(tmp_path):
    path = tmp_path / "full_shape_val_data.pkl"
    with open(path, "wb") as f:
        pickle.dump([record("Mug", scores_for_mug(), column=True)], f, protocol=4)
    (shape,) = load_affordancenet(path)
    assert shape.shape_id == "mug_1" and shape.semantic_class == "Mug"
    assert shape.category == "mug" and shape.view_id is None
    assert shape.points.shape == (N, 3) and shape.points.dtype == np.float32
    assert shape.regions.shape == (N,) and shape.regions.dtype == np.int64
    assert shape.scores["grasp"].shape == (N,)
    r = REGION_INDEX
    expected = [r["body"]] + [r["handle"]] * 3 + [r["body"]] * 4 + [r["rim"]] * 4
    expected += [r["body"]] * 4  # below threshold, ignored affordance, unlabelled
    np.testing.assert_array_equal(shape.regions, expected)


def test_bottle_pours_through_its_spout_and_partial_views_load(tmp_path):
    pour = np.zeros(N)
    pour[:3] = 1.0
    path = tmp_path / "partial_view_val_data.pkl"
    with open(path, "wb") as f:
        pickle.dump([record("Bottle", {"pourable": pour}, partial=True)], f, protocol=2)
    shapes = load_affordancenet(path, unlabelled=NO_REGION)
    assert [s.view_id for s in shapes] == ["0", "1"]
    np.testing.assert_array_equal(shapes[0].regions[:3], REGION_INDEX["spout"])
    np.testing.assert_array_equal(shapes[0].regions[3:], NO_REGION)


def test_class_filter(tmp_path):
    path = tmp_path / "d.pkl"
    with open(path, "wb") as f:
        pickle.dump([record("Mug", {}), record("Chair", {})], f)
    assert [s.semantic_class for s in load_affordancenet(path, classes={"Mug"})] == ["Mug"]


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_refuses_pickles_that_name_other_code(tmp_path):
    path = tmp_path / "evil.pkl"
    with open(path, "wb") as f:
        pickle.dump([{"shape_id": Evil()}], f)
    with pytest.raises(pickle.UnpicklingError, match="refusing"):
        load_pickle(path)


def test_y_up_to_z_up():
    np.testing.assert_allclose(y_up_to_z_up(np.array([[0.0, 1.0, 0.0]])), [[0, 0, 1]])
