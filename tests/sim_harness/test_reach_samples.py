"""``igsf-harness reach-samples``: poses the planner could return, labelled by the arm,
the same every time, resumed chunk by chunk."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from model.reach import load_samples  # noqa: E402
from sim_harness import reach  # noqa: E402


def test_sampled_poses_are_rigid_in_the_box_and_never_point_up_much():
    T = reach.sample_poses(500, np.random.default_rng(0))
    r = T[:, :3, :3]
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.tile(np.eye(3), (500, 1, 1)),
                               atol=1e-9)
    assert (np.linalg.det(r) > 0).all() and (r[:, 2, 2] <= reach.MAX_UPWARD + 1e-12).all()
    for i, (lo, hi) in enumerate(reach.BOX):
        assert (T[:, i, 3] >= lo).all() and (T[:, i, 3] <= hi).all()


def test_a_region_is_its_box_and_a_folder_keeps_its_region(tmp_path, monkeypatch):
    T = reach.sample_poses(300, np.random.default_rng(0), reach.WORKSPACE)
    for i, (lo, hi) in enumerate(reach.WORKSPACE):
        assert (T[:, i, 3] >= lo).all() and (T[:, i, 3] <= hi).all()
    seen = []
    monkeypatch.setattr(reach, "CHUNK", 2)
    monkeypatch.setattr(reach, "label_chunk", lambda args: seen.append(args) or {
        "poses": reach.sample_poses(2, np.random.default_rng(list(args[:2])), args[3]),
        "reachable": np.ones(2, bool), "ok": np.ones(2, bool)})
    reach.generate(tmp_path, 4, seed=2, progress=False, region="workspace")
    assert [a[3] for a in seen] == [reach.WORKSPACE] * 2
    poses, _ = load_samples(tmp_path)
    assert (poses[:, 0, 3] >= reach.WORKSPACE[0][0]).all()
    with pytest.raises(ValueError, match="another folder"):
        reach.generate(tmp_path, 4, seed=2, progress=False, region="full")
    with pytest.raises(ValueError, match="another folder"):
        reach.generate(tmp_path, 4, seed=3, progress=False, region="workspace")
    with pytest.raises(ValueError, match="region must be one of"):
        reach.generate(tmp_path / "x", 4, region="kitchen")


def test_labels_are_the_arms_and_the_run_resumes(tmp_path, monkeypatch):
    monkeypatch.setattr(reach, "CHUNK", 4)
    reach.generate(tmp_path, 8, seed=3, progress=False)
    poses, ok = load_samples(tmp_path)
    assert poses.shape == (8, 4, 4) and ok.dtype == bool
    first = (tmp_path / "chunk_00000.npz").stat().st_mtime_ns
    (tmp_path / "chunk_00001.npz").unlink()
    reach.generate(tmp_path, 8, seed=3, progress=False)  # only the missing chunk again
    assert (tmp_path / "chunk_00000.npz").stat().st_mtime_ns == first
    again, ok2 = load_samples(tmp_path)
    np.testing.assert_array_equal(again, poses)
    np.testing.assert_array_equal(ok2, ok)
    # a top-down grasp half a metre in front of the base is reached, one 1.5 m away is not
    near = np.diag([1.0, -1.0, -1.0, 1.0])
    near[:3, 3] = [0.5, 0.0, 0.1]
    far = near.copy()
    far[0, 3] = 1.5
    monkeypatch.setattr(reach, "sample_poses", lambda n, rng, box: np.stack([near, far]))
    got = reach.label_chunk((0, 0, 2))
    assert got["reachable"].tolist() == [True, False] and got["ok"].tolist() == [True, False]
    # straight down onto the table top 5 cm in front of the base: the hand meets the table
    # (the pose itself is one the arm reaches)
    low = near.copy()
    low[:3, 3] = [0.3, 0.0, 0.0]
    monkeypatch.setattr(reach, "sample_poses", lambda n, rng, box: low[None])
    got = reach.label_chunk((0, 0, 1))
    assert got["reachable"].tolist() == [True] and got["ok"].tolist() == [False]


def test_the_cli_says_when_a_folder_holds_another_region(tmp_path, capsys):
    from sim_harness.cli import main

    (tmp_path / reach.META).write_text('{"seed": 0, "region": "full", "box": []}\n')
    with pytest.raises(SystemExit, match="reach-samples: .* use another folder"):
        main(["reach-samples", "--out", str(tmp_path), "--samples", "4",
              "--region", "workspace", "--no-progress"])
