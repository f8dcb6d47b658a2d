"""How squarely a grasp's fingers meet the observed surface (the antipodal term of the
ranking).

A parallel-jaw grasp holds by friction at two contacts; it slips unless the closing line
lies inside the friction cone at each, i.e. the angle between the closing axis and the
surface normal there stays below ``atan(μ)`` (the test that proposes the label
candidates, ``model.data.antipodal``). The object's friction is not in the cloud, so the
planner cannot apply that cut, but it can prefer grasps whose contact angle is small
(``Planner(antipodal_weight=γ)``, the ranking ``S + λA − γθ`` of
``model.pipeline.ranking``). It is off by default (its measured effect:
docs/results.md); every answer reports θ of its grasps.

:func:`contact_angles` estimates the angle from the cloud alone. For each grasp it takes
the cloud points in the closing region at full opening; on each side of the grasp centre
along the closing axis the points within ``band`` of the outermost one are where that
finger pad touches first; their normals (:func:`estimate_normals`, PCA over the k
nearest neighbours, unsigned) against the closing axis give the side's angle, and the
grasp's angle is the mean over the sides that have points. A partial view often shows
one side only; a grasp with nothing between its fingers gets 90°.

:func:`contact_affordance` reads the task affordance map where each finger touches
first, and takes the smaller of the two sides that have points. ``A(G)`` averages every
point between the pads, so a grasp whose one pad lands on the handle and the other on
the body still scores half; the contact affordance scores it as its worse finger, which
is what the harness's task alignment asks of both. By default (``span="pads"``) the
first touch is the first-touch band of the pads above. A finger is more than its pad,
though: its inner face runs from the palm to the tip (``hand.finger_z_range``), and
closing, the first point it meets may lie above the pad, e.g. the lip of a cup whose
wall a grasp pinches from above. ``span="finger"`` seeks the first touch over the whole
face, each point's distance along the closing axis less the face's recess at its height
(``hand.finger_recess``), weighted by its gap behind the first touch.

NumPy and SciPy only; no randomness.
"""
from __future__ import annotations

import numpy as np

__all__ = ["CONTACT_SPANS", "NO_CONTACT_DEG", "CloudNormals", "contact_affordance",
           "contact_angles", "contact_slope", "estimate_normals"]

#: The contact angle of a grasp with no cloud point between its fingers.
NO_CONTACT_DEG = 90.0


