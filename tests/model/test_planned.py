"""Planner rows (``model.data.planned``, ``igsf-data planned``): the harness-like
placement, rows in the object frame verified by the label physics, resumable files,
and the dataset's ``held_planned`` rows."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from model.data.planned import (
    HARNESS_AZIMUTH_DEG,
    HARNESS_TABLE_Z,
    HARNESS_X,
    HARNESS_Y,
    PLANNED_FILE,
    PlannedConfig,
    harness_placement,
    load_planned,
    plan_object,
    planned_is_fresh,
    save_planned,
)


@pytest.fixture(scope="module")
def planned_data(tiny_data, tmp_path_factory):
    """A copy of the tiny data set whose objects carry planner rows of the shipped
    planner (written through the CLI with its default weights, as a user would)."""
    from pathlib import Path

    from model.data.cli import main

    root = tmp_path_factory.mktemp("planned") / "data"
    shutil.copytree(tiny_data, root)
    assert main(["planned", "--root", str(root), "--views", "2", "--grasps", "8"]) == 0
    weights = Path(__file__).resolve().parents[2] / "model" / "weights" / "igsf_compact.safetensors"
    return root, weights


def test_the_placement_stands_the_object_on_the_harness_table_facing_its_camera():
    rng = np.random.default_rng(0)
    for _ in range(50):
        cam = np.eye(4)
        cam[:3, 3] = rng.normal(size=3) * [0.6, 0.6, 0.2] + [0, 0, 0.5]
        T = harness_placement(cam, rng)
        o = T[:3, 3]
        assert HARNESS_X[0] <= o[0] <= HARNESS_X[1] and HARNESS_Y[0] <= o[1] <= HARNESS_Y[1]
        assert o[2] == HARNESS_TABLE_Z
        np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)  # a turn about z only
        eye = T[:3, :3] @ cam[:3, 3] + o
        bearing = np.arctan2(*(eye[:2] - o[:2])[::-1])
        to_robot = np.arctan2(-o[1], -o[0])
        rel = np.degrees(np.angle(np.exp(1j * (bearing - to_robot))))
        assert abs(rel) <= HARNESS_AZIMUTH_DEG + 1e-9
    a = harness_placement(np.eye(4), np.random.default_rng(3))
    np.testing.assert_array_equal(a, harness_placement(np.eye(4), np.random.default_rng(3)))


def test_the_placement_constants_are_the_harness_own():
    """The model package may not import the harness: its copy of where the harness
    stands objects and looks at them must stay equal to the harness's defaults."""
    from sim_harness.scene import ROBOT_BASE, TABLE_TOP, SceneConfig

    sc = SceneConfig()
    assert (HARNESS_X, HARNESS_Y) == (tuple(sc.object_x), tuple(sc.object_y))
    assert HARNESS_TABLE_Z == TABLE_TOP and tuple(ROBOT_BASE[:2]) == (0.0, 0.0)
    assert tuple(sc.camera.azimuth_deg) == (-HARNESS_AZIMUTH_DEG, HARNESS_AZIMUTH_DEG)


def test_rows_lie_on_the_object_in_its_frame_and_are_judged_by_the_label_physics(planned_data):
    from model.data.mesh import LabelledObject
    from model.data.regions import NO_REGION, REGIONS

    root, _ = planned_data
    folders = sorted(p for p in root.iterdir() if (p / PLANNED_FILE).is_file())
    assert len(folders) == 2
    total = 0
    for f in folders:
        rows = load_planned(f)
        n = len(rows["label"])
        total += n
        assert rows["centre"].shape == (n, 3) and rows["rot"].shape == (n, 3, 3)
        assert rows["touched"].shape == (n, 2) and rows["label"].dtype == bool
        assert set(np.unique(rows["view"])) <= {0, 1} and (rows["rank"] < 8).all()
        assert ((rows["touched"] == NO_REGION) | (rows["touched"] < len(REGIONS))).all()
        np.testing.assert_allclose(rows["rot"] @ rows["rot"].transpose(0, 2, 1),
                                   np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-6)
        if n == 0:
            continue
        # object frame, not the harness's world frame: the grasp centres sit on the object
        mesh = LabelledObject.load(f).mesh
        lo, hi = mesh.bounds
        assert (rows["centre"] > lo - 0.03).all() and (rows["centre"] < hi + 0.03).all()
        # a row held and lifted level touched the object with both fingers
        assert (rows["touched"][rows["label"]] != NO_REGION).all()
    assert total > 0


