"""Point-cloud subsampling (docs/design.md §2: clouds are downsampled to ``N`` points by farthest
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
    m = min(n, p)
    # float32: the picks only depend on distance comparisons, which float32 resolves at
    # millimetre scale without trouble, at half the memory traffic.
    idx = fps_numpy(np.asarray(pts, dtype=np.float32), m, np.full(b, start, dtype=np.int64))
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


def fps_numpy(pts: np.ndarray, m: int, start: np.ndarray) -> np.ndarray:
    """The farthest-point-sampling loop: ``pts (B, P, 3) float32``, ``m <= P`` picks,
    per-cloud ``start (B,)`` indices -> ``(B, m) int64``. Ties go to the lowest index.
    Shared by :func:`farthest_point_sampling` and ``model.ops.farthest_point_sample``."""
    b, n, _ = pts.shape
    out = np.empty((b, m), dtype=np.int64)
    # One contiguous array per coordinate: elementwise ufuncs on them beat (N, 3) rows.
    cx, cy, cz = (np.ascontiguousarray(pts[..., k]) for k in range(3))
    mind = np.full((b, n), np.inf, dtype=np.float32)
    t = np.empty((b, n), dtype=np.float32)
    u = np.empty((b, n), dtype=np.float32)
    if b == 1:  # scalar indexing: the cheapest loop for a single cloud (the planner's case)
        x, y, z, md, tt, uu = cx[0], cy[0], cz[0], mind[0], t[0], u[0]
        far = int(start[0])
        row = out[0]
        for i in range(m):
            row[i] = far
            np.subtract(x, x[far], out=tt)
            np.multiply(tt, tt, out=tt)
            np.subtract(y, y[far], out=uu)
            np.multiply(uu, uu, out=uu)
            np.add(tt, uu, out=tt)
            np.subtract(z, z[far], out=uu)
            np.multiply(uu, uu, out=uu)
            np.add(tt, uu, out=tt)
            np.minimum(md, tt, out=md)
            far = int(md.argmax())
        return out
    far = start.reshape(b, 1).astype(np.int64)
    for i in range(m):
        out[:, i] = far[:, 0]
        np.subtract(cx, np.take_along_axis(cx, far, 1), out=t)
        np.multiply(t, t, out=t)
        np.subtract(cy, np.take_along_axis(cy, far, 1), out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.subtract(cz, np.take_along_axis(cz, far, 1), out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.minimum(mind, t, out=mind)
        far = mind.argmax(1)[:, None]
    return out
