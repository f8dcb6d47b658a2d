"""Scenes on the wire (numpy only): which points of a cloud are the target, and the
checks of ``up``, ``target`` and ``approach`` that the schemas (HTTP) and the gRPC edge
share. Each failure is a :class:`SceneError` whose message starts with the field it is
about (``target.indices: ...``).

- ``target.indices``: point indices into the cloud, each once, each in range
- ``target.mask_b64``: base64 of one uint8 per point, 0 or 1, in cloud order
- ``target.box``: an oriented box ``center (3)``, ``size (3)`` (full edge lengths, > 0),
  ``quat`` ``[w, x, y, z]`` (optional, normalised; the box's axes in the cloud frame)

A target holds at least :data:`contract.limits.MIN_POINTS` points.
"""
from __future__ import annotations

import base64
import binascii
from typing import Optional, Sequence

import numpy as np

from .limits import MIN_POINTS

__all__ = ["SceneError", "box_mask", "decode_mask", "select_target", "unit_vector"]


class SceneError(ValueError):
    """A bad ``up``, ``target`` or ``approach``; the message names the field."""


def unit_vector(v: Sequence[float], field: str, n: int = 3) -> list[float]:
    """``v`` normalised; refuses a vector that is not ``n`` finite numbers of length > 0."""
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (n,):
        raise SceneError(f"{field}: give {n} numbers, got {len(a.reshape(-1))}")
    if not np.isfinite(a).all():
        raise SceneError(f"{field}: every component must be finite")
    big = float(np.abs(a).max())
    if big == 0.0:
        raise SceneError(f"{field}: must have a length > 0")
    a = a / big  # no underflow or overflow on the way to the norm
    return (a / np.linalg.norm(a)).tolist()


def decode_mask(mask_b64: str, field: str = "target.mask_b64") -> np.ndarray:
    """The mask as ``(M,) bool``; refuses bad base64 and values other than 0 and 1."""
    try:
        raw = base64.b64decode(mask_b64, validate=True)
    except (binascii.Error, ValueError):
        raise SceneError(f"{field}: not valid base64") from None
    m = np.frombuffer(raw, dtype=np.uint8)
    if m.size and m.max() > 1:
        raise SceneError(f"{field}: values must be 0 or 1, found {int(m.max())}")
    return m.astype(bool)


def encode_mask(mask: np.ndarray) -> str:
    """``mask (M,)`` (bool or 0/1) as ``target.mask_b64``."""
    return base64.b64encode(np.asarray(mask, dtype=bool).astype(np.uint8).tobytes()).decode()


def quat_matrix(q) -> np.ndarray:
    """Quaternions ``(..., 4)`` [w, x, y, z] (normalised here) to rotations ``(..., 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_quat(r) -> np.ndarray:
    """A rotation ``(3, 3)`` as a unit quaternion ``(4,)`` [w, x, y, z] with ``w >= 0``."""
    r = np.asarray(r, dtype=np.float64)
    # the largest of 4w², 4x², 4y², 4z² (from the trace and the diagonal) is well conditioned
    d = np.array([r.trace(), r[0, 0] - r[1, 1] - r[2, 2], r[1, 1] - r[0, 0] - r[2, 2],
                  r[2, 2] - r[0, 0] - r[1, 1]])
    k = int(np.argmax(d))
    s = 2.0 * np.sqrt(max(1.0 + d[k], 1e-12))
    if k == 0:
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.asarray(q) / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def box_mask(points: np.ndarray, center: Sequence[float], size: Sequence[float],
             quat: Optional[Sequence[float]] = None) -> np.ndarray:
    """Which of ``points (M, 3)`` lie inside the box (boundary included)."""
    r = np.eye(3)
    if quat is not None:
        r = quat_matrix(quat)
    local = (np.asarray(points, dtype=np.float64) - np.asarray(center, np.float64)) @ r
    return np.all(np.abs(local) <= 0.5 * np.asarray(size, np.float64), axis=1)


def select_target(cloud: np.ndarray, *, indices: Optional[Sequence[int]] = None,
                  mask_b64: Optional[str] = None, box: Optional[dict] = None) -> np.ndarray:
    """The target's point indices into ``cloud (M, 3)``, ascending, from exactly one of
    ``indices``, ``mask_b64`` or ``box`` (``{"center", "size", "quat"}``)."""
    m = len(cloud)
    given = [n for n, v in (("indices", indices), ("mask_b64", mask_b64), ("box", box))
             if v is not None]
    if len(given) != 1:
        raise SceneError("target: give exactly one of `indices`, `mask_b64` or `box`")
    field = f"target.{given[0]}"
    if indices is not None:
        flat = [int(i) for i in np.asarray(indices, dtype=object).reshape(-1)]
        bad = next((i for i in flat if not 0 <= i < m), None)  # before any int64 overflow
        if bad is not None:
            raise SceneError(f"{field}: index {bad} is out of range for a cloud of {m} "
                             "points")
        idx = np.asarray(flat, dtype=np.int64)
        if len(np.unique(idx)) != len(idx):
            raise SceneError(f"{field}: an index is repeated; give each point once")
        sel = np.sort(idx)
    elif mask_b64 is not None:
        mask = decode_mask(mask_b64, field)
        if len(mask) != m:
            raise SceneError(f"{field}: {len(mask)} values for a cloud of {m} points; give "
                             "one per point")
        sel = np.nonzero(mask)[0]
    else:
        sel = np.nonzero(box_mask(cloud, box["center"], box["size"], box.get("quat")))[0]
        if len(sel) == 0:
            raise SceneError(f"{field}: no point of the cloud lies in the box")
    if len(sel) < MIN_POINTS:
        raise SceneError(f"{field}: the target has {len(sel)} points; at least {MIN_POINTS} "
                         "are needed")
    return sel.astype(np.int64)
