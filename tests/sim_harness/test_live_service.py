"""End to end: a live service (random-init model, uvicorn in a subprocess), a 2-object,
1-task, 1-trial run through the CLI, resuming, and a valid report."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("pybullet")
pytest.importorskip("uvicorn")

LAUNCHER = (
    "import uvicorn; from service.app import create_app; from service.settings import Settings; "
    "uvicorn.run(create_app(Settings(random_init='compact', grpc_port=0, torch_threads=1)), "
    "host='{host}', port={port}, log_level='warning')"
)


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    from sim_harness.runner import SpawnedServer

    log = tmp_path_factory.mktemp("service") / "server.log"
    srv = SpawnedServer(f'{{python}} -c "{LAUNCHER}"', log=log, timeout=120)
    try:
        srv.start()
    except (RuntimeError, TimeoutError) as e:
        tail = log.read_text()[-3000:] if log.is_file() else ""
        pytest.fail(f"the service did not start: {e}\n{tail}")
    yield srv
    srv.stop()


def _run_args(url, objects, out, method):
    return [
        "run",
        "--server",
        url,
        "--objects",
        *map(str, objects),
        "--tasks",
        "lift",
        "--trials",
        "1",
        "--method",
        method,
        "--out",
        str(out),
        "--no-progress",
    ]


def test_two_objects_one_task_one_trial_against_the_service(
    service, tmp_path, cylinder_folder, box_folder
):
    from sim_harness.cli import main

    out = tmp_path / "run"
    objects = [cylinder_folder, box_folder]
    # Mode "random": a random-init model still returns grasps to execute (its igsf mode
    # typically finds none feasible).
    assert main(_run_args(service.url, objects, out, "random")) == 0
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows), rows
    for r in rows:
        assert r["plan"]["error"] is None and r["plan"]["n_grasps"] >= 1
        assert r["plan"]["model"]["sha256"] == "random-init"
        assert len(r["returned"][0]["pose"]) == 7 and r["top"] is not None
        assert r["cloud_points"] >= 64 and (out / r["cloud_file"]).is_file()
    # Running the same command again runs nothing.
    assert main(_run_args(service.url, objects, out, "random")) == 0
    assert len((out / "trials.jsonl").read_text().splitlines()) == 2
    rep = tmp_path / "report"
    assert main(["report", str(out), "--out", str(rep)]) == 0
    s = json.loads((rep / "summary.json").read_text())["random"]
    assert s["trials"] == 2
    for k in ("gsr", "ta", "inside", "kinematic_validity"):
        assert 0.0 <= s[k] <= 100.0
    assert "pose_mse" in s
    md = (rep / "report.md").read_text()
    assert "Table 3" in md and "Where trials fail" in md


def test_unknown_model_is_refused_readably(service, tmp_path, cylinder_folder):
    from sim_harness.cli import main

    with pytest.raises(SystemExit, match="hosts"):
        main(_run_args(service.url, [cylinder_folder], tmp_path / "x", "no_such_model"))


def test_mcap_recordings_carry_the_services_answer(service, tmp_path, cylinder_folder):
    pytest.importorskip("mcap_ros2")
    pytest.importorskip("rosbags")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from sim_harness.cli import main

    out, rec = tmp_path / "run", tmp_path / "mcap"
    args = _run_args(service.url, [cylinder_folder], out, "random")
    assert main([*args, "--mode", "floating", "--mcap", str(rec)]) == 0
    (row,) = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    (f,) = rec.glob("*.mcap")
    assert row["mcap_file"] == str(f)
    with open(f, "rb") as fh:
        got = {ch.topic: m for _, ch, _, m in
               make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()}
    assert set(got) == {"/igsf/cloud", "/igsf/affordance", "/igsf/grasps", "/igsf/grippers",
                        "/igsf/plan", "/igsf/outcome"}
    assert len(got["/igsf/grasps"].poses) == row["plan"]["n_grasps"] >= 1
    assert json.loads(got["/igsf/plan"].data)["model"]["sha256"] == "random-init"
    assert json.loads(got["/igsf/outcome"].data)["flags"] == row["flags"]

def test_a_clutter_trial_against_the_service(service, tmp_path, cylinder_folder, box_folder):
    """Two objects, one trial: the scene in the camera frame with the target's mask and no
    `up` (the service estimates it from the table), the poses back in the world frame,
    and the report's clutter section."""
    from sim_harness.cli import main

    out = tmp_path / "clutter"
    args = _run_args(service.url, [cylinder_folder, box_folder], out, "random")
    args += ["--clutter", "2", "--no-up-share", "1", "--limit", "1"]
    assert main(args) == 0
    (row,) = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert row["status"] == "ok" and row["run"] == "random+clutter", row
    assert row["plan"]["error"] is None and row["plan"]["n_grasps"] >= 1
    sc = row["scene"]
    assert sc["objects"] == 2 and sc["cloud_frame"] == "camera" and not sc["up_sent"]
    assert row["plan"]["frame"]["up_source"] == "estimated" == sc["up_source"]
    assert sc["up_error_deg"] < 2.0
    # The answer was mapped back to the world: the returned grasps sit at the target.
    start = row["object_start"][:3]
    for g in row["returned"]:
        assert abs(g["pose"][0] - start[0]) < 0.15 and abs(g["pose"][1] - start[1]) < 0.15
        assert 0.38 < g["pose"][2] < 0.6
    assert row["neighbours"][0]["moved_m"] is not None
    assert isinstance(row["flags"]["neighbour_disturbed"], bool)
    rep = tmp_path / "report"
    assert main(["report", str(out), "--out", str(rep), "--no-figures"]) == 0
    s = json.loads((rep / "summary.json").read_text())["random+clutter"]
    assert s["clutter"]["trials"] == 1 and s["clutter"]["up_views"] == 1
    assert s["clutter"]["up_within"] == 100.0
    md = (rep / "report.md").read_text()
    assert "Single object and clutter" in md and "Random, clutter" in md