def estimate_normals(points: np.ndarray, k: int = 16,
                     at: np.ndarray | None = None, tree=None) -> np.ndarray:
    """Unit surface normals (sign arbitrary): the least-variance direction of each point's
    ``k`` nearest neighbours in the cloud (itself included). ``(P, 3)`` for every point,
    or ``(len(at), 3)`` for the points of index array ``at`` only. ``tree``: a
    ``scipy.spatial.cKDTree`` of ``points`` already built (the same normals)."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 3:
        raise ValueError(f"need at least 3 points to estimate normals, got {len(pts)}")
    k = int(min(max(k, 3), len(pts)))
    where = pts if at is None else pts[np.asarray(at, dtype=int)]
    if len(where) == 0:
        return np.zeros((0, 3))
    _, idx = (cKDTree(pts) if tree is None else tree).query(where, k=k)
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues: column 0 is the normal
    return vecs[:, :, 0]


class CloudNormals:
    """A cloud's surface normals (:func:`estimate_normals`), each found the first time it
    is asked for and then kept: the stages of one plan ask for overlapping points (the
    pooled proposals' surface points, the contacts of several sets of grasps), and a
    normal depends only on the cloud, so it is the same whichever set asks first.

    ``points (P, 3)``, any frame; :meth:`at` returns normals in that frame."""

    def __init__(self, points: np.ndarray, k: int = 16):
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.k = k
        self._tree = None
        self._normals = np.zeros((len(self.points), 3))
        self._known = np.zeros(len(self.points), dtype=bool)

    @property
    def shape(self) -> tuple[int, int]:
        return self.points.shape

    def at(self, idx: np.ndarray) -> np.ndarray:
        """``(len(idx), 3)`` unit normals (sign arbitrary) of the points of index array
        ``idx``."""
        idx = np.asarray(idx, dtype=int).reshape(-1)
        new = np.unique(idx[~self._known[idx]])
        if len(new):
            if self._tree is None:
                from scipy.spatial import cKDTree

                self._tree = cKDTree(self.points)
            self._normals[new] = estimate_normals(self.points, self.k, at=new, tree=self._tree)
            self._known[new] = True
        return self._normals[idx]


def contact_angles(hand, poses: np.ndarray, points: np.ndarray,
                   normals: "np.ndarray | CloudNormals | None" = None,
                   band: float = 0.005) -> np.ndarray:
    """Contact angle in degrees ``(M,)`` of grasps ``poses (M, 4, 4)`` (or one ``(4, 4)``,
    giving ``(1,)``) on the cloud ``points (P, 3)`` with ``normals (P, 3)`` (or a
    :class:`CloudNormals` of ``points``): 0° when the closing axis meets the surface
    head-on at the contacts, :data:`NO_CONTACT_DEG` when no point lies between the
    fingers. Without ``normals`` only the points between some grasp's fingers get one
    (:func:`estimate_normals` ``at`` them): cheaper for a few grasps on a large cloud, the
    same angles."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return np.zeros(0)
    touched = _between_fingers(hand, poses, points, normals)
    if touched is None:
        return np.full(len(poses), NO_CONTACT_DEG)
    pts, inside, nrm = touched
    cos = np.abs(poses[:, :3, 0] @ nrm.T)                            # (M, P) closing axis
    total = np.zeros(len(poses))
    sides = np.zeros(len(poses))
    for has, touch in _first_touch_bands(poses, pts, inside, band):
        n = touch.sum(axis=1)
        mean_cos = np.where(has, (cos * touch).sum(axis=1) / np.maximum(n, 1), 1.0)
        total += np.where(has, np.degrees(np.arccos(np.clip(mean_cos, 0.0, 1.0))), 0.0)
        sides += has
    return np.where(sides > 0, total / np.maximum(sides, 1), NO_CONTACT_DEG)


def contact_slope(hand, poses: np.ndarray, points: np.ndarray,
                  normals: "np.ndarray | CloudNormals | None", up: np.ndarray,
                  band: float = 0.005) -> np.ndarray:
    """How much the surface each finger pad touches first faces ``up``: per side of each
    grasp ``poses (M, 4, 4)``, the mean over that side's first-touch band (as in
    :func:`contact_angles`) of the outward normal's component along ``up``, then the
    mean over the sides that have points; ``(M,)`` in [-1, 1], 0 with nothing between
    the fingers. The outward normal at a band point is the one that faces its finger.

    A pad closing on a surface that faces up (a shoulder above a body's widest part)
    pushes the object down as it squeezes; one on a surface that faces down (below the
    widest part) wedges it up. ``normals`` as in :func:`contact_angles` (None: estimated
    at the band points)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return np.zeros(0)
    touched = _between_fingers(hand, poses, points, normals)
    if touched is None:
        return np.zeros(len(poses))
    pts, inside, nrm = touched
    along = nrm @ np.asarray(up, dtype=np.float64).reshape(3)         # (P,)
    facing = poses[:, :3, 0] @ nrm.T                                  # (M, P): n . x
    total = np.zeros(len(poses))
    sides = np.zeros(len(poses))
    for sign, (has, touch) in zip((-1.0, 1.0), _first_touch_bands(poses, pts, inside, band),
                                  strict=True):
        # the normal turned to face this side's finger: sign(n . (sign x)) n
        out_up = np.where(sign * facing < 0, -1.0, 1.0) * along[None, :]
        n = touch.sum(axis=1)
        mean = np.where(has, (out_up * touch).sum(axis=1) / np.maximum(n, 1), 0.0)
        total += mean
        sides += has
    return np.where(sides > 0, total / np.maximum(sides, 1), 0.0)


def _between_fingers(hand, poses: np.ndarray, points, normals):
    """The cloud points between some grasp's fully open fingers (only these can be
    contacts) as ``(points (U, 3), inside (M, U), normals (U, 3))``, the normals from
    ``normals`` (``(P, 3)``, a :class:`CloudNormals` of ``points``, or None: estimated
    at those points); None when no point lies between any grasp's fingers."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if normals is not None and not isinstance(normals, CloudNormals):
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if normals is not None and normals.shape != pts.shape:
        raise ValueError(f"normals {normals.shape} do not match points {pts.shape}")
    inside = np.atleast_2d(hand.points_between_fingers(poses, pts, width=hand.max_opening))
    used = np.flatnonzero(inside.any(axis=0))
    if len(used) == 0:
        return None
    nrm = (estimate_normals(pts, at=used) if normals is None
           else normals.at(used) if isinstance(normals, CloudNormals) else normals[used])
    return pts[used], inside[:, used], nrm


def _first_touch_bands(poses: np.ndarray, pts: np.ndarray, inside: np.ndarray, band: float):
    """Per side of each grasp (``-x`` then ``+x``): ``(has (M,), touch (M, P))``, whether
    that side has cloud points between the open fingers (``inside (M, P)``), and which
    of them lie within ``band`` of the outermost one along the closing axis (where that
    pad touches first; every point when the side has none)."""
    axis = poses[:, :3, 0]
    s = (pts @ axis.T).T - np.einsum("mi,mi->m", poses[:, :3, 3], axis)[:, None]  # (M, P)
    out = []
    for sign in (-1.0, 1.0):
        d = np.where(inside & (sign * s > 0), sign * s, -np.inf)
        far = d.max(axis=1)
        has = np.isfinite(far)
        out.append((has, d >= (far - band)[:, None]))
    return out


