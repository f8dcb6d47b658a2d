"""The Contact-GraspNet comparison (benchmarks/cgn_compare.py). Runs only where
cgn-pytorch is installed (`make bench-cgn` builds .venv-cgn); skipped everywhere else."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cgn_pytorch", reason="cgn-pytorch lives in .venv-cgn (make bench-cgn)")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("cgn_compare",
                                                  ROOT / "benchmarks" / "cgn_compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def cgn(bench):
    import torch

    torch.set_num_threads(1)
    return bench.load_cgn()


def _box_cloud(n=2048, seed=0, offset=(0.4, -0.2, 0.7)):
    """Points on the faces of a 6 x 6 x 10 cm box, shifted away from the origin."""
    rng = np.random.default_rng(seed)
    half = np.array([0.03, 0.03, 0.05])
    p = rng.uniform(-half, half, size=(n, 3))
    axis = rng.integers(0, 3, size=n)
    p[np.arange(n), axis] = np.sign(rng.normal(size=n)) * half[axis]
    return (p + np.asarray(offset)).astype(np.float32)


def test_cgn_returns_rigid_poses_with_scores_above_threshold_in_the_cloud_frame(bench, cgn):
    cloud = _box_cloud()
    out = bench.cgn_plan(cgn, cloud, threshold=0.3)
    poses, scores = out["poses"], out["scores"]
    assert poses.ndim == 3 and poses.shape[1:] == (4, 4)
    assert scores.shape == (len(poses),)
    assert len(poses) <= 2048
    if len(poses):
        assert (scores > 0.3).all() and (scores <= 1.0).all()
        r = poses[:, :3, :3]
        np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape),
                                   atol=1e-4)
        # the centring is undone: grasps sit near the cloud, not near the origin
        d = np.linalg.norm(poses[:, :3, 3] - cloud.mean(0), axis=1)
        assert np.median(d) < 0.25


@pytest.mark.slow
def test_main_writes_both_methods_and_a_consistent_ratio(bench, tmp_path):
    out = tmp_path / "cmp"
    assert bench.main(["--clouds", "1", "--repeats", "1", "--points", "3000",
                       "--out", str(out)]) == 0
    res = json.loads(out.with_suffix(".json").read_text())
    assert set(res["stats"]) == {"igsf", "cgn"}
    assert res["stats"]["igsf"]["n"] == res["stats"]["cgn"]["n"] == 1
    assert res["ratio_p50"] == pytest.approx(res["stats"]["cgn"]["p50_ms"]
                                             / res["stats"]["igsf"]["p50_ms"])
    assert res["target_met"] == (res["ratio_p50"] >= 10.0)
    md = out.with_suffix(".md").read_text()
    assert "Ratio CGN / IGSF" in md and ("**met**" in md or "**not met**" in md)
