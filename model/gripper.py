"""The Franka Panda parallel-jaw hand as collision geometry in the grasp-centre frame.

Frames (docs/design.md §2): the grasp frame has ``+z`` approach, ``+x`` closing, ``y = z × x`` and
its origin at the grasp centre (midpoint of the open finger pads). The geometry comes
from the collision meshes of the Panda URDF in ``pybullet_data``
(``franka_panda/meshes/collision/hand.obj``, ``finger.obj``).

In the URDF the fingers slide along the hand link's ``±y`` (``panda_finger_joint1/2``,
origin ``z = 0.0584``, limits ``0..0.04`` each) and the right finger is the left one
turned by π about ``z``. Our closing axis is ``+x``, so the URDF hand link is
``R_hand = R_grasp @ Rz(-90°)`` (``x_hand = -y_grasp``, ``y_hand = x_grasp``) with its
origin at the hand base, ``t - HAND_DEPTH · z``. The left finger (joint1) moves to
``+x`` in the grasp frame.

Only numpy, scipy, trimesh and the ``pybullet_data`` *files* are used here: nothing in
this module imports pybullet.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from .geometry import HAND_DEPTH, MAX_OPENING, matrix_to_quat

#: Height of the finger joints above the hand base, along the approach (URDF, m).
FINGER_JOINT_Z = 0.0584
#: Half of the finger pads' extent along the grasp ``y`` axis (the pad's depth, m).
PAD_HALF_DEPTH = 0.01
#: Half of the finger pads' extent along the approach axis (m), about the grasp centre.
PAD_HALF_LENGTH = 0.01
#: The URDF hand link's rotation in the grasp frame: ``R_hand = R_grasp @ R_GRASP_HAND``.
R_GRASP_HAND = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # Rz(-90°)
#: Pre-grasp opening (:meth:`Gripper.pregrasp_openings`): the fingers' clearance from the
#: points (m), the ladder's step (m) and the backed-off poses tested along the way in (m;
#: with the grasp pose they cover the fingers' sweep over the last 10 cm: a finger is
#: 5.4 cm long).
PREGRASP_CLEARANCE = 0.01
PREGRASP_STEP = 0.01
PREGRASP_BACKOFFS = (0.05, 0.1)
#: Names of the rigid parts, in the order of every per-part result.
PARTS: tuple[str, ...] = ("hand", "left_finger", "right_finger")


def panda_mesh_dir() -> Path:
    """Folder of the Panda collision meshes inside ``pybullet_data``."""
    import pybullet_data  # pure data package; importing it does not load pybullet

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "collision"


def _as_poses(poses: np.ndarray) -> tuple[np.ndarray, bool]:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape[-2:] != (4, 4) or poses.ndim not in (2, 3):
        raise ValueError(f"poses must have shape (4, 4) or (M, 4, 4), got {poses.shape}")
    single = poses.ndim == 2
    return poses.reshape(-1, 4, 4), single


def _widths(width, m: int, max_opening: float = MAX_OPENING) -> np.ndarray:
    """Openings ``(m,)`` from a scalar or ``(m,)``, clipped to what the hand can do."""
    w = np.broadcast_to(np.asarray(width, dtype=np.float64), (m,))
    if not np.all(np.isfinite(w)):
        raise ValueError("width must be finite")
    return np.clip(w, 0.0, max_opening)


def _transform(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3]
    out[:3, 3] = t[:3, 3]
    return out


def urdf_hand_pose(centre_T: np.ndarray,
                   depth: float = HAND_DEPTH) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the URDF ``panda_hand`` link for grasp-centre transforms (of a described
    gripper's base link too, whose URDF uses the same axes: :func:`box_gripper_urdf_text`,
    with ``depth`` its ``base_to_centre``).

    Shapes:
        centre_T : (4, 4) or (M, 4, 4), grasp-centre frame in some world frame
        returns : position (3,) or (M, 3), quaternion (4,) or (M, 4) **xyzw** (PyBullet's
            order), of the hand link frame (= the hand base, ``t - depth · z``)
    """
    poses, single = _as_poses(centre_T)
    pos = poses[:, :3, 3] - depth * poses[:, :3, 2]
    rot = poses[:, :3, :3] @ R_GRASP_HAND
    wxyz = matrix_to_quat(rot)
    xyzw = np.concatenate([wxyz[:, 1:], wxyz[:, :1]], axis=1)
    if single:
        return pos[0], xyzw[0]
    return pos, xyzw


