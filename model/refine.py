"""Deterministic task-conditioned refinement (docs/design.md §5.4, paper eqs. 14-16).

1. Threshold the task map, ``A_T(p) >= θ`` (eq. 14), cluster the surviving points with
   DBSCAN and take the cluster holding the most affordance mass; its affordance-weighted
   centroid is ``c_T``.
2. Move each stable candidate by a bounded step toward it (eq. 15):
   ``t' = t + min(η_T, ‖c_T − t‖) · (c_T − t)/‖c_T − t‖`` — never past ``c_T``.
3. Rotate by ``ΔR_T`` (eq. 16): turn the approach axis toward the direction from ``c_T``
   into the object (from the outside onto the region) by at most ``α_T``, then project
   back onto SO(3) with an SVD.
4. Check the constraints of eq. 6 against the observed cloud: collision-free with the real
   Panda hand geometry, grasp centre inside the cloud's convex hull, hand above the
   support plane and not approaching from below it. A refined grasp that breaks one is
   retried with the step (and turn) halved, up to ``max_halvings`` times, and otherwise
   falls back to the unrefined grasp. The flags returned are the ones that were checked:
   a grasp is never reported as satisfying a constraint it breaks.
5. When the caller passes ``affordance`` (the planner's ``A(G)``), a refined grasp must
   also hold at least as much task affordance between its fingers as before. The
   centroid of a ring-shaped region (a rim) lies in the air at its middle, and a step
   toward it can carry a grasp off the very region it should reach; such a step is
   backed off like an infeasible one. A candidate that already holds the region
   (``A(G) >= settled``, by default the threshold θ) is left where it is: moving it
   toward the centroid gains nothing for the task and costs stability (the gate's
   measured effect: docs/results.md).

No randomness anywhere: same input, same output.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from .geometry import HAND_DEPTH, norms, project_to_so3


@dataclass(frozen=True)
class RefineParams:
    """Per-task refinement parameters (they live in the ontology file)."""

    threshold: float = 0.5        # θ: task-map threshold (eq. 14)
    step: float = 0.03            # η_T: largest translation step (m) (eq. 15)
    max_turn_deg: float = 20.0    # α_T: largest approach turn toward the region (eq. 16)
    eps: float = 0.02             # DBSCAN neighbourhood (m)
    min_samples: int = 8          # DBSCAN core size
    min_stability: float = 0.3    # only candidates at least this stable are moved
    max_halvings: int = 4         # back-off attempts before falling back
    settled: float = 0.5          # a candidate whose A(G) reaches this stays put (> 1: off)

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"threshold must lie in (0, 1), got {self.threshold}")
        if self.step < 0 or self.max_turn_deg < 0 or self.eps <= 0 or self.min_samples < 1:
            raise ValueError("step, max_turn_deg must be >= 0; eps > 0; min_samples >= 1")


#: Scene obstacle points at most this far above the support plane (m) are the plane.
SUPPORT_BAND = 0.01
#: How far back along the approach from the grasp centre (m) the arm clearance is read:
#: the pre-grasp's 0.1 m stand-off, the hand's 0.1 m and about as much of the wrist
#: (``Constraints(arm_clearance=...)``, the planner's ``arm_clearance``).
ARM_BACK = 0.3
#: Why a request's grasps were left unrefined when no region clears the threshold.
NO_REGION_REASON = "no task-affordance region above the threshold; grasps left unrefined"


@dataclass
class Region:
    """The chosen affordance cluster: ``centroid (3,)``, ``members (P,)`` point indices."""

    centroid: np.ndarray
    members: np.ndarray
    mass: float


def region_clusters(points: np.ndarray, task_map: np.ndarray,
                    params: RefineParams) -> list[np.ndarray]:
    """Eq. 14 + DBSCAN: the point indices of each cluster of the points whose task map
    clears the threshold, in DBSCAN's label order (noise left out)."""
    idx = np.nonzero(task_map >= params.threshold)[0]
    if len(idx) < params.min_samples:
        return []
    labels = dbscan_labels(points[idx], params.eps, params.min_samples)
    return [idx[labels == lab] for lab in range(int(labels.max()) + 1)]


