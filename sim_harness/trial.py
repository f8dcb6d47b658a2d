"""One trial of the protocol (docs/design.md §7), as one JSON-serialisable row.

1. A fresh simulation: table, robot (parked out of view), the object at a seeded random
   position and yaw on the table, left to settle.
2. A seeded random camera viewpoint; render depth + segmentation (TinyRenderer),
   back-project the object's pixels to a world-frame cloud, add depth noise.
3. Ask the planner (the service, through ``client.GraspClient``) for ranked grasps.
4. Take the returned grasps in order and execute the first the robot can reach (IK within
   joint limits and 5 mm / 3°, collision-free pre-grasp and approach): pre-grasp 0.1 m
   back along the approach, approach, close by force, lift 0.1 m, hold 5 s.
5. Record what the metrics need (``metrics.py``): contacts at closing with their regions,
   the grasp centre in the object frame, object height over time, IK residuals, the
   kinematic validity of the top returned grasp, timings.

Everything random comes from ``numpy.random.default_rng(seed)`` in a fixed order, and the
physics starts from ``resetSimulation`` every time, so a trial is a pure function of its
spec (and the planner's answer, which the service makes deterministic).

A clutter trial (``TrialConfig.clutter``, a spec with ``neighbours``; ``clutter.py``)
places the neighbours from a stream of its own, so the target's pose and the camera are
the single-object trial's; it renders the whole scene, sends it in the camera's optical
frame with the target's mask (and ``up``, in most trials), maps the poses back to the
world and records how far each neighbour moved.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from model.data.success import SuccessRule, judge_grasp, turn_in_hand
from model.data.regions import REGIONS
from model.data.views import object_target
from model.geometry import pose_to_matrix
from model.gripper import R_GRASP_HAND

from .metrics import (
    TaskTable,
    gripper_meets_regions,
    inside_hull,
    pose_sq_error,
    target_distance,
    task_aligned,
)
from .clutter import (
    CLOUD_FRAMES,
    PREGRASP_MODES,
    CLUTTER_TAG,
    ApproachCone,
    ClutterConfig,
    angle_deg,
    direction_to_camera,
    footprint_radius,
    place_neighbours,
    points_to_camera,
    poses_to_world,
    sends_up,
    stream,
)
from .objects import HarnessObject
from .panda import ControlConfig, Reach, make_robot
from .scene import ROBOT_BASE, TABLE_TOP, Capture, Scene, SceneConfig, pose7_from_matrix
from .camera import random_viewpoint


@dataclass(frozen=True)
class TrialSpec:
    """Which trial: the object, the task, the trial index, its seed, the method (the
    ``model`` / ``mode`` / ``refine`` it sends) and the robot (``TrialConfig.robot``)."""

    object_folder: str
    object: str
    task: str
    index: int
    seed: int
    method: str = "igsf"
    model: Optional[str] = None
    mode: Optional[str] = None
    refine: bool = True
    robot: str = "arm"
    #: The name the trials report under instead of the method's (``--run-name``), for
    #: runs of one method against services with different settings.
    label: Optional[str] = None
    #: The gripper the service plans for and the floating hand is built from
    #: (``TrialConfig.gripper``).
    gripper: str = "panda"
    #: A clutter trial's other objects (folders); empty for the protocol's single object.
    neighbours: tuple[str, ...] = ()

    @property
    def robot_tag(self) -> str:
        """The robot, with the gripper when it is not the Panda: ``floating:robotiq_2f85``."""
        return self.robot if self.gripper == "panda" else f"{self.robot}:{self.gripper}"

    @property
    def run(self) -> str:
        return run_name(self.label or self.method, self.robot_tag, bool(self.neighbours))

    @property
    def key(self) -> str:
        return trial_key(self.label or self.method, self.object, self.task, self.index,
                         self.robot_tag, bool(self.neighbours))


def run_name(method: str, robot: str = "arm", clutter: bool = False) -> str:
    """How results are grouped: the method, tagged with the robot unless it is the arm
    (the protocol's), and with ``+clutter`` for clutter trials: ``igsf``,
    ``igsf@floating``, ``igsf+clutter``."""
    name = method if robot == "arm" else f"{method}@{robot}"
    return name + CLUTTER_TAG if clutter else name


def check_run_name(name: Optional[str]) -> Optional[str]:
    """A ``--run-name`` as given, or ValueError: non-empty, without the ``|`` of the trial
    keys, the ``/`` of paths or the ``@`` of the robot tag."""
    if name is not None and (not name.strip() or any(c in name for c in "|/@")):
        raise ValueError(f"run name {name!r} must be non-empty without '|', '/' or '@'")
    return name


def trial_key(method: str, obj: str, task: str, index: int, robot: str = "arm",
              clutter: bool = False) -> str:
    return f"{run_name(method, robot, clutter)}|{obj}|{task}|{index}"


@dataclass(frozen=True)
class TrialConfig:
    robot: str = "arm"
    num_grasps: int = 10
    scene: SceneConfig = field(default_factory=SceneConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    #: Points of the cloud saved per trial under ``clouds/`` (0 = none).
    cloud_points: int = 2048
    ontology: Optional[str] = None
    #: The gripper (a built-in description's name, or one of ``gripper_file``): the
    #: service plans for it and the floating hand is built from it; the arm carries the
    #: Panda hand only.
    gripper: str = "panda"
    gripper_file: Optional[str] = None
    #: Clutter trials (``clutter.py``); None: the protocol's single object.
    clutter: Optional[ClutterConfig] = None
    #: Ask for grasps approaching from the robot's side; None: no ``approach`` sent.
    approach: Optional[ApproachCone] = None
    #: Send ``reach = {robot, base}`` (the arm's base pose in the cloud's frame) for this
    #: robot (``contract.schemas.REACH_ROBOTS``); None: no ``reach`` sent. Arm trials only.
    reach: Optional[str] = None
    #: How a single-object trial sends its cloud (:data:`CLOUD_FRAMES`): ``"world"``, the
    #: object's points in the z-up world frame (the protocol's); ``"camera"``, the same
    #: points in the camera's optical frame with ``up``; ``"scene"``, the whole render
    #: (table included) in the camera's optical frame with ``up`` and the object as
    #: ``target``. Clutter trials always send the scene.
    cloud_frame: str = "world"
    #: How far the hand opens before approaching (:data:`PREGRASP_MODES`): ``"service"``,
    #: each grasp's ``opening`` where the answer gives one (else fully); ``"full"``, always
    #: fully (as every run did before the answer had an opening).
    pregrasp: str = "service"

    def __post_init__(self) -> None:
        if self.robot not in ("arm", "floating"):
            raise ValueError(f"TrialConfig.robot must be 'arm' or 'floating', got {self.robot!r}")
        desc = self.gripper_description()
        if self.robot == "arm" and desc.mesh != "franka_panda":
            raise ValueError(f"gripper {self.gripper!r}: the arm carries the Panda hand; "
                             "run another gripper with the floating hand (--mode floating)")
        if not 1 <= self.num_grasps <= 100:
            raise ValueError(f"TrialConfig.num_grasps must lie in 1..100, got {self.num_grasps}")
        if self.cloud_points < 0:
            raise ValueError(f"TrialConfig.cloud_points must be >= 0, got {self.cloud_points}")
        if self.reach is not None:
            from contract.schemas import REACH_ROBOTS

            if self.reach not in REACH_ROBOTS:
                raise ValueError(f"TrialConfig.reach must be one of {', '.join(REACH_ROBOTS)}, "
                                 f"got {self.reach!r}")
            if self.robot != "arm":
                raise ValueError("TrialConfig.reach is for arm trials (the floating hand "
                                 "reaches everything)")
        if self.pregrasp not in PREGRASP_MODES:
            raise ValueError(f"TrialConfig.pregrasp must be one of {', '.join(PREGRASP_MODES)}, "
                             f"got {self.pregrasp!r}")
        if self.cloud_frame not in CLOUD_FRAMES:
            raise ValueError(f"TrialConfig.cloud_frame must be one of {', '.join(CLOUD_FRAMES)}, "
                             f"got {self.cloud_frame!r}")
        if self.clutter is not None and self.cloud_frame == "camera":
            raise ValueError("clutter trials send the whole scene: cloud_frame 'camera' is for "
                             "single-object trials")

    def gripper_description(self):
        """The ``contract.gripper.GripperDescription`` of :attr:`gripper`; ValueError
        naming the known ones for an unknown name."""
        from contract.gripper import builtin_grippers, load_gripper_file

        known = builtin_grippers()
        if self.gripper_file is not None:
            known.update(load_gripper_file(self.gripper_file))
        if self.gripper not in known:
            raise ValueError(f"unknown gripper {self.gripper!r}; known grippers: "
                             f"{', '.join(known)}")
        return known[self.gripper]


@dataclass
class PlanReply:
    """What a planner answered. ``poses (K, 7)`` world (= cloud) frame, best first;
    ``error`` is the service's readable refusal (e.g. too few points), if any."""

    poses: np.ndarray
    grasps: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    error: Optional[str] = None
    #: The service's full answer (``contract.schemas.GraspResponse``), for recordings;
    #: never in the row.
    response: Optional[object] = None


#: A planner: (cloud (P, 3) float32 world frame, spec, num_grasps) -> PlanReply, poses in
#: the cloud's frame. Clutter trials, approach cones and reach also pass the request's
#: ``up``, ``target`` (a bool mask), ``approach`` (``(direction, max_angle_deg)``) and
#: ``reach`` (``(robot, base (4, 4))``) as keywords (those given only); the cloud is then in
#: the camera's optical frame unless it is a plain world-frame trial.
Planner = Callable[..., PlanReply]


class ServicePlanner:
    """The service over HTTP (``client.GraspClient``). A 4xx answer (a cloud the service
    refuses) becomes ``PlanReply.error``; connection failures and 5xx raise."""

    def __init__(self, url: str, *, api_key: Optional[str] = None, timeout: float = 60.0,
                 affordance: bool = False):
        from client import GraspClient

        self.url = url
        #: Ask for the per-point maps too (for recordings; the grasps are the same).
        self.affordance = affordance
        self.client = GraspClient(url, api_key=api_key, timeout=timeout, retries=6)

    def __call__(self, points: np.ndarray, spec: TrialSpec, num_grasps: int,
                 **scene) -> PlanReply:
        from client import GraspServiceError

        try:
            res = self.client.plan(
                points,
                spec.task,
                num_grasps=num_grasps,
                refine=spec.refine,
                return_affordance=self.affordance,
                model=spec.model,
                mode=spec.mode,
                gripper=None if spec.gripper == "panda" else spec.gripper,
                **scene,
            )
        except GraspServiceError as e:
            if 400 <= e.status < 500 and e.status not in (401, 404):
                return PlanReply(np.zeros((0, 7)), error=f"HTTP {e.status}: {e.detail}")
            raise
        r = res.response
        grasps = [
            {
                "pose": [round(v, 6) for v in g.pose],
                "width": round(g.width, 5),
                "opening": round(g.opening, 5),
                "stability": round(g.stability, 5),
                "affordance": round(g.affordance, 5),
                "score": round(g.score, 5),
                "refined": g.refined,
                "collision_free": g.collision_free,
                "inside": g.inside,
            }
            for g in r.grasps
        ]
        info = {
            "model": r.model.model_dump(),
            "timing_ms": r.timing_ms.model_dump(),
            "reason": r.reason,
        }
        if scene and r.frame is not None:  # rows without scene fields stay as they were
            info["frame"] = {"up": [round(v, 6) for v in r.frame.up],
                             "up_source": r.frame.up_source}
        return PlanReply(res.poses, grasps=grasps, info=info, response=r)

    def close(self) -> None:
        self.client.close()


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _r(v, n=5):
    return None if v is None else round(float(v), n)


def _pts(a: np.ndarray, n=5) -> list:
    return np.round(np.asarray(a, dtype=np.float64), n).tolist()


class TrialRunner:
    """Runs trials in one PyBullet client; holds the objects it has loaded."""

    def __init__(
        self,
        cfg: TrialConfig | None = None,
        planner: Planner | None = None,
        out_dir: str | Path | None = None,
        mcap_dir: str | Path | None = None,
    ):
        self.cfg = cfg or TrialConfig()
        self.planner = planner
        self.out_dir = Path(out_dir) if out_dir is not None else None
        #: One MCAP recording per trial goes here (None: none); see ``_record``.
        self.mcap_dir = Path(mcap_dir) if mcap_dir is not None else None
        self.scene = Scene(self.cfg.scene)
        self.tasks = TaskTable.load(self.cfg.ontology)
        self._objects: dict[str, HarnessObject] = {}
        self.robot = None

    def _hand(self):
        """The gripper's collision geometry (for the paper-definition TA), made once: the
        Panda hand's meshes, or the boxes of the trial's gripper."""
        if getattr(self, "_panda_hand", None) is None:
            from model.gripper import PandaHand, build_gripper

            desc = self.cfg.gripper_description()
            self._panda_hand = (PandaHand() if desc.mesh == "franka_panda"
                                else build_gripper(desc))
        return self._panda_hand

    def close(self) -> None:
        self.scene.close()
        close = getattr(self.planner, "close", None)
        if close is not None:
            close()

    def object(self, folder: str | Path) -> HarnessObject:
        key = str(Path(folder).resolve())
        if key not in self._objects:
            if len(self._objects) >= 16:  # a clutter scene holds up to a few objects
                self._objects.pop(next(iter(self._objects)))
            self._objects[key] = HarnessObject.load(folder)
        return self._objects[key]

    # ------------------------------------------------------------------ setup
    def setup(
        self,
        hobj: HarnessObject,
        rng: np.random.Generator,
        neighbours: Sequence[HarnessObject] = (),
        placement_rng: Optional[np.random.Generator] = None,
    ) -> dict:
        """Fresh world, robot parked, object placed at a random pose (and the neighbours
        around it, drawn from ``placement_rng``, without overlap) and settled. Neighbours
        that found no free spot are left out; the placed ones are tracked from here on
        (``Scene.track_neighbours``)."""
        sc = self.cfg.scene
        self.scene.reset()
        desc = self.cfg.gripper_description()
        self.robot = make_robot(self.cfg.robot, self.scene, self.cfg.control,
                                None if desc.mesh == "franka_panda" else desc)
        x = rng.uniform(*sc.object_x)
        y = rng.uniform(*sc.object_y)
        yaw = rng.uniform(-np.pi, np.pi)
        pose = np.eye(4)
        pose[:3, :3] = _rz(yaw)
        pose[:3, 3] = [x, y, TABLE_TOP + sc.drop_height]
        self.scene.place_object(hobj, pose)
        spots = []
        if neighbours:
            if self.cfg.clutter is None:
                raise ValueError("neighbours need TrialConfig.clutter")
            spots = place_neighbours(
                placement_rng if placement_rng is not None else rng,
                (x, y),
                footprint_radius(hobj.obj.mesh.vertices),
                [footprint_radius(n.obj.mesh.vertices) for n in neighbours],
                self.cfg.clutter,
            )
            for n, spot in zip(neighbours, spots, strict=True):
                if spot is not None:
                    t = np.eye(4)
                    t[:3, :3] = _rz(spot[2])
                    t[:3, 3] = [spot[0], spot[1], TABLE_TOP + sc.drop_height]
                    self.scene.place_neighbour(n, t)
        settled = self.scene.settle()
        out = {"x": x, "y": y, "yaw": yaw, "settle_s": settled}
        if neighbours:
            self.scene.track_neighbours()
            out["neighbours"] = [
                {"name": n.name, "placed": s is not None,
                 **({"x": _r(s[0]), "y": _r(s[1]), "yaw": _r(s[2])} if s else {})}
                for n, s in zip(neighbours, spots, strict=True)
            ]
        return out

    # ------------------------------------------------------------------ trial
    def run(self, spec: TrialSpec) -> dict:
        """One full trial; returns the row."""
        if self.planner is None:
            raise RuntimeError("TrialRunner.run needs a planner (e.g. ServicePlanner(url))")
        if spec.robot != self.cfg.robot:
            raise ValueError(
                f"spec is for robot {spec.robot!r}, this runner drives {self.cfg.robot!r}"
            )
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        hobj = self.object(spec.object_folder)
        clutter = self.cfg.clutter if spec.neighbours else None
        if spec.neighbours and clutter is None:
            raise ValueError("a spec with neighbours needs TrialConfig.clutter")
        neighbours = [self.object(f) for f in spec.neighbours]
        rng = np.random.default_rng(spec.seed)
        placed = self.setup(hobj, rng, neighbours, stream(spec.seed, 3))
        placed_neighbours = placed.pop("neighbours", None)
        start = self.scene.object_pose()
        timings["setup"] = time.perf_counter() - t0

        target = start[:3, :3] @ object_target(hobj.obj) + start[:3, 3]
        cam_T = random_viewpoint(
            rng,
            target,
            np.asarray(ROBOT_BASE),
            self.cfg.scene.camera,
            clear=lambda eye, tgt: self.scene.clear_view(eye, tgt, self.robot.body),
        )
        fields: dict = {}
        sent_as = self.cfg.cloud_frame if clutter is None else "scene"
        in_camera = sent_as != "world"  # the request's frame; the arm executes world poses
        true_up = direction_to_camera(np.array([0.0, 0.0, 1.0]), cam_T)
        up_sent = True
        if sent_as != "scene":
            cap = self.scene.capture(cam_T, rng)
            cloud = cap.points
            if sent_as == "camera":
                cloud = points_to_camera(cap.points, cam_T).astype(np.float32)
                fields["up"] = true_up
        else:
            view = clutter or ClutterConfig()
            whole = self.scene.capture_scene(cam_T, rng, view.stride, view.max_depth)
            mask = whole.body == self.scene.body
            # The row and the saved cloud hold the target's points (world frame); the
            # request holds the whole scene in the camera's optical frame.
            cap = Capture(whole.points[mask], whole.pixels[mask], whole.camera_T, whole.seconds)
            cloud = points_to_camera(whole.points, cam_T).astype(np.float32)
            # a single object's scene always sends up; clutter leaves a share to estimate
            up_sent = clutter is None or sends_up(spec.seed, clutter.no_up_share)
            fields["target"] = mask
            if up_sent:
                fields["up"] = true_up
        timings["render"] = cap.seconds
        row = self._base_row(spec, hobj, start, placed, cap)
        row["cloud_file"] = self._save_cloud(spec, cap.points)
        if self.cfg.approach is not None:
            cone = self.cfg.approach
            axis = cone.direction(ROBOT_BASE, start[:3, 3])
            row["approach"] = {"direction": _pts(axis, 5), "max_angle_deg": cone.max_angle_deg,
                               "tilt_deg": cone.tilt_deg}
            sent = direction_to_camera(axis, cam_T) if in_camera else axis
            fields["approach"] = (sent, cone.max_angle_deg)
        if self.cfg.reach is not None:
            base = np.eye(4)
            base[:3, 3] = ROBOT_BASE
            row["reach"] = {"robot": self.cfg.reach, "base": _pts(ROBOT_BASE, 5)}
            fields["reach"] = (self.cfg.reach, np.linalg.inv(cam_T) @ base if in_camera else base)

        t = time.perf_counter()
        if len(cap.points) == 0:
            what = "object" if clutter is None else "target"
            reply = PlanReply(np.zeros((0, 7)), error=f"the camera saw no {what} pixels")
        else:
            reply = self.planner(cloud, spec, self.cfg.num_grasps, **fields)
        timings["plan"] = time.perf_counter() - t
        if in_camera:
            # Poses come back in the camera's optical frame: the arm executes world poses.
            reply.poses = poses_to_world(reply.poses, cam_T)
            if reply.grasps:  # stand-in planners return poses only
                for g, pw in zip(reply.grasps, reply.poses, strict=True):
                    g["pose"] = _pts(pw, 6)
        row["plan"] = {"n_grasps": int(len(reply.poses)), "error": reply.error, **reply.info}
        row["returned"] = reply.grasps or [{"pose": _pts(p, 6)} for p in reply.poses]
        if in_camera:
            frame = reply.info.get("frame")
            row["scene"] = {
                "kind": "clutter" if clutter is not None else sent_as,
                "objects": 1 + sum(n["placed"] for n in placed_neighbours or []),
                "cloud_points": int(len(cloud)),
                "cloud_frame": "camera",
                "up_sent": up_sent,
                "up_true": _pts(true_up, 6),
                "up_source": frame["up_source"] if frame else None,
                "up_error_deg": _r(angle_deg(frame["up"], true_up), 4) if frame else None,
            }

        t = time.perf_counter()
        chosen, top = self.choose(reply.poses, self._openings(reply))
        timings["choose"] = time.perf_counter() - t
        row["top"] = top
        t = time.perf_counter()
        row.update(self.execute_chosen(chosen, hobj, start))
        timings["execute"] = time.perf_counter() - t
        row["flags"] = self.flags(row, hobj, spec.task, start, reply.poses)
        if clutter is not None:
            moves = iter(self.scene.neighbour_moves())
            for n in placed_neighbours:
                n["moved_m"] = _r(next(moves), 5) if n["placed"] else None
            row["neighbours"] = placed_neighbours
            moved = [n["moved_m"] for n in placed_neighbours if n["placed"]]
            row["flags"]["neighbour_moved_m"] = max(moved, default=0.0)
            row["flags"]["neighbour_disturbed"] = bool(max(moved, default=0.0) > clutter.disturbed)
        timings["total"] = time.perf_counter() - t0
        row["timings"] = {k: round(v, 4) for k, v in timings.items()}
        if self.mcap_dir is not None:
            row["mcap_file"] = self._record(spec, cap.points, reply, row)
        return row

    def _record(self, spec: TrialSpec, points: np.ndarray, reply: PlanReply, row: dict) -> str:
        """The trial as an MCAP file (``client.ros.recording``) in the world frame: the
        cloud the planner saw, its grasps (the service's answer when there is one), and
        the row as ``/igsf/outcome``. Returns the file's path."""
        from client.ros.panda import MAX_OPENING
        from client.ros.recording import write_plan, write_recording

        path = self.mcap_dir / (spec.key.replace("|", "__").replace("/", "_") + ".mcap")
        outcome = {**row, "mcap_file": str(path)}
        if reply.response is not None:
            write_plan(path, points, reply.response, frame_id="world", outcome=outcome,
                       extra={"trial": spec.key})
        else:  # another planner: its poses, drawn at the widths it gave (else fully open)
            widths = [g.get("width", MAX_OPENING) for g in reply.grasps] \
                if len(reply.grasps) == len(reply.poses) else [MAX_OPENING] * len(reply.poses)
            write_recording(path, points, frame_id="world", poses=reply.poses, widths=widths,
                            plan={"trial": spec.key, "error": reply.error, **reply.info},
                            outcome=outcome)
        return str(path)

    def _base_row(
        self, spec: TrialSpec, hobj: HarnessObject, start: np.ndarray, placed: dict, cap
    ) -> dict:
        intr = self.cfg.scene.camera.intrinsics
        return {
            "key": spec.key,
            "status": "ok",
            "run": spec.run,
            "method": spec.method,
            "model": spec.model,
            "mode": spec.mode,
            "refine": spec.refine,
            "robot": self.cfg.robot,
            "gripper": self.cfg.gripper,
            "object": hobj.name,
            "category": hobj.category,
            "object_folder": str(spec.object_folder),
            "task": spec.task,
            "trial": spec.index,
            "seed": spec.seed,
            "object_regions": hobj.regions,
            "object_start": _pts(pose7_from_matrix(start), 6),
            "placement": {k: _r(v) for k, v in placed.items()},
            "camera": {
                "T": _pts(cap.camera_T, 6),
                "intrinsics": _pts(intr.as_array(), 3),
                "depth_noise": self.cfg.scene.camera.depth_noise,
            },
            "cloud_points": int(len(cap.points)),
        }

    def _save_cloud(self, spec: TrialSpec, points: np.ndarray) -> Optional[str]:
        n = self.cfg.cloud_points
        if self.out_dir is None or n == 0 or len(points) == 0:
            return None
        pts = points
        if len(pts) > n:
            sub = np.random.default_rng(spec.seed ^ 0x5EED).choice(len(pts), n, replace=False)
            pts = pts[np.sort(sub)]
        rel = Path("clouds") / (spec.key.replace("|", "__").replace("/", "_") + ".npy")
        path = self.out_dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, np.asarray(pts, dtype=np.float32))
        return str(rel)

    # ------------------------------------------------------------------ choosing
    def _openings(self, reply: PlanReply) -> Optional[list]:
        """Each returned grasp's pre-grasp opening (m), or None: open fully."""
        if self.cfg.pregrasp != "service" or len(reply.grasps) != len(reply.poses):
            return None
        return [g.get("opening") for g in reply.grasps]

    def choose(self, poses: np.ndarray, openings: Optional[list] = None
               ) -> tuple[Optional[tuple[int, Reach]], Optional[dict]]:
        """The first returned grasp the robot can execute, and the check of the top one;
        each opened to its entry of ``openings`` before the approach (None: fully)."""
        top = None
        chosen = None
        for rank, pose in enumerate(np.asarray(poses, dtype=np.float64).reshape(-1, 7)):
            # The top grasp is checked in full (kinematic validity asks both questions);
            # the others may be rejected on a cheap hand-only collision test first.
            opening = None if openings is None else openings[rank]
            reach = self.robot.check(pose_to_matrix(pose), full=rank == 0, opening=opening)
            if rank == 0:
                top = reach.summary()
            if reach.ok:
                chosen = (rank, reach)
                break
        self.robot.park()
        return chosen, top

    # ------------------------------------------------------------------ execution
    def execute_chosen(self, chosen, hobj: HarnessObject, start: np.ndarray) -> dict:
        if chosen is None:
            return {"chosen": None, "execution": None}
        rank, reach = chosen
        T = reach.centre_T
        obj_T = np.linalg.inv(start) @ T
        info = {
            "rank": rank,
            "pose_world": _pts(pose7_from_matrix(T), 6),
            "pose_object": _pts(pose7_from_matrix(obj_T), 6),
            **reach.summary(),
        }
        return {"chosen": info, "execution": self.execute(reach, hobj)}

    def execute(self, reach: Reach, hobj: HarnessObject) -> dict:
        """Approach, close by force, lift, hold; the facts of what happened."""
        sc, robot, ctl = self.scene, self.robot, self.cfg.control
        body = sc.body
        z0 = sc.object_com_height()
        steps = 0
        robot.start(reach)
        robot.approach(reach, ctl.approach_time)
        sc.step(sc.steps(0.1))
        steps += sc.steps(ctl.approach_time) + sc.steps(0.1)

        robot.squeeze()
        n_close, done = sc.steps(ctl.close_time), 0
        while done < n_close:
            sc.step(6)
            done += 6
            if done >= sc.steps(0.15) and robot.finger_speed() < 0.005:
                break
        steps += done
        closing, closing_raw = self._contacts(hobj)
        closing["time"] = _r(done / sc.cfg.rate, 3)
        closing["width"] = _r(robot.finger_width(), 5)
        closing["other_links"] = robot.other_contacts(body)
        closing["moved_mm"] = _r(1000 * abs(sc.object_com_height() - z0), 2)

        hand0, hand_q0 = robot.hand_pose()
        orn0 = sc.p.getBasePositionAndOrientation(body, **sc.kw)[1]
        heights: list[list[float]] = []
        every = max(1, sc.steps(ctl.sample_every))
        early = False
        touching_any = closing["n_points"][0] + closing["n_points"][1] + closing["other_links"] > 0
        if touching_any:
            t_lift = sc.steps(ctl.lift_time)
            heights.append([0.0, _r(sc.object_com_height() - z0)])

            def sample(i: int) -> None:
                if i % every == 0:
                    heights.append([_r(i / sc.cfg.rate, 2), _r(sc.object_com_height() - z0)])

            robot.lift(reach, ctl.lift_time, on_step=sample)
            steps += t_lift
            n_hold = sc.steps(ctl.hold_time)
            for i in range(1, n_hold + 1):
                robot.hold_step()
                if i % every == 0:
                    rise = sc.object_com_height() - z0
                    heights.append([_r(ctl.lift_time + i / sc.cfg.rate, 2), _r(rise)])
                    # Dropped: nothing of the robot touches it and it is below the target
                    # height; it cannot come back up.
                    if (
                        rise < ctl.lift_height - ctl.rise_tolerance
                        and not sc.p.getContactPoints(bodyA=robot.body, bodyB=body, **sc.kw)
                        and i >= sc.steps(0.3)
                    ):
                        early = True
                        steps += i
                        break
            else:
                steps += n_hold
        rise = sc.object_com_height() - z0
        touching = robot.touching_both(body)
        hand1, hand_q1 = robot.hand_pose()
        orn1 = sc.p.getBasePositionAndOrientation(body, **sc.kw)[1]
        # The shared success rule (labels use it too): held, risen with the hand (and at
        # least the lift less the IK tolerance), not turned in the hand.
        turn_deg, turn_axis = turn_in_hand(hand_q0, orn0, hand_q1, orn1)
        outcome = judge_grasp(
            touching_both=touching, object_rise=rise, hand_rise=float(hand1[2] - hand0[2]),
            turn_deg=turn_deg,
            finger=closing_raw[0], regions=closing_raw[1], normal_force=closing_raw[2],
            rule=SuccessRule(min_rise=ctl.lift_height - ctl.rise_tolerance))
        success = outcome.lifted_level
        closing["touched"] = [REGIONS[r] if r >= 0 else None for r in outcome.touched]
        # How far the object turned in the world, closing to end: tells an object that
        # pivoted in the grasp from one the hand never lifted.
        dq = abs(float(np.dot(orn0, orn1)))
        return {
            "closing": closing,
            "heights": heights,
            "rise": _r(rise),
            "hand_rise": _r(outcome.hand_rise),
            "object_turn_deg": _r(float(np.degrees(2 * np.arccos(min(dq, 1.0)))), 2),
            "turn_in_hand_deg": _r(outcome.turn_deg, 2),
            # The turn's axis in the grasp frame (+x closing, +z approach): along x the
            # object spun about the pads' normal, in y-z it tilted between the pads.
            "turn_axis_grasp": _pts(R_GRASP_HAND @ turn_axis, 3),
            "touching_both": touching,
            "held": outcome.held,
            "lifted_level": outcome.lifted_level,
            "success": success,
            "early_stop": early,
            "sim_steps": int(steps),
        }

    def _contacts(self, hobj: HarnessObject) -> tuple[dict, tuple]:
        """Finger-object contacts now, in the object frame, with their regions: the
        trial row's record (each finger's touched region is added once the success rule
        has judged the grasp), and the unrounded (finger, region, normal force) arrays
        the rule judges."""
        sc = self.scene
        per = self.robot.finger_contacts(sc.body)
        finger = np.concatenate([np.full(len(c[0]), k) for k, c in enumerate(per)]).astype(int)
        pts_w = np.concatenate([c[0] for c in per]) if len(finger) else np.zeros((0, 3))
        force = np.concatenate([c[1] for c in per]) if len(finger) else np.zeros(0)
        pts = sc.to_object_frame(pts_w)
        regions = hobj.obj.point_regions(pts) if len(pts) else np.zeros(0, int)
        raw = (finger, np.asarray(regions, dtype=np.int64), force)
        return {
            "finger": finger.tolist(),
            "points_object": _pts(pts),
            "normal_force": _pts(force, 3),
            "regions": [REGIONS[int(r)] if r >= 0 else None for r in regions],
            "n_points": [int((finger == 0).sum()), int((finger == 1).sum())],
        }, raw

    # ------------------------------------------------------------------ flags
    def flags(
        self, row: dict, hobj: HarnessObject, task: str, start: np.ndarray, poses: np.ndarray
    ) -> dict:
        """The per-trial metric inputs (``metrics.py``)."""
        targets = self.tasks.targets(task, hobj.regions)
        inv = np.linalg.inv(start)
        ex = row.get("execution")
        centre = None
        if row.get("chosen") is not None:
            centre = (inv @ pose_to_matrix(np.asarray(row["chosen"]["pose_world"])))[:3, 3]
        elif len(poses):
            centre = (inv @ pose_to_matrix(np.asarray(poses[0], dtype=np.float64)))[:3, 3]
        touched = ex["closing"]["touched"] if ex else [None, None]
        regions = [r for r in (ex["closing"]["regions"] if ex else []) if r is not None]
        top = row.get("top")
        gt = hobj.gt
        executed = row.get("chosen") is not None
        paper_ta = False
        if executed and ex:
            pose_obj = inv @ pose_to_matrix(np.asarray(row["chosen"]["pose_world"]))
            paper_ta = gripper_meets_regions(self._hand(), pose_obj, ex["closing"]["width"],
                                             hobj.obj, targets)
        return {
            "targets": targets,
            "executed": executed,
            "success": bool(ex["success"]) if ex else False,
            "task_aligned": task_aligned(touched, targets) if ex else False,
            "task_aligned_paper": bool(paper_ta),
            "target_fraction": _r(np.mean([r in targets for r in regions]), 4) if regions else None,
            "inside": inside_hull(centre, hobj.hull) if centre is not None else False,
            "kinematic_valid": bool(top["valid"]) if top else False,
            "grasp_centre_object": _pts(centre, 6) if centre is not None else None,
            "pose_sq_error": _r(pose_sq_error(centre, gt.centres, gt.regions, targets), 7)
            if (executed and gt is not None)
            else None,
            "target_distance": _r(target_distance(centre, hobj.region_centroids, targets), 5)
            if executed
            else None,
        }


def trial_config_dict(cfg: TrialConfig) -> dict:
    """The config as plain JSON (for the run's ``config.json``). Clutter, the approach
    cone, reach and a cloud frame other than the world's appear only when set, so a
    single-object run's config is what it always was (and its folders resume)."""
    d = asdict(cfg)
    d["scene"]["camera"]["intrinsics"] = cfg.scene.camera.intrinsics.as_array().tolist()
    for k in ("clutter", "approach", "reach"):
        if d[k] is None:
            del d[k]
    if d["cloud_frame"] == "world":
        del d["cloud_frame"]
    return d
