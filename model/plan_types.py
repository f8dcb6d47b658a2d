"""What goes into and comes out of the planner (``PlanItem``, ``PlanOutput``): NumPy only,
so that a process that only passes them on (the service in front of its planner workers)
never imports torch. ``model.planner`` re-exports both."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .data.regions import REGIONS


@dataclass
class PlanItem:
    """One request. ``points (M, 3) float32`` in the sender's frame; ``up (3,)`` the
    direction opposite gravity in that frame (None: estimated from the scene's dominant
    plane when ``target`` is given, else ``+z``); the planner plans in a frame where it
    is ``+z`` and answers in the sender's. ``target (T,)`` int: the indices of the object
    to grasp when ``points`` is a scene (the rest are obstacles); ``approach``
    ``(direction (3,), max_angle_deg)``: only grasps approaching within that cone;
    ``reach`` ``(robot, base (4, 4))``: only grasps that robot's arm reaches from its
    base pose (base-to-sender transform; :mod:`model.reach`).
    ``refine`` turns the task-conditioned refinement off when False. ``gripper`` is the
    name of a gripper the planner hosts, or a ``contract.gripper.GripperDescription``
    (None: the planner's default hand, the Panda's); its geometry drives the collision
    and width checks and ``base_transforms`` (docs/design.md §2.1).

    ``mode`` is a research setting: ``igsf`` (the default) is the full model, the others
    are the paper's baselines (:mod:`model.baselines`), kept for the benchmark; a robot
    wants the default."""

    points: np.ndarray
    task: str
    num_grasps: int = 10
    refine: bool = True
    mode: str = "igsf"
    return_affordance: bool = True
    up: Optional[np.ndarray] = None
    target: Optional[np.ndarray] = None
    approach: Optional[tuple] = None
    reach: Optional[tuple] = None
    gripper: Optional[Any] = None


@dataclass
class PlanOutput:
    """Ranked grasps, best first, all in the frame of the input cloud.

    poses : (K, 7) float64, [x, y, z, qw, qx, qy, qz], grasp centres
    base_transforms : (K, 4, 4) transforms of the gripper's base (the Panda's: ACRONYM's)
    widths, stability, affordance, scores : (K,) float64
    openings : (K,) float64, how far to open the hand before approaching (m; the
        fingers clear the cloud by 1 cm on the way in, else the largest opening)
    contact_angles : (K,) float64, degrees between the closing axis and the observed
        surface at the contacts (``model.contacts``); ``scores`` of the ``igsf`` mode are
        ``S + λA − γθ`` with it (``model.pipeline.ranking``), a baseline's its own
    refined, collision_free, inside : (K,) bool
    points : (N, 3) float32, the downsampled cloud the maps refer to
    task_map : (N,) float32; region_probs : (N, R) float32 or None
    timings : milliseconds per stage
    up : (3,) the unit up the plan used, input frame; up_source ``given``, ``estimated``
        (from the scene's plane) or ``default`` (``+z``)
    """

    poses: np.ndarray
    base_transforms: np.ndarray
    widths: np.ndarray
    stability: np.ndarray
    affordance: np.ndarray
    scores: np.ndarray
    refined: np.ndarray
    collision_free: np.ndarray
    inside: np.ndarray
    points: Optional[np.ndarray]
    task_map: Optional[np.ndarray]
    region_probs: Optional[np.ndarray]
    region_names: tuple[str, ...] = REGIONS
    timings: dict = field(default_factory=dict)
    reason: Optional[str] = None
    contact_angles: Optional[np.ndarray] = None
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    up_source: str = "default"
    openings: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return len(self.poses)


def empty_output(reason: str, points=None, task_map=None, region_probs=None,
                 timings=None) -> PlanOutput:
    """No grasps, with the reason why."""
    z = np.zeros(0)
    return PlanOutput(np.zeros((0, 7)), np.zeros((0, 4, 4)), z, z, z, z, z.astype(bool),
                      z.astype(bool), z.astype(bool), points, task_map, region_probs,
                      timings=timings or {}, reason=reason, contact_angles=z.copy(),
                      openings=z.copy())
