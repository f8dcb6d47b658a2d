"""The robot: the Franka Panda arm + gripper (``franka_panda/panda.urdf``, fixed base), or
the Panda hand alone floating in space, with one interface for the trial.

Frames (docs/design.md §2, ``model.gripper``): a grasp is a grasp-centre transform ``centre_T``
(``+z`` approach, ``+x`` closing); the URDF hand link sits at ``t - 0.1034 z`` turned by
``R_grasp @ Rz(-90°)``, because the URDF's fingers slide along the hand link's ``±y``.
Finger 0 is ``panda_finger_joint1`` (the left finger), on the grasp's ``+x`` side.

Arm. ``solve_ik`` chains PyBullet's null-space IK (joint limits, rest pose) with a few
plain damped-least-squares refinements, from the seed and then from the home pose, and
checks the result by forward kinematics: reachable means inside the joint limits and
within ``pos_tol`` (5 mm) and ``rot_tol_deg`` (3°) of the target. ``check`` solves the
whole motion (pre-grasp, approach waypoints, grasp, lift waypoints), each seeded by the
previous one, rejects jumps between waypoints (not a straight-line motion), and tests
the arm and open hand against the table and the object (``getClosestPoints``) at the
pre-grasp and every approach waypoint. The arm's transit from its parking pose to the
pre-grasp is not simulated (the arm is reset to the checked pre-grasp configuration);
everything from there on is: joint position motors with the URDF's effort limits,
fingers closed by force (velocity motors whose force limit is the grip force).

Floating hand. ``model.data.physics``'s floating hand URDF (its base inertial frame is
the hand link frame, docs/design.md §10), driven by a ``JOINT_FIXED`` constraint to the world
whose orientations are passed by keyword (docs/design.md §10); reachability is not a question,
collisions are checked the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.geometry import HAND_DEPTH, flip_about_approach
from model.gripper import urdf_hand_pose

from .scene import ROBOT_BASE, Scene

ARM_JOINTS = tuple(range(7))
HAND_LINK = 8
ARM_FINGERS = (9, 10)
#: The usual ready pose of a Panda, hand pointing down in front of the base.
HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
#: Out of every camera's way: the ready pose turned to face away from the table.
PARK = (2.9, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
FINGER_OPEN = 0.04
#: IK starts for a pose with no motion to continue: the ready pose, a pose reaching
#: forward (wrist up, for side grasps) and three fixed spread-out configurations.
IK_SEEDS = (
    HOME,
    (0.0, 0.3, 0.0, -2.0, 0.0, 2.9, 0.785),
    (0.8, 0.2, 0.0, -2.2, 0.0, 2.4, -0.8),
    (-0.8, 0.2, 0.0, -2.2, 0.0, 2.4, 2.3),
    (0.0, -0.3, 0.0, -2.6, 0.0, 2.3, 2.3),
)


@dataclass(frozen=True)
class ControlConfig:
    """The grasp protocol (docs/design.md §7). Distances in m, times in simulated s, forces in N."""

    pregrasp: float = 0.1
    approach_time: float = 0.8
    approach_waypoints: int = 5
    grip_force: float = 40.0
    close_speed: float = 0.1
    close_time: float = 0.8
    lift_height: float = 0.1
    lift_time: float = 1.0
    lift_waypoints: int = 4
    hold_time: float = 5.0
    sample_every: float = 0.1
    #: Success needs the object to rise at least ``lift_height - rise_tolerance``: the
    #: arm itself only reaches its targets within the IK tolerance.
    rise_tolerance: float = 0.005
    pos_tol: float = 0.005
    rot_tol_deg: float = 3.0
    #: Penetration (m) below which a closest-point distance counts as a collision.
    collision_tol: float = 0.001
    #: Largest joint step (rad) between consecutive waypoints of a straight-line motion.
    max_joint_step: float = 0.6
    hand_force: float = 500.0
    try_flipped: bool = True
    #: IK starts beyond ``IK_SEEDS`` for a pose with no motion to continue (the
    #: pre-grasp): configurations drawn uniformly within the joint limits, the same draw
    #: every time; 0 keeps the five fixed starts alone.
    ik_restarts: int = 0

    def __post_init__(self) -> None:
        for name in (
            "approach_time",
            "grip_force",
            "close_speed",
            "close_time",
            "lift_time",
            "sample_every",
            "pos_tol",
            "rot_tol_deg",
            "hand_force",
            "max_joint_step",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"ControlConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("pregrasp", "lift_height", "hold_time", "rise_tolerance", "collision_tol"):
            if getattr(self, name) < 0:
                raise ValueError(f"ControlConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.ik_restarts <= 1000:
            raise ValueError(
                f"ControlConfig.ik_restarts must lie in 0..1000, got {self.ik_restarts}")
        if self.approach_waypoints < 1 or self.lift_waypoints < 1:
            raise ValueError("ControlConfig.approach_waypoints and lift_waypoints must be >= 1")


@dataclass
class IKResult:
    q: np.ndarray
    pos_err: float  # m
    rot_err: float  # rad
    within_limits: bool

    def ok(self, cfg: ControlConfig) -> bool:
        return (
            self.within_limits
            and self.pos_err <= cfg.pos_tol
            and np.degrees(self.rot_err) <= cfg.rot_tol_deg
        )


@dataclass
class Reach:
    """Whether and how the robot can execute one grasp.

    centre_T : (4, 4) the grasp-centre pose it would execute (possibly the 180° twin)
    approach : hand-link poses (pos (3,), quat xyzw (4,)) from pre-grasp to grasp
    lift : hand-link poses of the lift
    q_approach, q_lift : (K, 7) joint targets (arm only; empty for the floating hand)
    pos_err_mm, rot_err_deg : IK residual at the grasp pose (0 for the floating hand)
    max_pos_err_mm, max_rot_err_deg : the worst over every waypoint
    reachable, collision_free : None where the check stopped before asking
    opening : the opening between the fingers the approach starts from (m)
    """

    centre_T: np.ndarray
    flipped: bool
    reachable: bool | None
    collision_free: bool | None
    reason: str = ""
    approach: list = field(default_factory=list)
    lift: list = field(default_factory=list)
    q_approach: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    q_lift: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    pos_err_mm: float | None = None
    rot_err_deg: float | None = None
    max_pos_err_mm: float | None = None
    max_rot_err_deg: float | None = None
    opening: float = 2 * FINGER_OPEN

    @property
    def ok(self) -> bool:
        return bool(self.reachable and self.collision_free)

    def summary(self) -> dict:
        r = lambda v: None if v is None else round(float(v), 4)  # noqa: E731
        return {
            "reachable": self.reachable,
            "collision_free": self.collision_free,
            "valid": self.ok,
            "flipped": bool(self.flipped),
            "reason": self.reason,
            "ik_pos_mm": r(self.pos_err_mm),
            "ik_rot_deg": r(self.rot_err_deg),
            "ik_max_pos_mm": r(self.max_pos_err_mm),
            "ik_max_rot_deg": r(self.max_rot_err_deg),
            "opening": r(self.opening),
        }


def _smooth(s: float) -> float:
    return s * s * (3.0 - 2.0 * s)


def _hand_path(centre_T: np.ndarray, start: np.ndarray, n: int,
               depth: float = HAND_DEPTH) -> list:
    """Hand-link poses along a straight line of the grasp centre from
    ``centre_T + start`` to ``centre_T`` in ``n`` steps (``n + 1`` poses); ``depth`` the
    gripper's base-to-centre offset."""
    out = []
    for k in range(n + 1):
        t = np.array(centre_T, dtype=np.float64, copy=True)
        t[:3, 3] = t[:3, 3] + (1.0 - k / n) * np.asarray(start)
        pos, q = urdf_hand_pose(t, depth)
        out.append((pos, q))
    return out


