"""Stage 6, feasibility: of the checked candidates, the ones that satisfy every
constraint (collision-free with the hand, centre inside the cloud's convex hull, above
the support plane; :class:`model.refine.Constraints`), best first by their final score,
with near-duplicates suppressed (docs/design.md §5)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..geometry import rotation_angle_between
from .types import Candidates, Checked, Scene, Selection


def distinct(poses: np.ndarray, order: np.ndarray, k: int, min_dist: float = 0.01,
             min_angle_deg: float = 15.0) -> list[int]:
    """Greedy non-maximum suppression over ``order``: keep a grasp unless an already kept
    one is within ``min_dist`` and ``min_angle_deg`` (symmetric about the approach);
    at most ``k``."""
    kept: list[int] = []
    lim = np.deg2rad(min_angle_deg)
    for i in order:
        if len(kept) == k:
            break
        if kept:
            kp = poses[kept]
            near = np.linalg.norm(kp[:, :3, 3] - poses[i, :3, 3], axis=1) < min_dist
            if near.any():
                ang = rotation_angle_between(kp[near, :3, :3], poses[i, :3, :3][None])
                if (ang < lim).any():
                    continue
        kept.append(int(i))
    return kept


def select_feasible(checked: Checked, num_grasps: int) -> Selection:
    """Up to ``num_grasps`` feasible, distinct grasps, best first; the reason when there
    are fewer."""
    c = checked.candidates
    order = np.argsort(-c.scores, kind="stable")
    order = order[checked.feasible[order]]
    keep = distinct(c.poses, order, num_grasps)
    reason = checked.reason
    if len(keep) < num_grasps and reason is None:
        reason = (f"{len(keep)} feasible distinct grasps of {len(c)} candidates "
                  "(the rest collide with the cloud, lie outside it, approach from "
                  "below the support plane or lie outside the request's approach cone "
                  "or reach)")
    return Selection(checked, np.asarray(keep, dtype=int), reason)


#: How far (m) across ``up`` from a grasp centre, and along it, the cloud's points count
#: for the top of the surface the grasp closes on (:func:`seat_below_top`).
SEAT_RADIUS = 0.01
SEAT_HEIGHT = 0.02


def seat_below_top(sel: Selection, scene: Scene, seat: float) -> Selection:
    """The answers of ``sel`` whose centre lies within ``seat`` (m) of the top of the
    surface it closes on, moved straight down (along ``-up``) to ``seat`` below that top,
    where the moved grasp still passes every constraint; the others as they were.

    The top is the highest cloud point within :data:`SEAT_RADIUS` of the centre across
    ``up`` and :data:`SEAT_HEIGHT` along it: a rim's top edge, where a noisy cloud ends a
    little above the surface it samples. A centre from ``seat`` above that point to
    ``seat`` below it moves at most ``2 · seat``. A rim grasp's pads then close on the
    rim's wall rather than on its edge. The moved answers keep their scores and count as
    refined."""
    c, keep = sel.checked.candidates, sel.keep
    if len(keep) == 0 or seat <= 0:
        return sel
    up = np.asarray(scene.constraints.up, dtype=np.float64)
    pts = np.asarray(scene.points, dtype=np.float64)
    height = pts @ up
    poses = c.poses[keep]
    centre = poses[:, :3, 3]
    rel = pts[None, :, :] - centre[:, None, :]                      # (k, N, 3)
    along = rel @ up                                                # (k, N)
    across2 = np.einsum("knd,knd->kn", rel, rel) - along ** 2
    near = (across2 < SEAT_RADIUS ** 2) & (np.abs(along) < SEAT_HEIGHT)
    top = np.where(near, height[None, :], -np.inf).max(axis=1)
    gap = top - centre @ up                                         # top above the centre
    move = np.isfinite(top) & (gap < seat) & (gap >= -seat)
    if not move.any():
        return sel
    idx = np.flatnonzero(move)
    moved = np.array(poses[idx], dtype=np.float64, copy=True)
    moved[:, :3, 3] -= (seat - gap[idx])[:, None] * up
    ok = scene.constraints.check(moved, lazy=True)["collision_free"]  # all three hold
    if not ok.any():
        return sel
    rows = keep[idx[ok]]
    new_poses = np.array(c.poses, copy=True)
    new_poses[rows] = moved[ok]
    refined = np.array(sel.checked.refined, copy=True)
    refined[rows] = True
    checked = replace(sel.checked, candidates=replace(c, poses=new_poses), refined=refined)
    return Selection(checked, keep, sel.reason)


#: The contact slope (:meth:`Scene.contact_slope`) below which :func:`penalise_slip`
#: costs nothing: a wall within about 6° of vertical.
SLIP_FLOOR = 0.1


def penalise_slip(sel: Selection, scene: Scene, weight: float, floor: float,
                  num_grasps: int) -> Selection:
    """The answers of ``sel`` re-ordered by ``score − weight·max(0, s(G) − floor)``, where
    ``s(G)`` (:meth:`Scene.contact_slope`) is how much the surface the pads touch first
    faces up: pads that close on a shoulder push the object down out of the grasp. Cut
    to ``num_grasps``; their scores become the penalised ones."""
    c, keep = sel.checked.candidates, sel.keep
    if len(keep) == 0 or weight <= 0:
        return sel
    excess = np.maximum(scene.contact_slope(c.poses[keep]) - floor, 0.0)
    scores = np.array(c.scores, dtype=np.float64, copy=True)
    scores[keep] = scores[keep] - weight * excess
    order = np.argsort(-scores[keep], kind="stable")
    checked = replace(sel.checked, candidates=replace(c, scores=scores))
    new = keep[order][:num_grasps]
    reason = sel.reason if len(new) < num_grasps else sel.checked.reason
    return Selection(checked, new, reason)


def rerank_by_crop(sel: Selection, scene: Scene, judge, weight: float,
                   num_grasps: int, head: str = "task") -> Selection:
    """The answers of ``sel`` re-ordered by ``score + weight·C(G)``, the crop judgement
    (:mod:`model.crop_judge`) on the scene's points (gravity frame, ``+z`` up; a
    task-aware judgement also reads the scene's ``A_T`` and answers its ``head``), cut
    to ``num_grasps``; their scores become the re-ranked ones."""
    c, keep = sel.checked.candidates, sel.keep
    if len(keep) == 0:
        return sel
    crop = judge.probability(scene.points, c.poses[keep], c.widths[keep],
                             task_map=scene.task_map, head=head)
    scores = np.array(c.scores, dtype=np.float64, copy=True)
    scores[keep] = scores[keep] + weight * crop
    order = np.argsort(-scores[keep], kind="stable")
    checked = replace(sel.checked, candidates=replace(c, scores=scores))
    new = keep[order][:num_grasps]
    reason = sel.reason if len(new) < num_grasps else sel.checked.reason
    return Selection(checked, new, reason)


def select_unfiltered(ranked: Candidates, scene: Scene, num_grasps: int) -> Selection:
    """The first ``num_grasps`` of ``ranked`` as they are, each with all three flags
    tested (for a baseline that is reported as drawn, such as ``random``)."""
    fl = scene.constraints.check(ranked.poses)
    checked = Checked(ranked, np.zeros(len(ranked), bool), fl["collision_free"],
                      fl["inside"], fl["above_support"], reason=ranked.reason)
    return Selection(checked, np.arange(len(ranked))[:num_grasps], checked.reason)
