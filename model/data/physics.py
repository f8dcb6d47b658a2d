"""Physics check of grasp labels in PyBullet (docs/design.md §6): close on the object
standing on a table, lift against gravity, (shake,) hold; ``object_in_gripper`` is 1
when the shared success rule (``success.py``, the harness's too) says held and lifted
level.

The object is a dynamic multibody made of convex pieces (``coacd``, cached in the
object folder as ``collision.obj``: one ``o`` group per piece, which PyBullet loads as
one compound shape). The hand is a floating Panda hand (``panda_hand`` and its two
prismatic fingers, meshes from ``pybullet_data``) written as a small URDF whose base
inertial frame *is* the link frame, so its base pose is the hand base pose (docs/design.md §10:
the stock URDF's hand has its inertial origin 4 cm off). A ``JOINT_FIXED`` constraint to
the world drives it, orientations passed by keyword (docs/design.md §10).

pybullet and coacd are imported inside the functions that need them (STYLE §6).
"""
from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import HAND_DEPTH, MAX_OPENING
from ..gripper import FINGER_JOINT_Z, panda_mesh_dir, urdf_hand_pose
from .mesh import OBJECT_JSON, LabelledObject
from .regions import NO_REGION
from .success import DEFAULT_RULE, GraspOutcome, SuccessRule, judge_grasp, turn_in_hand_deg
from .success import touched_regions_from_contacts  # noqa: F401  (re-exported)

COLLISION_FILE = "collision.obj"

#: coacd settings: about 3 s for a 6k-face thin-walled mug on one core, cavities kept
#: (volume of the pieces ~1.2x the mesh's; a filled mug would be ~3.5x).
COACD_DEFAULTS = dict(
    threshold=0.05,
    max_convex_hull=-1,
    resolution=500,
    mcts_nodes=10,
    mcts_iterations=40,
    mcts_max_depth=2,
    max_ch_vertex=64,
    merge=True,
    seed=0,
)


# ------------------------------------------------------------------ convex pieces
def sources_mtime(folder: Path) -> float:
    """Newest modification time of the object's own files (object.json and its meshes)."""
    import json

    meta = folder / OBJECT_JSON
    times = [meta.stat().st_mtime]
    try:
        for fname in json.loads(meta.read_text()).get("regions", {}).values():
            if (folder / fname).is_file():
                times.append((folder / fname).stat().st_mtime)
    except (ValueError, OSError):
        pass
    return max(times)


def write_pieces_obj(pieces: list[tuple[np.ndarray, np.ndarray]], path: str | Path) -> Path:
    """Write convex pieces ``[(V_i (n, 3), F_i (k, 3)), ...]`` as one OBJ, one ``o``
    group per piece (atomically: temporary name, then rename)."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # one per writer: workers may race
    offset = 1
    with open(tmp, "w") as f:
        f.write(f"# {len(pieces)} convex pieces (coacd), metres, object frame\n")
        for i, (v, fc) in enumerate(pieces):
            v = np.asarray(v, dtype=np.float64)
            fc = np.asarray(fc, dtype=np.int64)
            f.write(f"o piece_{i:03d}\n")
            f.write("".join(f"v {a:.7f} {b:.7f} {c:.7f}\n" for a, b, c in v))
            f.write("".join(f"f {a} {b} {c}\n" for a, b, c in fc + offset))
            offset += len(v)
    os.replace(tmp, path)
    return path


def read_pieces_obj(path: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read a file written by :func:`write_pieces_obj` back into its pieces."""
    pieces, verts, faces, offset = [], [], [], 0
    total = 0

    def close():
        nonlocal verts, faces, offset
        if verts:
            pieces.append((np.array(verts, float), np.array(faces, np.int64) - offset))
            offset += len(verts)
        verts, faces = [], []

    for line in Path(path).read_text().splitlines():
        if line.startswith("o "):
            close()
        elif line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
            total += 1
        elif line.startswith("f "):
            faces.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    close()
    return pieces


