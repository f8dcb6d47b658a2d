"""Point-cloud operations in plain PyTorch (no compiled extensions), batched and vectorised.

Everything here runs on CPU and GPU alike and takes channels-last tensors:

- ``xyz`` : (B, N, 3) float, point coordinates (metres)
- ``feats`` : (B, N, C) float, per-point features
- index tensors are ``torch.long`` and index the point axis (dim 1) of their source.

Farthest point sampling is the one inherently sequential op: its loop runs over the
samples, each iteration vectorised over the batch and the points. On CPU the loop runs on
NumPy views of the tensor, whose per-call overhead is several times lower than PyTorch's
(about 2x-4x faster for one cloud); the arithmetic is the same, so both paths give the
same indices.
"""
from __future__ import annotations

import numpy as np
import torch

from .data.sampling import fps_numpy as _fps_numpy

__all__ = [
    "farthest_point_sample",
    "downsample_indices",
    "gather_points",
    "neighbour_max",
    "ball_query",
    "knn",
    "square_distance",
    "three_nn_interpolate",
]


# --------------------------------------------------------------------------------------
# farthest point sampling (docs/design.md §2, paper eq. 4)
# --------------------------------------------------------------------------------------
def farthest_point_sample(
    xyz: torch.Tensor, m: int, start_idx: int | torch.Tensor = 0, backend: str = "auto"
) -> torch.Tensor:
    """Greedy farthest point sampling.

    Starts at ``start_idx`` and repeatedly adds the point farthest (Euclidean) from the
    points chosen so far; ties go to the lowest index. Deterministic.

    The result is *prefix-consistent*: the first ``k`` indices of a sample of ``m > k``
    points are the sample of ``k`` points, and FPS of the points ``xyz[idx[:m]]`` (from
    their first point) gives ``arange(k)``. The encoder relies on this to run FPS once
    for all its set-abstraction layers.

    Parameters
    ----------
    xyz : (B, N, 3) float tensor
    m : number of samples, ``1 <= m <= N``
    start_idx : int, or (B,) long tensor of per-cloud start indices
    backend : ``"auto"`` (NumPy loop for CPU tensors, PyTorch otherwise), ``"numpy"``
        or ``"torch"``

    Returns
    -------
    (B, m) long tensor on ``xyz.device``, distinct indices into dim 1 of ``xyz``.
    """
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must have shape (B, N, 3), got {tuple(xyz.shape)}")
    b, n, _ = xyz.shape
    if not 1 <= m <= n:
        raise ValueError(f"m must be in [1, N={n}], got {m}")
    start = torch.as_tensor(start_idx, dtype=torch.long).reshape(-1).expand(b).clone()
    if start.numel() and (int(start.min()) < 0 or int(start.max()) >= n):
        raise ValueError(f"start_idx must be in [0, N={n}), got {start_idx}")
    if backend not in ("auto", "numpy", "torch"):
        raise ValueError(f"backend must be 'auto', 'numpy' or 'torch', got {backend!r}")
    if backend == "numpy" or (backend == "auto" and xyz.device.type == "cpu"):
        pts = xyz.detach().to("cpu", torch.float32).numpy()
        out = _fps_numpy(pts, m, start.numpy())
        return torch.from_numpy(out).to(xyz.device)
    return _fps_torch(xyz.detach().float(), m, start.to(xyz.device))


def _fps_torch(xyz: torch.Tensor, m: int, start: torch.Tensor) -> torch.Tensor:
    b, n, _ = xyz.shape
    cx, cy, cz = (xyz[..., k].contiguous() for k in range(3))
    out = torch.empty(b, m, dtype=torch.long, device=xyz.device)
    mind = torch.full((b, n), float("inf"), device=xyz.device)
    t = torch.empty(b, n, device=xyz.device)
    u = torch.empty(b, n, device=xyz.device)
    far = start.view(b, 1)
    for i in range(m):  # no host sync inside the loop: indices stay on the device
        out[:, i : i + 1] = far
        torch.sub(cx, cx.gather(1, far), out=t)
        t.mul_(t)
        torch.sub(cy, cy.gather(1, far), out=u)
        t.addcmul_(u, u)
        torch.sub(cz, cz.gather(1, far), out=u)
        t.addcmul_(u, u)
        torch.minimum(mind, t, out=mind)
        far = mind.argmax(1, keepdim=True)
    return out


