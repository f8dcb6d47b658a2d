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
from typing import Optional

import numpy as np

from .geometry import MAX_OPENING, cross3, grasp_frame, normalize, norms, random_rotations
from .gripper import PAD_HALF_DEPTH, PAD_HALF_LENGTH
from .pipeline.types import Candidates, Recipe, Scene
from .plan_types import PlanItem

__all__ = ["BASELINES", "affordance_candidates", "from_origin_side", "pool_affordance_candidates",
           "random_candidates"]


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
    w = np.full(n, min(MAX_OPENING, scene.hand.max_opening))
    return Candidates(poses, w, np.zeros(n), scene.affordance(poses, w))


#: Why the affordance-only baseline has no candidates.
NO_AFFORDANCE_REASON = "no task-affordance region above the threshold"


#: Affordance-only baseline: clusters of the task region used (the most mass first),
#: surface points taken per cluster, and the radius (m) of the neighbourhood whose
#: principal axes orient a grasp there.
AFFORDANCE_REGIONS = 3
AFFORDANCE_SEEDS = 16
AFFORDANCE_RADIUS = 0.015
#: When no point clears the task's threshold, the points at or above this quantile of
#: the task map make the region instead.
FALLBACK_QUANTILE = 0.9
#: A part whose extent across (m) is at most this is thin (a handle, a rim band, a
#: spout): the hand may close through it onto its unobserved far side.
THIN_PART = 0.02
#: The largest contact angle (degrees, :func:`model.contacts.contact_angles`) of a kept
#: grasp: the pads must meet the observed surface roughly head-on.
AFFORDANCE_MAX_CONTACT_DEG = 45.0
#: The widest part (m) along the closing axis the hand is asked to close on.
AFFORDANCE_MAX_SPAN = MAX_OPENING - 0.01
#: A span along the closing axis below this (m) is one observed side, not two.
ONE_SIDE_SPAN = 0.006
#: How far (m) past the one observed side a grasp centre goes into the part.
ONE_SIDE_DEPTH = 0.003


def affordance_candidates(scene: Scene, item: PlanItem) -> Candidates:
    """Grasps from the task's affordance map alone, on the observed surface of the task
    region (the affordance-only baseline; no stability, no refinement).

    1. **Regions.** Threshold the task map and cluster it with DBSCAN as the refinement
       does (the task's ``RefineParams``); take up to :data:`AFFORDANCE_REGIONS`
       clusters, the most affordance mass first. When no point clears the threshold (an
       object without the task's targets: a bottle has no rim to drink from), the
       points in the top decile of the map (:data:`FALLBACK_QUANTILE`) are clustered
       instead, so the baseline still answers.
    2. **Surface points.** Per cluster up to :data:`AFFORDANCE_SEEDS` of its observed
       points, spread by farthest-point sampling from its highest-affordance point.
    3. **Local geometry.** At each point ``p``: the surface normal ``n`` (PCA over its 16
       nearest cloud points, turned away from the cloud's centroid) and the principal
       axes of the cluster's points within :data:`AFFORDANCE_RADIUS`: ``across`` (the
       tangent direction of least extent: across a handle, up a rim band) and
       ``along`` (``n × across``).
    4. **Orientations.** Per point: approach ``−n`` (onto the surface) closing across
       or along the part; and closing along ``n`` (through a wall, a rim or a handle)
       approaching from above (``−up`` made orthogonal to ``n``) or along ``±across``
       or ``±along`` (those not from below).
    5. **Placement.** The cluster's points in the closing slab of each frame (within
       the pads' depth, ``|y| ≤ 1 cm``) give the two surface hits, the extremes along the
       closing axis; the centre is their midpoint, moved along the approach past the
       first point met by half the part's span (at most a pad's half length, 1 cm). When
       the hits are one observed side only (span < :data:`ONE_SIDE_SPAN`) the far pad's
       contact is not seen: such a grasp is made only on a thin part (the region's
       extent across, through ``p``, at most :data:`THIN_PART`: a handle, a rim band, a
       spout), with the centre :data:`ONE_SIDE_DEPTH` past the observed side, toward the
       cloud's centroid; a broad part's far side may lie beyond the fingers (a bottle's
       body). A part wider than
       :data:`AFFORDANCE_MAX_SPAN` along the closing axis gets no grasp in that frame.
       The width is the span plus 1 cm.
    6. **Contacts.** On a broad part (not thin) the far side of a grasp across it is not
       observed; such a grasp is kept only when its pads meet the observed surface
       head-on, contact angle at most :data:`AFFORDANCE_MAX_CONTACT_DEG`
       (:func:`model.contacts.contact_angles`), unless none does.

    ``A(G)`` of each grasp (the scene's, at that width) is its score; the planner's
    feasibility filter then keeps the collision-free grasps inside the cloud's hull and
    above the support, so the answer is executable. Deterministic: no randomness.
    """
    placed = _placed_grasps(scene)
    if placed is None:
        return replace(Candidates.empty(), reason=NO_AFFORDANCE_REASON)
    poses, w, broad, through = placed
    tier = _unsure(scene, poses, broad, through).astype(int)  # unsure ones come after
    return Candidates(poses, w, np.zeros(len(poses)), scene.affordance(poses, w), tier=tier)