def test_rows_are_deterministic_and_a_rerun_skips_fresh_objects(planned_data, tmp_path):
    from model.planner import Planner

    root, weights = planned_data
    folder = sorted(p for p in root.iterdir() if (p / PLANNED_FILE).is_file())[0]
    rows = load_planned(folder)
    again = plan_object(folder, Planner.from_weights(weights),
                        config=PlannedConfig(views=2, grasps=8))
    for k, v in rows.items():
        np.testing.assert_array_equal(v, again[k], err_msg=k)
    cfg = PlannedConfig(views=2, grasps=8)
    from model.data.cli import plan_folder

    assert plan_folder(folder, weights, cfg) == {"object": folder.name, "skipped": True}
    from model.data.planned import planner_identity
    from model.weights import read_card, write_card

    sha = planner_identity(weights)
    assert planned_is_fresh(folder, sha, cfg)
    assert not planned_is_fresh(folder, sha, PlannedConfig(views=3, grasps=8))
    assert not planned_is_fresh(folder, "0" * 64, cfg)
    # the card's planner section is part of the planner: a new setting makes rows stale
    # and so is every file it names beside the weights (the crop judgement)
    copy = tmp_path / "w.safetensors"
    shutil.copy(weights, copy)
    card = read_card(weights)
    named = [card["planner"]["crop_judge"]]
    for f in named:
        shutil.copy(weights.parent / f, tmp_path / f)
    write_card(copy, card)
    assert planner_identity(copy) == sha
    write_card(copy, {**card, "planner": {**card["planner"], "lam": 0.5}})
    assert planner_identity(copy) != sha
    assert not planned_is_fresh(folder, planner_identity(copy), cfg)
    write_card(copy, card)
    (tmp_path / named[0]).write_bytes(b"another judgement")
    assert planner_identity(copy) != sha


def test_save_is_atomic_and_load_reads_what_was_saved(tmp_path):
    rows = {"view": np.array([0, 1]), "task": np.array([2, 2]), "rank": np.array([0, 1]),
            "centre": np.zeros((2, 3)), "rot": np.tile(np.eye(3), (2, 1, 1)),
            "width": np.array([0.01, 0.02]), "label": np.array([True, False]),
            "touched": np.array([[3, 3], [-1, 1]]), "rise_ratio": np.ones(2),
            "turn_deg": np.zeros(2)}
    save_planned(tmp_path, rows, "ab" * 32, PlannedConfig())
    assert sorted(p.name for p in tmp_path.iterdir()) == [PLANNED_FILE]
    back = load_planned(tmp_path)
    for k, v in rows.items():
        np.testing.assert_array_equal(v, back[k])
    assert load_planned(tmp_path / "nowhere") is None


def test_config_and_cli_refuse_bad_settings(tmp_path, capsys):
    from model.data.cli import main

    for kw in ({"views": 0}, {"grasps": 0}, {"grasps": 65}, {"tasks": ()}):
        with pytest.raises(ValueError, match="PlannedConfig"):
            PlannedConfig(**kw)
    assert main(["planned", "--root", str(tmp_path), "--weights",
                 str(tmp_path / "none.safetensors")]) == 2
    assert "no weights file" in capsys.readouterr().err