def convex_pieces(obj: LabelledObject, folder: str | Path, *, force: bool = False,
                  **coacd_kwargs) -> Path:
    """Convex decomposition of ``obj.mesh`` with coacd, cached as ``folder/collision.obj``.

    The cache is reused when it is newer than the object's files. The mesh goes in
    as-is (``preprocess_mode="off"`` for a watertight mesh: coacd's voxel remeshing would
    close thin walls); keyword arguments override ``COACD_DEFAULTS``.
    """
    folder = Path(folder)
    out = folder / COLLISION_FILE
    if not force and out.is_file():
        meta = folder / OBJECT_JSON
        if not meta.is_file() or out.stat().st_mtime >= sources_mtime(folder):
            return out
    import coacd

    coacd.set_log_level("error")
    kw = dict(COACD_DEFAULTS)
    kw["preprocess_mode"] = "off" if obj.mesh.is_watertight else "auto"
    kw.update(coacd_kwargs)
    mesh = coacd.Mesh(np.asarray(obj.mesh.vertices, float), np.asarray(obj.mesh.faces, np.int64))
    parts = coacd.run_coacd(mesh, **kw)
    folder.mkdir(parents=True, exist_ok=True)
    return write_pieces_obj([(np.asarray(v), np.asarray(f)) for v, f in parts], out)


# --------------------------------------------------------------------- the hand
#: The stock Panda URDF's contact settings, for every link of a floating hand.
_CONTACT = (
    '<contact><friction_anchor/><stiffness value="30000.0"/><damping value="1000.0"/>'
    '<spinning_friction value="0.1"/><lateral_friction value="1.0"/></contact>'
)


def _finger_joint(name: str, parent: str, child: str, z: float, axis: str, effort: float,
                  upper: float) -> str:
    """A prismatic finger joint ``z`` in front of the ``parent`` link, along ``axis``."""
    return (
        f'<joint name="{name}" type="prismatic"><parent link="{parent}"/>'
        f'<child link="{child}"/><origin rpy="0 0 0" xyz="0 0 {z}"/>'
        f'<axis xyz="{axis}"/><limit effort="{effort}" lower="0.0" upper="{upper}" '
        'velocity="0.2"/></joint>'
    )


def hand_urdf_text(mesh_dir: str | Path | None = None, finger_effort: float = 70.0) -> str:
    """A floating Panda hand: ``panda_hand`` (base) + the two prismatic fingers of the
    stock URDF, meshes by absolute path, every inertial origin at its link frame.
    Fingers: joint1 (left) along the hand's ``+y``, joint2 (right) along ``-y``, limits
    ``0..0.04``; contact settings (lateral friction 1.0 etc.) as in the stock URDF."""
    d = Path(mesh_dir) if mesh_dir is not None else panda_mesh_dir()
    hand, finger = d / "hand.obj", d / "finger.obj"

    def finger_link(name: str, yaw: float) -> str:
        return (
            f'<link name="{name}">{_CONTACT}'
            '<inertial><origin xyz="0 0 0"/><mass value="0.1"/>'
            '<inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="1e-5"/></inertial>'
            f'<collision><origin rpy="0 0 {yaw}" xyz="0 0 0"/>'
            f'<geometry><mesh filename="{finger}"/></geometry></collision></link>'
        )

    def joint(name: str, child: str, axis: str) -> str:
        return _finger_joint(name, "panda_hand", child, FINGER_JOINT_Z, axis, finger_effort, 0.04)

    return (
        '<?xml version="1.0"?><robot name="panda_hand_floating">'
        f'<link name="panda_hand">{_CONTACT}'
        '<inertial><origin xyz="0 0 0"/><mass value="0.81"/>'
        '<inertia ixx="3e-3" ixy="0" ixz="0" iyy="8e-4" iyz="0" izz="3e-3"/></inertial>'
        f'<collision><geometry><mesh filename="{hand}"/></geometry></collision></link>'
        + finger_link("panda_leftfinger", 0.0)
        + finger_link("panda_rightfinger", np.pi)
        + joint("panda_finger_joint1", "panda_leftfinger", "0 1 0")
        + joint("panda_finger_joint2", "panda_rightfinger", "0 -1 0")
        + "</robot>"
    )