def _unsure(scene: Scene, poses: np.ndarray, broad: np.ndarray, through: np.ndarray,
            among: Optional[np.ndarray] = None) -> np.ndarray:
    """``(K,)`` whether each placed grasp is one the baseline is unsure of (its second
    tier): on a broad part (a body), one that closes through the part (its far side is
    not observed and may lie beyond the fingers) or whose pads meet the observed surface
    at a slant (partway round the body, not at its silhouette; contact angle over
    :data:`AFFORDANCE_MAX_CONTACT_DEG`). The angle is measured only where it decides: the
    broad-part grasps that do not close through (and, with ``among (K,)``, only those
    of them it marks)."""
    unsure = broad & through
    ask = broad & ~through if among is None else broad & ~through & among
    ask = np.flatnonzero(ask)
    if len(ask):
        unsure[ask] = scene.contact_angles(poses[ask]) > AFFORDANCE_MAX_CONTACT_DEG
    return unsure


def _placed_grasps(scene: Scene) -> Optional[tuple[np.ndarray, ...]]:
    """Steps 1-5 of :func:`affordance_candidates`: the grasps' ``(K, 4, 4)`` poses,
    ``(K,)`` widths, whether each lies on a broad part and whether it closes through the
    part; None when the scene has no task map or no region."""
    from .refine import task_regions

    pts = np.asarray(scene.points, dtype=np.float64)
    if scene.task_map is None:
        return None
    regions = task_regions(scene.points, scene.task_map, scene.refine_params,
                           clusters=scene.clusters(scene.refine_params))
    if not regions:  # the object lacks the task's targets: its most-affording points
        low = float(np.quantile(scene.task_map, FALLBACK_QUANTILE))
        params = replace(scene.refine_params, threshold=min(max(low, 1e-6), 0.999))
        regions = task_regions(scene.points, scene.task_map, params,
                               clusters=scene.clusters(params))
    if not regions:
        return None
    centroid = pts.mean(0)
    up = scene.constraints.up
    tmap = np.asarray(scene.task_map, dtype=np.float64)
    poses, widths, broad, through = [], [], [], []
    for region in regions[:AFFORDANCE_REGIONS]:
        members = region.members
        seeds = _spread(pts[members], tmap[members], AFFORDANCE_SEEDS)
        at = members[seeds]
        normals = scene.normals_at(at)
        normals *= np.where(np.einsum("ij,ij->i", normals, pts[at] - centroid) < 0,
                            -1.0, 1.0)[:, None]
        mpts = pts[members]
        approach, closing, pinch, at_p, thin = [], [], [], [], []
        for p, n in zip(pts[at], normals, strict=True):
            across, extent = _across(mpts, p, n)
            a, c, t = _frames(n, across, up, scene.constraints.max_upward)
            approach += a
            closing += c
            pinch += t
            at_p += [p] * len(a)
            thin += [extent <= THIN_PART] * len(a)
        # every frame of the region's surface points in one pass
        rots = grasp_frame(np.asarray(approach), np.asarray(closing))
        placed, width, ok = _place(rots, np.asarray(at_p), mpts, centroid)
        poses.extend(placed[ok])
        widths.extend(width[ok])
        broad.extend(~np.asarray(thin)[ok])
        through.extend(np.asarray(pinch)[ok])
    if not poses:
        return None
    return (np.asarray(poses), np.asarray(widths), np.asarray(broad, dtype=bool),
            np.asarray(through, dtype=bool))