def downsample_indices(xyz: torch.Tensor, m: int, oversample: int = 3) -> torch.Tensor:
    """FPS to ``m`` points that stays cheap on large raw clouds.

    Exact FPS costs ``O(N·m)``: for a 20k-point raw cloud about 25 ms (to 1024) or 47 ms
    (to 2048) on one core here. When ``N > 2·oversample·m`` this first thins the cloud
    on a voxel grid to about ``oversample·m`` points (one point per occupied voxel, the
    lowest index; the voxel size is fitted in a few passes), then runs exact FPS on
    those. Deterministic: it depends only on the coordinates. Measured on a 20k-point
    partial cylinder: 20k -> 1024 in ~11 ms, worst-case coverage radius 6.1 mm vs 4.8 mm for
    exact FPS. Smaller clouds get exact :func:`farthest_point_sample`.

    Parameters
    ----------
    xyz : (B, N, 3) float tensor
    m : number of samples, ``1 <= m <= N``

    Returns
    -------
    (B, m) long tensor, distinct indices into dim 1 of ``xyz``
    """
    b, n, _ = xyz.shape
    if oversample < 1:
        raise ValueError(f"oversample must be >= 1, got {oversample}")
    if not 1 <= m <= n:
        raise ValueError(f"m must be in [1, N={n}], got {m}")
    if n <= 2 * oversample * m:
        return farthest_point_sample(xyz, m)
    pts = xyz.detach().to("cpu", torch.float64).numpy()
    out = []
    for i in range(b):
        sub = _voxel_thin(pts[i], oversample * m)
        if len(sub) < m:  # a degenerate cloud (all in a few voxels): no thinning
            sub = np.arange(n)
        idx = farthest_point_sample(torch.from_numpy(pts[i][sub]).float()[None], m)[0].numpy()
        out.append(sub[idx])
    return torch.from_numpy(np.stack(out)).to(xyz.device)


def _voxel_thin(p: np.ndarray, target: int, passes: int = 4) -> np.ndarray:
    """Sorted indices of one point per occupied voxel, about ``target`` of them."""
    lo = p.min(0)
    ext = np.maximum(p.max(0) - lo, 1e-9)
    # object clouds are surfaces, and a partial view sees about half of the bounding
    # box's surface: start from "half that area / target" (one pass for most views)
    area = ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2]
    v = float(np.sqrt(area / target))
    first = np.arange(len(p))
    for _ in range(passes):
        cell = np.floor((p - lo) / v).astype(np.int64)
        key = (cell[:, 0] * (1 << 21) + cell[:, 1]) * (1 << 21) + cell[:, 2]
        _, first = np.unique(key, return_index=True)
        count = len(first)
        if 0.8 * target <= count <= 1.25 * target:
            break
        v *= float(np.sqrt(count / target))
    return np.sort(first)


# --------------------------------------------------------------------------------------
# gathering and neighbourhoods
# --------------------------------------------------------------------------------------
def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather rows of ``x`` along its point axis.

    Parameters
    ----------
    x : (B, N, C) tensor
    idx : (B, ...) long tensor of indices into ``[0, N)``, any trailing shape

    Returns
    -------
    (B, ..., C) tensor, ``out[b, i..., :] = x[b, idx[b, i...], :]``. Differentiable in x.
    """
    b, n, c = x.shape
    # One index_select on the flattened batch is several times faster than torch.gather
    # with an expanded index on CPU.
    offset = (torch.arange(b, device=idx.device) * n).view(b, *([1] * (idx.dim() - 1)))
    flat = (idx + offset).reshape(-1)
    return x.reshape(b * n, c).index_select(0, flat).view(*idx.shape, c)


class _NeighbourMax(torch.autograd.Function):
    """``max_j x[idx[..., j]]`` whose backward scatters to the winners only, instead of
    back through the full ``(B, M, k, C)`` gathered tensor."""

    @staticmethod
    def forward(ctx, x, idx):
        b, n, c = x.shape
        vals, arg = gather_points(x, idx).max(dim=2)  # (B, M, C)
        winner = torch.gather(idx, 2, arg)  # (B, M, C) index of the winning point
        ctx.save_for_backward(winner)
        ctx.n = n
        return vals

    @staticmethod
    def backward(ctx, grad):
        (winner,) = ctx.saved_tensors
        b, m, c = grad.shape
        gx = grad.new_zeros(b, ctx.n, c)
        gx.scatter_add_(1, winner, grad)
        return gx, None


def neighbour_max(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Channel-wise max over gathered neighbours.

    Parameters
    ----------
    x : (B, N, C) features
    idx : (B, M, k) long neighbour indices into ``[0, N)``

    Returns
    -------
    (B, M, C), ``out[b, i, c] = max_j x[b, idx[b, i, j], c]``; differentiable in ``x``
    (the gradient goes to the arg-max neighbour of each channel).
    """
    if torch.is_grad_enabled() and x.requires_grad:
        return _NeighbourMax.apply(x, idx)
    # Without autograd: a running maximum over the k neighbours never materialises the
    # (B, M, k, C) tensor (about 3x faster on a batch of 16 clouds).
    b, n, c = x.shape
    m, k = idx.shape[1], idx.shape[2]
    flat = (idx + (torch.arange(b, device=idx.device) * n).view(b, 1, 1)).reshape(b * m, k)
    flat = flat.t().contiguous()
    rows = x.reshape(b * n, c)
    best = rows.index_select(0, flat[0])
    for j in range(1, k):
        torch.maximum(best, rows.index_select(0, flat[j]), out=best)
    return best.view(b, m, c)