#: How fast a point's share of a finger's first touch falls with its gap behind the first
#: point the closing face meets (m): weight ``exp(-gap / τ)``, nothing past ``5 τ``.
TOUCH_SOFTNESS = 0.001


def _finger_first_touch(hand, poses: np.ndarray, pts: np.ndarray, softness: float):
    """Per side of each grasp (``-x`` then ``+x``): ``(has (M,), rows, cols, weight)``
    over the whole inner face of that side's finger at full opening: whether any cloud
    point lies in front of the face (``|y| <= pad_half_depth``, ``z`` within the face's
    span, on that side of the centre), and, sparse, each such point's share of the first
    touch (grasp ``rows``, point ``cols``): ``exp(-gap / softness)`` for its gap behind
    the first point the closing face meets (the largest ``|x|`` less the face's recess at
    the point's height), 0 past five ``softness``."""
    rot = poses[:, :3, :3].astype(np.float32)
    shift = np.einsum("mik,mi->km", rot, poses[:, :3, 3].astype(np.float32))  # (3, M)
    p32 = pts.astype(np.float32)
    x, y, z = ((p32 @ rot[:, :, k].T - shift[k]).T for k in range(3))  # (M, P) each
    lo, hi = hand.finger_z_range
    half = hand.max_opening / 2.0
    deepest = float(hand.finger_recess(np.linspace(lo, hi, 65)).max())
    # the recess is read only where a point can lie in front of a face (few of M x P)
    rows, cols = np.nonzero((z >= lo) & (z <= hi) & (np.abs(y) <= hand.pad_half_depth)
                            & (np.abs(x) <= half + deepest))
    xs = x[rows, cols].astype(np.float64)
    recess = hand.finger_recess(z[rows, cols])
    keep = np.abs(xs) <= half + recess
    rows, cols, xs, recess = rows[keep], cols[keep], xs[keep], recess[keep]
    out = []
    for sign in (-1.0, 1.0):
        on = sign * xs > 0
        r, c, d = rows[on], cols[on], sign * xs[on] - recess[on]
        far = np.full(len(poses), -np.inf)
        np.maximum.at(far, r, d)
        gap = far[r] - d
        near = gap <= 5.0 * softness
        out.append((np.isfinite(far), r[near], c[near], np.exp(-gap[near] / softness)))
    return out


#: Where :func:`contact_affordance` seeks each finger's first touch: ``pads``, the band
#: within 5 mm of the outermost point between the pads; ``finger``, the finger's whole
#: inner face, palm to tip, each point weighted by its gap behind the first touch.
CONTACT_SPANS = ("pads", "finger")


def contact_affordance(hand, poses: np.ndarray, points: np.ndarray, task_map: np.ndarray,
                       band: float = 0.005, inside: np.ndarray | None = None, *,
                       span: str = "pads", softness: float = TOUCH_SOFTNESS) -> np.ndarray:
    """``A_c(G)`` in [0, 1] ``(M,)`` of grasps ``poses (M, 4, 4)`` on the cloud ``points
    (P, 3)`` with per-point task affordance ``task_map (P,)``: per finger the mean
    ``A_T`` where it touches first, then the smaller over the sides that have points (one
    side when the view shows only one); 0 with nothing between the fingers.

    ``span="pads"``: the points within ``band`` of the outermost one on each side,
    between the fully open pads (``inside (M, P)``, when the caller has it:
    ``hand.points_between_fingers(poses, points)``). ``span="finger"``: over the
    finger's whole inner face, palm to tip, at full opening, each point weighted by
    ``exp(-gap / softness)`` for its gap behind the first touch (``band`` and ``inside``
    unused)."""
    if span not in CONTACT_SPANS:
        raise ValueError(f"span must be one of {', '.join(CONTACT_SPANS)}, got {span!r}")
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return np.zeros(0)
    if span == "finger" and not softness > 0:
        raise ValueError(f"softness must be > 0 m, got {softness}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tm = np.asarray(task_map, dtype=np.float64).reshape(-1)
    if tm.shape != (len(pts),):
        raise ValueError(f"task_map {tm.shape} does not match points {pts.shape}")
    worst = np.full(len(poses), np.inf)
    if span == "pads":
        if inside is None:
            inside = hand.points_between_fingers(poses, pts, width=hand.max_opening)
        inside = np.atleast_2d(inside)
        for has, touch in _first_touch_bands(poses, pts, inside, band):
            mean = (touch @ tm) / np.maximum(touch.sum(axis=1), 1)
            worst = np.where(has, np.minimum(worst, mean), worst)
        return np.where(np.isfinite(worst), worst, 0.0)
    m = len(poses)
    for has, rows, cols, weight in _finger_first_touch(hand, poses, pts, softness):
        total = np.bincount(rows, weights=weight, minlength=m)
        mean = np.bincount(rows, weights=weight * tm[cols], minlength=m) / np.maximum(total, 1e-12)
        worst = np.where(has, np.minimum(worst, mean), worst)
    return np.where(np.isfinite(worst), worst, 0.0)