#: A pooled grasp (:func:`pool_affordance_candidates`) whose approach lies farther than
#: this from straight down (degrees) comes from the side.
POOL_SIDE_DEG = 45.0


def from_origin_side(poses: np.ndarray, scene: Scene) -> np.ndarray:
    """``(K,)`` whether each grasp's approach suits an arm at the cloud frame's origin
    when the request says nothing of the arm (no ``reach``): a grasp from above (within
    :data:`POOL_SIDE_DEG` of straight down) always does; one from the side must travel
    away from the origin (a robot's base, or its camera), not back toward it, which
    takes the arm round the object. With a ``reach`` model, or a cloud about its
    frame's origin, every grasp does (the reach model judges the arm)."""
    from .pipeline.frame import FACING_MIN

    keep = np.ones(len(poses), dtype=bool)
    cons = scene.constraints
    if cons.reach is not None or len(poses) == 0:
        return keep
    up = cons.up
    heading = np.asarray(scene.centroid, dtype=np.float64)  # origin -> cloud (centred frame)
    heading = heading - (heading @ up) * up
    if np.linalg.norm(heading) < FACING_MIN:
        return keep
    z = poses[:, :3, 2]
    side = z @ up > -np.cos(np.radians(POOL_SIDE_DEG))
    return ~side | ((z - np.outer(z @ up, up)) @ heading >= 0.0)


def wall_tilt(scene: Scene, poses: np.ndarray) -> np.ndarray:
    """``(K,)`` degrees from vertical of the observed surface where each grasp's fingers
    close: the median, over the points between the open fingers that lie in the outer
    fifth on either side along the closing axis, of the angle whose sine is their
    normal's component along ``up``. 90 where fewer than 3 points lie between the
    fingers. A straight wall (a bottle's, a cup's) is near 0; a bowl's curve or a vase's
    bulge away from its widest point is not."""
    out = np.full(len(poses), 90.0)
    if len(poses) == 0:
        return out
    pts = np.asarray(scene.points, dtype=np.float64)
    up = scene.constraints.up
    inside = scene.hand.points_between_fingers(poses, scene.points)
    # every grasp at once: (grasp, point) pairs grouped by grasp, points ascending
    rows, cols = np.nonzero(inside)
    enough = np.bincount(rows, minlength=len(poses)) >= 3
    rows, cols = rows[enough[rows]], cols[enough[rows]]
    if len(rows) == 0:
        return out
    x = np.einsum("ni,ni->n", pts[cols] - poses[rows, :3, 3], poses[rows, :3, 0])
    order = np.lexsort((x, rows))  # by grasp, then along the closing axis
    low = x <= _group_quantile(x[order], rows[order], 0.2)[rows]
    high = x >= _group_quantile(x[order], rows[order], 0.8)[rows]
    # per grasp its points in the outer fifth toward -x, then those toward +x
    owner = np.concatenate([rows[low], rows[high]])
    by_grasp = np.argsort(owner, kind="stable")
    owner, ends = owner[by_grasp], np.concatenate([cols[low], cols[high]])[by_grasp]
    sin = np.abs(scene.normals_at(ends) @ up)
    owned = np.unique(owner)
    med = _group_median(sin[np.lexsort((sin, owner))], owner)[owned]
    out[owned] = np.degrees(np.arcsin(np.minimum(1.0, med)))
    return out