def test_held_items_take_the_views_planner_rows_first(planned_data):
    from model.data.dataset import GraspViewDataset
    from model.geometry import quat_to_matrix

    root, _ = planned_data
    with pytest.raises(ValueError, match="held_planned"):
        GraspViewDataset(root, 256, progress=False, held_grasps=16, held_planned=17)
    with pytest.raises(ValueError, match="held_planned"):
        GraspViewDataset(root, 256, progress=False, held_grasps=16, held_colliding=6,
                         held_planned=6)
    ds = GraspViewDataset(root, 256, augment=True, progress=False, held_grasps=16,
                          held_planned=6)
    base = GraspViewDataset(root, 256, augment=True, progress=False, held_grasps=16)
    used = 0
    for i in range(len(ds)):
        item, ref = ds[i], base[i]
        torch.testing.assert_close(item["points"], ref["points"])
        assert item["held_centre"].shape == (16, 3)
        k, v = ds.items[i]
        rows = load_planned(ds.folders[k])
        mine = np.nonzero(rows["view"] == v)[0]
        n = min(6, len(mine))
        used += n
        rot, c0 = item["rotation"].numpy().astype(np.float64), item["centroid"].numpy()
        centre = item["held_centre"].numpy()[:n] @ rot + c0  # back to the object frame
        r = rot.T @ quat_to_matrix(item["held_quat"].numpy()[:n].astype(np.float64))
        for j in range(n):  # each of the first n rows is one of the view's planner rows
            d = np.linalg.norm(rows["centre"][mine] - centre[j], axis=1)
            m = mine[int(np.argmin(d))]
            assert d.min() < 1e-5
            np.testing.assert_allclose(r[j], rows["rot"][m], atol=1e-5)
            assert item["held_label"][j].item() == float(rows["label"][m])
            assert item["held_width"][j].item() == pytest.approx(rows["width"][m], abs=1e-6)
            np.testing.assert_array_equal(item["held_touched"][j].numpy(), rows["touched"][m])
        labels = rows["label"][mine]
        if labels.any() and (~labels).any() and n >= 2:  # both kinds present: both taken
            got = item["held_label"].numpy()[:n]
            assert 0 < got.sum() < n
        assert (item["held_valid"].numpy()[:n] == 1).all()
    assert used > 0


@pytest.mark.slow
def test_train_learns_from_the_planner_rows_when_asked(planned_data, tmp_path, monkeypatch):
    """``igsf-train --held-planned P`` builds its data set with ``held_planned=P`` and
    trains the held judgement on those rows (its loss is logged); the card records it."""
    import json

    import model.data.dataset as dataset_mod
    import model.train as train_mod
    from model.weights import read_card

    root, _ = planned_data
    seen = []
    real = dataset_mod.GraspViewDataset

    def spy(*a, **kw):
        ds = real(*a, **kw)
        seen.append(ds.held_planned)
        return ds

    monkeypatch.setattr(dataset_mod, "GraspViewDataset", spy)
    out = tmp_path / "run"
    train_mod.train(train_mod.TrainConfig(
        config="compact-held", data=[str(root)], val=None, out=str(out), name="tiny",
        steps=2, batch_size=2, queries=32, log_every=1, ckpt_every=1, eval_every=100,
        threads=1, workers=0, held_planned=8))
    assert seen and seen[0] == 8
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert any(np.isfinite(r.get("train_held_bce", np.nan)) for r in rows)
    assert "--held-planned 8" in read_card(out / "tiny.safetensors")["train_command"]


# ---------------------------------------------------------------- the crop judgement
def _random_rotation(rng):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()


