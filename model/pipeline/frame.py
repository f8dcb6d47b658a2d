"""Before stage 1: the request's frame and scene (docs/design.md §5.0).

A cloud may come in any frame (a camera's optical frame: z forward, y down) and may be a
whole scene. :func:`scene_frame` turns a :class:`~model.plan_types.PlanItem` into what
the stages need:

- the rotation ``R`` taking the sent frame to a gravity-aligned one (``R @ up = +z``),
  and, for a planner that asks for it (``face_origin``), turned about ``+z`` so that the
  horizontal direction from the sent frame's origin to the cloud is ``+x``
  (:func:`facing`); the network and every check work there, the response maps the
  poses back (``T_sent = R^T T``)
- with a ``target``: only the target's points go on to the network; the other points,
  cropped to the hand's reach and thinned to a 4 mm grid, are the obstacles (the hand
  must not meet them at the grasp nor backed off along its approach up to the
  pre-grasp distance), and the support plane is fitted to them
- ``up`` when none is given but a target is: the normal of the scene's dominant plane
  (RANSAC), turned toward the target
- the approach cone in the gravity frame, and the robot's base pose for ``reach``

With none of ``up``, ``target``, ``approach`` and ``reach`` the cloud is taken as z-up: it goes on
as it came (no rotation, not even the identity), or with ``face_origin`` only turned
about ``+z``, unless it is centred near its frame's origin.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .preprocess import finite_rows

#: Pre-grasp distance (m): the hand backs off this far along -z of the grasp frame.
PREGRASP = 0.1
#: Backed-off poses checked for collision with the obstacles, metres along -z.
APPROACH_STEPS = (0.025, 0.05, 0.075, 0.1)
#: Obstacles farther than this from the target (beyond its own radius) cannot meet the
#: hand (0.1 m pre-grasp + the hand's ~0.23 m span, rounded up).
REACH = PREGRASP + 0.25
#: Grid (m) the obstacles are thinned to.
OBSTACLE_VOXEL = 0.004
#: RANSAC: inlier distance (m), hypotheses, points scored.
PLANE_TOL, PLANE_ITERS, PLANE_SAMPLE = 0.005, 300, 4000
#: The support plane lies at most this far below the target's lowest point (m).
SUPPORT_BELOW = 0.05
#: A cloud whose centroid lies closer than this (m, horizontally) to its frame's origin
#: keeps its heading (:func:`facing`): the direction to it is not defined well enough.
FACING_MIN = 0.05
#: An approach direction whose horizontal part is shorter than this (unit vector: within
#: about 6° of vertical) gives no heading (:func:`facing_approach`).
APPROACH_HEADING_MIN = 0.1

Z = np.array([0.0, 0.0, 1.0])


@dataclass
class SceneFrame:
    """One request's frame and scene, all but ``up`` in the gravity frame.

    rotation : (3, 3) sent → gravity frame, or None (nothing rotated)
    up : (3,) unit, sent frame; up_source : given | estimated | default
    points : (T, 3) float32, the finite points the network plans on (the target's)
    obstacles : (P, 3) float64 or None; floor : the support height (z), or None (the
        lowest of ``points``)
    approach : (direction (3,), cos of the half-angle), or None
    reach : (the robot's :class:`~model.reach.ReachModel`, (4, 4) gravity frame -> the
        robot's base frame), or None
    """

    rotation: Optional[np.ndarray]
    up: np.ndarray
    up_source: str
    points: np.ndarray
    obstacles: Optional[np.ndarray] = None
    floor: Optional[float] = None
    approach: Optional[tuple[np.ndarray, float]] = None
    reach: Optional[tuple] = None


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """The smallest rotation ``R`` with ``R @ up = +z`` (``up`` unit)."""
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    v = np.cross(u, Z)
    s, c = np.linalg.norm(v), float(u @ Z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    th = np.arctan2(s, c)
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * (k @ k)


def _heading_to_x(rot: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``rot`` followed by the turn about ``+z`` that takes the horizontal part of ``v``
    (gravity frame) to ``+x``."""
    a = -np.arctan2(v[1], v[0])
    rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return rz @ rot


def facing(rot: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """``rot`` (sent -> gravity frame) turned about ``+z`` so that the horizontal direction
    from the sent frame's origin (a camera, a robot's base) to ``centroid (3,)`` (sent
    frame) is ``+x``; ``rot`` itself when the centroid lies within ``FACING_MIN`` of the
    origin horizontally. The network then sees every cloud from its frame's origin."""
    c = rot @ np.asarray(centroid, dtype=np.float64)
    if np.hypot(c[0], c[1]) < FACING_MIN:
        return rot
    return _heading_to_x(rot, c)


def facing_approach(rot: np.ndarray, direction) -> Optional[np.ndarray]:
    """``rot`` (sent -> gravity frame) turned about ``+z`` so that the horizontal part of
    an ``approach`` direction (sent frame; the way the hand travels onto the object) is
    ``+x``; None when the direction is within about 6° of vertical (no heading in it).
    The direction is physical, so a cloud sent in any frame with the same approach is
    seen from the same side."""
    d = rot @ (np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction))
    if np.hypot(d[0], d[1]) < APPROACH_HEADING_MIN:
        return None
    return _heading_to_x(rot, d)


def fit_plane(points: np.ndarray, *, tol: float = PLANE_TOL, iters: int = PLANE_ITERS,
              sample: int = PLANE_SAMPLE, seed: int = 0) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """The dominant plane of ``points (P, 3)`` by RANSAC (deterministic: ``seed``),
    refined by least squares on its inliers: ``(unit normal, a point on it)``, or None
    when there are too few points."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        return None
    rng = np.random.default_rng(seed)
    if len(pts) > sample:
        pts = pts[rng.choice(len(pts), sample, replace=False)]
    tri = pts[rng.integers(0, len(pts), size=(iters, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 1e-9
    if not ok.any():
        return None
    n, tri = n[ok] / ln[ok, None], tri[ok]
    dist = np.abs(pts @ n.T - np.einsum("hi,hi->h", tri[:, 0], n))  # (P, H)
    best = int(np.argmax((dist < tol).sum(0)))
    inl = pts[dist[:, best] < tol]
    for _ in range(2):  # least squares on the inliers, then once more on its own inliers
        c = inl.mean(0)
        normal = np.linalg.svd(inl - c, full_matrices=False)[2][2]
        inl2 = pts[np.abs((pts - c) @ normal) < tol]
        if len(inl2) < 3:
            break
        inl = inl2
    c = inl.mean(0)
    normal = np.linalg.svd(inl - c, full_matrices=False)[2][2]
    return normal, c


def estimate_up(scene: np.ndarray, target_centroid: np.ndarray) -> Optional[np.ndarray]:
    """The normal of the dominant plane of ``scene (P, 3)``, turned so that the target's
    centroid lies above it; None without a plane."""
    plane = fit_plane(scene)
    if plane is None:
        return None
    normal, c = plane
    return normal if (target_centroid - c) @ normal >= 0 else -normal


def support_height(obstacles: np.ndarray, lowest: float) -> Optional[float]:
    """The height (z, gravity frame) of the support plane under a target whose lowest
    point is at ``lowest``: the densest 5 mm band of obstacle points between
    ``SUPPORT_BELOW`` under it and 1 cm above, refined to its points' median; None when
    fewer than 30 obstacle points lie there."""
    h = obstacles[:, 2]
    h = h[(h >= lowest - SUPPORT_BELOW) & (h <= lowest + 0.01)]
    if len(h) < 30:
        return None
    hs = np.sort(h)
    counts = (np.searchsorted(hs, hs + PLANE_TOL, side="right")
              - np.searchsorted(hs, hs - PLANE_TOL, side="left"))
    if counts.max() < 30:
        return None
    centre = hs[int(np.argmax(counts))]
    return float(np.median(hs[np.abs(hs - centre) <= PLANE_TOL]))


def thin(points: np.ndarray, voxel: float = OBSTACLE_VOXEL) -> np.ndarray:
    """One point per ``voxel`` cell (the first in cloud order), in cloud order."""
    if len(points) == 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def scene_frame(item, face_origin: bool = False,
                reach_models: Optional[dict] = None) -> SceneFrame:
    """The :class:`SceneFrame` of ``item`` (a valid :class:`~model.plan_types.PlanItem`);
    ``face_origin`` turns the gravity frame about ``+z`` so that the horizontal part of
    the item's ``approach`` direction is ``+x`` (:func:`facing_approach`) or, without
    one (or with one about vertical), so that the cloud lies along ``+x`` from the
    ``reach`` base's origin, or without one from the sent frame's origin
    (:func:`facing`). ``reach_models`` (robot -> ``ReachModel``) replace the shipped
    reach models of the robots they name."""
    if item.up is None and item.target is None and item.approach is None and item.reach is None:
        pts = finite_rows(item.points)
        if not face_origin or not len(pts):
            return SceneFrame(None, Z.copy(), "default", pts)
        rot = facing(np.eye(3), pts.astype(np.float64).mean(0))
        if np.array_equal(rot, np.eye(3)):  # centred on its origin: as it came
            return SceneFrame(None, Z.copy(), "default", pts)
        return SceneFrame(rot, Z.copy(), "default",
                          (pts.astype(np.float64) @ rot.T).astype(np.float32))
    raw = np.asarray(item.points, dtype=np.float32)
    finite = np.isfinite(raw).all(axis=1)
    if item.target is not None:
        is_target = np.zeros(len(raw), dtype=bool)
        is_target[np.asarray(item.target, dtype=np.int64)] = True
        target, others = raw[is_target & finite], raw[~is_target & finite]
    else:
        target, others = raw[finite], None
    if item.up is not None:
        up, source = np.asarray(item.up, dtype=np.float64), "given"
        up = up / np.linalg.norm(up)
    elif others is not None and len(target):
        up = estimate_up(others, target.astype(np.float64).mean(0))
        up, source = (Z.copy(), "default") if up is None else (up, "estimated")
    else:
        up, source = Z.copy(), "default"
    rot = rotation_to_z(up)
    if face_origin and len(target):
        turned = (None if item.approach is None
                  else facing_approach(rot, item.approach[0]))
        # seen from the robot's base when the request says where it is, else from the
        # sent frame's origin
        origin = np.zeros(3) if item.reach is None else np.asarray(item.reach[1])[:3, 3]
        rot = (turned if turned is not None
               else facing(rot, target.astype(np.float64).mean(0) - origin))
    pts = (target.astype(np.float64) @ rot.T).astype(np.float32)
    frame = SceneFrame(rot, up, source, pts)
    if others is not None and len(pts):
        obs = others.astype(np.float64) @ rot.T
        centre = pts.mean(0)
        radius = float(np.linalg.norm(pts - centre, axis=1).max())
        obs = obs[np.linalg.norm(obs - centre, axis=1) <= radius + REACH]
        frame.obstacles = thin(obs)
        lowest = float(pts[:, 2].min())
        floor = support_height(frame.obstacles, lowest)
        frame.floor = None if floor is None else min(floor, lowest)
    if item.approach is not None:
        direction, angle = item.approach
        d = rot @ (np.asarray(direction, np.float64) / np.linalg.norm(direction))
        frame.approach = (d, float(np.cos(np.deg2rad(angle))))
    if item.reach is not None:
        from ..reach import robot_model

        robot, base = item.reach
        base_g = np.eye(4)  # the base in the gravity frame
        base_g[:3, :3] = rot @ np.asarray(base, np.float64)[:3, :3]
        base_g[:3, 3] = rot @ np.asarray(base, np.float64)[:3, 3]
        model = (reach_models or {}).get(robot) or robot_model(robot)
        frame.reach = (model, np.linalg.inv(base_g))
    return frame