def _lift_path(centre_T: np.ndarray, height: float, n: int, depth: float = HAND_DEPTH) -> list:
    out = []
    for k in range(1, n + 1):
        t = np.array(centre_T, dtype=np.float64, copy=True)
        t[2, 3] += height * k / n
        out.append(urdf_hand_pose(t, depth))
    return out


class _Robot:
    """What the trial needs from either robot."""

    scene: Scene
    cfg: ControlConfig
    body: int
    fingers: tuple[int, int]
    #: Each finger's joint position when open (m; the Panda's 0.04).
    finger_open: float = FINGER_OPEN

    def check(self, centre_T: np.ndarray, full: bool = True,
              opening: float | None = None) -> Reach:
        """Reach of a grasp, trying its 180° twin when the grasp itself fails, with the
        hand opened to ``opening`` (m between the fingers, at most fully; None: fully)
        from the pre-grasp on.

        With ``full=False`` a grasp whose open hand alone already collides along the
        approach is rejected before any IK (``reachable`` stays None: not asked), and
        its twin is not tried (the hand is symmetric under the turn). ``full=True``
        answers both questions, as kinematic validity needs for the top grasp."""
        q = (self.finger_open if opening is None
             else float(np.clip(opening / 2.0, 0.0, self.finger_open)))
        first = self._check_one(np.asarray(centre_T, dtype=np.float64), False, full, q)
        if first.ok or not self.cfg.try_flipped or first.reason.startswith("hand collision"):
            return first
        twin = np.array(centre_T, dtype=np.float64, copy=True)
        twin[:3, :3] = flip_about_approach(twin[:3, :3])
        second = self._check_one(twin, True, full, q)
        if second.ok:
            return second
        # Report the better of the two failures (reachable beats unreachable).
        return second if (second.reachable and not first.reachable) else first

    def _check_one(self, centre_T: np.ndarray, flipped: bool, full: bool = True,
                   finger: float = FINGER_OPEN) -> Reach:
        """One pose's reach, each finger's joint at ``finger`` (m) for the approach."""
        raise NotImplementedError

    # ------------------------------------------------------------ collisions
    def _collisions(self) -> str:
        """Name of the first obstacle the robot penetrates now, or ''."""
        sc = self.scene
        tol = -self.cfg.collision_tol
        for name, other in sc.obstacles():
            if other < 0:
                continue
            for c in sc.closest(self.body, other, 0.0):
                if c[8] < tol:
                    return f"{name} (link {c[3]}, {1000 * c[8]:.1f} mm)"
        return ""

    # ------------------------------------------------------------ fingers
    def open_fingers(self, finger: float | None = None) -> None:
        """Each finger's joint to ``finger`` (m; None: fully open)."""
        p, kw = self.scene.p, self.scene.kw
        q = self.finger_open if finger is None else finger
        for j in self.fingers:
            p.resetJointState(self.body, j, q, 0.0, **kw)
            p.setJointMotorControl2(
                self.body,
                j,
                p.POSITION_CONTROL,
                targetPosition=q,
                force=self.cfg.grip_force,
                **kw,
            )

    def squeeze(self) -> None:
        """Close by force: velocity motors towards closed, force-limited to the grip."""
        p, kw = self.scene.p, self.scene.kw
        for j in self.fingers:
            p.setJointMotorControl2(
                self.body,
                j,
                p.VELOCITY_CONTROL,
                targetVelocity=-self.cfg.close_speed,
                force=self.cfg.grip_force,
                **kw,
            )

    def finger_width(self) -> float:
        p, kw = self.scene.p, self.scene.kw
        return float(sum(p.getJointState(self.body, j, **kw)[0] for j in self.fingers))

    def finger_speed(self) -> float:
        p, kw = self.scene.p, self.scene.kw
        return float(max(abs(p.getJointState(self.body, j, **kw)[1]) for j in self.fingers))

    def finger_contacts(self, body: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per finger: contact points on ``body`` (P, 3) world frame and normal forces (P,)."""
        p, kw = self.scene.p, self.scene.kw
        out = []
        for j in self.fingers:
            cps = p.getContactPoints(bodyA=self.body, bodyB=body, linkIndexA=j, **kw)
            out.append(
                (
                    np.array([c[6] for c in cps], float).reshape(-1, 3),
                    np.array([c[9] for c in cps], float),
                )
            )
        return out

    def other_contacts(self, body: int) -> int:
        """Contacts between ``body`` and any robot link that is not a finger."""
        p, kw = self.scene.p, self.scene.kw
        return sum(
            1
            for c in p.getContactPoints(bodyA=self.body, bodyB=body, **kw)
            if c[3] not in self.fingers
        )

    def touching_both(self, body: int) -> bool:
        p, kw = self.scene.p, self.scene.kw
        return all(
            len(p.getContactPoints(bodyA=self.body, bodyB=body, linkIndexA=j, **kw)) > 0
            for j in self.fingers
        )

    # ------------------------------------------------------------ motion
    def start(self, reach: Reach) -> None:
        raise NotImplementedError

    def approach(self, reach: Reach, seconds: float) -> None:
        raise NotImplementedError

    def lift(self, reach: Reach, seconds: float, on_step=None) -> None:
        """Raise the grasp by ``cfg.lift_height``; ``on_step(i)`` after every step."""
        raise NotImplementedError

    def hold_step(self) -> None:
        self.scene.step(1)


class PandaArm(_Robot):
    """The arm in a scene (call after ``scene.reset()``)."""

    def __init__(self, scene: Scene, cfg: ControlConfig | None = None, base=ROBOT_BASE):
        p, kw = scene.p, scene.kw
        self.scene, self.cfg = scene, cfg or ControlConfig()
        # Collision shapes only: parsing the arm's visual meshes took most of a trial's
        # setup (1.5 s of 1.7 s here), and the camera only has to see the object (it
        # renders while the arm waits at home; the object mask ignores everything else).
        self.body = p.loadURDF(
            "franka_panda/panda.urdf",
            basePosition=list(base),
            useFixedBase=True,
            flags=p.URDF_IGNORE_VISUAL_SHAPES,
            **kw,
        )
        self.fingers = ARM_FINGERS
        info = [p.getJointInfo(self.body, j, **kw) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.max_force = np.array([i[10] for i in info])
        restarts = np.random.default_rng(0).uniform(self.lower, self.upper,
                                                    (self.cfg.ik_restarts, len(ARM_JOINTS)))
        self._seeds = IK_SEEDS + tuple(tuple(q) for q in restarts)
        self._ik_kw = dict(
            lowerLimits=self.lower.tolist() + [0.0, 0.0],
            upperLimits=self.upper.tolist() + [FINGER_OPEN, FINGER_OPEN],
            jointRanges=(self.upper - self.lower).tolist() + [FINGER_OPEN, FINGER_OPEN],
            restPoses=list(HOME) + [FINGER_OPEN, FINGER_OPEN],
        )
        for link in (-1,) + tuple(range(p.getNumJoints(self.body, **kw))):
            p.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0, **kw)
        for j in self.fingers:
            p.changeDynamics(self.body, j, lateralFriction=1.0, spinningFriction=0.1, **kw)
        self.set_joints(PARK)
        self.hold(PARK)
        self.open_fingers()
        self._ghost = None

    # ------------------------------------------------------------ kinematics
    def set_joints(self, q) -> None:
        p, kw = self.scene.p, self.scene.kw
        for j, v in zip(ARM_JOINTS, q, strict=True):
            p.resetJointState(self.body, j, float(v), 0.0, **kw)

    def joints(self) -> np.ndarray:
        p, kw = self.scene.p, self.scene.kw
        return np.array([s[0] for s in p.getJointStates(self.body, ARM_JOINTS, **kw)])

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the hand link frame: position (3,), quaternion xyzw (4,)."""
        p, kw = self.scene.p, self.scene.kw
        s = p.getLinkState(self.body, HAND_LINK, computeForwardKinematics=True, **kw)
        return np.asarray(s[4]), np.asarray(s[5])

    def _residual(self, pos, orn) -> tuple[float, float]:
        p = self.scene.p
        hp, hq = self.hand_pose()
        d = p.getDifferenceQuaternion(hq.tolist(), list(orn))
        return float(np.linalg.norm(hp - pos)), float(2.0 * np.arccos(min(1.0, abs(d[3]))))

    def solve_ik(self, pos, orn, seed=None, iterations: int = 15) -> IKResult:
        """Joint angles (7,) putting the hand link at ``pos`` / ``orn`` (xyzw), checked by
        forward kinematics. From ``seed`` alone when given (a waypoint of a continuous
        motion), else from ``IK_SEEDS`` and then ``ControlConfig.ik_restarts`` random
        starts. Each start iterates PyBullet's null-space IK
        (joint limits) with the rest pose set to the previous iterate, so the null-space
        pull does not bias the answer. Leaves the arm at the answer (callers reset it)."""
        p, kw = self.scene.p, self.scene.kw
        pos = np.asarray(pos, dtype=np.float64)
        orn = [float(v) for v in orn]
        best: IKResult | None = None
        seeds = self._seeds if seed is None else (tuple(seed),)
        ik_kw = dict(self._ik_kw)
        for s in seeds:
            q = np.asarray(s, dtype=np.float64)
            self.set_joints(q)
            for it in range(iterations):
                ik_kw["restPoses"] = q.tolist() + [FINGER_OPEN, FINGER_OPEN]
                q = np.asarray(
                    p.calculateInverseKinematics(
                        self.body,
                        HAND_LINK,
                        pos.tolist(),
                        orn,
                        maxNumIterations=100,
                        residualThreshold=1e-7,
                        **ik_kw,
                        **kw,
                    )[:7]
                )
                self.set_joints(q)
                pe, re = self._residual(pos, orn)
                if (pe < 1e-4 and re < 1e-3) or (it >= 4 and pe > 0.05):
                    break
            within = bool(np.all(q >= self.lower - 1e-4) and np.all(q <= self.upper + 1e-4))
            res = IKResult(q=q, pos_err=pe, rot_err=re, within_limits=within)
            if res.ok(self.cfg):
                return res
            if best is None or (res.within_limits, -res.pos_err) > (
                best.within_limits,
                -best.pos_err,
            ):
                best = res
        self.set_joints(best.q)
        return best

    def _check_one(self, centre_T: np.ndarray, flipped: bool, full: bool = True,
                   finger: float = FINGER_OPEN) -> Reach:
        cfg = self.cfg
        z = centre_T[:3, 2]
        approach = _hand_path(centre_T, -cfg.pregrasp * z, cfg.approach_waypoints)
        lift = _lift_path(centre_T, cfg.lift_height, cfg.lift_waypoints)
        if not full:
            hit = self._ghost_collision(approach, finger)
            if hit:
                return Reach(
                    centre_T=centre_T,
                    flipped=flipped,
                    reachable=None,
                    collision_free=False,
                    reason=f"hand collision {hit}",
                    approach=approach,
                    lift=lift,
                    opening=2 * finger,
                )
        reach = Reach(
            centre_T=centre_T,
            flipped=flipped,
            reachable=False,
            collision_free=None,
            approach=approach,
            lift=lift,
            opening=2 * finger,
        )
        # The two poses that decide most cases first: pre-grasp and grasp.
        q_pre = self.solve_ik(*approach[0])
        if not q_pre.ok(self.cfg):
            reach.reason = self._ik_reason("pre-grasp", q_pre)
            return reach
        qs, errs, prev = [q_pre.q], [(q_pre.pos_err, q_pre.rot_err)], q_pre
        for k, target in enumerate(approach[1:] + lift, start=1):
            r = self.solve_ik(*target, seed=prev.q)
            where = "approach" if k < len(approach) else "lift"
            if not r.ok(self.cfg):
                reach.reason = self._ik_reason(where, r)
                return reach
            if np.abs(r.q - prev.q).max() > cfg.max_joint_step:
                reach.reason = f"ik: {where} is not a straight-line motion (joint jump)"
                return reach
            qs.append(r.q)
            errs.append((r.pos_err, r.rot_err))
            prev = r
        n_app = len(approach)
        errs = np.asarray(errs)
        reach.q_approach = np.asarray(qs[:n_app])
        reach.q_lift = np.asarray(qs[n_app:])
        reach.reachable = True
        reach.pos_err_mm = 1000 * errs[n_app - 1, 0]
        reach.rot_err_deg = float(np.degrees(errs[n_app - 1, 1]))
        reach.max_pos_err_mm = 1000 * float(errs[:, 0].max())
        reach.max_rot_err_deg = float(np.degrees(errs[:, 1].max()))
        # Collisions at the pre-grasp and along the approach, hand open.
        self.open_fingers(finger)
        reach.collision_free = True
        for k, q in enumerate(reach.q_approach):
            self.set_joints(q)
            hit = self._collisions()
            if hit:
                reach.collision_free = False
                reach.reason = f"collision at {k / (n_app - 1):.0%} of the approach with {hit}"
                break
        return reach

    def _ghost_collision(self, approach: list, finger: float = FINGER_OPEN) -> str:
        """First obstacle the hand alone, each finger's joint at ``finger``, meets along
        ``approach`` (hand-link poses), or ''. The hand is a ghost copy of the
        floating-hand URDF (the same collision meshes as the arm's hand): it never takes
        part in the physics, only in ``getClosestPoints``, and waits far below the floor
        (out of every camera)."""
        p, kw = self.scene.p, self.scene.kw
        if self._ghost is None:
            from model.data.physics import hand_urdf_path

            g = p.loadURDF(
                str(hand_urdf_path()),
                basePosition=[0, 0, -5],
                useFixedBase=True,
                flags=p.URDF_IGNORE_VISUAL_SHAPES,
                **kw,
            )
            for link in range(-1, p.getNumJoints(g, **kw)):
                p.setCollisionFilterGroupMask(g, link, 0, 0, **kw)
            self._ghost = g
        g = self._ghost
        for j in range(p.getNumJoints(g, **kw)):
            p.resetJointState(g, j, finger, 0.0, **kw)
        tol = -self.cfg.collision_tol
        try:
            for k, (pos, orn) in enumerate(approach):
                p.resetBasePositionAndOrientation(self._ghost, list(pos), list(orn), **kw)
                for name, other in self.scene.obstacles():
                    if other < 0:
                        continue
                    for c in self.scene.closest(self._ghost, other, 0.0):
                        if c[8] < tol:
                            return (
                                f"at {k / max(len(approach) - 1, 1):.0%} of the approach "
                                f"with {name} ({1000 * c[8]:.1f} mm)"
                            )
        finally:
            p.resetBasePositionAndOrientation(self._ghost, [0, 0, -5], [0, 0, 0, 1], **kw)
        return ""

    def _ik_reason(self, where: str, r: IKResult) -> str:
        if not r.within_limits:
            return f"ik: {where} outside the joint limits"
        return (
            f"ik: {where} residual {1000 * r.pos_err:.1f} mm / {np.degrees(r.rot_err):.1f} deg "
            f"over {1000 * self.cfg.pos_tol:.0f} mm / {self.cfg.rot_tol_deg:.0f} deg"
        )

    # ------------------------------------------------------------ motion
    def hold(self, q) -> None:
        p, kw = self.scene.p, self.scene.kw
        p.setJointMotorControlArray(
            self.body,
            list(ARM_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=[float(v) for v in q],
            forces=self.max_force.tolist(),
            **kw,
        )

    def park(self) -> None:
        self.set_joints(PARK)
        self.hold(PARK)
        self.open_fingers()

    def start(self, reach: Reach) -> None:
        self.set_joints(reach.q_approach[0])
        self.hold(reach.q_approach[0])
        self.open_fingers(reach.opening / 2.0)

    def _follow(self, qs: np.ndarray, seconds: float, on_step=None) -> None:
        n = max(1, self.scene.steps(seconds))
        segs = len(qs) - 1
        for i in range(n):
            s = _smooth((i + 1) / n) * segs
            k = min(int(s), segs - 1)
            a = s - k
            self.hold((1 - a) * qs[k] + a * qs[k + 1])
            self.scene.step(1)
            if on_step is not None:
                on_step(i + 1)

    def approach(self, reach: Reach, seconds: float) -> None:
        self._follow(reach.q_approach, seconds)

    def lift(self, reach: Reach, seconds: float, on_step=None) -> None:
        self._follow(np.concatenate([reach.q_approach[-1:], reach.q_lift]), seconds, on_step)


class FloatingHand(_Robot):
    """The Panda hand alone, driven by a fixed constraint (call after ``scene.reset()``);
    with a box ``description`` (``contract.gripper``, no mesh) the gripper built from it
    instead (``model.data.physics.gripper_urdf_text``: palm + two prismatic fingers,
    driven and closed by force the same way)."""

    def __init__(self, scene: Scene, cfg: ControlConfig | None = None, description=None):
        from model.data.physics import gripper_urdf_path, hand_urdf_path

        p, kw = scene.p, scene.kw
        self.scene, self.cfg = scene, cfg or ControlConfig()
        self._parked = ([0.0, 0.0, 2.0], [1.0, 0.0, 0.0, 0.0])  # upside down, far above
        panda = description is None or description.mesh == "franka_panda"
        if not panda and description.mesh is not None:
            raise ValueError(f"gripper {description.name!r}: the floating harness builds "
                             "box grippers (a description without mesh) or the Panda")
        joint_names = (("panda_finger_joint1", "panda_finger_joint2") if panda
                       else ("finger_joint1", "finger_joint2"))
        self.depth = HAND_DEPTH if panda else float(description.base_to_centre)
        self.finger_open = FINGER_OPEN if panda else float(description.max_opening) / 2.0
        self.body = p.loadURDF(
            str(hand_urdf_path() if panda else gripper_urdf_path(description)),
            basePosition=self._parked[0],
            baseOrientation=self._parked[1],
            useFixedBase=False,
            flags=p.URDF_IGNORE_VISUAL_SHAPES,
            **kw,
        )
        names = {
            p.getJointInfo(self.body, j, **kw)[1].decode(): j
            for j in range(p.getNumJoints(self.body, **kw))
        }
        self.fingers = (names[joint_names[0]], names[joint_names[1]])
        for link in (-1,) + self.fingers:
            p.changeDynamics(self.body, link, lateralFriction=1.0, **kw)
        self.constraint = p.createConstraint(
            parentBodyUniqueId=self.body,
            parentLinkIndex=-1,
            childBodyUniqueId=-1,
            childLinkIndex=-1,
            jointType=p.JOINT_FIXED,
            jointAxis=[0, 0, 0],
            parentFramePosition=[0, 0, 0],
            childFramePosition=self._parked[0],
            parentFrameOrientation=[0, 0, 0, 1],
            childFrameOrientation=self._parked[1],
            **kw,
        )
        self.open_fingers()

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the hand's base: position (3,), quaternion xyzw (4,)."""
        pos, orn = self.scene.p.getBasePositionAndOrientation(self.body, **self.scene.kw)
        return np.asarray(pos), np.asarray(orn)

    def _place(self, pos, orn) -> None:
        p, kw = self.scene.p, self.scene.kw
        p.resetBasePositionAndOrientation(self.body, list(pos), list(orn), **kw)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], **kw)
        self._drive(pos, orn)

    def _drive(self, pos, orn) -> None:
        self.scene.p.changeConstraint(
            self.constraint,
            jointChildPivot=list(pos),
            jointChildFrameOrientation=list(orn),
            maxForce=self.cfg.hand_force,
            **self.scene.kw,
        )

    def _check_one(self, centre_T: np.ndarray, flipped: bool, full: bool = True,
                   finger: float = FINGER_OPEN) -> Reach:
        cfg = self.cfg
        z = centre_T[:3, 2]
        approach = _hand_path(centre_T, -cfg.pregrasp * z, cfg.approach_waypoints, self.depth)
        lift = _lift_path(centre_T, cfg.lift_height, cfg.lift_waypoints, self.depth)
        reach = Reach(
            centre_T=centre_T,
            flipped=flipped,
            reachable=True,
            collision_free=True,
            approach=approach,
            lift=lift,
            pos_err_mm=0.0,
            rot_err_deg=0.0,
            max_pos_err_mm=0.0,
            max_rot_err_deg=0.0,
            opening=2 * finger,
        )
        self.open_fingers(finger)
        n = len(approach)
        for k, (pos, orn) in enumerate(approach):
            self._place(pos, orn)
            hit = self._collisions()
            if hit:
                reach.collision_free = False
                reach.reason = f"collision at {k / (n - 1):.0%} of the approach with {hit}"
                break
        self.park()
        return reach

    def park(self) -> None:
        self._place(*self._parked)
        self.open_fingers()

    def start(self, reach: Reach) -> None:
        self._place(*reach.approach[0])
        self.open_fingers(reach.opening / 2.0)

    def _follow(self, poses: list, seconds: float, on_step=None) -> None:
        n = max(1, self.scene.steps(seconds))
        segs = len(poses) - 1
        for i in range(n):
            s = _smooth((i + 1) / n) * segs
            k = min(int(s), segs - 1)
            a = s - k
            (p0, q0), (p1, q1) = poses[k], poses[k + 1]
            pos = (1 - a) * np.asarray(p0) + a * np.asarray(p1)
            q = self.scene.p.getQuaternionSlerp(list(q0), list(q1), a)
            self._drive(pos, q)
            self.scene.step(1)
            if on_step is not None:
                on_step(i + 1)

    def approach(self, reach: Reach, seconds: float) -> None:
        self._follow(reach.approach, seconds)

    def lift(self, reach: Reach, seconds: float, on_step=None) -> None:
        self._follow(reach.approach[-1:] + reach.lift, seconds, on_step)


def make_robot(kind: str, scene: Scene, cfg: ControlConfig | None = None,
               gripper=None) -> _Robot:
    """``"arm"`` (the default of the protocol) or ``"floating"``; ``gripper`` a
    ``contract.gripper.GripperDescription`` for the floating hand (None: the Panda's)."""
    if kind == "arm":
        if gripper is not None and gripper.mesh != "franka_panda":
            raise ValueError(f"gripper {gripper.name!r}: the arm carries the Panda hand; "
                             "another gripper runs with the floating hand (--mode floating)")
        return PandaArm(scene, cfg)
    if kind == "floating":
        return FloatingHand(scene, cfg, gripper)
    raise ValueError(f"unknown robot mode {kind!r}; use 'arm' or 'floating'")