def _smallest_k(d: torch.Tensor, k: int, sorted: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Values and indices of the ``k`` smallest entries along the last axis of ``d``
    (no gradient). On CPU NumPy's introselect (argpartition) is 2-3x faster than
    ``torch.topk`` for the k-NN graphs (k = 20 of 1,024: 3.5 vs 9.5 ms), but for a
    handful of neighbours in a large matrix (feature propagation's 3 of 256 for 1,024
    points) ``topk`` is twice as fast (0.7 vs 1.3 ms)."""
    if d.device.type != "cpu" or (k <= 4 and d.shape[-1] * d.shape[-2] >= 1 << 16):
        return d.topk(k, dim=-1, largest=False, sorted=sorted)
    a = d.detach().contiguous().numpy()
    if k < a.shape[-1]:
        idx = np.argpartition(a, k - 1, axis=-1)[..., :k]
    else:
        idx = np.broadcast_to(np.arange(a.shape[-1]), a.shape).copy()
    vals = np.take_along_axis(a, idx, -1)
    if sorted:
        order = np.argsort(vals, axis=-1, kind="stable")
        idx = np.take_along_axis(idx, order, -1)
        vals = np.take_along_axis(vals, order, -1)
    return torch.from_numpy(vals), torch.from_numpy(np.ascontiguousarray(idx))


def square_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise squared Euclidean distances.

    Parameters
    ----------
    a : (B, M, C), b : (B, N, C)

    Returns
    -------
    (B, M, N) tensor, ``|a_i - b_j|^2`` clamped at 0 (computed as
    ``|a|^2 + |b|^2 - 2 a·b``: one batched matmul, then in-place passes).
    """
    d = _rank_distance(a, b)
    d.add_((a * a).sum(-1, keepdim=True))
    return d.clamp_min_(0.0)


def _rank_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``|b_j|^2 - 2 a_i·b_j`` (B, M, N): the squared distance minus the per-row constant
    ``|a_i|^2``, enough to rank the ``b_j`` for each ``a_i``."""
    bn = (b * b).sum(-1).unsqueeze(1)  # (B, 1, N)
    return torch.baddbmm(bn, a, b.transpose(1, 2), alpha=-2.0)


def ball_query(
    xyz: torch.Tensor,
    centroids: torch.Tensor,
    radius: float,
    nsample: int,
    mode: str = "index",
) -> torch.Tensor:
    """Neighbours of each centroid within ``radius``.

    ``mode="index"`` follows PointNet++: the first ``nsample`` points *in index order*
    inside the ball (on an FPS-ordered cloud a spread-out subset of the ball).
    ``mode="nearest"`` takes the ``nsample`` nearest points inside the ball. Either way,
    when the ball holds fewer than ``nsample`` points, the remaining slots repeat the
    first one found; a ball with no point at all (impossible when the centroids are
    points of ``xyz``) falls back to the nearest point.

    Parameters
    ----------
    xyz : (B, N, 3) float, the points to search
    centroids : (B, M, 3) float
    radius : ball radius (same units as xyz)
    nsample : neighbours per centroid

    Returns
    -------
    (B, M, nsample) long, indices into dim 1 of ``xyz``
    """
    if mode not in ("index", "nearest"):
        raise ValueError(f"mode must be 'index' or 'nearest', got {mode!r}")
    n = xyz.shape[1]
    with torch.no_grad():
        d2 = square_distance(centroids, xyz)  # (B, M, N)
        inside = d2 <= radius * radius
        k = min(nsample, n)
        if mode == "nearest":
            d2 = d2.masked_fill_(~inside, float("inf"))
            dist, idx = _smallest_k(d2, k, sorted=True)
            valid = torch.isfinite(dist)
        else:
            # The j-th inside point (index order) is where the running count of inside
            # points first reaches j: one cumsum and a batched binary search per row.
            count = inside.cumsum(-1, dtype=torch.int32)
            want = torch.arange(1, k + 1, dtype=torch.int32, device=xyz.device)
            idx = torch.searchsorted(count, want.expand(*count.shape[:2], k).contiguous())
            valid = idx < n
            idx = idx.clamp_max_(n - 1)
        empty = ~valid[..., :1]
        if bool(empty.any()):
            nearest = square_distance(centroids, xyz).argmin(-1, keepdim=True)
            idx[..., :1] = torch.where(empty, nearest, idx[..., :1])
            valid[..., :1] = True
        idx = torch.where(valid, idx, idx[..., :1].expand_as(idx))
        if k < nsample:
            idx = torch.cat([idx, idx[..., :1].expand(*idx.shape[:2], nsample - k)], -1)
    return idx


def knn(x: torch.Tensor, k: int, query: torch.Tensor | None = None,
        sorted: bool = True) -> torch.Tensor:
    """Indices of the ``k`` nearest neighbours (Euclidean, in any feature space).

    Parameters
    ----------
    x : (B, N, C) the points (or features) to search
    k : neighbours, ``k <= N``
    query : (B, M, C) query points; default ``x`` itself (then each point is its own
        first neighbour)

    Returns
    -------
    (B, M, k) long, nearest first when ``sorted`` (else in no particular order, a little
    faster); among equal distances (duplicate points) the order is arbitrary. Not
    differentiable (indices). Coordinates (C <= 3) on CPU go through a k-d tree.
    """
    n = x.shape[1]
    if not 1 <= k <= n:
        raise ValueError(f"k must be in [1, N={n}], got {k}")
    q = x if query is None else query
    if x.device.type == "cpu" and x.shape[-1] <= 3:
        # coordinates on CPU: a k-d tree per cloud beats the dense (M, N) distance
        # matrix (~3 ms vs ~5 ms for 1024 points, 3x faster on a batch of 16)
        return _knn_kdtree(x.detach(), q.detach(), k)
    with torch.no_grad():
        q, x = q.detach(), x.detach()
        d = _rank_distance(q, x)
        if query is None:  # a point is its own nearest neighbour, whatever the rounding
            d.diagonal(dim1=1, dim2=2).fill_(-float("inf"))
        return _smallest_k(d, k, sorted=sorted)[1]


def _knn_kdtree(x: torch.Tensor, q: torch.Tensor, k: int) -> torch.Tensor:
    from scipy.spatial import cKDTree

    xs, qs = x.double().numpy(), q.double().numpy()
    out = np.empty(qs.shape[:2] + (k,), dtype=np.int64)
    for b in range(xs.shape[0]):
        _, idx = cKDTree(xs[b]).query(qs[b], k=k)
        out[b] = np.asarray(idx).reshape(qs.shape[1], k)
    return torch.from_numpy(out)


def three_nn_interpolate(
    query_xyz: torch.Tensor,
    known_xyz: torch.Tensor,
    known_feats: torch.Tensor,
    k: int = 3,
    eps: float = 1e-8,
) -> torch.Tensor:
    """Inverse-distance-weighted interpolation from the ``k`` (default 3) nearest known
    points (PointNet++ feature propagation).

    Parameters
    ----------
    query_xyz : (B, M, 3) where to interpolate
    known_xyz : (B, N, 3) points carrying features
    known_feats : (B, N, C)

    Returns
    -------
    (B, M, C), differentiable in ``known_feats``. A query that coincides with a known
    point gets (to within ``eps``) that point's feature.
    """
    n = known_xyz.shape[1]
    k = min(k, n)
    with torch.no_grad():
        q, kx = query_xyz.detach(), known_xyz.detach()
        _, idx = _smallest_k(_rank_distance(q, kx), k, sorted=False)
        idx = idx.to(q.device)
        # exact distances to the chosen ones (the expanded form cancels badly near 0)
        dist = torch.linalg.vector_norm(gather_points(kx, idx) - q.unsqueeze(2), dim=-1)
        w = 1.0 / (dist + eps)
        w = w / w.sum(-1, keepdim=True)
    nb = gather_points(known_feats, idx)  # (B, M, k, C)
    return (nb * w.unsqueeze(-1).to(nb.dtype)).sum(2)