def _group_starts(groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each group of the sorted labels ``groups (n,)`` starts, and its size:
    ``(G,)`` each, indexed by label (0 for a label that does not occur)."""
    size = np.bincount(groups)
    return np.concatenate([[0], np.cumsum(size)[:-1]]), size


def _group_quantile(xs: np.ndarray, groups: np.ndarray, q: float) -> np.ndarray:
    """``np.quantile(x, q)`` (its default, linear interpolation, the same arithmetic) of
    each group of values ``xs (n,)``, sorted by the group labels ``groups (n,)`` and
    ascending within a group: ``(G,)`` by label (meaningless for a missing label)."""
    start, size = _group_starts(groups)
    v = np.maximum(size - 1, 0) * q
    i = np.floor(v)
    g = v - i
    i = i.astype(np.int64)
    a = xs[np.minimum(start + i, len(xs) - 1)]
    b = xs[np.minimum(start + np.minimum(i + 1, np.maximum(size - 1, 0)), len(xs) - 1)]
    return np.where(g >= 0.5, b - (b - a) * (1 - g), a + (b - a) * g)


def _group_median(xs: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """``np.median`` (the mean of the two middle values for an even count) of each group
    of ``xs (n,)``, sorted as for :func:`_group_quantile`: ``(G,)`` by label."""
    start, size = _group_starts(groups)
    hi = np.minimum(start + size // 2, len(xs) - 1)
    lo = np.minimum(start + np.maximum(size - 1, 0) // 2, len(xs) - 1)
    return np.where(size % 2 == 1, xs[hi], (xs[lo] + xs[hi]) / 2)


def pool_affordance_candidates(cands: Candidates, scene: Scene, broad: bool = False,
                               broad_tilt: Optional[float] = None) -> Candidates:
    """``cands`` (the grasp field's) followed by :func:`affordance_candidates` (grasps on
    the observed surface of the task region) that suit the arm
    (:func:`from_origin_side`: the grasp field learned that from the clouds it saw, the
    baseline's grasps face every way) and, unless ``broad``, that the baseline is sure of
    (its first tier: not through a broad part nor at a slant on one, where the grasp
    field's own grasps on a body hold more often; with ``broad_tilt`` its second tier
    too where the wall between the fingers is within that many degrees of vertical,
    :func:`wall_tilt`), the latter measured as the ranking reads
    the former: ``A(G)`` and ``A_c(G)`` from the scene, and for stability the contact
    stream's held judgement ``H`` (they have no grasp-field query, so no field ``S``; 0
    without the judgement). ``P_c`` and ``θ``, where ``cands`` carry them, are left to
    the stages that measure them (``judge_best``) or 0 and 90° when measured up front.
    The planner's card keys ``pool_affordance``, ``pool_broad`` and ``pool_broad_tilt``."""
    placed = _placed_grasps(scene)
    if placed is None:
        return cands
    poses, w, on_broad, through = placed
    keep = from_origin_side(poses, scene)
    if not broad or broad_tilt is not None:  # the first tier (affordance_candidates)
        second = _unsure(scene, poses, on_broad, through, among=keep)
        if not broad:
            keep &= ~second
        else:  # the second tier only on a wall within broad_tilt of vertical
            ask = np.flatnonzero(keep & second)
            if len(ask):
                keep[ask] = wall_tilt(scene, poses[ask]) < broad_tilt
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return cands
    poses, w = poses[idx], np.asarray(w[idx], dtype=np.float64)
    n = len(idx)
    held = (np.asarray(scene.judge_of(poses, w)[1], dtype=np.float64)
            if scene.judge_of is not None else np.zeros(n))
    aff, a_c = scene.affordances(poses, w)

    def cat(mine, theirs, fill: float = 0.0):
        if mine is None:
            return None
        return np.concatenate([mine, theirs if theirs is not None else np.full(n, fill)])

    return replace(cands, poses=np.concatenate([cands.poses, poses]),
                   widths=np.concatenate([cands.widths, w]),
                   stability=np.concatenate([cands.stability, held]),
                   affordance=np.concatenate([cands.affordance, aff]),
                   contact_angles=cat(cands.contact_angles, None, 90.0),
                   contact_affordance=cat(cands.contact_affordance, a_c),
                   contact_probability=cat(cands.contact_probability, None),
                   field_stability=cat(cands.field_stability, held), tier=None)


def _spread(pts: np.ndarray, aff: np.ndarray, k: int) -> np.ndarray:
    """Indices of up to ``k`` of ``pts`` by farthest-point sampling, starting from the
    point of highest affordance ``aff`` (the first one of ties)."""
    chosen = [int(np.argmax(aff))]
    dist = norms(pts - pts[chosen[0]])
    while len(chosen) < min(k, len(pts)):
        i = int(np.argmax(dist))
        if dist[i] <= 0:
            break
        chosen.append(i)
        dist = np.minimum(dist, norms(pts - pts[i]))
    return np.asarray(chosen)


def _across(region_pts: np.ndarray, p: np.ndarray,
            n: np.ndarray) -> tuple[np.ndarray, float]:
    """The unit tangent at ``p`` (orthogonal to ``n``) along which the region's nearby
    points extend least (the second principal axis of the neighbourhood, projected), and
    the region's extent along it through ``p`` (m; over a 2 cm wide strip)."""
    near = region_pts[norms(region_pts - p) <= AFFORDANCE_RADIUS]
    axis = None
    if len(near) >= 5:
        x = near - near.mean(0)
        _, vecs = np.linalg.eigh(x.T @ x)  # ascending: [normal-ish, across, along]
        for cand in (vecs[:, 1], vecs[:, 0]):
            t = cand - (cand @ n) * n
            if np.linalg.norm(t) > 0.3:
                axis = t
                break
    if axis is None:  # too few points: any tangent
        axis = cross3(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    axis = normalize(axis)
    # the extent across: over the region's points on a strip through p along the axis
    d = region_pts - p
    strip = (np.abs(d @ cross3(n, axis)) <= PAD_HALF_LENGTH) & (np.abs(d @ n) <= 0.02)
    proj = d[strip] @ axis
    return axis, float(proj.max() - proj.min()) if len(proj) else 0.0


def _frames(n: np.ndarray, across: np.ndarray, up: np.ndarray,
            max_upward: float) -> tuple[list, list, list]:
    """The candidate grasps' approach and closing directions at a surface point (see
    step 4 above), and whether each closes through the part (along ``n``)."""
    along = cross3(n, across)
    approach, closing, through = [-n, -n], [across, along], [False, False]
    down = -(up - (up @ n) * n)
    if np.linalg.norm(down) > 0.3:
        approach.append(down)
        closing.append(n)
        through.append(True)
    for t in (across, along, -across, -along):
        if t @ up <= max_upward:  # the support check refuses grasps from below anyway
            approach.append(t)
            closing.append(n)
            through.append(True)
    return approach, closing, through


def _place(rots: np.ndarray, at: np.ndarray, region_pts: np.ndarray,
           centroid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grasps of rotations ``rots (F, 3, 3)`` at surface points ``at (F, 3)`` on the
    region (step 5 above): ``(F, 4, 4)`` poses, ``(F,)`` widths and ``(F,)`` whether each
    was placed (False: no region point in its closing slab, or the part too wide along
    its closing axis)."""
    local = np.matmul(region_pts[None] - at[:, None], rots)  # (F, P, 3): x closing, y, z approach
    slab = ((np.abs(local[..., 1]) <= PAD_HALF_DEPTH) & (np.abs(local[..., 0]) <= MAX_OPENING / 2)
            & (local[..., 2] >= -2 * PAD_HALF_LENGTH) & (local[..., 2] <= 3 * PAD_HALF_LENGTH))
    lo = np.where(slab, local[..., 0], np.inf).min(1)
    hi = np.where(slab, local[..., 0], -np.inf).max(1)
    first = np.where(slab, local[..., 2], np.inf).min(1)  # the first point met
    span = hi - lo
    ok = slab.any(1) & (span <= AFFORDANCE_MAX_SPAN)
    poses = np.tile(np.eye(4), (len(rots), 1, 1))
    widths = np.zeros(len(rots))
    rot, p, span = rots[ok], at[ok], span[ok]
    x = (lo[ok] + hi[ok]) / 2
    # one observed side: go into the part, toward the cloud
    toward = np.einsum("fi,fi->f", rot[:, :, 0], centroid - p) >= 0
    x = np.where(span < ONE_SIDE_SPAN,
                 x + np.where(toward, ONE_SIDE_DEPTH, -ONE_SIDE_DEPTH), x)
    z = first[ok] + np.minimum(PAD_HALF_LENGTH, span / 2 + 0.002)
    local_centre = np.stack([x, np.zeros(len(x)), z], axis=1)
    poses[ok, :3, :3] = rot
    poses[ok, :3, 3] = p + np.matmul(rot, local_centre[:, :, None])[:, :, 0]
    widths[ok] = np.clip(span + 0.01, 0.01, MAX_OPENING)
    return poses, widths, ok


def _by_stability(c: Candidates) -> np.ndarray:
    return np.asarray(c.stability, dtype=np.float64)


def _by_affordance(c: Candidates) -> np.ndarray:
    """``A(G)``, a later tier below every earlier one (``A`` lies in [0, 1])."""
    a = np.asarray(c.affordance, dtype=np.float64)
    return a if c.tier is None else a - 2.0 * c.tier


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