def gripper_urdf_text(description, finger_effort: float = 70.0) -> str:
    """A floating gripper built from a box description (``contract.gripper``): the palm
    box as the base link ``gripper_base`` and two prismatic finger boxes, in the Panda
    hand link's axes so that :func:`model.gripper.urdf_hand_pose` (with the description's
    ``base_to_centre``) places it: the fingers slide along the link's ``±y`` (the grasp's
    ``±x``), joint ``finger_joint1`` (``+y``) and ``finger_joint2`` (``-y``), limits
    ``0..max_opening/2``, each joint's value the distance of its finger's inner face
    from the approach axis. Every inertial origin at its link frame (docs/design.md
    §10); contact settings as the Panda hand's."""
    d = description
    px, py, pz = (float(v) for v in d.palm)
    tx, wy, fl = float(d.finger_thickness), float(d.finger_width), float(d.finger_length)
    half = float(d.max_opening) / 2.0

    def finger_link(name: str, side: float) -> str:
        return (
            f'<link name="{name}">{_CONTACT}'
            '<inertial><origin xyz="0 0 0"/><mass value="0.05"/>'
            '<inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="1e-5"/></inertial>'
            f'<collision><origin xyz="0 {side * tx / 2.0} {fl / 2.0}"/>'
            f'<geometry><box size="{wy} {tx} {fl}"/></geometry></collision></link>'
        )

    def joint(name: str, child: str, axis: str) -> str:
        return _finger_joint(name, "gripper_base", child, pz, axis, finger_effort, half)

    # hand-link axes: x_hand = -y_grasp, y_hand = x_grasp, so the palm's grasp x/y swap
    return (
        f'<?xml version="1.0"?><robot name="{d.name}_floating">'
        f'<link name="gripper_base">{_CONTACT}'
        '<inertial><origin xyz="0 0 0"/><mass value="0.8"/>'
        '<inertia ixx="3e-3" ixy="0" ixz="0" iyy="3e-3" iyz="0" izz="3e-3"/></inertial>'
        f'<collision><origin xyz="0 0 {pz / 2.0}"/>'
        f'<geometry><box size="{py} {px} {pz}"/></geometry></collision></link>'
        + finger_link("finger_left", 1.0)
        + finger_link("finger_right", -1.0)
        + joint("finger_joint1", "finger_left", "0 1 0")
        + joint("finger_joint2", "finger_right", "0 -1 0")
        + "</robot>"
    )


_GRIPPER_URDFS: dict[str, Path] = {}


def gripper_urdf_path(description) -> Path:
    """:func:`gripper_urdf_text` of ``description``, written once per process and
    description into a temporary folder."""
    key = description.model_dump_json()
    path = _GRIPPER_URDFS.get(key)
    if path is None or not path.is_file():
        folder = Path(tempfile.mkdtemp(prefix="igsf_gripper_"))
        path = folder / f"{description.name}_floating.urdf"
        path.write_text(gripper_urdf_text(description))
        _GRIPPER_URDFS[key] = path
    return path


_HAND_URDF: Path | None = None


def hand_urdf_path() -> Path:
    """The floating-hand URDF, written once per process into a temporary folder."""
    global _HAND_URDF
    if _HAND_URDF is None or not _HAND_URDF.is_file():
        folder = Path(tempfile.mkdtemp(prefix="igsf_hand_"))
        _HAND_URDF = folder / "panda_hand_floating.urdf"
        _HAND_URDF.write_text(hand_urdf_text())
    return _HAND_URDF


