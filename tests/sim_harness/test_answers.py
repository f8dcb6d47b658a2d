"""Every answer of a trial executed on its own (``igsf-harness answers``), and the crop
judgement learning from those harness rows (``model.crop_training --harness``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sim_harness.runner import trial_seed  # noqa: E402
from sim_harness.trial import (  # noqa: E402
    PlanReply,
    TrialConfig,
    TrialRunner,
    TrialSpec,
    trial_config_dict,
)
from tests.sim_harness.test_trial import _centroid_planner  # noqa: E402


def _two_answers(points, spec, k):
    """test_trial's two grasps the other way round: one in the air first (reachable by
    the floating hand, holds nothing), then top-down at the cloud's top (holds the
    cylinder), each with the width, opening and score an answer carries."""
    poses = _centroid_planner(points, spec, k).poses[::-1]
    return PlanReply(poses, grasps=[{"pose": p.tolist(), "width": 0.05, "opening": 0.08,
                                     "score": 1.0 - i} for i, p in enumerate(poses)])


def _base_judge(tmp_path):
    """A small random plain judgement (seed 0) saved with its card, to fine-tune from."""
    import torch

    from model.crop_judge import CropJudge, save_crop_judge

    torch.manual_seed(0)
    base = tmp_path / "base.safetensors"
    save_crop_judge(CropJudge(width=32), base, {"train_command": "test"})
    return base


@pytest.fixture(scope="module")
def run_folder(cylinder_folder, tmp_path_factory):
    """A run folder of three trials (config.json, trials.jsonl, clouds/), as
    ``igsf-harness run`` writes one."""
    run = tmp_path_factory.mktemp("run")
    cfg = TrialConfig(robot="floating")
    r = TrialRunner(cfg, _two_answers, out_dir=run)
    rows = []
    try:
        for i in range(3):
            seed = trial_seed("cyl_test", "lift", i)
            rows.append(r.run(TrialSpec(str(cylinder_folder), "cyl_test", "lift", i, seed,
                                        robot="floating")))
    finally:
        r.close()
    (run / "config.json").write_text(json.dumps({"trial": trial_config_dict(cfg)}))
    (run / "trials.jsonl").write_text("".join(json.dumps(d) + "\n" for d in rows))
    return run, rows


@pytest.fixture(scope="module")
def answers(run_folder):
    from sim_harness.answers import load_answers, run_answers

    run, _ = run_folder
    out = run_answers(run, trials=None, workers=1, progress=False)
    return out, load_answers(out)


def test_the_run_config_round_trips_and_unreplayable_runs_are_refused():
    from sim_harness.answers import trial_config_from_dict

    for cfg in (TrialConfig(), TrialConfig(robot="floating", pregrasp="full")):
        assert trial_config_from_dict(json.loads(json.dumps(trial_config_dict(cfg)))) == cfg
    with pytest.raises(ValueError, match="clutter"):
        trial_config_from_dict({"clutter": {"neighbours": [2, 3]}})
    with pytest.raises(ValueError, match="camera"):
        trial_config_from_dict({"cloud_frame": "camera"})


def test_every_answer_is_executed_and_agrees_with_the_trial(run_folder, answers):
    _, rows = run_folder
    path, lines = answers
    assert sorted(a["key"] for a in lines) == sorted(d["key"] for d in rows)
    by_key = {d["key"]: d for d in rows}
    for a in lines:
        d = by_key[a["key"]]
        air, top = a["answers"]
        assert air["reachable"] and not air["success"] and air["rise"] < 0.01
        assert top["reachable"] and top["success"] and top["held"]
        assert top["touched"] == ["body", "body"] and top["aligned"]  # lift: the body
        assert a["targets"] == ["body"]
        # The trial itself executed its first reachable answer: the one in the air.
        assert a["protocol_rank"] == 0 == d["chosen"]["rank"]
        assert a["protocol_success"] == d["flags"]["success"] == air["success"]


def test_answers_resume_and_the_table_shows_the_gain_of_a_better_order(run_folder, answers):
    from sim_harness.answers import answer_table, load_answers, run_answers

    run, _ = run_folder
    path, lines = answers
    before = path.read_text()
    run_answers(run, trials=None, workers=1, progress=False)  # all done: nothing added
    assert path.read_text() == before
    part = run / "part.jsonl"
    run_answers(run, part, trials=[0, 2], workers=1, progress=False, limit=1)
    run_answers(run, part, trials=[0, 2], workers=1, progress=False)
    assert sorted(a["trial"] for a in load_answers(part)) == [0, 2]
    table = answer_table(lines)
    assert "| lift | 3 | 0.0 % | 100.0 % | 0.0 % | 100.0 % | 50.0 % |" in table
    assert table.splitlines()[-1].startswith("| all | 3 |")


def test_the_cli_replays_and_prints_and_refuses_bad_arguments(run_folder, answers, tmp_path,
                                                               capsys):
    from sim_harness.cli import main

    run, _ = run_folder
    assert main(["answers", str(run), "--table"]) == 0
    assert "best of the answers" in capsys.readouterr().out
    out = tmp_path / "a.jsonl"
    assert main(["answers", str(run), "--out", str(out), "--trials", "1",
                 "--no-progress"]) == 0
    assert [json.loads(s)["trial"] for s in out.read_text().splitlines()] == [1]
    with pytest.raises(SystemExit, match="--trials"):
        main(["answers", str(run), "--trials", "one"])
    with pytest.raises(SystemExit, match="no trials.jsonl|no config.json"):
        main(["answers", str(tmp_path), "--out", str(tmp_path / "b.jsonl")])
    with pytest.raises(SystemExit, match="no answers file"):
        main(["answers", str(tmp_path), "--table"])


def test_harness_rows_are_crops_of_the_executed_answers_with_their_outcome(run_folder,
                                                                           answers):
    from model.crop_judge import crop_inputs
    from model.crop_training import harness_set, merge_sets
    from model.geometry import pose_to_matrix
    from model.pipeline.preprocess import downsample

    run, rows = run_folder
    data = harness_set([run], progress=False)
    n = 2 * len(rows)
    assert data["crops"].shape == (n, 256, 3) and data["glob"].shape == (n, 8)
    assert data["harness"].all() and data["planned"].all()
    # Per trial: the answer in the air failed, the top-down one held.
    assert data["label"].tolist() == [False, True] * len(rows)
    assert np.bincount(data["group"]).tolist() == [2] * len(rows)
    # The crops are the trial's cloud, downsampled as the planner does, at its answers.
    _, a0 = answers
    d = {r["key"]: r for r in rows}[a0[0]["key"]]
    pts = downsample(np.load(run / d["cloud_file"]).astype(np.float32), 1024)
    poses = np.stack([pose_to_matrix(np.asarray(g["pose"])) for g in d["returned"]])
    crops, _ = crop_inputs(pts.astype(np.float64), poses, [0.05, 0.05])
    np.testing.assert_allclose(data["crops"][:2], crops)
    assert not data["crops"][0].any() and data["crops"][1].any()  # nothing in the air
    merged = merge_sets(data, data, weights=[1.0, 3.0])
    assert len(merged["label"]) == 2 * n and merged["weight"].tolist() == [1.0] * n + [3.0] * n
    assert merged["object"].tolist() == [0] * n + [1] * n
    with pytest.raises(ValueError, match="weight"):
        merge_sets(data, weights=[0.0])
    with pytest.raises(FileNotFoundError, match="answers"):
        harness_set([run / "none.jsonl"])


def test_a_judgement_fine_tuned_on_harness_rows_learns_them(run_folder, answers, tmp_path,
                                                             capsys):
    import torch

    from model.crop_judge import load_crop_judge
    from model.crop_training import harness_set, main

    run, _ = run_folder
    base = _base_judge(tmp_path)
    out = tmp_path / "tuned.safetensors"
    assert main(["train", "--harness", str(run), "--init", str(base), "--out", str(out),
                 "--epochs", "80", "--lr", "3e-3", "--threads", "1"]) == 0
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["harness_rows"] == card["rows"] == 6 and card["init"] == str(base)
    assert card["width"] == 32 and card["losses"][-1] < card["losses"][0]
    data = harness_set([run], progress=False)
    net = load_crop_judge(out)
    with torch.no_grad():
        p = torch.sigmoid(net(torch.from_numpy(data["crops"]),
                              torch.from_numpy(data["glob"]))).numpy()
    assert (p[data["label"]] > 0.8).all() and (p[~data["label"]] < 0.2).all()
    assert main(["train", "--out", str(out)]) == 2
    assert "--harness" in capsys.readouterr().err
    assert main(["train", "--harness", str(run), "--lr", "0", "--out", str(out)]) == 2


def test_widened_judgement_answers_as_the_plain_one_on_both_heads():
    import torch

    from model.crop_judge import CropJudge, crop_inputs
    from model.crop_training import widened

    torch.manual_seed(1)
    plain = CropJudge(width=32).eval()
    wide = widened(plain)
    assert wide.task_aware and wide.width == 32 and widened(wide) is wide
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3)) * 0.03
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(4, 3)) * 0.01
    crops, glob = crop_inputs(pts, poses, np.full(4, 0.05), values=rng.random((300, 1)))
    with torch.no_grad():
        a = plain(torch.from_numpy(crops[..., :3].copy()), torch.from_numpy(glob))
        b = wide(torch.from_numpy(crops), torch.from_numpy(glob))
    torch.testing.assert_close(b, torch.stack([a, a], -1))


def test_task_aware_harness_rows_label_every_task_from_the_touched_regions(run_folder,
                                                                            answers, tmp_path):
    from model.crop_training import harness_set, main
    from model.planner import Planner

    run, rows = run_folder
    planner = Planner.random_init("compact", seed=0)
    data = harness_set([run], planner=planner, progress=False)
    tasks = list(data["tasks"])
    assert tasks == list(planner.ontology.tasks)
    n = 2 * len(rows)
    assert data["crops"].shape == (n, 256, 3 + len(tasks))
    assert data["aligned"].shape == (n, len(tasks)) and data["trial_task"].tolist() == ["lift"] * n
    # The cylinder's body: held level on it serves lift, handover and grasp (whose targets
    # are the body here), never drink (the rim); the answer in the air serves none.
    held = data["label"]
    assert not data["aligned"][~held].any()
    for t in ("lift", "grasp"):
        assert data["aligned"][held, tasks.index(t)].all()
    assert not data["aligned"][held, tasks.index("drink")].any()
    assert ((0 <= data["crops"][..., 3:]) & (data["crops"][..., 3:] <= 1)).all()
    # The CLI fine-tunes a plain judgement into a task-aware one on these rows (the
    # shipped planner's A_T), and refuses to mix them with --data rows.

    from model.crop_judge import load_crop_judge

    base = _base_judge(tmp_path)
    out = tmp_path / "aware.safetensors"
    assert main(["train", "--harness", str(run), "--task-aware", "--init", str(base),
                 "--out", str(out), "--epochs", "60", "--lr", "3e-3", "--threads", "1"]) == 0
    net = load_crop_judge(out)
    assert net.task_aware and net.width == 32
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["harness_rows"] == n and card["tasks"] == tasks
    assert card["losses"][-1] < card["losses"][0]
    assert main(["train", "--harness", str(run), "--data", str(tmp_path), "--task-aware",
                 "--out", str(out)]) == 2


def test_pairwise_batches_keep_groups_whole_and_the_pair_loss_ranks_within_them():
    import torch

    from model.crop_training import _group_batches, _pair_loss

    groups = torch.tensor([3, 0, 0, 1, 3, 2, 2, 2, 1, 0])
    for seed in (0, 1):
        batches = _group_batches(groups, 4, torch.Generator().manual_seed(seed))
        rows = torch.cat(batches)
        assert sorted(rows.tolist()) == list(range(10))  # every row once
        for b in batches:  # a group lies in one batch, whole
            for k in groups[b].unique():
                assert int((groups[b] == k).sum()) == int((groups == k).sum())
        again = _group_batches(groups, 4, torch.Generator().manual_seed(seed))
        assert all(torch.equal(a, b) for a, b in zip(batches, again, strict=True))
    # Only pairs of one group with different targets count: here (0 over 1) in group 0;
    # row 2 (group 1) outranks nothing of its own group.
    logit = torch.tensor([2.0, 0.0, 5.0])
    target = torch.tensor([1.0, 0.0, 0.0])
    g = torch.tensor([0, 0, 1])
    torch.testing.assert_close(_pair_loss(logit, target, g),
                               torch.nn.functional.softplus(torch.tensor(-2.0)))
    # Two heads: each head's pairs, the mean over the heads that have any.
    two = _pair_loss(torch.stack([logit, -logit], -1), torch.stack([target, target], -1), g)
    torch.testing.assert_close(two, (torch.nn.functional.softplus(torch.tensor(-2.0))
                                     + torch.nn.functional.softplus(torch.tensor(2.0))) / 2)
    assert float(_pair_loss(logit, torch.zeros(3), g)) == 0.0


def test_a_pairwise_judgement_orders_each_trial_and_the_cli_checks_its_use(run_folder,
                                                                           answers, tmp_path,
                                                                           capsys):
    import torch

    from model.crop_judge import load_crop_judge
    from model.crop_training import harness_set, main, train_crop_judge

    run, _ = run_folder
    data = harness_set([run], progress=False)
    with pytest.raises(ValueError, match="groups"):
        train_crop_judge({k: v for k, v in data.items() if k != "group"}, epochs=1,
                         pairwise=1.0, progress=False)
    base = _base_judge(tmp_path)
    out = tmp_path / "pw.safetensors"
    assert main(["train", "--harness", str(run), "--init", str(base), "--out", str(out),
                 "--epochs", "60", "--lr", "3e-3", "--threads", "1", "--pairwise", "2"]) == 0
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["pairwise"] == 2.0 and card["losses"][-1] < card["losses"][0]
    net = load_crop_judge(out)
    with torch.no_grad():
        p = net(torch.from_numpy(data["crops"]), torch.from_numpy(data["glob"])).numpy()
    mixed = 0
    for k in np.unique(data["group"]):  # within each trial, the held answer ranks first
        m = data["group"] == k
        if 0 < data["label"][m].sum() < m.sum():
            mixed += 1
            assert p[m][data["label"][m]].min() > p[m][~data["label"][m]].max()
    assert mixed == len(np.unique(data["group"]))  # each trial: one answer fails, one holds
    for bad in (["--pairwise", "-1"], ["--pairwise", "1", "--data", str(run)]):
        assert main(["train", "--harness", str(run), "--out", str(out), *bad]) == 2
        assert "--pairwise" in capsys.readouterr().err
