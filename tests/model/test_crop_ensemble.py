"""The crop judgement ensemble: the mean of its members, saved and loaded as one file."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from model.crop_judge import CropEnsemble, CropJudge, load_crop_judge, save_crop_judge


def _scene(seed=0, m=6):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(400, 3)) * 0.03
    poses = np.tile(np.eye(4), (m, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(m, 3)) * 0.01
    return pts, poses, np.full(m, 0.05), rng.random(400)


def _judges(tmp_path, aware=True, n=2):
    files = []
    for i in range(n):
        torch.manual_seed(i)
        f = tmp_path / f"j{i}.safetensors"
        save_crop_judge(CropJudge(width=32, task_aware=aware), f, {"train_command": f"t{i}"})
        files.append(f)
    return files


@pytest.mark.parametrize("aware", [False, True])
def test_the_ensemble_answers_the_mean_of_its_judgements_and_round_trips(tmp_path, aware):
    from model.crop_training import main

    files = _judges(tmp_path, aware)
    members = [load_crop_judge(f) for f in files]
    pts, poses, widths, amap = _scene()
    heads = ("level", "task") if aware else ("task",)
    out = tmp_path / "ens.safetensors"
    assert main(["ensemble", *map(str, files), "--out", str(out)]) == 0
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["members"] == 2 and card["task_aware"] is aware and card["width"] == 32
    assert [m["train_command"] for m in card["member_files"]] == ["t0", "t1"]
    ens = load_crop_judge(out)
    assert isinstance(ens, CropEnsemble) and ens.task_aware is aware and ens.points == 256
    for head in heads:
        each = [m.probability(pts, poses, widths, task_map=amap, head=head) for m in members]
        got = ens.probability(pts, poses, widths, task_map=amap, head=head)
        np.testing.assert_allclose(got, np.mean(each, 0), atol=1e-6)
        assert not np.allclose(each[0], each[1])  # two different judgements, averaged


def test_the_ensemble_refuses_what_it_cannot_average(tmp_path, capsys):
    from model.crop_training import main, train_crop_judge

    with pytest.raises(ValueError, match="at least 2"):
        CropEnsemble([CropJudge(width=32)])
    with pytest.raises(ValueError, match="share"):
        CropEnsemble([CropJudge(width=32), CropJudge(width=64)])
    with pytest.raises(ValueError, match="share"):
        CropEnsemble([CropJudge(width=32), CropJudge(width=32, task_aware=True)])
    plain, aware = _judges(tmp_path, False, 1)[0], tmp_path / "aware.safetensors"
    save_crop_judge(CropJudge(width=32, task_aware=True), aware, {"train_command": "t"})
    out = tmp_path / "ens.safetensors"
    assert main(["ensemble", str(plain), str(aware), "--out", str(out)]) == 2
    assert "share" in capsys.readouterr().err
    assert main(["ensemble", str(plain), str(tmp_path / "none.safetensors"),
                 "--out", str(out)]) == 2
    assert not out.exists()
    ens = CropEnsemble([CropJudge(width=32), CropJudge(width=32)])
    data = {"crops": np.zeros((4, 256, 3), np.float32),
            "glob": np.zeros((4, 8), np.float32), "label": np.ones(4, bool)}
    with pytest.raises(ValueError, match="ensemble"):
        train_crop_judge(data, epochs=1, init=ens, progress=False)


def test_a_planner_reranks_by_an_ensemble_file(tmp_path):
    from model.crop_training import ensemble
    from model.planner import Planner
    from model.weights import SHIPPED

    out = tmp_path / "ens.safetensors"
    ensemble(_judges(tmp_path, True), out)
    planner = Planner.from_weights(SHIPPED, crop_judge=str(out), crop_weight=50.0)
    assert isinstance(planner.crop_judge, CropEnsemble)
    rng = np.random.default_rng(0)
    a, h = rng.uniform(-np.pi / 2, np.pi / 2, 2048), rng.uniform(0.0, 0.12, 2048)
    cloud = np.stack([0.55 - 0.03 * np.cos(a), 0.03 * np.sin(a), 0.4 + h], 1).astype(
        np.float32)  # the near half of an upright cylinder, as a camera sees it
    plain = Planner.from_weights(SHIPPED, crop_weight=0.0).plan(cloud, "grasp", num_grasps=10)
    plan = planner.plan(cloud, "grasp", num_grasps=10)
    assert len(plan.poses) == len(plain.poses) > 1 and (np.diff(plan.scores) <= 1e-9).all()
    key = lambda o: sorted(map(tuple, np.round(o.poses, 5)))  # noqa: E731
    assert key(plan) == key(plain)  # the same pool of answers, re-ordered
    assert not np.array_equal(plan.poses, plain.poses)
