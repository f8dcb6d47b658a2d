"""Point-cloud subsampling (DESIGN §2: clouds are downsampled to ``N`` points by farthest
point sampling, paper eq. 4)."""
from __future__ import annotations

import numpy as np


def farthest_point_sampling(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices of ``n`` points picked by farthest point sampling.

    Deterministic: the first pick is ``start`` and every later pick is the point farthest
    from all picks so far (ties go to the lowest index). The loop runs over the ``n``
    picks; each step is vectorised over the points (and over the batch).

    Shapes:
        points : (P, 3) or (B, P, 3), any float dtype
        returns : (n,) or (B, n) int64 indices into the ``P`` axis

    When ``n >= P`` every point is returned once, in FPS order, and the order repeats
    cyclically to fill ``n`` (padding by repetition), so the result always has ``n``
    entries.
    """
    pts = np.asarray(points)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (P, 3) or (B, P, 3), got {pts.shape}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    batched = pts.ndim == 3
    if not batched:
        pts = pts[None]
    b, p, _ = pts.shape
    if p == 0:
        raise ValueError("cannot sample from an empty cloud")
    if not 0 <= start < p:
        raise ValueError(f"start must lie in [0, {p}), got {start}")
    # float32 halves the memory traffic of the inner loop; the picks only depend on
    # distance comparisons, which float32 resolves at millimetre scale without trouble.
    # Coordinates are kept as three contiguous (B, P) planes: elementwise ufuncs with
    # out= buffers are ~3x faster here than an einsum over (B, P, 3).
    x, y, z = (np.ascontiguousarray(pts[..., k], dtype=np.float32) for k in range(3))
    m = min(n, p)
    idx = np.empty((b, m), dtype=np.int64)
    idx[:, 0] = start
    dist = (x - x[:, start:start + 1]) ** 2 + (y - y[:, start:start + 1]) ** 2
    dist += (z - z[:, start:start + 1]) ** 2
    tmp = np.empty_like(x)
    acc = np.empty_like(x)
    for i in range(1, m):
        if b == 1:  # scalar indexing avoids fancy-index overhead on the common case
            j = int(np.argmax(dist[0]))
            idx[0, i] = j
            xj, yj, zj = x[0, j], y[0, j], z[0, j]
        else:
            j = np.argmax(dist, axis=1)
            idx[:, i] = j
            xj, yj, zj = (c[np.arange(b), j][:, None] for c in (x, y, z))
        np.subtract(x, xj, out=tmp)
        np.multiply(tmp, tmp, out=acc)
        np.subtract(y, yj, out=tmp)
        tmp *= tmp
        acc += tmp
        np.subtract(z, zj, out=tmp)
        tmp *= tmp
        acc += tmp
        np.minimum(dist, acc, out=dist)
    if n > m:
        idx = idx[:, np.arange(n) % m]
    return idx if batched else idx[0]


def random_sampling(num_points: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` indices into a cloud of ``num_points``: a random subset without replacement
    when there are enough points, otherwise every point once plus random repeats.

    Shapes: returns (n,) int64.
    """
    if num_points < 1:
        raise ValueError("cannot sample from an empty cloud")
    if n <= num_points:
        return rng.choice(num_points, size=n, replace=False).astype(np.int64)
    extra = rng.integers(0, num_points, size=n - num_points)
    return np.concatenate([rng.permutation(num_points), extra]).astype(np.int64)
