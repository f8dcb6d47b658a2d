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
    monkeypatch.setattr(reach, "sample_poses", lambda n, rng: np.stack([near, far]))
    got = reach.label_chunk((0, 0, 2))
    assert got["reachable"].tolist() == [True, False] and got["ok"].tolist() == [True, False]
    # straight down onto the table top 5 cm in front of the base: the hand meets the table
    # (the pose itself is one the arm reaches)
    low = near.copy()
    low[:3, 3] = [0.3, 0.0, 0.0]
    monkeypatch.setattr(reach, "sample_poses", lambda n, rng: low[None])
    got = reach.label_chunk((0, 0, 1))
    assert got["reachable"].tolist() == [True] and got["ok"].tolist() == [False]