# ------------------------------------------------------------------ simulation
@dataclass
class SimConfig:
    """The verification protocol. Times are simulated seconds at ``1 / rate`` steps."""

    rate: float = 240.0
    #: N per finger: the harness's grip (the real hand holds 70 N). With the stock URDF's
    #: 20 N and a shake, the labels failed half the grasps the harness's arm lifts
    #: (docs/design.md §6, "Label physics").
    grip_force: float = 40.0
    close_speed: float = 0.2        # m/s per finger
    close_time: float = 0.25
    #: The harness's lift, so that the success rule's relative rise (95 %) allows the same
    #: 5 mm of slip in the labels as in the benchmark.
    lift_height: float = 0.1
    lift_time: float = 0.3
    #: No shake by default (the harness holds the object still); ``shake_*`` > 0 add one.
    shake_time: float = 0.0
    shake_freq: float = 3.0         # Hz
    shake_translation: float = 0.0  # m amplitude (0.025 m: peak ~0.9 g at 3 Hz)
    shake_rotation: float = 0.0     # rad amplitude, about the closing axis and the vertical
    hold_time: float = 0.5
    #: Close on the object standing on a table (its top at the object frame's z = 0) under
    #: gravity, as the harness does; False: close in zero gravity, no table.
    table: bool = True
    table_friction: float = 0.6     # the harness's
    hand_force: float = 500.0       # N, the constraint driving the hand
    solver_iterations: int = 30

    def __post_init__(self) -> None:
        for name in ("rate", "grip_force", "close_speed", "close_time", "hand_force"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SimConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("lift_height", "lift_time", "shake_time", "shake_translation",
                     "shake_rotation", "hold_time", "shake_freq"):
            if getattr(self, name) < 0:
                raise ValueError(f"SimConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.solver_iterations < 1:
            raise ValueError(
                f"SimConfig.solver_iterations must be >= 1, got {self.solver_iterations}")


@dataclass
class VerifyResult:
    """Per grasp (all arrays have ``M`` rows; finger 0 is on ``+x``, finger 1 on ``-x``),
    each judged by the shared rule (``success.judge_grasp``).

    object_in_gripper : (M,) bool, the success label: held *and* lifted level (the object
        rose with the hand and did not turn in it beyond the rule's bound)
    held : (M,) bool, the object touches both fingers after lift and shake
    rise, hand_rise : (M,) float64, metres the object and the hand rose, closing to end
    turn_deg : (M,) float64, the object's turn in the hand, closing to end
    touched_regions : (M, 2) int64, region each finger touched when closed, -1 for none
    contacts : (M, 2, 3) float64, mean contact point of each finger when closed, object
        frame, NaN for none
    widths : (M,) float64, finger opening when closed (m)
    seconds : wall time of the whole call
    """

    object_in_gripper: np.ndarray
    touched_regions: np.ndarray
    contacts: np.ndarray
    widths: np.ndarray
    seconds: float = 0.0
    held: np.ndarray | None = None
    rise: np.ndarray | None = None
    hand_rise: np.ndarray | None = None
    turn_deg: np.ndarray | None = None

    @property
    def ms_per_grasp(self) -> float:
        return 1e3 * self.seconds / max(len(self.object_in_gripper), 1)


_CLIENT: tuple[int, int] | None = None  # (pid, client id)


def _client():
    """This process's PyBullet DIRECT client (made once, reused; a forked worker makes
    its own rather than sharing its parent's in-process server)."""
    global _CLIENT
    import pybullet as p

    if _CLIENT is None or _CLIENT[0] != os.getpid() or not p.isConnected(_CLIENT[1]):
        _CLIENT = (os.getpid(), p.connect(p.DIRECT))
    return p, _CLIENT[1]


def _quat_mul(a, b):
    """xyzw quaternion product ``a * b``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _axis_quat(axis, angle):
    s = np.sin(angle / 2.0)
    return (axis[0] * s, axis[1] * s, axis[2] * s, np.cos(angle / 2.0))


class _Scene:
    """One object and the floating hand in the process's client; reused across grasps."""

    def __init__(self, obj: LabelledObject, pieces_path: Path, cfg: SimConfig,
                 rule: SuccessRule = DEFAULT_RULE):
        p, cid = _client()
        self.p, self.cid, self.cfg, self.obj, self.rule = p, cid, cfg, obj, rule
        kw = {"physicsClientId": cid}
        p.resetSimulation(**kw)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.rate, numSubSteps=0,
                                    numSolverIterations=cfg.solver_iterations, **kw)
        p.setGravity(0, 0, 0, **kw)
        # Object: link frame = the mesh frame, inertial frame at the centre of mass.
        mesh = obj.mesh
        self.com = np.asarray(mesh.center_mass if mesh.is_volume else mesh.centroid, float)
        col = p.createCollisionShape(p.GEOM_MESH, fileName=str(pieces_path), **kw)
        if col < 0:
            raise RuntimeError(f"PyBullet could not load the convex pieces {pieces_path}")
        self.body = p.createMultiBody(baseMass=obj.mass, baseCollisionShapeIndex=col,
                                      baseInertialFramePosition=self.com.tolist(), **kw)
        inertia = self._inertia_diagonal(mesh, obj.mass)
        p.changeDynamics(self.body, -1, lateralFriction=obj.friction, spinningFriction=0.001,
                         rollingFriction=0.0, linearDamping=0.0, angularDamping=0.0,
                         localInertiaDiagonal=inertia, **kw)
        # Hand: base pose = hand base pose (inertial origin at the link frame).
        self.hand = p.loadURDF(str(hand_urdf_path()), useFixedBase=False, **kw)
        names = {p.getJointInfo(self.hand, j, **kw)[1].decode(): j
                 for j in range(p.getNumJoints(self.hand, **kw))}
        # Finger 0 = joint1 = left finger = grasp +x; finger 1 = joint2 = -x.
        self.fingers = [names["panda_finger_joint1"], names["panda_finger_joint2"]]
        for link in [-1] + self.fingers:
            p.changeDynamics(self.hand, link, lateralFriction=1.0, **kw)
        self.table = -1
        if cfg.table:
            box = p.createCollisionShape(p.GEOM_BOX, halfExtents=[1.0, 1.0, 0.05], **kw)
            self.table = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=box,
                                           basePosition=[0.0, 0.0, -0.05], **kw)
            p.changeDynamics(self.table, -1, lateralFriction=cfg.table_friction, **kw)
        self.constraint = p.createConstraint(
            parentBodyUniqueId=self.hand, parentLinkIndex=-1, childBodyUniqueId=-1,
            childLinkIndex=-1, jointType=p.JOINT_FIXED, jointAxis=[0, 0, 0],
            parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 1],
            parentFrameOrientation=[0, 0, 0, 1], childFrameOrientation=[0, 0, 0, 1], **kw)

    @staticmethod
    def _inertia_diagonal(mesh, mass: float) -> list[float]:
        try:
            if not mesh.is_volume:
                raise ValueError
            tensor = np.asarray(mesh.moment_inertia) * (mass / mesh.mass)
            diag = np.clip(np.diag(tensor), 1e-7, None)
        except ValueError:
            ext = mesh.extents
            diag = mass / 12.0 * np.array([ext[1] ** 2 + ext[2] ** 2, ext[0] ** 2 + ext[2] ** 2,
                                           ext[0] ** 2 + ext[1] ** 2])
        return diag.tolist()

    # ----------------------------------------------------------------- helpers
    def _move(self, pos, orn):
        self.p.changeConstraint(self.constraint, jointChildPivot=list(pos),
                                jointChildFrameOrientation=list(orn),
                                maxForce=self.cfg.hand_force, physicsClientId=self.cid)

    def _steps(self, n: int):
        for _ in range(n):
            self.p.stepSimulation(physicsClientId=self.cid)

    def _finger_contacts(self):
        """Per finger: contact points on the object (world) and normal forces."""
        out = []
        for j in self.fingers:
            cps = self.p.getContactPoints(bodyA=self.hand, bodyB=self.body, linkIndexA=j,
                                          physicsClientId=self.cid)
            pts = np.array([c[6] for c in cps], float).reshape(-1, 3)
            force = np.array([c[9] for c in cps], float)
            out.append((pts, force))
        return out

    def _object_frame(self, pts_world: np.ndarray) -> np.ndarray:
        pos, orn = self.p.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        rot = np.array(self.p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return (pts_world - np.asarray(pos)) @ rot + self.com

    # ------------------------------------------------------------------- trial
    def _poses(self):
        """(hand base z, hand orientation, object centre-of-mass z, object orientation)."""
        kw = {"physicsClientId": self.cid}
        hpos, horn = self.p.getBasePositionAndOrientation(self.hand, **kw)
        opos, oorn = self.p.getBasePositionAndOrientation(self.body, **kw)
        return hpos[2], horn, opos[2], oorn

    def trial(self, centre_T: np.ndarray, rng: np.random.Generator):
        """One grasp: returns (outcome, contacts (2, 3), width), the outcome judged by the
        shared rule (``success.judge_grasp``) from the rise and turn measured between
        closing and the end of the hold."""
        p, cid, cfg = self.p, self.cid, self.cfg
        kw = {"physicsClientId": cid}
        dt = 1.0 / cfg.rate
        nan2 = np.full((2, 3), np.nan)
        pos, orn = urdf_hand_pose(centre_T)
        pos, orn = pos.tolist(), orn.tolist()
        p.setGravity(0, 0, -9.81 if cfg.table else 0.0, **kw)
        p.resetBasePositionAndOrientation(self.body, self.com.tolist(), [0, 0, 0, 1], **kw)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], **kw)
        p.resetBasePositionAndOrientation(self.hand, pos, orn, **kw)
        p.resetBaseVelocity(self.hand, [0, 0, 0], [0, 0, 0], **kw)
        for j in self.fingers:
            p.resetJointState(self.hand, j, MAX_OPENING / 2.0, 0.0, **kw)
        self._move(pos, orn)
        # Close by force: a velocity motor towards 0 whose force limit is the grip.
        for j in self.fingers:
            p.setJointMotorControl2(self.hand, j, p.VELOCITY_CONTROL,
                                    targetVelocity=-cfg.close_speed, force=cfg.grip_force, **kw)
        # Stop closing early once both fingers press and have stopped moving.
        n_close, chunk, done = int(round(cfg.close_time * cfg.rate)), 6, 0
        while done < n_close:
            self._steps(min(chunk, n_close - done))
            done += chunk
            if done >= 0.05 * cfg.rate and self._settled():
                break
        contacts = self._finger_contacts()
        mean = nan2.copy()
        width = sum(p.getJointState(self.hand, j, **kw)[0] for j in self.fingers)
        finger_idx = np.concatenate([np.full(len(c[0]), k) for k, c in enumerate(contacts)])
        regions = np.zeros(0, dtype=np.int64)
        force = np.zeros(0)
        if len(finger_idx):
            pts_obj = self._object_frame(np.concatenate([c[0] for c in contacts]))
            regions = self.obj.point_regions(pts_obj)
            force = np.concatenate([c[1] for c in contacts])
            for k in (0, 1):
                if np.any(finger_idx == k):
                    mean[k] = pts_obj[finger_idx == k].mean(axis=0)
        hz0, hq0, oz0, oq0 = self._poses()

        def judged(touching: bool) -> GraspOutcome:
            hz1, hq1, oz1, oq1 = self._poses()
            return judge_grasp(touching_both=touching, object_rise=oz1 - oz0,
                               hand_rise=hz1 - hz0, turn_deg=turn_in_hand_deg(hq0, oq0, hq1, oq1),
                               finger=finger_idx, regions=regions, normal_force=force,
                               rule=self.rule)

        # A finger that closed on air makes no grasp: no need to lift (the finger that
        # touched is still reported).
        if any(len(c[0]) == 0 for c in contacts):
            return judged(False), mean, width

        # Lift against gravity, then shake, then hold.
        p.setGravity(0, 0, -9.81, **kw)
        base = np.asarray(pos)
        n_lift = int(round(cfg.lift_time * cfg.rate))
        for i in range(n_lift):
            s = (i + 1) / n_lift
            s = s * s * (3 - 2 * s)  # smoothstep: no jerk at the ends
            self._move(base + [0, 0, cfg.lift_height * s], orn)
            self._steps(1)
        top = base + [0, 0, cfg.lift_height]
        # Shake: translate along a random horizontal direction and turn about the
        # closing axis and about the world vertical (the moments that make a grasp slip).
        phi = rng.uniform(0, 2 * np.pi)
        horiz = np.array([np.cos(phi), np.sin(phi), 0.0])
        closing = np.asarray(centre_T)[:3, 0]
        n_shake = int(round(cfg.shake_time * cfg.rate))
        w = 2 * np.pi * cfg.shake_freq
        for i in range(n_shake):
            t = (i + 1) * dt
            env = min(1.0, t / 0.1) * min(1.0, (cfg.shake_time - t) / 0.1 + 1e-9)
            a = env * np.sin(w * t)
            b = env * np.sin(w * t + np.pi / 2)
            q = _quat_mul(_axis_quat(closing, cfg.shake_rotation * a),
                          _axis_quat((0.0, 0.0, 1.0), cfg.shake_rotation * b))
            # Turn about the grasp centre, not the hand base.
            rot = np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)
            centre = top + np.asarray(centre_T)[:3, 2] * HAND_DEPTH
            hpos = centre + rot @ (top - centre) + cfg.shake_translation * a * horiz
            self._move(hpos, _quat_mul(q, orn))
            self._steps(1)
            if i % 30 == 29 and not self._holding():
                return judged(False), mean, width
        self._move(top, orn)
        self._steps(int(round(cfg.hold_time * cfg.rate)))
        return judged(self._holding()), mean, width

    def _settled(self) -> bool:
        states = self.p.getJointStates(self.hand, self.fingers, physicsClientId=self.cid)
        return all(abs(s[1]) < 0.005 for s in states) and self._holding()

    def _holding(self) -> bool:
        return all(
            len(self.p.getContactPoints(bodyA=self.hand, bodyB=self.body, linkIndexA=j,
                                        physicsClientId=self.cid)) > 0
            for j in self.fingers
        )


