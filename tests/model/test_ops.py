"""Point ops: FPS, ball query, k-NN, gathering, interpolation (model/ops.py)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from model.ops import (
    ball_query,
    downsample_indices,
    farthest_point_sample,
    gather_points,
    knn,
    neighbour_max,
    square_distance,
    three_nn_interpolate,
)


def _cloud(b: int, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * 0.2 - 0.1


def _coverage_radius(pts: np.ndarray, sample: np.ndarray) -> float:
    """Largest distance from any point to its nearest sample point."""
    d = np.linalg.norm(pts[:, None] - sample[None], axis=-1)
    return float(d.min(1).max())


# ---- farthest point sampling ---------------------------------------------------------
def test_fps_shape_distinct_deterministic():
    x = _cloud(3, 500)
    idx = farthest_point_sample(x, 64)
    assert idx.shape == (3, 64) and idx.dtype == torch.long
    for row in idx:
        assert len(set(row.tolist())) == 64
        assert row.min() >= 0 and row.max() < 500
    assert (idx[:, 0] == 0).all()
    assert torch.equal(idx, farthest_point_sample(x, 64))


def test_fps_start_index_and_backends_agree():
    x = _cloud(2, 300, seed=1)
    a = farthest_point_sample(x, 40, start_idx=7, backend="numpy")
    b = farthest_point_sample(x, 40, start_idx=7, backend="torch")
    assert (a[:, 0] == 7).all()
    assert torch.equal(a, b)
    per_cloud = torch.cat([farthest_point_sample(x[i : i + 1], 40, start_idx=7) for i in range(2)])
    assert torch.equal(a, per_cloud)


def test_fps_greedy_definition_small():
    # brute-force greedy FPS on a tiny cloud
    x = _cloud(1, 60, seed=2)
    p = x[0].double().numpy()
    chosen = [0]
    mind = np.linalg.norm(p - p[0], axis=1)
    for _ in range(9):
        j = int(mind.argmax())
        chosen.append(j)
        mind = np.minimum(mind, np.linalg.norm(p - p[j], axis=1))
    assert farthest_point_sample(x, 10)[0].tolist() == chosen


def test_fps_prefix_consistent():
    x = _cloud(2, 400, seed=3)
    big = farthest_point_sample(x, 100)
    small = farthest_point_sample(x, 30)
    assert torch.equal(big[:, :30], small)
    # FPS of the FPS-ordered subset is the identity order (the encoder relies on it)
    sub = gather_points(x, big)
    assert torch.equal(farthest_point_sample(sub, 50), torch.arange(50).expand(2, 50))


def test_fps_covers_a_grid_better_than_random():
    g = torch.linspace(0, 1, 20)
    grid = torch.stack(torch.meshgrid(g, g, torch.zeros(1), indexing="ij"), -1).reshape(1, -1, 3)
    pts = grid[0].numpy()
    fps = farthest_point_sample(grid, 25)[0].numpy()
    rng = np.random.default_rng(0)
    random_r = np.median([_coverage_radius(pts, pts[rng.choice(len(pts), 25, replace=False)])
                          for _ in range(10)])
    assert _coverage_radius(pts, pts[fps]) < 0.75 * random_r


def test_fps_rejects_bad_arguments():
    x = _cloud(1, 10)
    with pytest.raises(ValueError, match="m must be"):
        farthest_point_sample(x, 11)
    with pytest.raises(ValueError, match="start_idx"):
        farthest_point_sample(x, 3, start_idx=10)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        farthest_point_sample(x[0], 3)


def _surface(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    th = torch.rand(n, generator=g) * 3.1416
    z = torch.rand(n, generator=g) * 0.2
    return torch.stack([0.05 * th.cos(), 0.05 * th.sin(), z], -1)[None]


def test_downsample_indices_large_and_small_clouds():
    x = torch.cat([_surface(4000, seed=4), _surface(4000, seed=5)])
    idx = downsample_indices(x, 100)
    assert idx.shape == (2, 100)
    assert all(len(set(row.tolist())) == 100 for row in idx)
    assert torch.equal(idx, downsample_indices(x, 100))
    pts = x[0].numpy()
    exact = farthest_point_sample(x[:1], 100)[0].numpy()
    assert _coverage_radius(pts, pts[idx[0].numpy()]) < 1.6 * _coverage_radius(pts, pts[exact])
    small = _cloud(1, 200)
    assert torch.equal(downsample_indices(small, 100), farthest_point_sample(small, 100))
    # a degenerate cloud (everything in one spot but one point) still gets m distinct points
    clump = torch.zeros(1, 2000, 3)
    clump[0, :, 0] = torch.arange(2000) * 1e-9
    clump[0, -1] = 1.0
    assert len(set(downsample_indices(clump, 50)[0].tolist())) == 50


# ---- neighbourhoods ------------------------------------------------------------------
def test_square_distance_matches_cdist():
    a, b = _cloud(2, 30, 5), _cloud(2, 40, 6)
    assert torch.allclose(square_distance(a, b), torch.cdist(a, b) ** 2, atol=1e-6)


@pytest.mark.parametrize("mode", ["index", "nearest"])
def test_ball_query_within_radius(mode):
    x = _cloud(2, 300, seed=7)
    cents = x[:, :20]
    r, ns = 0.05, 16
    idx = ball_query(x, cents, r, ns, mode=mode)
    assert idx.shape == (2, 20, ns) and idx.dtype == torch.long
    d = torch.linalg.norm(gather_points(x, idx) - cents.unsqueeze(2), dim=-1)
    assert (d <= r + 1e-6).all()
    dist = torch.cdist(cents, x)
    for b in range(2):
        for i in range(20):
            inside = torch.nonzero(dist[b, i] <= r).flatten()
            got = idx[b, i]
            k = min(ns, len(inside))
            if mode == "index":  # PointNet++: first points in index order, padded with the first
                assert got[:k].tolist() == inside[:k].tolist()
            else:
                nearest = inside[dist[b, i, inside].argsort()][:k]
                assert set(got[:k].tolist()) == set(nearest.tolist())
            assert (got[k:] == got[0]).all()


def test_ball_query_empty_ball_falls_back_to_nearest():
    x = _cloud(1, 50)
    far = torch.tensor([[[5.0, 5.0, 5.0]]])
    idx = ball_query(x, far, 0.01, 4)
    nearest = torch.cdist(far, x).argmin(-1)
    assert (idx == nearest.unsqueeze(-1)).all()


def test_knn_matches_brute_force_and_includes_self():
    x = torch.randn(2, 80, 5)
    idx = knn(x, 6)
    ref = torch.cdist(x, x).topk(6, largest=False).indices
    assert torch.equal(idx, ref)
    assert (idx[..., 0] == torch.arange(80)).all()
    unsorted = knn(x, 6, sorted=False)
    assert torch.equal(unsorted.sort(-1).values, ref.sort(-1).values)
    q = torch.randn(2, 7, 5)
    assert torch.equal(knn(x, 3, query=q), torch.cdist(q, x).topk(3, largest=False).indices)


def test_gather_points_matches_indexing():
    x = torch.randn(3, 20, 4)
    idx = torch.randint(0, 20, (3, 5, 2))
    ref = torch.stack([x[b][idx[b]] for b in range(3)])
    assert torch.equal(gather_points(x, idx), ref)


def test_neighbour_max_value_and_gradient():
    x = torch.randn(2, 15, 4, dtype=torch.float64, requires_grad=True)
    idx = torch.randint(0, 15, (2, 9, 5))
    ref_x = x.detach().clone().requires_grad_(True)
    out = neighbour_max(x, idx)
    ref = gather_points(ref_x, idx).amax(2)
    assert torch.equal(out, ref.detach())
    with torch.no_grad():
        assert torch.equal(neighbour_max(x, idx), ref)
    g = torch.randn_like(out)
    out.backward(g)
    ref.backward(g)
    assert torch.allclose(x.grad, ref_x.grad)


def test_three_nn_interpolate():
    known = _cloud(1, 40, seed=8)
    feats = torch.randn(1, 40, 6)
    at_known = three_nn_interpolate(known[:, :10], known, feats)
    assert torch.allclose(at_known, feats[:, :10], atol=1e-4)
    const = torch.ones(1, 40, 2) * 3.0
    q = _cloud(1, 25, seed=9)
    assert torch.allclose(three_nn_interpolate(q, known, const), torch.full((1, 25, 2), 3.0))
    feats.requires_grad_(True)
    three_nn_interpolate(q, known, feats).sum().backward()
    assert feats.grad is not None and torch.isfinite(feats.grad).all()


def test_knn_on_coordinates_matches_brute_force():
    x = _cloud(2, 200, seed=10)  # 3-D on CPU: the k-d tree path
    idx = knn(x, 8)
    ref = torch.cdist(x, x).topk(8, largest=False).indices
    assert idx.dtype == torch.long and torch.equal(idx, ref)
    q = _cloud(2, 9, seed=11)
    assert torch.equal(knn(x, 4, query=q), torch.cdist(q, x).topk(4, largest=False).indices)