def grasp_from_urdf_hand(pos: np.ndarray, quat_xyzw: np.ndarray,
                         depth: float = HAND_DEPTH) -> np.ndarray:
    """Inverse of :func:`urdf_hand_pose`: grasp-centre transforms ``(..., 4, 4)`` from the
    hand link's position ``(..., 3)`` and xyzw quaternion ``(..., 4)``."""
    from .geometry import quat_to_matrix

    pos = np.asarray(pos, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    wxyz = np.concatenate([q[..., 3:], q[..., :3]], axis=-1)
    rot = quat_to_matrix(wxyz) @ R_GRASP_HAND.T
    t = np.zeros(pos.shape[:-1] + (4, 4))
    t[..., :3, :3] = rot
    t[..., :3, 3] = pos + depth * rot[..., :, 2]
    t[..., 3, 3] = 1.0
    return t


class _Hull:
    """A convex part as half-spaces ``A p + b <= 0`` plus its axis-aligned bounds."""

    def __init__(self, vertices: np.ndarray) -> None:
        vertices = np.asarray(vertices, dtype=np.float64)
        hull = ConvexHull(vertices)
        tri = vertices[hull.simplices]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        eq = np.round(hull.equations, 9)
        eq, inverse = np.unique(eq, axis=0, return_inverse=True)  # merge coplanar facets
        facet_area = np.bincount(inverse.ravel(), weights=area, minlength=len(eq))
        eq = eq[np.argsort(-facet_area, kind="stable")]
        self.A = np.ascontiguousarray(eq[:, :3])
        self.b = np.ascontiguousarray(eq[:, 3])
        edges = [e for e in (0, 4, 12, 32) if e < len(eq)] + [len(eq)]
        self.blocks = [
            (self.A[i:j], self.b[i:j]) for i, j in zip(edges[:-1], edges[1:], strict=True)
        ]
        self.vertices = vertices[hull.vertices]
        self.lo = self.vertices.min(axis=0)
        self.hi = self.vertices.max(axis=0)


class Gripper:
    """A parallel-jaw gripper's collision geometry, expressed in the grasp-centre frame:
    a palm and two fingers, each a convex hull, the fingers sliding along ``±x`` with the
    opening. :class:`PandaHand` (the Panda URDF's meshes), :class:`BoxGripper` (boxes
    from a :class:`contract.gripper.GripperDescription`) and :class:`MeshGripper` (a
    description's own meshes) fill it; :func:`build_gripper` picks one.

    ``width`` everywhere is the opening between the finger pads (m), clipped to
    ``0..max_opening``; the default is fully open. Poses are grasp-centre transforms
    ``(M, 4, 4)`` in the frame of the mesh or cloud they are tested against; a single
    ``(4, 4)`` pose gives ``(1,)`` results from the per-pose tests.

    Attributes: ``name``; ``max_opening`` (m); ``depth``, the base-to-centre offset (the
    base is at ``t - depth · z``); ``pad_half_length`` and ``pad_half_depth``, the half
    extents of the closing region along ``z`` and ``y`` (:meth:`points_between_fingers`);
    ``palm_z``, where the palm ends along ``z`` (for :meth:`outline`); ``description``,
    the description it was built from (None for a bare ``PandaHand()``).
    """

    name: str = "gripper"
    max_opening: float = MAX_OPENING
    depth: float = HAND_DEPTH
    pad_half_length: float = PAD_HALF_LENGTH
    pad_half_depth: float = PAD_HALF_DEPTH
    palm_z: float = FINGER_JOINT_Z - HAND_DEPTH
    description = None

    def _set_parts(self, palm: trimesh.Trimesh, left0: trimesh.Trimesh,
                   right0: trimesh.Trimesh) -> None:
        """The three rigid parts in the grasp frame, fingers at zero opening."""
        self._hand = palm
        self._left0 = left0
        self._right0 = right0
        self._hulls = (
            _Hull(self._hand.vertices),
            _Hull(self._left0.vertices),
            _Hull(self._right0.vertices),
        )
        # Direction each part moves per metre of opening, along grasp x.
        self._open_sign = np.array([0.0, 0.5, -0.5])
        # The palm, and the two fingers together: each group's y/z box is the first cull.
        self._groups = ((0,), (1, 2))
        self._group_boxes = [
            (
                np.min([self._hulls[i].lo for i in g], axis=0),
                np.max([self._hulls[i].hi for i in g], axis=0),
            )
            for g in self._groups
        ]
        self._surface_cache: dict[str, tuple[trimesh.Trimesh, np.ndarray]] = {}
        self._bvh_cache: dict[str, tuple] = {}
        self._bvh_widths: dict[float, list] = {}

    def _open(self, width) -> float:
        return self.max_opening if width is None else width

    def _openings(self, width, m: int) -> np.ndarray:
        """``width`` (None: fully open) as ``(m,)`` openings within this gripper's."""
        return _widths(self._open(width), m, self.max_opening)

    def base_transforms(self, centre_T: np.ndarray) -> np.ndarray:
        """The gripper's base (flange side) for grasp-centre transforms ``(..., 4, 4)``:
        the same rotation, ``depth`` back along ``z``."""
        t = np.array(centre_T, dtype=np.float64, copy=True)
        t[..., :3, 3] -= self.depth * t[..., :3, 2]
        return t

    def dimensions(self) -> dict:
        """What a listing shows of it: the description's fields, or the Panda's."""
        if self.description is not None:
            return self.description.summary()
        return {"name": self.name, "max_opening": self.max_opening,
                "base_to_centre": self.depth}


    # ------------------------------------------------------------------ geometry
    @property
    def finger_tip_z(self) -> float:
        """How far the finger tips reach past the grasp centre along the approach (m)."""
        return float(self._hulls[1].hi[2])

    def part_meshes(self, width: float | None = None) -> dict[str, trimesh.Trimesh]:
        """The three rigid parts (``PARTS``) in the grasp frame at an opening ``width``."""
        width = float(self._openings(width, 1)[0])
        left = self._left0.copy()
        left.apply_translation([width / 2.0, 0.0, 0.0])
        right = self._right0.copy()
        right.apply_translation([-width / 2.0, 0.0, 0.0])
        return {"hand": self._hand.copy(), "left_finger": left, "right_finger": right}

    def meshes(self, width: float | None = None) -> trimesh.Trimesh:
        """Hand and both fingers as one mesh in the grasp frame (not watertight as a
        whole: three closed parts)."""
        return trimesh.util.concatenate(list(self.part_meshes(width).values()))

    def hull_vertices(self, width: float | None = None) -> np.ndarray:
        """Convex-hull vertices ``(V, 3)`` of all parts at ``width``, grasp frame."""
        width = self._open(width)
        out = []
        for hull, s in zip(self._hulls, self._open_sign, strict=True):
            out.append(hull.vertices + np.array([s * width, 0.0, 0.0]))
        return np.concatenate(out)

    def lowest_z(self, poses: np.ndarray, width=None) -> np.ndarray:
        """Lowest world ``z`` ``(M,)`` reached by any hand part (its hull) at each pose.
        Used for the support-plane constraint: a hand on a table needs this ``>= 0``."""
        return self.lowest_along(poses, np.array([0.0, 0.0, 1.0]), width)

    def lowest_along(self, poses: np.ndarray, up: np.ndarray, width=None) -> np.ndarray:
        """Lowest height along the unit vector ``up (3,)`` ``(M,)`` that any hand part (its
        hull) reaches at each pose: the hand clears a plane ``p · up = h`` when this is
        ``>= h``."""
        poses, single = _as_poses(poses)
        w = self._openings(width, len(poses))
        up = np.asarray(up, dtype=np.float64)
        local_up = np.einsum("i,mik->mk", up, poses[:, :3, :3])  # R^T up, (M, 3)
        base = poses[:, :3, 3] @ up
        low = np.full(len(poses), np.inf)
        for hull, s in zip(self._hulls, self._open_sign, strict=True):
            # height of R (v + s*w*ex) + t: (R^T up) . v + s*w*(R^T up)_x + up . t
            h = (hull.vertices @ local_up.T).min(axis=0) + s * w * local_up[:, 0] + base
            low = np.minimum(low, h)
        return low[0:1] if single else low

    # ----------------------------------------------------------------- collision
    def collides_with_mesh(
        self,
        poses: np.ndarray,
        mesh: trimesh.Trimesh,
        width=None,
        margin: float = 0.0,
        surface_samples: int = 512,
    ) -> np.ndarray:
        """Whether the hand at each pose touches ``mesh``: ``(M,)`` bool.

        Two tests, OR-ed: FCL triangle intersection (the BVHs of the object and of the
        hand parts are built once, as ``trimesh.collision.CollisionManager`` would, and
        only the transform changes per pose), which misses a surface lying wholly inside
        a part; and a containment test of ``surface_samples`` points on the object
        against the parts' convex hulls, which catches those. With ``margin > 0`` the
        FCL test becomes ``distance < margin``.

        Shapes: poses (M, 4, 4) grasp-centre in the mesh frame; width scalar or (M,).
        """
        import fcl

        poses, single = _as_poses(poses)
        m = len(poses)
        w = self._openings(width, m)
        hit = np.zeros(m, dtype=bool)
        if m == 0:
            return hit
        if surface_samples > 0:
            surface = self._surface_points(mesh, surface_samples)
            hit |= self.collides_with_points(poses, surface, width=w, margin=margin)
        obj = fcl.CollisionObject(self._object_bvh(mesh), fcl.Transform())
        for i in np.nonzero(~hit)[0]:
            tf = fcl.Transform(poses[i, :3, :3], poses[i, :3, 3])
            for bvh in self._part_bvhs(float(w[i])):
                part = fcl.CollisionObject(bvh, tf)
                if margin > 0:
                    d = fcl.distance(part, obj, fcl.DistanceRequest(), fcl.DistanceResult())
                    touching = d < margin
                else:
                    n = fcl.collide(part, obj, fcl.CollisionRequest(), fcl.CollisionResult())
                    touching = n > 0
                if touching:
                    hit[i] = True
                    break
        return hit[:1] if single else hit

    def _object_bvh(self, mesh: trimesh.Trimesh):
        cached = self._bvh_cache.get("object")
        if cached is None or cached[0] is not mesh:
            cached = (mesh, trimesh.collision.mesh_to_BVH(mesh))
            self._bvh_cache["object"] = cached  # one object at a time: the sampler's
        return cached[1]

    def _part_bvhs(self, width: float):
        key = round(width, 6)
        if key not in self._bvh_widths:
            if len(self._bvh_widths) > 64:
                self._bvh_widths.clear()
            self._bvh_widths[key] = [
                trimesh.collision.mesh_to_BVH(part) for part in self.part_meshes(key).values()
            ]
        return self._bvh_widths[key]

    def _surface_points(self, mesh: trimesh.Trimesh, count: int) -> np.ndarray:
        cached = self._surface_cache.get("object")
        if cached is not None and cached[0] is mesh and len(cached[1]) == count:
            return cached[1]
        # Deterministic, area-weighted samples (independent of any caller's rng).
        rng = np.random.default_rng(0)
        area = mesh.area_faces
        faces = rng.choice(len(area), size=count, p=area / area.sum())
        u, v = rng.random(count), rng.random(count)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        tri = mesh.triangles[faces]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        pts = tri[:, 0] + u[:, None] * e1 + v[:, None] * e2
        self._surface_cache["object"] = (mesh, pts)
        return pts

    def collides_with_points(
        self,
        poses: np.ndarray,
        points: np.ndarray,
        width=None,
        margin: float = 0.002,
        chunk: int = 32,
        parts: tuple[int, ...] | None = None,
    ) -> np.ndarray:
        """Whether any point lies inside a hand part (grown by ``margin``): ``(M,)`` bool.

        The parts are their convex hulls (hand.obj and finger.obj are near-convex) as
        half-spaces; points are moved into each grasp frame, culled by each part's
        bounding box, and only the survivors meet the plane tests. Vectorised over poses
        in chunks of ``chunk``.

        Shapes: poses (M, 4, 4) grasp-centre, points (P, 3), both in the cloud frame;
        width scalar or (M,). ``parts`` (indices into ``PARTS``; None: all three) limits
        the test to those parts.
        """
        poses, single = _as_poses(poses)
        m = len(poses)
        w = self._openings(width, m)
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(m, dtype=bool)
        if len(pts) == 0 or m == 0:
            return out[:1] if single else out
        pts32 = pts.astype(np.float32)
        f32 = np.float32
        for s in range(0, m, chunk):
            e = min(s + chunk, m)
            rot = poses[s:e, :3, :3]
            t = poses[s:e, :3, 3]
            # Local coordinates as three (P, c) float32 planes, one GEMM each, with the
            # translation folded into the thresholds: local x_k = p . R[:, k] - t . R[:, k].
            raw = [pts32 @ rot[:, :, k].T.astype(f32) for k in range(3)]
            shift = np.einsum("mik,mi->km", rot, t)  # (3, c): t . R[:, k]
            for group, (glo, ghi) in zip(self._groups, self._group_boxes, strict=True):
                group = tuple(g for g in group if parts is None or g in parts)
                if not group:
                    continue
                # The y/z slab of the group first (the fingers share theirs).
                slab = (
                    (raw[2] >= (glo[2] - margin + shift[2]).astype(f32))
                    & (raw[2] <= (ghi[2] + margin + shift[2]).astype(f32))
                    & (raw[1] >= (glo[1] - margin + shift[1]).astype(f32))
                    & (raw[1] <= (ghi[1] + margin + shift[1]).astype(f32))
                )
                for part in group:
                    hull = self._hulls[part]
                    x0 = shift[0] + self._open_sign[part] * w[s:e]
                    box = (
                        slab
                        & (raw[0] >= (hull.lo[0] - margin + x0).astype(f32))
                        & (raw[0] <= (hull.hi[0] + margin + x0).astype(f32))
                        & ~out[None, s:e]  # a pose that already collides needs no more tests
                    )
                    jp, ip = np.nonzero(box)  # point, pose (within the chunk)
                    if len(ip) == 0:
                        continue
                    # A pose deep in the cloud has thousands of points in the box and one
                    # inside the hull settles it: test a few per pose first, then the rest
                    # only for the poses still undecided.
                    order = np.argsort(ip, kind="stable")
                    jp, ip = jp[order], ip[order]
                    rank = np.arange(len(ip)) - np.searchsorted(ip, ip, side="left")
                    for stage in (rank < 16, rank >= 16):
                        idx = np.nonzero(stage & ~out[s + ip])[0]
                        if len(idx) == 0:
                            continue
                        ji, ii = jp[idx], ip[idx]
                        q = np.stack(
                            [raw[0][ji, ii] - x0[ii], raw[1][ji, ii] - shift[1][ii],
                             raw[2][ji, ii] - shift[2][ii]],
                            axis=1,
                        )
                        sel = np.arange(len(ii))
                        # Planes in blocks, largest facets first: most points leave early.
                        for a, b in hull.blocks:
                            sel = sel[np.all(q[sel] @ a.T + b <= margin, axis=1)]
                            if len(sel) == 0:
                                break
                        out[s + ii[sel]] = True
        return out[:1] if single else out

    def pregrasp_openings(
        self,
        poses: np.ndarray,
        points: np.ndarray,
        clearance: float = PREGRASP_CLEARANCE,
        step: float = PREGRASP_STEP,
        backoffs: tuple[float, ...] = PREGRASP_BACKOFFS,
    ) -> np.ndarray:
        """How far to open before approaching each grasp: ``(M,)`` widths (m).

        The smallest opening of the ladder ``step, 2·step, ...`` (below the largest
        opening, and at least ``2·clearance``) at which both fingers miss every point by
        ``clearance`` (each finger's hull grown by it, as :meth:`collides_with_points`
        grows it), at the grasp and backed off along ``-z`` by each of ``backoffs`` (the
        way in); else the largest opening. The backed-off poses keep a finger from being
        placed inside a solid whose near side the points show: between a body's walls
        lies no point, but the way in passes through the near one. A hand opened this far
        does not reach across a cup's mouth to the far rim.

        A finger slides along ``x`` with the opening, so each point meets the grown hull
        of the ``+x`` finger for an interval of half-openings ``s`` (the line ``q - s·x``
        through a convex set); the ``-x`` finger is the same hull turned half a turn about
        ``z``. One pass over the points gives every interval, and a rung is free when
        its half-opening lies in none of its grasp's intervals.

        Shapes: poses (M, 4, 4) grasp-centre, points (P, 3), both in the cloud frame.
        """
        poses, single = _as_poses(poses)
        m = len(poses)
        out = np.full(m, float(self.max_opening))
        rungs = np.arange(1, int(np.floor(self.max_opening / step - 1e-9)) + 1) * step
        rungs = rungs[rungs >= 2 * clearance - 1e-12]
        if m == 0 or len(rungs) == 0:
            return out[:1] if single else out
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        hull = self._hulls[1]
        lo, hi = hull.lo - clearance, hull.hi + clearance
        ax = hull.A[:, 0]
        pos, neg, flat = ax > 1e-12, ax < -1e-12, np.abs(ax) <= 1e-12
        back = np.concatenate([[0.0], np.asarray(backoffs, dtype=np.float64)])
        blocked = np.zeros((m, len(rungs)), dtype=bool)
        half = rungs / 2.0
        rot = poses[:, :3, :3]
        # Grasp-frame coordinates as (P, M) float32 planes, one GEMM per axis; each
        # backoff only shifts them (x_k = p . R[:, k] - t . R[:, k]).
        pts32 = pts.astype(np.float32)
        raw = [pts32 @ rot[:, :, k].T.astype(np.float32) for k in range(3)]
        f32 = np.float32
        for b in back:
            t = poses[:, :3, 3] - b * poses[:, :3, 2]
            shift = np.einsum("mik,mi->km", rot, t)  # (3, M)
            x, y, z = (raw[k] - shift[k].astype(f32) for k in range(3))
            zin = (z >= f32(lo[2])) & (z <= f32(hi[2]))
            for sign in (1.0, -1.0):  # the +x finger, then the -x one as its mirror
                xs, ys = (x, y) if sign > 0 else (-x, -y)
                near = (zin & (ys >= f32(lo[1])) & (ys <= f32(hi[1])) & (xs >= f32(lo[0]))
                        & (xs <= f32(hi[0] + half[-1])))
                pi, gi = np.nonzero(near)
                if len(gi) == 0:
                    continue
                qq = np.stack([xs[pi, gi], ys[pi, gi], z[pi, gi]], 1).astype(np.float64)
                d = qq @ hull.A.T + hull.b - clearance  # inside: d - s·a_x <= 0 per plane
                ok = np.all(d[:, flat] <= 0.0, axis=1) if flat.any() else np.ones(len(qq), bool)
                s_lo = (d[:, pos] / ax[pos]).max(axis=1) if pos.any() else np.full(len(qq), -np.inf)
                s_hi = (d[:, neg] / ax[neg]).min(axis=1) if neg.any() else np.full(len(qq), np.inf)
                hit = ok[:, None] & (s_lo[:, None] <= half[None]) & (half[None] <= s_hi[:, None])
                for r in range(len(rungs)):
                    blocked[gi[hit[:, r]], r] = True
        free = ~blocked
        first = np.argmax(free, axis=1)
        has = free.any(axis=1)
        out[has] = rungs[first[has]]
        return out[:1] if single else out

    # ------------------------------------------------------------------ fingers
    @property
    def finger_z_range(self) -> tuple[float, float]:
        """Where a finger's inner face runs along ``z`` (m, grasp frame): from the palm
        side of the finger to its tip. The pads are only its last ``2 · pad_half_length``;
        closing, any part of the face can meet the object first."""
        hull = self._hulls[1]
        return float(hull.lo[2]), float(hull.hi[2])

    def finger_recess(self, z: np.ndarray) -> np.ndarray:
        """How far the ``+x`` finger's inner face at height ``z`` (grasp frame, at ``y =
        0``) lies behind the face's innermost point (m, >= 0), ``z``'s shape; outside
        :attr:`finger_z_range` it is the value at the nearer end. The ``-x`` finger is
        its mirror, so one profile serves both. A finger that is one flat face has 0
        everywhere; the Panda's collision finger recedes 2.7 mm toward the palm, and more
        where its tip is bevelled."""
        if getattr(self, "_recess", None) is None:
            hull = self._hulls[1]
            zs = np.linspace(hull.lo[2], hull.hi[2], 65)
            # the inner face is where x is smallest inside A p + b <= 0 at y = 0: the
            # largest lower bound -(a_z z + b) / a_x over the planes with a_x < 0
            back = hull.A[:, 0] < -1e-9
            lower = -(hull.A[back, 2][None, :] * zs[:, None] + hull.b[back][None, :])
            x_in = (lower / hull.A[back, 0][None, :]).max(axis=1)
            self._recess = (zs, x_in - x_in.min())
        zs, f = self._recess
        return np.interp(np.asarray(z, dtype=np.float64), zs, f)

    # ------------------------------------------------------------------- queries
    def points_between_fingers(
        self, pose: np.ndarray, points: np.ndarray, width=None
    ) -> np.ndarray:
        """Mask of the points in the closing region: the box between the pads,
        ``|x| <= width/2``, ``|y| <= pad_half_depth``, ``|z| <= pad_half_length``.

        Shapes: pose (4, 4) -> (P,) bool; poses (M, 4, 4) -> (M, P) bool; points (P, 3).
        """
        poses, single = _as_poses(pose)
        mask = self.points_between_fingers_at(poses, points, [width])[0]
        return mask[0] if single else mask

    def points_between_fingers_at(self, poses: np.ndarray, points: np.ndarray,
                                  widths: list) -> list[np.ndarray]:
        """:meth:`points_between_fingers` of ``poses (M, 4, 4)`` once per entry of
        ``widths`` (each a scalar, ``(M,)`` or None for the full opening), ``(M, P)``
        each: the grasp-frame coordinates are computed once for all of them."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        # float32 (sub-micrometre at these sizes): the (P, M) planes are the cost of
        # ranking a thousand candidates, and half the bytes is twice the speed.
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        rot, t = poses[:, :3, :3].astype(np.float32), poses[:, :3, 3].astype(np.float32)
        # local_k = (p - t) . R[:, k] = p . R[:, k] - t . R[:, k]: one (P, 3) x (3, M) GEMM
        # per axis instead of M small (P, 3) x (3, 3) products; (P, M) planes.
        shift = np.einsum("mik,mi->km", rot, t)  # (3, M)
        box = np.abs(pts @ rot[:, :, 2].T - shift[2]) <= self.pad_half_length
        box &= np.abs(pts @ rot[:, :, 1].T - shift[1]) <= self.pad_half_depth
        across = np.abs(pts @ rot[:, :, 0].T - shift[0])
        out = []
        for width in widths:
            w = self._openings(width, len(poses))
            out.append((box & (across <= (w / 2.0).astype(np.float32)[None, :])).T)
        return out

    def outline(self, pose: np.ndarray, width=None) -> np.ndarray:
        """A schematic of the hand as line segments for drawing (ACRONYM's marker shape):
        base to palm, the palm bar, and the two fingers to their tips.

        Shapes: pose (4, 4) -> (4, 2, 3); poses (M, 4, 4) -> (M, 4, 2, 3), pose frame.
        """
        poses, single = _as_poses(pose)
        w = self._openings(width, len(poses))
        palm = self.palm_z
        tip = self.finger_tip_z
        segs = np.zeros((len(poses), 4, 2, 3))
        half = w / 2.0
        segs[:, 0, 0] = [0.0, 0.0, -self.depth]
        segs[:, 0, 1] = [0.0, 0.0, palm]
        segs[:, 1, 0, 0], segs[:, 1, 1, 0] = -half, half
        segs[:, 1, :, 2] = palm
        for k, sgn in ((2, 1.0), (3, -1.0)):
            segs[:, k, :, 0] = sgn * half[:, None]
            segs[:, k, 0, 2], segs[:, k, 1, 2] = palm, tip
        world = segs @ np.swapaxes(poses[:, None, :3, :3], -1, -2) + poses[:, None, None, :3, 3]
        return world[0] if single else world


class PandaHand(Gripper):
    """The Panda hand's collision geometry (the URDF's collision meshes), expressed in the
    grasp-centre frame."""

    name = "panda"

    def __init__(self, mesh_dir: str | Path | None = None, description=None) -> None:
        mesh_dir = Path(mesh_dir) if mesh_dir is not None else panda_mesh_dir()
        self.description = description
        hand = trimesh.load(mesh_dir / "hand.obj", file_type="obj", force="mesh")
        finger = trimesh.load(mesh_dir / "finger.obj", file_type="obj", force="mesh")
        # Hand link frame -> grasp frame.
        t_gh = np.eye(4)
        t_gh[:3, :3] = R_GRASP_HAND
        t_gh[2, 3] = -HAND_DEPTH
        palm = hand.copy()
        palm.apply_transform(t_gh)
        # Fingers at zero opening; the opening adds +-width/2 along grasp x.
        t_left = t_gh.copy()
        t_left[:3, 3] += R_GRASP_HAND @ np.array([0.0, 0.0, FINGER_JOINT_Z])
        rz_pi = np.diag([-1.0, -1.0, 1.0, 1.0])
        left0 = finger.copy()
        left0.apply_transform(t_left)
        right0 = finger.copy()
        right0.apply_transform(t_left @ rz_pi)
        self._set_parts(palm, left0, right0)


def _box(extents, centre) -> trimesh.Trimesh:
    t = np.eye(4)
    t[:3, 3] = centre
    return trimesh.creation.box(extents=np.asarray(extents, dtype=np.float64), transform=t)


def _described(gripper: Gripper, desc) -> None:
    """The dimensions every described gripper takes from its description."""
    gripper.description = desc
    gripper.name = desc.name
    gripper.max_opening = float(desc.max_opening)
    gripper.depth = float(desc.base_to_centre)
    gripper.palm_z = float(desc.palm[2] - desc.base_to_centre)
    gripper.pad_half_depth = float(desc.finger_width) / 2.0
    # The closing region: the finger's extent about the grasp centre, symmetric (the
    # tips bound it on one side, the palm on the other).
    gripper.pad_half_length = float(min(desc.tip_past_centre, -gripper.palm_z,
                                        desc.finger_length / 2.0))


class BoxGripper(Gripper):
    """A gripper built from a :class:`contract.gripper.GripperDescription` without mesh:
    the palm box from the base (``z = -base_to_centre``) along the approach, and two
    finger boxes standing on it whose inner faces sit at ``±width/2``."""

    def __init__(self, description) -> None:
        d = description
        _described(self, d)
        px, py, pz = (float(v) for v in d.palm)
        base = -float(d.base_to_centre)
        tx, wy, fl = float(d.finger_thickness), float(d.finger_width), float(d.finger_length)
        fz = base + pz + fl / 2.0
        self._set_parts(_box((px, py, pz), (0.0, 0.0, base + pz / 2.0)),
                        _box((tx, wy, fl), (tx / 2.0, 0.0, fz)),
                        _box((tx, wy, fl), (-tx / 2.0, 0.0, fz)))


class MeshGripper(Gripper):
    """A gripper whose description names a mesh folder: ``palm.obj`` and ``finger.obj``
    (the ``+x`` finger at zero opening) in the base frame with the grasp axes; the
    ``-x`` finger is the finger turned by π about ``z``. Each part counts as its convex
    hull in the point tests (:meth:`Gripper.collides_with_points`)."""

    def __init__(self, description) -> None:
        _described(self, description)
        folder = Path(description.mesh)
        shift = np.eye(4)
        shift[2, 3] = -float(description.base_to_centre)
        palm = trimesh.load(folder / "palm.obj", file_type="obj", force="mesh")
        finger = trimesh.load(folder / "finger.obj", file_type="obj", force="mesh")
        palm.apply_transform(shift)
        left0 = finger.copy()
        left0.apply_transform(shift)
        right0 = finger.copy()
        right0.apply_transform(shift @ np.diag([-1.0, -1.0, 1.0, 1.0]))
        self._set_parts(palm, left0, right0)


def build_gripper(description) -> Gripper:
    """The gripper of a :class:`contract.gripper.GripperDescription`: the Panda hand for
    ``mesh = "franka_panda"`` (its exact URDF geometry), a :class:`MeshGripper` for a
    mesh folder, else a :class:`BoxGripper`."""
    from contract.gripper import PANDA_MESH

    if description.mesh == PANDA_MESH:
        hand = PandaHand(description=description)
        hand.name = description.name
        return hand
    if description.mesh is not None:
        return MeshGripper(description)
    return BoxGripper(description)