def test_crops_are_in_the_grasp_frame_and_move_with_the_scene():
    from model.crop_judge import BOX_HI, BOX_LO, CROP_POINTS, GLOBAL_DIM, crop_inputs

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(600, 3)) * 0.04
    pts[0] = [5.0, 5.0, 5.0]  # far from every grasp: in no crop
    poses = np.tile(np.eye(4), (3, 1, 1))
    for i in range(3):
        poses[i, :3, :3] = _random_rotation(rng)
        poses[i, :3, 3] = rng.normal(size=3) * 0.01
    widths = np.array([0.02, 0.05, 0.08])
    crops, glob = crop_inputs(pts, poses, widths)
    assert crops.shape == (3, CROP_POINTS, 3) and glob.shape == (3, GLOBAL_DIM)
    assert crops.dtype == np.float32 and glob.dtype == np.float32
    assert (crops > np.array(BOX_LO) - 1e-6).all() and (crops < np.array(BOX_HI) + 1e-6).all()
    np.testing.assert_allclose(np.linalg.norm(glob[:, :3], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(glob[:, 6], widths / 0.08, atol=1e-6)
    # the same scene turned and moved (its up with it): the same inputs
    R, t = _random_rotation(rng), np.array([0.3, -0.2, 0.5])
    moved = poses.copy()
    moved[:, :3, :3] = R @ poses[:, :3, :3]
    moved[:, :3, 3] = poses[:, :3, 3] @ R.T + t
    c2, g2 = crop_inputs(pts @ R.T + t, moved, widths, up=R @ [0, 0, 1.0])
    np.testing.assert_allclose(c2, crops, atol=1e-5)
    np.testing.assert_allclose(g2, glob, atol=1e-5)
    # deterministic; a grasp whose box holds no point sees zeros
    np.testing.assert_array_equal(crop_inputs(pts, poses, widths)[0], crops)
    far = np.eye(4)[None].copy()
    far[0, :3, 3] = [-3.0, 0, 0]
    c3, g3 = crop_inputs(pts, far, [0.05])
    assert not c3.any() and g3[0, 7] == 0.0


def test_the_judgement_is_a_probability_blind_to_point_order():
    from model.crop_judge import CropJudge, crop_inputs

    torch.manual_seed(0)
    net = CropJudge().eval()
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(400, 3)) * 0.03
    poses = np.tile(np.eye(4), (4, 1, 1))
    p = net.probability(pts, poses, np.full(4, 0.04))
    assert p.shape == (4,) and ((p >= 0) & (p <= 1)).all()
    crops, glob = crop_inputs(pts, poses, np.full(4, 0.04))
    with torch.no_grad():
        a = net(torch.from_numpy(crops), torch.from_numpy(glob))
        b = net(torch.from_numpy(crops[:, ::-1].copy()), torch.from_numpy(glob))
    torch.testing.assert_close(a, b)
    assert net.probability(pts, np.zeros((0, 4, 4)), np.zeros(0)).shape == (0,)


@pytest.fixture(scope="module")
def crop_weights(planned_data, tmp_path_factory):
    from model.crop_training import main

    out = tmp_path_factory.mktemp("crop") / "judge.safetensors"
    root, _ = planned_data
    assert main(["train", "--data", str(root), "--out", str(out), "--epochs", "60",
                 "--threads", "1"]) == 0
    return out


def test_training_learns_the_rows_and_the_file_is_checked(planned_data, crop_weights):
    import json

    from model.crop_judge import load_crop_judge
    from model.crop_training import training_set

    root, _ = planned_data
    card = json.loads(crop_weights.with_suffix(".json").read_text())
    assert card["losses"][-1] < card["losses"][0]
    assert card["planner_rows"] > 0 and card["rows"] > card["planner_rows"]
    data = training_set(sorted(root.iterdir()), progress=False)
    assert len(data["label"]) == card["rows"] and data["crops"].shape[1:] == (256, 3)
    net = load_crop_judge(crop_weights)
    from sklearn.metrics import roc_auc_score

    with torch.no_grad():
        logits = net(torch.from_numpy(data["crops"]), torch.from_numpy(data["glob"])).numpy()
    if 0 < data["label"].sum() < len(data["label"]):
        assert roc_auc_score(data["label"], logits) > 0.6  # it fitted its rows
    bad = crop_weights.parent / "bad.safetensors"
    shutil.copy(crop_weights, bad)
    bad.with_suffix(".json").write_text(json.dumps({**card, "sha256": "0" * 64}))
    with pytest.raises(ValueError, match="sha256"):
        load_crop_judge(bad)
    with pytest.raises(ValueError, match="not found"):
        load_crop_judge(crop_weights.parent / "none.safetensors")


def test_the_planner_reranks_its_answers_by_the_crop_judgement(planned_data, crop_weights,
                                                               tmp_path):
    import json

    from model.crop_judge import load_crop_judge
    from model.planner import Planner

    root, weights = planned_data
    folder = sorted(p for p in root.iterdir() if (p / PLANNED_FILE).is_file())[0]
    with np.load(folder / "views.npz") as z:
        cloud = z["points"][z["offsets"][0]:z["offsets"][1]].astype(np.float32)
    cloud = cloud + np.float32([0.55, 0.0, 0.4])
    plain = Planner.from_weights(weights).plan(cloud, "grasp", num_grasps=10)
    judge = load_crop_judge(crop_weights)
    with pytest.raises(ValueError, match="crop_judge"):
        Planner.from_weights(weights, crop_weight=1.0, crop_judge=None)
    with pytest.raises(ValueError, match="crop_weight"):
        Planner.from_weights(weights, crop_weight=-1.0, crop_judge=judge)
    # the card names the judge's file beside the weights
    shutil.copy(weights, tmp_path / "w.safetensors")
    card = json.loads(weights.with_suffix(".json").read_text())
    card["planner"] = {**card.get("planner", {}), "crop_judge": "judge.safetensors",
                       "crop_weight": 50.0}
    (tmp_path / "w.json").write_text(json.dumps(card))
    for ext in (".safetensors", ".json"):
        shutil.copy(crop_weights.with_suffix(ext), tmp_path / ("judge" + ext))
    planner = Planner.from_weights(tmp_path / "w.safetensors")
    assert planner.crop_weight == 50.0 and planner.crop_judge is not None
    out = planner.plan(cloud, "grasp", num_grasps=10)
    assert len(out.poses) == len(plain.poses) > 1
    assert (np.diff(out.scores) <= 1e-9).all()  # ranked by the re-ranked score
    # the same answers (the pool is the 10 best), re-ordered by score + w*C
    key = lambda o: sorted(map(tuple, np.round(o.poses, 5)))  # noqa: E731
    assert key(out) == key(plain)
    sent = np.asarray(planner.plan(cloud, "grasp", num_grasps=3).poses)
    np.testing.assert_allclose(sent, out.poses[:3], atol=1e-9)
    # crop_task_weights: a task's own weight in place of crop_weight (0: not re-ranked)
    per_task = Planner.from_weights(tmp_path / "w.safetensors",
                                    crop_task_weights={"grasp": 0.0, "pour": 50.0})
    assert per_task.crop_task_weights == {"grasp": 0.0, "pour": 50.0}
    unranked = Planner.from_weights(weights, crop_weight=0.0).plan(cloud, "grasp",
                                                                   num_grasps=10)
    np.testing.assert_array_equal(per_task.plan(cloud, "grasp", num_grasps=10).poses,
                                  unranked.poses)
    np.testing.assert_array_equal(per_task.plan(cloud, "pour", num_grasps=10).poses,
                                  planner.plan(cloud, "pour", num_grasps=10).poses)
    for bad, why in (({"stir": 1.0}, "unknown task 'stir'"), ({"pour": -1.0}, "'pour'"),
                     ({"pour": True}, "'pour'"), ([1.0], "an object")):
        with pytest.raises(ValueError, match=f"crop_task_weights.*{why}"):
            Planner.from_weights(weights, crop_judge=judge, crop_task_weights=bad)
    with pytest.raises(ValueError, match="crop_judge"):
        Planner.from_weights(weights, crop_weight=0.0, crop_judge=None,
                             crop_task_weights={"pour": 1.0})


# ------------------------------------------------------ the task-aware crop judgement
def test_crop_points_carry_the_values_of_the_cloud_points_they_are():
    from model.crop_judge import crop_inputs

    rng = np.random.default_rng(4)
    pts = rng.normal(size=(500, 3)) * 0.03
    values = rng.random((500, 2)).astype(np.float32)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(3, 3)) * 0.01
    plain, glob = crop_inputs(pts, poses, np.full(3, 0.05))
    crops, glob2 = crop_inputs(pts, poses, np.full(3, 0.05), values=values)
    assert crops.shape == plain.shape[:2] + (5,)
    np.testing.assert_array_equal(crops[..., :3], plain)
    np.testing.assert_array_equal(glob2, glob)
    for i in range(3):  # each crop point's values are those of the cloud point it is
        d = np.linalg.norm((pts - poses[i, :3, 3])[None] - crops[i, :, None, :3], axis=-1)
        np.testing.assert_array_equal(crops[i, :, 3:], values[d.argmin(1)])


