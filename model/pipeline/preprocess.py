"""Stage 1, preprocess: a raw cloud of any size in any frame → the ``N`` centred points
the network sees (:class:`Prepared`), or the reason it has no graspable volume."""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

# The fewest points a cloud may have (the one definition, which the service enforces at
# its edge); here a cloud with fewer finite points gets an empty answer with the reason.
from contract.limits import MIN_POINTS

from .types import Prepared


def finite_rows(points: np.ndarray) -> np.ndarray:
    """``points (M, 3)`` as float32 without its rows holding a NaN or an Inf."""
    pts = np.asarray(points, dtype=np.float32)
    if not np.isfinite(pts.sum(axis=1)).all():  # a NaN/Inf row (or an overflow)
        pts = pts[np.isfinite(pts).all(axis=1)]
    return pts


def degenerate_reason(pts: np.ndarray) -> Optional[str]:
    """Why the finite cloud ``pts (M, 3)`` cannot be grasped (too few points, no extent,
    a line or a flat sheet), or None."""
    if len(pts) < MIN_POINTS:
        return f"only {len(pts)} finite points; at least {MIN_POINTS} are needed"
    ext = pts.max(0) - pts.min(0)
    if ext.max() < 1e-3:
        return "the cloud has no extent (all points within 1 mm)"
    x = (pts - pts.mean(0)).astype(np.float64)
    ev = np.linalg.eigvalsh(x.T @ x)[::-1]  # squared singular values, largest first
    if ev[1] < 1e-6 * ev[0] or ev[2] < 1e-8 * ev[0]:
        return "the cloud is a line or a flat sheet; no graspable volume"
    return None


def downsample(pts: np.ndarray, n: int) -> np.ndarray:
    """Exactly ``n`` points of ``pts``: farthest-point sampling (in FPS order) from a
    larger cloud, repetition of a smaller one (the network sees a fixed ``n``)."""
    import torch

    from ..ops import downsample_indices

    if len(pts) < n:
        reps = np.resize(np.arange(len(pts)), n)
        return pts[reps]
    idx = downsample_indices(torch.from_numpy(pts)[None], n)[0].numpy()
    return pts[idx]


def prepare(pts: np.ndarray, n: int, t0: Optional[float] = None) -> Prepared:
    """The finite, non-degenerate cloud ``pts`` downsampled to ``n`` points and centred
    on their mean. ``t0`` (``time.perf_counter()``) starts the stage's clock."""
    t0 = time.perf_counter() if t0 is None else t0
    sub = downsample(pts, n)
    c = sub.mean(0)
    return Prepared(points=sub - c, centroid=c, fps_ordered=len(pts) >= n,
                    ms=(time.perf_counter() - t0) * 1000.0)