def dbscan_labels(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """DBSCAN's cluster label of each of ``points (n, 3)`` (-1: noise), as scikit-learn's
    ``DBSCAN(eps, min_samples).fit_predict`` numbers them: a point with at least
    ``min_samples`` points (itself included) within ``eps`` is a core point; core points
    within ``eps`` of each other share a cluster; clusters are numbered in the order of
    their first core point; a non-core point within ``eps`` of core points joins the
    lowest-numbered of their clusters. The neighbourhoods come from a k-d tree and the
    clusters from connected components: a few milliseconds less per request than
    scikit-learn's estimator, whose checks and tree dominate at a few hundred points."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    pairs = cKDTree(pts).query_pairs(eps, output_type="ndarray")  # i < j, |pi - pj| <= eps
    core = 1 + np.bincount(pairs.ravel(), minlength=n) >= min_samples
    if not core.any():
        return labels
    both = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(both)), (both[:, 0], both[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    # number the components of core points by their first core point
    cores = np.flatnonzero(core)
    comps, first = np.unique(comp[cores], return_index=True)
    number = np.empty(comp.max() + 1, dtype=np.int64)
    number[comps[np.argsort(first)]] = np.arange(len(comps))
    labels[cores] = number[comp[cores]]
    # a border point takes the lowest label among its core neighbours
    edge = pairs[core[pairs[:, 0]] ^ core[pairs[:, 1]]]
    if len(edge):
        border = np.where(core[edge[:, 0]], edge[:, 1], edge[:, 0])
        owner = labels[np.where(core[edge[:, 0]], edge[:, 0], edge[:, 1])]
        best = np.full(n, np.iinfo(np.int64).max)
        np.minimum.at(best, border, owner)
        hit = best < np.iinfo(np.int64).max
        labels[hit] = best[hit]
    return labels


def _region(points: np.ndarray, task_map: np.ndarray, members: np.ndarray) -> Region:
    w = task_map[members].astype(np.float64)
    centroid = (points[members] * w[:, None]).sum(0) / w.sum()
    return Region(centroid=centroid, members=members, mass=float(task_map[members].sum()))


def task_region(points: np.ndarray, task_map: np.ndarray, params: RefineParams,
                clusters: list[np.ndarray] | None = None) -> Region | None:
    """The densest-in-affordance cluster of ``points (N, 3)`` whose ``task_map (N,)``
    clears the threshold (:func:`task_regions`), or ``None`` when nothing does;
    ``clusters`` are :func:`region_clusters` of the same, when already found."""
    if clusters is None:
        clusters = region_clusters(points, task_map, params)
    best, best_mass = None, -1.0
    for members in clusters:
        mass = float(task_map[members].sum())
        if mass > best_mass + 1e-9:  # ties keep the lower label: deterministic
            best, best_mass = members, mass
    if best is None:
        return None
    return _region(points, task_map, best)


def task_regions(points: np.ndarray, task_map: np.ndarray, params: RefineParams,
                 clusters: list[np.ndarray] | None = None) -> list[Region]:
    """Every cluster of ``points (N, 3)`` whose ``task_map (N,)`` clears the threshold
    (eq. 14, clustered with DBSCAN), the most affordance mass first (ties: DBSCAN's
    order); empty when nothing clears it. ``clusters`` are :func:`region_clusters` of
    the same, when already found."""
    if clusters is None:
        clusters = region_clusters(points, task_map, params)
    regions = [_region(points, task_map, m) for m in clusters]
    return sorted(regions, key=lambda r: -r.mass)  # stable: ties keep their order


def bounded_step(t: np.ndarray, target: np.ndarray, eta: float) -> np.ndarray:
    """Eq. 15 for translations ``t (K, 3)``: a step of at most ``eta`` toward ``target``,
    never past it."""
    d = target[None, :] - t
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    step = np.minimum(eta, dist)
    return t + np.where(dist > 1e-12, step * d / np.maximum(dist, 1e-12), 0.0)


def turn_approach(r: np.ndarray, direction: np.ndarray, max_angle: float) -> np.ndarray:
    """Rotate grasp frames ``r (K, 3, 3)`` so their approach axis (column z) turns toward
    the unit ``direction (3,)`` by at most ``max_angle`` rad, about the axis z × d; then
    project onto SO(3) (eq. 16)."""
    out = np.array(r, dtype=np.float64, copy=True)
    z = out[:, :, 2]
    axis = np.cross(z, direction[None, :])
    s = np.linalg.norm(axis, axis=1)
    c = np.clip(z @ direction, -1.0, 1.0)
    angle = np.minimum(np.arctan2(s, c), max_angle)
    live = s > 1e-9
    if live.any():  # Rodrigues' formula for every grasp at once
        a = axis[live] / s[live, None]
        kx = np.zeros((len(a), 3, 3))
        kx[:, 0, 1], kx[:, 0, 2] = -a[:, 2], a[:, 1]
        kx[:, 1, 0], kx[:, 1, 2] = a[:, 2], -a[:, 0]
        kx[:, 2, 0], kx[:, 2, 1] = -a[:, 1], a[:, 0]
        th = angle[live][:, None, None]
        delta = np.eye(3) + np.sin(th) * kx + (1.0 - np.cos(th)) * (kx @ kx)
        out[live] = delta @ out[live]
    return project_to_so3(out)


#: The hand's clearance from the cloud's points (m) in the collision test; a planner
#: may set its own (``planner.collision_margin``).
COLLISION_MARGIN = 0.002


def upright_axis(points: np.ndarray, *, tol: float = 0.003, tries: int = 64,
                 seed: int = 0, band: float = 0.01) -> Optional[np.ndarray]:
    """Where a roughly round object's vertical axis crosses the ``xy`` plane, ``(2,)``,
    from a partial view ``points (N, 3)`` in a z-up frame.

    First the circle (RANSAC over triples of the points' ``xy``, then a least-squares fit
    to the inliers within ``tol``) that most points lie on; a handle or a spout is an
    outlier of the body's circle. None when no circle holds a quarter of the points (a
    flat or scattered cloud). Then :func:`_body_of_revolution` refits the centre to every
    height at once, each ``band`` (m) of height with its own radius: a tapered cup, a
    bottle's shoulder and neck all constrain the axis, where one circle keeps only the
    heights of one radius."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    if len(xy) < 10:
        return None
    rng = np.random.default_rng(seed)
    tri = xy[rng.integers(0, len(xy), size=(tries, 3))]  # (T, 3, 2)
    # circle through three points: solve 2 (b - a) . c = |b|^2 - |a|^2 for c
    a = 2.0 * (tri[:, 1:] - tri[:, :1])                     # (T, 2, 2)
    rhs = (tri[:, 1:] ** 2).sum(-1) - (tri[:, :1] ** 2).sum(-1)  # (T, 2)
    ok = np.abs(np.linalg.det(a)) > 1e-12
    if not ok.any():
        return None
    centres = np.linalg.solve(a[ok], rhs[ok][..., None])[..., 0]  # (T', 2)
    radii = norms(tri[ok, 0] - centres)
    vote = xy[:: max(1, len(xy) // 512)]  # the vote needs a few hundred points, not all
    dist = np.abs(norms(vote[None] - centres[:, None]) - radii[:, None])
    best = int(np.argmax((dist < tol).sum(1)))
    inl = np.abs(norms(xy - centres[best]) - radii[best]) < tol
    if inl.sum() < max(10, len(xy) // 4):
        return None
    # least-squares circle of the inliers: x^2 + y^2 + D x + E y + F = 0
    p = xy[inl]
    m = np.c_[p, np.ones(len(p))]
    d, e, _ = np.linalg.lstsq(m, -(p ** 2).sum(1), rcond=None)[0]
    centre = np.array([-d / 2.0, -e / 2.0])
    return _body_of_revolution(np.asarray(points, dtype=np.float64), centre, tol=tol,
                               band=band)


def _body_of_revolution(points: np.ndarray, centre: np.ndarray, *, tol: float, band: float,
                        rounds: int = 3, steps: int = 5, min_band: int = 6) -> np.ndarray:
    """The axis ``centre (2,)`` refitted to ``points (N, 3)`` as a body of revolution: one
    centre for all heights and one radius per ``band`` of height, by Gauss-Newton on the
    points' radial residuals. Each round keeps the points within ``tol`` of their band's
    median radius about the current centre (the outliers: handles, spouts, a band seen
    too thinly to have a radius). The first centre comes back when too few points fit."""
    xy = points[:, :2]
    bands = np.floor((points[:, 2] - points[:, 2].min()) / band).astype(np.int64)
    c = np.array(centre, dtype=np.float64)
    size = np.bincount(bands)
    start = np.concatenate([[0], np.cumsum(size)[:-1]])
    lo, hi = start + (size - 1) // 2, start + size // 2  # each band's middle, sorted
    thick = size >= min_band
    for _ in range(rounds):
        dist = norms(xy - c)
        ordered = dist[np.lexsort((dist, bands))]  # by band, then by distance
        radius = np.where(thick, 0.5 * (ordered[np.minimum(lo, len(dist) - 1)]
                                        + ordered[np.minimum(hi, len(dist) - 1)]), np.nan)
        keep = np.abs(dist - radius[bands]) < tol  # NaN (a thin band) compares False
        if keep.sum() < 10:
            return c
        ids, which = np.unique(bands[keep], return_inverse=True)
        q, r = xy[keep], radius[ids]
        count = np.bincount(which, minlength=len(ids)).astype(np.float64)
        for _ in range(steps):
            # Gauss-Newton on e_i = |q_i - c| - r_k(i): the normal equations' radius block
            # is diagonal (one band per point), so the centre's 2 x 2 Schur complement
            # gives the step, and each band's radius step follows from it.
            v = q - c
            n = np.maximum(norms(v), 1e-12)
            u = v / n[:, None]
            e = n - r[which]
            b = np.stack([np.bincount(which, u[:, j], len(ids)) for j in (0, 1)])  # (2, K)
            h_r = np.bincount(which, e, len(ids))
            schur = u.T @ u - (b / count) @ b.T
            rhs = u.T @ e - b @ (h_r / count)
            try:
                dc = np.linalg.solve(schur, rhs)
            except np.linalg.LinAlgError:  # a view that cannot place the centre
                return c
            c, r = c + dc, r + (h_r - b.T @ dc) / count
    return c


def mirrored_back(points: np.ndarray, axis: Optional[np.ndarray] = None) -> np.ndarray:
    """An estimate of the side of an upright object the camera did not see: the view
    ``points (N, 3)`` (every other one) turned half a turn about the object's vertical
    axis (``axis (2,)``, else :func:`upright_axis`). Empty when no axis is found."""
    c = upright_axis(points) if axis is None else np.asarray(axis, dtype=np.float64)
    if c is None:
        return np.zeros((0, 3))
    out = np.array(points[::2], dtype=np.float64, copy=True)  # every other point will do
    out[:, :2] = 2.0 * c - out[:, :2]
    return out


def centre_on_axis(poses: np.ndarray, axis: np.ndarray, max_shift: float):
    """Grasps ``poses (K, 4, 4)`` of an upright round object moved along their closing
    axis (``x``) until the object's vertical axis (through ``axis (2,)`` in ``xy``, at
    the grasp's height) lies midway between the fingers, so that a hand closing on the
    body has the same room on both sides. Returns the moved poses and ``(K,)`` which
    moved: a grasp whose shift would exceed ``max_shift`` (m), or whose closing axis is
    steeper than 45° (its fingers are not beside the body), stays where it is."""
    out = np.array(poses, dtype=np.float64, copy=True)
    x = out[:, :3, 0]
    level = np.abs(x[:, 2]) < np.sqrt(0.5)
    across = np.maximum((x[:, :2] ** 2).sum(1), 0.5)  # |x_xy|^2 of a level enough axis
    shift = np.einsum("kj,kj->k", np.asarray(axis, dtype=np.float64) - out[:, :2, 3],
                      x[:, :2]) / across
    moved = level & (np.abs(shift) <= max_shift) & (np.abs(shift) > 1e-6)
    out[moved, :3, 3] += shift[moved, None] * x[moved]
    return out, moved


class Constraints:
    """Eq. 6 against an observed cloud ``points (N, 3)``.

    ``up (3,)`` is the support normal in the cloud frame (default ``+z``); the support
    plane passes through the lowest point of the cloud along ``up``, or at ``floor``
    (its height along ``up``) when given.

    A scene's other points, ``obstacles (P, 3)``, count for the collision test: the hand
    must miss them at the grasp and at each pose backed off along its approach (``-z``
    of the grasp frame) by ``approach_steps`` metres. When ``floor`` is given with them,
    the obstacle points within ``SUPPORT_BAND`` of the support plane are that plane:
    they are dropped, and the hand instead must clear the plane itself by ``margin`` at
    each of those poses (one dot product per hull vertex instead of a test per point;
    a table is most of a scene's points). ``approach`` ``(direction (3,),
    cos_limit)`` keeps only poses whose approach axis lies within that cone (folded
    into ``above_support``: both are about where the hand comes from), and ``reach``
    ``(model, to_base (4, 4))`` only poses a robot's arm reaches
    (:class:`model.reach.ReachModel` of the poses mapped by ``to_base`` into its base
    frame; folded in there too). ``arm_clearance`` (m, None: off) keeps the arm behind
    the hand clear of the support: the point :data:`ARM_BACK` back along the approach
    from the grasp centre (the pre-grasp's stand-off, the hand and the wrist) must lie
    that far above the support plane. A hand that comes in level and low, or from below
    the level, brings the forearm and elbow down to the table top an arm is mounted on;
    the reach model, which knows no table, passes such poses.
    ``hidden (H, 3)`` are points the collision test at the grasp counts beside ``points``
    (an estimate of the side the camera did not see, :func:`mirrored_back`), without the
    margin: the estimate is only as good as its fit; the hull and the support plane stay
    the observed cloud's. ``finger_clearance`` (m, 0: off) is what a grasp the hand must
    approach fully open (no narrower pre-grasp opening, :meth:`openings`) needs between
    its fingers and those points: such a grasp holds an object about as wide as the hand
    opens, and its fingers pass the object's sides closely on the way in.
    ``inside_margin`` (m, 0: the hull itself) is how far inside the cloud's hull a grasp
    centre must lie: the hull of a noisy cloud reaches past the surface it samples (most
    at a rim's top edge, the cloud's extreme), so a centre on its boundary may lie
    outside the object.
    """

    def __init__(self, points: np.ndarray, hand, *, up: np.ndarray | None = None,
                 width: float | None = None, margin: float = COLLISION_MARGIN,
                 max_upward: float = 0.2,
                 obstacles: np.ndarray | None = None, floor: float | None = None,
                 approach: tuple[np.ndarray, float] | None = None,
                 approach_steps: tuple[float, ...] = (0.025, 0.05, 0.075, 0.1),
                 hidden: np.ndarray | None = None, finger_clearance: float = 0.0,
                 arm_clearance: float | None = None,
                 reach: tuple | None = None, inside_margin: float = 0.0):
        from scipy.spatial import ConvexHull, QhullError

        self.points = np.asarray(points, dtype=np.float64)
        self.hidden = (None if hidden is None or len(hidden) == 0
                       else np.asarray(hidden, dtype=np.float64))
        self.hand = hand
        # The collision test opens the hand fully: its own largest opening.
        self.width = float(getattr(hand, "max_opening", 0.08)) if width is None else width
        self.depth = float(getattr(hand, "depth", HAND_DEPTH))
        self.margin = margin
        self.finger_clearance = float(finger_clearance)
        self.inside_margin = float(inside_margin)
        self.up = np.asarray(up if up is not None else (0.0, 0.0, 1.0), dtype=np.float64)
        self.up = self.up / np.linalg.norm(self.up)
        self.floor = float((self.points @ self.up).min()) if floor is None else float(floor)
        self.max_upward = max_upward
        self.obstacles = (None if obstacles is None or len(obstacles) == 0
                          else np.asarray(obstacles, dtype=np.float64))
        self.support_plane = self.obstacles is not None and floor is not None
        if self.support_plane:
            above = self.obstacles @ self.up > self.floor + SUPPORT_BAND
            self.obstacles = self.obstacles[above]
        self.approach = approach
        self.reach = reach
        self.arm_clearance = None if arm_clearance is None else float(arm_clearance)
        self.approach_steps = tuple(approach_steps)
        # What the fingers' clearance tests read: the cloud and the hidden estimate, and
        # for the pre-grasp opening the obstacles too.
        self._seen = np.concatenate([self.points] + ([] if self.hidden is None
                                                     else [self.hidden]))
        self._known = (self._seen if self.obstacles is None
                       else np.concatenate([self._seen, self.obstacles]))
        try:  # facet planes a·p + b <= 0 inside; a point test is one small GEMM
            self._planes = ConvexHull(self.points).equations
        except (QhullError, ValueError):  # degenerate cloud (flat, a line): nothing inside
            self._planes = None

    def collision_free(self, poses: np.ndarray) -> np.ndarray:
        free = ~self.hand.collides_with_points(poses, self.points, width=self.width,
                                               margin=self.margin)
        if self.hidden is not None and free.any():  # an estimate: no margin on top of it
            free[free] = ~self.hand.collides_with_points(poses[free], self.hidden,
                                                         width=self.width, margin=0.0)
        if self.finger_clearance > 0 and free.any():
            idx = np.nonzero(free)[0]
            tight = idx[self.hand.collides_with_points(
                poses[idx], self._seen, width=self.width, margin=self.finger_clearance,
                parts=(1, 2))]
            if len(tight):  # fine if the hand may open less than fully for it
                wide = (self.hand.pregrasp_openings(poses[tight], self._seen)
                        >= self.width - 1e-9)
                free[tight[wide]] = False
        if self.obstacles is None and not self.support_plane:
            return free
        for back in (0.0, *self.approach_steps):  # at the grasp, then backing off
            if not free.any():
                break
            moved = np.array(poses[free], dtype=np.float64, copy=True)
            moved[:, :3, 3] -= back * moved[:, :3, 2]
            ok = np.ones(len(moved), dtype=bool)
            if self.support_plane:
                ok = (self.hand.lowest_along(moved, self.up, width=self.width)
                      >= self.floor + self.margin)
            if len(self.obstacles) and ok.any():
                ok[ok] = ~self.hand.collides_with_points(moved[ok], self.obstacles,
                                                         width=self.width,
                                                         margin=self.margin)
            free[free] = ok
        return free

    def clear_of_hidden(self, poses: np.ndarray) -> np.ndarray:
        """``(K,)`` whether the fully open hand misses the hidden estimate by the collision
        margin (as it must miss the cloud; :meth:`collision_free` asks it of the estimate
        without a margin). True for every pose when there is no estimate."""
        if self.hidden is None:
            return np.ones(len(poses), dtype=bool)
        return ~self.hand.collides_with_points(poses, self.hidden, width=self.width,
                                               margin=self.margin)

    def openings(self, poses: np.ndarray) -> np.ndarray:
        """``(K,)`` pre-grasp openings (m, :meth:`model.gripper.Gripper.pregrasp_openings`)
        against every point the collision test knows: the cloud, the hidden estimate and
        the obstacles."""
        return self.hand.pregrasp_openings(poses, self._known)

    def inside(self, poses: np.ndarray) -> np.ndarray:
        if self._planes is None:
            return np.zeros(len(poses), dtype=bool)
        c = poses[:, :3, 3]
        return np.all(c @ self._planes[:, :3].T + self._planes[:, 3]
                      <= 1e-9 - self.inside_margin, axis=1)

    def above_support(self, poses: np.ndarray) -> np.ndarray:
        z = poses[:, :3, 2]
        centre = poses[:, :3, 3]
        base = centre - self.depth * z
        not_from_below = z @ self.up <= self.max_upward
        base_above = base @ self.up >= self.floor
        ok = not_from_below & base_above
        if self.arm_clearance is not None:
            ok &= (centre - ARM_BACK * z) @ self.up >= self.floor + self.arm_clearance
        if self.approach is not None:
            direction, cos_limit = self.approach
            ok &= z @ direction >= cos_limit - 1e-12
        if self.reach is not None and ok.any():
            model, to_base = self.reach
            ok[ok] = model.reachable(to_base @ poses[ok])
        return ok

    def check(self, poses: np.ndarray, lazy: bool = False) -> dict[str, np.ndarray]:
        """The three flags of ``poses (K, 4, 4)``. With ``lazy`` the collision test (by far
        the dearest) runs only for the poses inside the hull and above the support, and
        ``collision_free`` is False for the rest: "tested and free". Either way a pose
        passes all three exactly when it is feasible."""
        inside, above = self.inside(poses), self.above_support(poses)
        if not lazy:
            return {"collision_free": self.collision_free(poses), "inside": inside,
                    "above_support": above}
        free = inside & above
        if free.any():
            free[free] = self.collision_free(poses[free])
        return {"collision_free": free, "inside": inside, "above_support": above}


@dataclass
class RefineResult:
    """``poses (K, 4, 4)`` grasp-centre transforms; ``refined (K,)`` whether each moved;
    the constraint flags of the returned poses (``collision_free`` is tested only for poses
    inside and above the support, see ``Constraints.check(lazy=True)``); ``region`` the
    target cluster or None."""

    poses: np.ndarray
    refined: np.ndarray
    collision_free: np.ndarray
    inside: np.ndarray
    above_support: np.ndarray
    region: Region | None
    reason: str | None = None


def refine(poses: np.ndarray, stability: np.ndarray, points: np.ndarray, task_map: np.ndarray,
           constraints: Constraints, params: RefineParams,
           affordance: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None,
           current_affordance: Optional[np.ndarray] = None,
           region: Optional[Region] = None) -> RefineResult:
    """Refine candidate grasps ``poses (K, 4, 4)`` toward the task region of the cloud.

    Parameters
    ----------
    poses : (K, 4, 4) grasp-centre transforms, cloud frame
    stability : (K,) predicted stability in [0, 1]
    points : (N, 3) the observed (downsampled) cloud, same frame
    task_map : (N,) task affordance A_T per point
    affordance : optional ``A(G)``: ``affordance(poses (J, 4, 4), index (J,)) -> (J,)``,
        ``index`` saying which input grasps they are (for their widths); a refined grasp
        is kept only when it does not lower it
    current_affordance : optional ``(K,)`` ``A(G)`` of the input grasps, when the caller
        already has it (otherwise ``affordance`` computes it)
    region : the task region (:func:`task_region`) when the caller already has it, so
        that refining candidates in several chunks clusters the cloud once
    """
    poses = np.asarray(poses, dtype=np.float64)
    k = len(poses)
    flags = constraints.check(poses, lazy=True) if k else {
        n: np.zeros(0, bool) for n in ("collision_free", "inside", "above_support")}
    result = RefineResult(poses.copy(), np.zeros(k, bool), flags["collision_free"],
                          flags["inside"], flags["above_support"], None)
    if k == 0:
        return result
    if region is None:
        region = task_region(points, task_map, params)
    result.region = region
    if region is None:
        result.reason = NO_REGION_REASON
        return result
    into = points.mean(0) - region.centroid
    n = np.linalg.norm(into)
    direction = into / n if n > 1e-9 else None
    todo = np.nonzero(stability >= params.min_stability)[0]
    before = None
    if affordance is not None and len(todo):
        before = (np.asarray(current_affordance, dtype=np.float64)
                  if current_affordance is not None else affordance(poses, np.arange(k)))
        todo = todo[before[todo] < params.settled]
    scale = 1.0
    for _ in range(params.max_halvings + 1):
        if len(todo) == 0:
            break
        cand = poses[todo].copy()
        cand[:, :3, 3] = bounded_step(poses[todo, :3, 3], region.centroid, params.step * scale)
        if direction is not None and params.max_turn_deg > 0:
            cand[:, :3, :3] = turn_approach(poses[todo, :3, :3], direction,
                                            np.deg2rad(params.max_turn_deg) * scale)
        # cheapest test first; the collision test only for what is left
        ok = constraints.inside(cand) & constraints.above_support(cand)
        if before is not None and ok.any():
            sel = np.nonzero(ok)[0]
            ok[sel] = affordance(cand[sel], todo[sel]) >= before[todo[sel]] - 1e-6
        if ok.any():
            ok[ok] = constraints.collision_free(cand[ok])
        for j in np.nonzero(ok)[0]:
            i = todo[j]
            result.poses[i] = cand[j]
            result.refined[i] = True
            result.collision_free[i] = True
            result.inside[i] = True
            result.above_support[i] = True
        todo = todo[~ok]
        scale *= 0.5
    return result