@pytest.fixture(scope="module")
def task_crop(planned_data, tmp_path_factory):
    """A task-aware judgement trained on the planner rows by the CLI, and its set."""
    from model.crop_training import main, training_set
    from model.planner import Planner

    root, weights = planned_data
    out = tmp_path_factory.mktemp("crop_task") / "judge.safetensors"
    assert main(["train", "--data", str(root), "--out", str(out), "--epochs", "40",
                 "--threads", "1", "--width", "32", "--task-aware", str(weights)]) == 0
    data = training_set(sorted(root.iterdir()), planner=Planner.from_weights(weights),
                        progress=False)
    return out, data


def test_the_task_aware_set_labels_every_task_as_the_harness_counts(planned_data, task_crop):
    from model.crop_judge import BOX_HI, BOX_LO
    from model.data.regions import NO_REGION

    _, data = task_crop
    tasks = list(data["tasks"])
    assert tasks == ["pour", "handover", "drink", "lift", "grasp"]
    m = len(data["label"])
    assert data["crops"].shape == (m, 256, 3 + len(tasks)) and data["aligned"].shape == (m, 5)
    assert not (data["aligned"] & ~data["label"][:, None]).any()  # aligned ones are held
    xyz, amap = data["crops"][..., :3], data["crops"][..., 3:]
    occupied = np.abs(xyz).sum(-1) > 0
    assert (xyz[occupied] > np.array(BOX_LO) - 1e-5).all()
    assert (xyz[occupied] < np.array(BOX_HI) + 1e-5).all()
    assert (amap >= 0).all() and (amap <= 1 + 1e-5).all() and amap[occupied].std() > 0
    # "grasp" counts every region: held level with both fingers on the object
    root, _ = planned_data
    rows = [load_planned(f) for f in sorted(root.iterdir()) if (f / PLANNED_FILE).is_file()]
    order = [np.argsort(r["view"], kind="stable") for r in rows]  # the set goes view by view
    touched = np.concatenate([r["touched"][o] for r, o in zip(rows, order, strict=True)])
    label = np.concatenate([r["label"][o] for r, o in zip(rows, order, strict=True)])
    planner_rows = data["planned"]
    np.testing.assert_array_equal(data["aligned"][planner_rows, 4],
                                  label & (touched != NO_REGION).all(1))
    assert data["aligned"][:, :4].any() and not data["aligned"][:, :4].all()


