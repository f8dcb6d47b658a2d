"""The paper's baselines, as planner modes (a research setting: ``PlanItem.mode``, the
service's ``mode`` field; the default ``igsf`` is the full model).

Each baseline is a :class:`~model.pipeline.Recipe`: it replaces the candidates and the
ranking stages of the pipeline (:mod:`model.pipeline`) and skips the refinement; the
feasibility stage is the full model's unless the recipe says otherwise.

- ``stability_only``: the network's grasp field ranked by ``S(G)`` alone (no affordance,
  no refinement).
- ``affordance_only``: grasps from the affordance map alone, ranked by ``A(G)`` (no
  stability stream, no refinement); see :func:`affordance_candidates`.
- ``random``: uniform poses in the cloud's bounding box, reported as drawn (flagged, not
  filtered).
"""
from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np

from .geometry import MAX_OPENING, grasp_frame, normalize, random_rotations
from .pipeline.types import Candidates, Recipe, Scene
from .plan_types import PlanItem
from .refine import task_region

__all__ = ["BASELINES", "affordance_candidates", "random_candidates"]


def _cloud_seed(points: np.ndarray, task: str) -> int:
    h = hashlib.sha256(np.ascontiguousarray(points, dtype=np.float32).tobytes())
    h.update(task.encode())
    return int.from_bytes(h.digest()[:8], "little")


def random_candidates(scene: Scene, item: PlanItem) -> Candidates:
    """``num_grasps`` uniform positions in the cloud's bounding box with uniform
    rotations, fully open; seeded by the cloud and the task, so the same request gets
    the same answer."""
    pts = scene.points
    rng = np.random.default_rng(_cloud_seed(pts, item.task))
    n = item.num_grasps
    lo, hi = pts.min(0), pts.max(0)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = random_rotations(n, rng)
    poses[:, :3, 3] = rng.uniform(lo, hi, size=(n, 3))
    w = np.full(n, MAX_OPENING)
    return Candidates(poses, w, np.zeros(n), scene.affordance(poses, w))


#: Why the affordance-only baseline has no candidates.
NO_AFFORDANCE_REASON = "no task-affordance region above the threshold"


def affordance_candidates(scene: Scene, item: PlanItem) -> Candidates:
    """One grasp per principal axis of the task region's cluster, at its centroid:
    approach from outside the object onto the centroid, closing along the axis."""
    pts = scene.points
    none = replace(Candidates.empty(), reason=NO_AFFORDANCE_REASON)
    if scene.task_map is None:
        return none
    region = task_region(pts, scene.task_map, scene.refine_params)
    if region is None:
        return none
    c = region.centroid
    approach = normalize(pts.mean(0) - c)
    if np.linalg.norm(pts.mean(0) - c) < 1e-6:
        approach = np.array([0.0, 0.0, -1.0])
    local = pts[region.members] - c
    _, _, vt = np.linalg.svd(local - local.mean(0), full_matrices=False)
    poses = []
    for axis in vt:
        if abs(axis @ approach) > 0.9:
            continue
        t = np.eye(4)
        t[:3, :3] = grasp_frame(approach, axis)
        t[:3, 3] = c
        poses.append(t)
    poses = np.asarray(poses).reshape(-1, 4, 4)
    w = np.full(len(poses), MAX_OPENING)
    return Candidates(poses, w, np.zeros(len(poses)), scene.affordance(poses, w),
                      reason=None if len(poses) else NO_AFFORDANCE_REASON)


def _by_stability(c: Candidates) -> np.ndarray:
    return np.asarray(c.stability, dtype=np.float64)


def _by_affordance(c: Candidates) -> np.ndarray:
    return np.asarray(c.affordance, dtype=np.float64)


def _as_drawn(c: Candidates) -> np.ndarray:
    return np.zeros(len(c))


BASELINES: dict[str, Recipe] = {r.name: r for r in (
    Recipe("stability_only", "the grasp field ranked by S(G) alone; no refinement",
           score=_by_stability),
    Recipe("affordance_only", "grasps from the affordance map alone, ranked by A(G); "
           "no stability stream, no refinement",
           propose=affordance_candidates, score=_by_affordance, needs_affordance=True),
    Recipe("random", "uniform poses in the cloud's bounding box, as drawn",
           propose=random_candidates, score=_as_drawn, feasible_only=False),
)}