def verify_grasps(
    obj: LabelledObject,
    pieces_path: str | Path,
    transforms: np.ndarray,
    *,
    seed: int = 0,
    config: SimConfig | None = None,
    progress: bool = False,
    rule: SuccessRule = DEFAULT_RULE,
) -> VerifyResult:
    """Run the physics check on grasp-centre poses ``transforms (M, 4, 4)`` (object
    frame, the object standing as in its folder), each judged by ``rule``. One PyBullet
    DIRECT client per process is reused; the scene is rebuilt once per call.
    Deterministic for a seed.
    """
    cfg = config or SimConfig()
    t = np.asarray(transforms, dtype=np.float64)
    if t.ndim != 3 or t.shape[1:] != (4, 4):
        raise ValueError(f"transforms must have shape (M, 4, 4), got {t.shape}")
    start = time.perf_counter()
    m = len(t)
    ok = np.zeros(m, dtype=bool)
    held = np.zeros(m, dtype=bool)
    rise, hand_rise, turn = np.zeros(m), np.zeros(m), np.zeros(m)
    touched = np.full((m, 2), NO_REGION, dtype=np.int64)
    contacts = np.full((m, 2, 3), np.nan)
    widths = np.zeros(m)
    if m:
        scene = _Scene(obj, Path(pieces_path), cfg, rule)
        rng = np.random.default_rng(seed)
        it = range(m)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc=f"verify {obj.name}", unit="grasp")
        for i in it:
            out, contacts[i], widths[i] = scene.trial(t[i], rng)
            ok[i], held[i], touched[i] = out.lifted_level, out.held, out.touched
            rise[i], hand_rise[i], turn[i] = out.rise, out.hand_rise, out.turn_deg
    return VerifyResult(ok, touched, contacts, widths, time.perf_counter() - start,
                        held=held, rise=rise, hand_rise=hand_rise, turn_deg=turn)