def test_a_task_aware_judgement_reads_the_task_map_and_ranks_with_its_head(planned_data,
                                                                           task_crop):
    import json

    from model.crop_judge import load_crop_judge
    from model.planner import Planner

    path, data = task_crop
    card = json.loads(path.with_suffix(".json").read_text())
    assert card["task_aware"] and card["version"] == "2" and card["width"] == 32
    assert card["tasks"][1] == "handover" and len(card["aligned_share"]) == 5
    assert card["losses"][-1] < card["losses"][0]
    net = load_crop_judge(path)
    assert net.task_aware and net.width == 32
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(400, 3)) * 0.03
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(5, 3)) * 0.01
    w = np.full(5, 0.05)
    ones = net.probability(pts, poses, w, task_map=np.ones(400))
    np.testing.assert_allclose(net.probability(pts, poses, w), ones)  # None: all targets
    zeros = net.probability(pts, poses, w, task_map=np.zeros(400))
    level = net.probability(pts, poses, w, task_map=np.zeros(400), head="level")
    assert ones.shape == zeros.shape == level.shape == (5,)
    assert not np.allclose(ones, zeros) and not np.allclose(level, zeros)
    with pytest.raises(ValueError, match="head"):
        net.probability(pts, poses, w, head="stable")
    root, weights = planned_data
    with pytest.raises(ValueError, match="crop_head"):
        Planner.from_weights(weights, crop_judge=net, crop_weight=1.0, crop_head="both")
    folder = sorted(p for p in root.iterdir() if (p / PLANNED_FILE).is_file())[0]
    with np.load(folder / "views.npz") as z:
        cloud = z["points"][z["offsets"][0]:z["offsets"][1]].astype(np.float32)
    cloud = cloud + np.float32([0.55, 0.0, 0.4])
    plain = Planner.from_weights(weights, crop_weight=0.0).plan(cloud, "drink", num_grasps=10)
    key = lambda o: sorted(map(tuple, np.round(o.poses, 5)))  # noqa: E731
    for head in ("task", "level"):
        out = Planner.from_weights(weights, crop_judge=net, crop_weight=50.0,
                                   crop_head=head).plan(cloud, "drink", num_grasps=10)
        assert key(out) == key(plain) and (np.diff(out.scores) <= 1e-9).all()
    # a wider pool: the answers come from the plain planner's 20 best feasible ones
    with pytest.raises(ValueError, match="crop_pool"):
        Planner.from_weights(weights, crop_judge=net, crop_weight=1.0, crop_pool=0)
    plain20 = Planner.from_weights(weights, crop_weight=0.0).plan(cloud, "drink", num_grasps=20)
    wide = Planner.from_weights(weights, crop_judge=net, crop_weight=50.0,
                                crop_pool=20).plan(cloud, "drink", num_grasps=10)
    assert len(wide.poses) == 10 and set(key(wide)) <= set(key(plain20))
    assert set(key(wide)) != set(key(plain))  # it reached past the first 10


