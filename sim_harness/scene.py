"""The PyBullet scene of one trial: floor, table, robot, one object (and, in a clutter
trial, its neighbours), one depth camera.

World frame: metres, ``z`` up, the floor plane at ``z = 0``. The table is a static box
whose top is at ``TABLE_TOP`` (0.4 m), spanning ``x`` in [0.15, 0.95] and ``y`` in
[-0.5, 0.5]. The Panda's base stands at ``ROBOT_BASE`` = (0, 0, TABLE_TOP), level with
the table top, just off its edge (a pedestal, not modelled: the base is fixed). Objects
are placed on the table in front of the robot, ``x`` in ~[0.45, 0.62].

The object is a dynamic body (never welded): its collision shape is the cached convex
decomposition (one compound of convex pieces), its visual shape the true mesh (so the
camera sees cavities and handles as they are), mass and friction from ``object.json``,
inertia from the mesh. PyBullet's base pose is the *inertial* frame (docs/design.md §10); the
object-frame pose is recovered by undoing the centre-of-mass offset.

pybullet is imported where a scene is made (STYLE §6).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from model.geometry import matrix_to_quat, quat_to_matrix

from .camera import (
    CameraConfig,
    add_depth_noise,
    backproject,
    column_major,
    projection_matrix,
    view_matrix,
)
from .objects import HarnessObject

TABLE_TOP = 0.4
TABLE_X = (0.15, 0.95)
TABLE_Y = (-0.5, 0.5)
ROBOT_BASE = (0.0, 0.0, TABLE_TOP)


@dataclass(frozen=True)
class SceneConfig:
    """Physics and placement. Times are simulated seconds at ``rate`` Hz."""

    rate: float = 240.0
    solver_iterations: int = 50
    table_friction: float = 0.6
    object_x: tuple[float, float] = (0.45, 0.62)
    object_y: tuple[float, float] = (-0.15, 0.15)
    drop_height: float = 0.002
    settle_time: float = 0.3
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError(f"SceneConfig.rate must be > 0, got {self.rate}")
        if self.solver_iterations < 1:
            raise ValueError(
                f"SceneConfig.solver_iterations must be >= 1, got {self.solver_iterations}"
            )
        for name in ("object_x", "object_y"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"SceneConfig.{name} must be (low, high), got {(lo, hi)}")
        if not (
            TABLE_X[0] < self.object_x[0]
            and self.object_x[1] < TABLE_X[1]
            and TABLE_Y[0] < self.object_y[0]
            and self.object_y[1] < TABLE_Y[1]
        ):
            raise ValueError(
                f"SceneConfig object_x/object_y must lie on the table "
                f"(x in {TABLE_X}, y in {TABLE_Y})"
            )
        if self.settle_time < 0 or self.drop_height < 0:
            raise ValueError("SceneConfig.settle_time and drop_height must be >= 0")


@dataclass
class Capture:
    """One depth image turned into the object's cloud.

    points : (P, 3) float32, world frame, with depth noise
    pixels : (P, 2) int64 (u, v)
    camera_T : (4, 4) camera-to-world, OpenCV axes
    """

    points: np.ndarray
    pixels: np.ndarray
    camera_T: np.ndarray
    seconds: float


def pose7_from_matrix(t: np.ndarray) -> list[float]:
    """``(4, 4)`` -> ``[x, y, z, qw, qx, qy, qz]`` as plain floats."""
    t = np.asarray(t, dtype=np.float64)
    return [float(v) for v in np.concatenate([t[:3, 3], matrix_to_quat(t[:3, :3])])]


def _xyzw(r: np.ndarray) -> list[float]:
    q = matrix_to_quat(r)
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


def _matrix(pos, orn_xyzw) -> np.ndarray:
    t = np.eye(4)
    x, y, z, w = orn_xyzw
    t[:3, :3] = quat_to_matrix(np.array([w, x, y, z], dtype=np.float64))
    t[:3, 3] = pos
    return t


@dataclass
class SceneCapture:
    """One whole-scene depth image (a clutter trial) as a cloud.

    points : (P, 3) float32, world frame, with depth noise (every body the camera saw
        within ``max_depth``: table, floor, objects)
    body : (P,) int64, the body each point belongs to (the segmentation mask's value)
    pixels : (P, 2) int64 (u, v)
    camera_T : (4, 4) camera-to-world, OpenCV axes
    """

    points: np.ndarray
    body: np.ndarray
    pixels: np.ndarray
    camera_T: np.ndarray
    seconds: float


class Scene:
    """One PyBullet DIRECT client and the bodies of the current trial.

    ``reset()`` empties the world (a fresh simulation per trial keeps every trial a pure
    function of its seed, whatever ran before it in the same worker), then the robot and
    the object are added by ``panda.py`` and ``place_object``.
    """

    def __init__(self, cfg: SceneConfig | None = None):
        import pybullet as p
        import pybullet_data

        self.p = p
        self.cfg = cfg or SceneConfig()
        self.cid = p.connect(p.DIRECT)
        self.data_path = pybullet_data.getDataPath()
        self.kw = {"physicsClientId": self.cid}
        self.plane = self.table = self.body = -1
        self.object: HarnessObject | None = None
        #: A clutter trial's other objects: (object, body id), dynamic like the target.
        self.neighbours: list[tuple[HarnessObject, int]] = []
        self._visual_cache: dict[str, tuple[list, list]] = {}
        #: body -> (start position (3,), largest distance from it so far), while tracked
        self._tracked: dict[int, tuple[np.ndarray, float]] = {}

    def close(self) -> None:
        if self.p.isConnected(self.cid):
            self.p.disconnect(self.cid)

    # ------------------------------------------------------------------ world
    def reset(self) -> None:
        p, kw, cfg = self.p, self.kw, self.cfg
        p.resetSimulation(**kw)
        p.setAdditionalSearchPath(self.data_path, **kw)
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / cfg.rate,
            numSubSteps=0,
            numSolverIterations=cfg.solver_iterations,
            deterministicOverlappingPairs=1,
            **kw,
        )
        p.setGravity(0, 0, -9.81, **kw)
        self.plane = p.loadURDF("plane.urdf", **kw)
        half = [(TABLE_X[1] - TABLE_X[0]) / 2, (TABLE_Y[1] - TABLE_Y[0]) / 2, TABLE_TOP / 2]
        centre = [(TABLE_X[1] + TABLE_X[0]) / 2, (TABLE_Y[1] + TABLE_Y[0]) / 2, TABLE_TOP / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, **kw)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.6, 0.5, 0.4, 1], **kw)
        self.table = p.createMultiBody(0, col, vis, basePosition=centre, **kw)
        p.changeDynamics(self.table, -1, lateralFriction=cfg.table_friction, **kw)
        self.body = -1
        self.object = None
        self.neighbours = []
        self._tracked = {}

    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            self.p.stepSimulation(**self.kw)
            if self._tracked:
                self._track()

    def track_neighbours(self) -> None:
        """From now on, record how far each neighbour's centre of mass gets from where it
        is now (the largest distance over every later step; :meth:`neighbour_moves`)."""
        self._tracked = {
            b: (np.asarray(self.p.getBasePositionAndOrientation(b, **self.kw)[0]), 0.0)
            for _, b in self.neighbours
        }

    def _track(self) -> None:
        for b, (p0, far) in self._tracked.items():
            d = float(np.linalg.norm(
                np.asarray(self.p.getBasePositionAndOrientation(b, **self.kw)[0]) - p0))
            if d > far:
                self._tracked[b] = (p0, d)

    def neighbour_moves(self) -> list[float]:
        """Per neighbour (in :attr:`neighbours` order), the largest distance (m) its
        centre of mass got from where it was at :meth:`track_neighbours`."""
        return [self._tracked[b][1] if b in self._tracked else 0.0 for _, b in self.neighbours]

    def obstacles(self) -> list[tuple[str, int]]:
        """What the robot must not collide with, by name: the table, the object and, in a
        clutter trial, each neighbour (``neighbour <name>``)."""
        out = [("table", self.table), ("object", self.body)]
        out += [(f"neighbour {h.name}", b) for h, b in self.neighbours]
        return out

    def steps(self, seconds: float) -> int:
        return int(round(seconds * self.cfg.rate))

    # ------------------------------------------------------------------ object
    def place_object(self, hobj: HarnessObject, pose: np.ndarray) -> int:
        """Add the object with its object frame at world ``pose (4, 4)`` (only the object
        frame: the mesh rests on its ``z = 0``). Returns the body id."""
        self.body = self._add_body(hobj, pose)
        self.object = hobj
        return self.body

    def place_neighbour(self, hobj: HarnessObject, pose: np.ndarray) -> int:
        """Add another object (a clutter trial's neighbour), dynamic like the target, with
        its object frame at world ``pose (4, 4)``. Returns the body id."""
        body = self._add_body(hobj, pose)
        self.neighbours.append((hobj, body))
        return body

    def _add_body(self, hobj: HarnessObject, pose: np.ndarray) -> int:
        p, kw = self.p, self.kw
        col = p.createCollisionShape(p.GEOM_MESH, fileName=str(hobj.pieces), **kw)
        if col < 0:
            raise RuntimeError(f"PyBullet could not load the convex pieces {hobj.pieces}")
        verts, idx = self._visual(hobj)
        vis = p.createVisualShape(
            p.GEOM_MESH, vertices=verts, indices=idx, rgbaColor=[0.8, 0.8, 0.9, 1], **kw
        )
        pose = np.asarray(pose, dtype=np.float64)
        com_world = pose[:3, :3] @ hobj.com + pose[:3, 3]
        body = p.createMultiBody(
            baseMass=hobj.obj.mass,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=com_world.tolist(),
            baseOrientation=_xyzw(pose[:3, :3]),
            baseInertialFramePosition=hobj.com.tolist(),
            **kw,
        )
        p.changeDynamics(
            body,
            -1,
            lateralFriction=hobj.obj.friction,
            spinningFriction=0.001,
            rollingFriction=0.0,
            localInertiaDiagonal=hobj.inertia.tolist(),
            **kw,
        )
        # The base pose is the inertial frame's (docs/design.md §10): set it explicitly.
        p.resetBasePositionAndOrientation(body, com_world.tolist(), _xyzw(pose[:3, :3]), **kw)
        return body

    def _visual(self, hobj: HarnessObject) -> tuple[list, list]:
        key = str(hobj.folder)
        if key not in self._visual_cache:
            if len(self._visual_cache) >= 8:  # a clutter scene holds up to a few objects
                self._visual_cache.pop(next(iter(self._visual_cache)))
            m = hobj.obj.mesh
            self._visual_cache[key] = (
                np.asarray(m.vertices).tolist(), np.asarray(m.faces).reshape(-1).tolist()
            )
        return self._visual_cache[key]

    def object_pose(self) -> np.ndarray:
        """World pose ``(4, 4)`` of the object frame now."""
        pos, orn = self.p.getBasePositionAndOrientation(self.body, **self.kw)
        t = _matrix(pos, orn)
        t[:3, 3] = np.asarray(pos) - t[:3, :3] @ self.object.com
        return t

    def object_com_height(self) -> float:
        return float(self.p.getBasePositionAndOrientation(self.body, **self.kw)[0][2])

    def to_object_frame(
        self, points_world: np.ndarray, pose: np.ndarray | None = None
    ) -> np.ndarray:
        """World points ``(P, 3)`` into the object frame (of ``pose``, default: now)."""
        t = self.object_pose() if pose is None else np.asarray(pose, dtype=np.float64)
        return (np.asarray(points_world, dtype=np.float64).reshape(-1, 3) - t[:3, 3]) @ t[:3, :3]

    def settle(self, seconds: float | None = None, max_speed: float = 1e-3) -> float:
        """Step until the object (and every neighbour) rests (or ``seconds``). Returns the
        simulated time."""
        seconds = self.cfg.settle_time if seconds is None else seconds
        n = self.steps(seconds)
        bodies = [self.body] + [b for _, b in self.neighbours]
        done = 0
        while done < n:
            self.step(12)
            done += 12
            resting = True
            for b in bodies:
                lin, ang = self.p.getBaseVelocity(b, **self.kw)
                resting &= bool(np.linalg.norm(lin) < max_speed
                                and np.linalg.norm(ang) < 10 * max_speed)
            if resting and done >= 24:
                break
        return done / self.cfg.rate

    # ------------------------------------------------------------------ camera
    def render(self, camera_T: np.ndarray, roi=None):
        """Depth buffer ``(H, W)`` and segmentation ``(H, W)`` from ``camera_T``, with the
        view and projection matrices (row-major) it was rendered with.

        ``roi = (u0, v0, u1, v1)`` (inclusive pixel bounds) renders only that window of the
        full image: the same focal length and pixel grid, the principal point shifted, so
        every pixel inside it is the pixel the full image would have had there. The
        matrices returned are the window's, so :func:`backproject` needs no offset."""
        cam = self.cfg.camera
        intr = cam.intrinsics
        if roi is not None:
            u0, v0, u1, v1 = (int(x) for x in roi)
            intr = replace(intr, cx=intr.cx - u0, cy=intr.cy - v0,
                           width=u1 - u0 + 1, height=v1 - v0 + 1)
        view = view_matrix(camera_T)
        proj = projection_matrix(intr, cam.near, cam.far)
        _, _, _, depth, seg = self.p.getCameraImage(
            intr.width,
            intr.height,
            column_major(view),
            column_major(proj),
            renderer=self.p.ER_TINY_RENDERER,
            **self.kw,
        )
        depth = np.asarray(depth, dtype=np.float64).reshape(intr.height, intr.width)
        seg = np.asarray(seg, dtype=np.int64).reshape(intr.height, intr.width)
        return depth, seg, view, proj

    def object_roi(self, camera_T: np.ndarray, body: int, pad: int = 8):
        """The pixel window ``(u0, v0, u1, v1)`` of the full image that holds ``body``'s
        bounding box (plus ``pad`` pixels), or ``None`` when the box reaches behind the
        camera's near plane (then the whole image is rendered)."""
        cam = self.cfg.camera
        intr = cam.intrinsics
        lo, hi = (np.asarray(v, dtype=np.float64) for v in self.p.getAABB(body, **self.kw))
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        inv = np.linalg.inv(np.asarray(camera_T, dtype=np.float64))
        c = corners @ inv[:3, :3].T + inv[:3, 3]
        if (c[:, 2] <= cam.near).any():
            return None
        u, v = intr.project(c).T
        u0 = max(int(np.floor(u.min())) - pad, 0)
        v0 = max(int(np.floor(v.min())) - pad, 0)
        u1 = min(int(np.ceil(u.max())) + pad, intr.width - 1)
        v1 = min(int(np.ceil(v.max())) + pad, intr.height - 1)
        if u0 > u1 or v0 > v1:  # entirely outside the image: nothing to see
            return (0, 0, 7, 7)
        return (u0, v0, u1, v1)

    def capture(
        self,
        camera_T: np.ndarray,
        rng: np.random.Generator,
        body: int | None = None,
        crop: bool = True,
    ) -> Capture:
        """Render, keep the pixels of ``body`` (default: the object) in the segmentation
        mask, back-project them to the world frame and add depth noise. ``crop`` renders
        only the window around the body (:meth:`object_roi`)."""
        import time

        t0 = time.perf_counter()
        body = self.body if body is None else body
        # Only the object's window is rendered (the renderer's cost grows with pixels,
        # and the object covers a small part of the image); the pixels are the same.
        roi = self.object_roi(camera_T, body) if crop else None
        depth, seg, view, proj = self.render(camera_T, roi)
        pts, pix = backproject(depth, seg == body, view, proj)
        if roi is not None:
            pix = pix + np.array([roi[0], roi[1]], dtype=np.int64)
        pts = add_depth_noise(pts, camera_T, self.cfg.camera.depth_noise, rng)
        return Capture(
            points=pts.astype(np.float32),
            pixels=pix,
            camera_T=np.asarray(camera_T, dtype=np.float64),
            seconds=time.perf_counter() - t0,
        )

    def capture_scene(
        self,
        camera_T: np.ndarray,
        rng: np.random.Generator,
        stride: int = 2,
        max_depth: float = 1.5,
    ) -> SceneCapture:
        """Render the whole image and back-project every ``stride``-th pixel (in u and v)
        that sees a body within ``max_depth`` along the optical axis, as a depth camera
        driver publishes a scene; depth noise as in :meth:`capture`. Each point keeps the
        body the segmentation mask gives it (the target's mask for the request)."""
        import time

        t0 = time.perf_counter()
        depth, seg, view, proj = self.render(camera_T)
        grid = np.zeros(seg.shape, dtype=bool)
        grid[::stride, ::stride] = True
        pts, pix = backproject(depth, grid & (seg >= 0), view, proj)
        pts = add_depth_noise(pts, camera_T, self.cfg.camera.depth_noise, rng)
        cam = np.asarray(camera_T, dtype=np.float64)
        near = (pts - cam[:3, 3]) @ cam[:3, 2] <= max_depth
        pts, pix = pts[near], pix[near]
        return SceneCapture(
            points=pts.astype(np.float32),
            body=seg[pix[:, 1], pix[:, 0]].astype(np.int64),
            pixels=pix,
            camera_T=cam,
            seconds=time.perf_counter() - t0,
        )

    def clear_view(self, eye, target, robot: int, min_distance: float = 0.1) -> bool:
        """Whether a camera at ``eye`` sees ``target`` past the robot: the eye is at least
        ``min_distance`` from every robot link and no ray from it to the target and to
        four points around the target first hits the robot."""
        eye = np.asarray(eye, dtype=np.float64)
        target = np.asarray(target, dtype=np.float64)
        p, kw = self.p, self.kw
        probe = p.createCollisionShape(p.GEOM_SPHERE, radius=min_distance, **kw)
        ball = p.createMultiBody(0, probe, -1, basePosition=eye.tolist(), **kw)
        p.setCollisionFilterGroupMask(ball, -1, 0, 0, **kw)  # never collides in the physics
        near = len(p.getClosestPoints(ball, robot, 0.0, **kw)) > 0
        p.removeBody(ball, **kw)
        if near:
            return False
        offsets = np.array([[0, 0, 0], [0.02, 0, 0], [-0.02, 0, 0], [0, 0.02, 0], [0, -0.02, 0]])
        ends = (target + offsets).tolist()
        hits = p.rayTestBatch([eye.tolist()] * len(ends), ends, **kw)
        return all(h[0] != robot for h in hits)

    # --------------------------------------------------------------- contacts
    def closest(
        self, body_a: int, body_b: int, distance: float = 0.0, link_a: int | None = None
    ) -> list:
        kw = dict(self.kw)
        if link_a is not None:
            kw["linkIndexA"] = link_a
        return self.p.getClosestPoints(body_a, body_b, distance, **kw)
