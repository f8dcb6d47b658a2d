"""Seeds, resuming and the report, with a stand-in planner (no service needed)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim_harness.methods import resolve
from sim_harness.runner import RunConfig, finished_keys, make_specs, read_rows, run, trial_seed
from sim_harness.trial import TrialConfig

pytest.importorskip("pybullet")


def test_trial_seeds_are_stable_and_distinct():
    # A fixed value: the seed must never depend on the process (Python's hash is salted).
    assert trial_seed("mug_1000000", "pour", 0) == trial_seed("mug_1000000", "pour", 0)
    assert trial_seed("mug_1000000", "pour", 0) == 7341219063190988425
    import hashlib

    digest = hashlib.sha256(b"0|mug_1000000|pour|0").digest()
    assert trial_seed("mug_1000000", "pour", 0) == int.from_bytes(digest[:8], "little") & (
        2**63 - 1
    )
    seeds = {trial_seed(o, t, i) for o in ("a", "b") for t in ("pour", "lift") for i in range(5)}
    assert len(seeds) == 20
    assert trial_seed("a", "pour", 0, base=1) != trial_seed("a", "pour", 0)


def top_down_planner():
    """Factory of a planner that grasps the cloud top-down (picklable for workers)."""
    from model.geometry import grasp_frame, matrix_to_pose
    from sim_harness.trial import PlanReply

    def plan(points, spec, k):
        c = points.mean(0)
        t = np.eye(4)
        t[:3, :3] = grasp_frame(np.array([0, 0, -1.0]), np.array([0, 1.0, 0]))
        t[:3, 3] = [c[0], c[1], points[:, 2].max() - 0.03]
        return PlanReply(matrix_to_pose(t)[None], info={"model": {"name": "stand-in"}})

    return plan


def _cfg(out, folders, trials, method="igsf", run_name=None):
    return RunConfig(
        out=out,
        objects=folders,
        method=resolve(method),
        tasks=["lift"],
        trials=trials,
        workers=1,
        progress=False,
        trial=TrialConfig(robot="floating", cloud_points=256),
        planner_factory=top_down_planner,
        run_name=run_name,
    )


def test_resume_skips_finished_trials_and_retries_errors(tmp_path, cylinder_folder):
    out = tmp_path / "run"
    s1 = run(_cfg(out, [cylinder_folder], 2))
    assert (s1["ran"], s1["skipped"]) == (2, 0)
    first = read_rows(out)
    assert [r["trial"] for r in first] == [0, 1]
    s2 = run(_cfg(out, [cylinder_folder], 3))
    assert (s2["ran"], s2["skipped"]) == (1, 2)
    rows = read_rows(out)
    assert len(rows) == 3 and rows[:2] == first
    # An error row (e.g. the service went away) is retried; a half-written line is ignored.
    with open(out / "trials.jsonl", "a") as f:
        err = {"key": "igsf@floating|cyl_test|lift|3", "status": "error", "error": "x"}
        f.write(json.dumps(err) + "\n")
        f.write('{"key": "igsf@floating|cyl_te')
    assert finished_keys(out) == {
        "igsf@floating|cyl_test|lift|0",
        "igsf@floating|cyl_test|lift|1",
        "igsf@floating|cyl_test|lift|2",
    }
    (out / "trials.jsonl").write_text((out / "trials.jsonl").read_text() + "\n")
    s3 = run(_cfg(out, [cylinder_folder], 4))
    assert (s3["ran"], s3["skipped"]) == (1, 3)
    assert len(finished_keys(out)) == 4
    # Same seeds as a fresh run: the trial's seed is in its spec.
    specs = make_specs(_cfg(out, [cylinder_folder], 4))
    by_key = {r["key"]: r for r in read_rows(out) if r.get("status") == "ok"}
    assert all(by_key[s.key]["seed"] == s.seed for s in specs)
    assert (out / "config.json").is_file() and len(
        (out / "runs.jsonl").read_text().splitlines()
    ) == 3


def test_report_from_two_methods(tmp_path, cylinder_folder, box_folder):
    from sim_harness.report import build_report

    a, b = tmp_path / "igsf", tmp_path / "ta"
    run(_cfg(a, [cylinder_folder, box_folder], 2, "igsf"))
    run(_cfg(b, [cylinder_folder, box_folder], 2, "task_agnostic"))
    rep = tmp_path / "report"
    summary = build_report([a, b], rep)
    for f in (
        "report.md",
        "summary.json",
        "metrics.png",
        "precision.png",
        "per_task.png",
        "figure3.png",
    ):
        assert (rep / f).is_file(), f
    data = json.loads((rep / "summary.json").read_text())
    assert set(data) == {"igsf@floating", "task_agnostic@floating"}
    for m in data.values():
        for k in ("trials", "gsr", "ta", "inside", "kinematic_validity", "pose_mse"):
            assert k in m
        assert m["trials"] == 4
        assert 0 <= m["gsr"] <= 100
        assert m["pose_mse"] is None  # no grasps.h5 in these folders
    # The same planner on the same seeds: both methods agree trial by trial.
    assert data["igsf@floating"]["gsr"] == data["task_agnostic@floating"]["gsr"]
    md = (rep / "report.md").read_text()
    for heading in ("Table 3", "Table 4", "Table 5", "Table 6", "paired t-tests", "95.1"):
        assert heading in md
    assert summary["igsf@floating"]["pairs"] == 2


def test_a_folder_refuses_a_different_experiment(tmp_path, cylinder_folder):
    from dataclasses import replace

    from sim_harness.panda import ControlConfig

    out = tmp_path / "run"
    run(_cfg(out, [cylinder_folder], 1))
    other = _cfg(out, [cylinder_folder], 2)
    other.trial = replace(other.trial, control=ControlConfig(grip_force=10.0))
    with pytest.raises(ValueError, match="different trial"):
        run(other)
    other.allow_mixed = True
    assert run(other)["ran"] == 1


def test_a_run_name_reports_one_method_twice_paired(tmp_path, cylinder_folder, box_folder):
    """Two runs of ``igsf`` (say, against services with different planner settings) under
    their own names: their own trial keys, the same seeds, and a report that pairs them."""
    from sim_harness.report import build_report

    objs = [cylinder_folder, box_folder]
    a, b = tmp_path / "paper", tmp_path / "contact"
    run(_cfg(a, objs, 2))
    s = run(_cfg(b, objs, 2, run_name="igsf_contact"))
    rows_a, rows_b = read_rows(a), read_rows(b)
    assert {r["run"] for r in rows_b} == {"igsf_contact@floating"}
    assert {r["method"] for r in rows_b} == {"igsf"}
    assert sorted(r["key"] for r in rows_b) == sorted(
        r["key"].replace("igsf@", "igsf_contact@", 1) for r in rows_a
    )
    assert sorted(r["seed"] for r in rows_a) == sorted(r["seed"] for r in rows_b)
    runs_b = [json.loads(line) for line in (b / "runs.jsonl").read_text().splitlines()]
    assert runs_b[0]["run"] == "igsf_contact@floating" and s["ran"] == 4
    # Resuming under the same name runs nothing; under another name the folder refuses.
    assert run(_cfg(b, objs, 2, run_name="igsf_contact"))["ran"] == 0
    with pytest.raises(ValueError, match="different run_name"):
        run(_cfg(b, objs, 2, run_name="other"))
    summary = build_report([a, b], tmp_path / "report", figures=False)
    assert set(summary) == {"igsf@floating", "igsf_contact@floating"}
    assert summary["igsf_contact@floating"]["trials"] == 4
    md = (tmp_path / "report" / "report.md").read_text()
    assert "IGSF (ours), floating hand vs igsf_contact, floating hand" in md


@pytest.mark.parametrize("name", ["", " ", "a|b", "a/b", "igsf@arm"])
def test_a_bad_run_name_is_refused(tmp_path, cylinder_folder, name):
    with pytest.raises(ValueError, match="run name"):
        _cfg(tmp_path / "x", [cylinder_folder], 1, run_name=name)
    from sim_harness.cli import main

    argv = ["run", "--server", "http://127.0.0.1:9", "--objects", str(cylinder_folder),
            "--run-name", name, "--out", str(tmp_path / "y"), "--no-progress"]
    with pytest.raises(SystemExit, match="igsf-harness: run name"):
        main(argv)
    assert not (tmp_path / "y").exists()


def test_report_names_an_earlier_folder_of_the_same_method(tmp_path, cylinder_folder):
    """``NAME=FOLDER`` puts an earlier run of ``igsf`` beside a new one, paired by seed."""
    from sim_harness.report import build_report

    old, new = tmp_path / "old", tmp_path / "new"
    run(_cfg(old, [cylinder_folder], 2))
    run(_cfg(new, [cylinder_folder], 2))
    summary = build_report([f"igsf_v3={old}", new], tmp_path / "report", figures=False)
    assert set(summary) == {"igsf@floating", "igsf_v3"}
    assert summary["igsf_v3"]["trials"] == summary["igsf@floating"]["trials"] == 2
    assert summary["igsf_v3"]["gsr"] == summary["igsf@floating"]["gsr"]  # same planner, seeds
    assert "igsf_v3" in (tmp_path / "report" / "report.md").read_text()
    with pytest.raises(FileNotFoundError):
        build_report([f"igsf_v3={tmp_path / 'missing'}"], tmp_path / "r2", figures=False)


def test_mcap_writes_one_recording_per_trial_and_leaves_rows_alone(tmp_path, cylinder_folder):
    pytest.importorskip("mcap_ros2")
    pytest.importorskip("rosbags")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    plain = run(_cfg(tmp_path / "plain", [cylinder_folder], 1))
    cfg = _cfg(tmp_path / "rec", [cylinder_folder], 1)
    cfg.mcap = tmp_path / "mcap"
    recorded = run(cfg)
    assert plain["ran"] == recorded["ran"] == 1
    (a,), (b,) = read_rows(tmp_path / "plain"), read_rows(tmp_path / "rec")
    assert "mcap_file" not in a
    path = b.pop("mcap_file")
    for r in (a, b):
        r.pop("timings")
        r["camera"].pop("render_s", None)
    assert a == b  # the flag changes nothing the trial measures
    (f,) = sorted((tmp_path / "mcap").glob("*.mcap"))
    assert str(f) == path and f.name == "igsf@floating__cyl_test__lift__0.mcap"
    with open(f, "rb") as fh:
        got = {ch.topic: (sch.name, m) for sch, ch, _, m in
               make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()}
    assert {t: n for t, (n, _) in got.items()} == {
        "/igsf/cloud": "sensor_msgs/msg/PointCloud2",
        "/igsf/grasps": "geometry_msgs/msg/PoseArray",
        "/igsf/grippers": "visualization_msgs/msg/MarkerArray",
        "/igsf/plan": "std_msgs/msg/String",
        "/igsf/outcome": "std_msgs/msg/String",
    }
    cloud = got["/igsf/cloud"][1]
    assert cloud.header.frame_id == "world" and cloud.width == b["cloud_points"]
    outcome = json.loads(got["/igsf/outcome"][1].data)
    assert outcome["key"] == b["key"] and outcome["flags"] == b["flags"]
    assert len(got["/igsf/grasps"][1].poses) == b["plan"]["n_grasps"] == 1