# ------------------------------------------------------------------ robust replays
def test_robust_replays_shake_each_row_and_are_added_to_fresh_rows(planned_data, tmp_path):
    from model.crop_training import training_set
    from model.data.cli import main
    from model.data.planned import has_robust, robust_replays

    root = tmp_path / "data"
    shutil.copytree(planned_data[0], root)
    folder = sorted(p for p in root.iterdir() if (p / PLANNED_FILE).is_file())[0]
    rows = load_planned(folder)
    n = len(rows["label"])
    a = robust_replays(folder, rows, 2)
    assert a["robust_label"].shape == (n, 2) and a["robust_touched"].shape == (n, 2, 2)
    b = robust_replays(folder, rows, 2)
    np.testing.assert_array_equal(a["robust_label"], b["robust_label"])  # deterministic
    # a 2 mm / 2 degree shake keeps most outcomes
    assert (a["robust_label"] == rows["label"][:, None]).mean() >= 0.6
    assert not has_robust(folder, 2)
    assert main(["planned", "--root", str(root), "--views", "2", "--grasps", "8",
                 "--robust", "2"]) == 0
    after = load_planned(folder)
    assert has_robust(folder, 2) and not has_robust(folder, 3)
    for key in ("centre", "rot", "label"):  # the rows were kept, not planned again
        np.testing.assert_array_equal(after[key], rows[key])
    np.testing.assert_array_equal(after["robust_label"], a["robust_label"])
    assert main(["planned", "--root", str(root), "--robust", "-1"]) == 2
    # the crop judgement fits the share of the row and its replays held level
    data = training_set([folder], progress=False)
    planned = data["planned"]
    assert data["replayed"][planned].all() and not data["replayed"][~planned].any()
    order = np.argsort(after["view"], kind="stable")
    want = (after["label"][order] + after["robust_label"][order].sum(1)) / 3
    np.testing.assert_allclose(data["target"][planned], want, rtol=1e-6)
    np.testing.assert_array_equal(data["target"][~planned], data["label"][~planned])
    plain = training_set([folder], progress=False, robust=False)
    np.testing.assert_array_equal(plain["target"], plain["label"])
