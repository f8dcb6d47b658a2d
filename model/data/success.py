"""The one rule that decides whether a simulated grasp succeeded.

Label physics (``physics.py``: a floating hand lifts and shakes the object) and the
benchmark harness (``sim_harness/trial.py``: a Panda arm lifts and holds it) measure the
same quantities at the end of a grasp and hand them to :func:`judge_grasp`:

- ``held``: both fingers still touch the object.
- ``lifted_level``: held, the object rose at least ``level_fraction`` (95 %) of the
  hand's rise, and it turned in the hand by at most ``max_turn_deg``. The turn is the
  object's rotation *relative to the hand* from closing to the end, so a label shake that
  turns hand and object together does not count, while an object that swings on the
  finger pads does.
- ``touched``: each finger's dominant contact region at closing (the region carrying
  the largest total normal force over that finger's contact points).

Why 20° for the turn: a held object settles on the pads by a few degrees (pad
compliance, solver creep), while one whose gravity torque beats the pads' torsional
friction swings on them; 20° is also about the tilt at which a full cup starts to spill,
so a grasp that turns more has not served pour or drink however high it rose. The
measured spread of turns is in docs/design.md §6.

Quaternions here are PyBullet's ``[x, y, z, w]`` (what both simulators hand over).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Optional, Sequence

import numpy as np

from .regions import NO_REGION


@dataclass(frozen=True)
class SuccessRule:
    """Thresholds of :func:`judge_grasp`.

    level_fraction : the object's rise over the hand's rise that counts as lifted
    max_turn_deg : the largest turn of the object in the hand that counts as level
    min_rise : an absolute rise (m) the object must also reach, when given (the harness
        asks for its 0.1 m lift less the 5 mm IK tolerance, as it always has)
    """

    level_fraction: float = 0.95
    max_turn_deg: float = 20.0
    min_rise: Optional[float] = None

    def __post_init__(self) -> None:
        if not 0.0 < self.level_fraction <= 1.0:
            raise ValueError(
                f"SuccessRule.level_fraction must lie in (0, 1], got {self.level_fraction}")
        if not 0.0 < self.max_turn_deg <= 180.0:
            raise ValueError(
                f"SuccessRule.max_turn_deg must lie in (0, 180], got {self.max_turn_deg}")
        if self.min_rise is not None and self.min_rise < 0:
            raise ValueError(f"SuccessRule.min_rise must be >= 0, got {self.min_rise}")


#: The rule every label and every harness trial is judged by.
DEFAULT_RULE = SuccessRule()


@dataclass(frozen=True)
class GraspOutcome:
    """What :func:`judge_grasp` decided, with the measurements it decided from.

    touched : (2,) region index per finger (finger 0 on the grasp's ``+x``), -1 for none
    rise, hand_rise : metres the object's centre of mass and the hand rose
    turn_deg : the object's turn in the hand from closing to the end (degrees)
    """

    held: bool
    lifted_level: bool
    rise: float
    hand_rise: float
    turn_deg: float
    touched: tuple[int, int]

    @property
    def success(self) -> bool:
        return self.lifted_level

    def as_dict(self) -> dict:
        d = asdict(self)
        d["touched"] = [int(r) for r in self.touched]
        return d


def touched_regions_from_contacts(finger: np.ndarray, regions: np.ndarray,
                                  normal_force: np.ndarray | None = None) -> np.ndarray:
    """The region each finger touches: per finger, the region carrying the largest total
    normal force over its contact points (the most points when forces are not given).

    Shapes: finger (C,) int in {0, 1} (0 = ``+x`` finger), regions (C,) int region index
    of each contact, normal_force (C,) float. Returns (2,) int64, ``NO_REGION`` (-1) for
    a finger without contacts.
    """
    finger = np.asarray(finger, dtype=np.int64).reshape(-1)
    regions = np.asarray(regions, dtype=np.int64).reshape(-1)
    if normal_force is None:
        w = np.ones(len(finger))
    else:
        w = np.asarray(normal_force, dtype=np.float64).reshape(-1)
    if not (len(finger) == len(regions) == len(w)):
        raise ValueError("finger, regions and normal_force must have the same length")
    out = np.full(2, NO_REGION, dtype=np.int64)
    for k in (0, 1):
        sel = (finger == k) & (regions >= 0)
        if not sel.any():
            continue
        r = regions[sel]
        # Zero-force contacts still count as touching: add a tiny weight per point.
        score = np.bincount(r, weights=np.maximum(w[sel], 0.0) + 1e-9)
        out[k] = int(np.argmax(score))
    return out


def _quat_xyzw_to_matrix(q: Sequence[float]) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def turn_in_hand_deg(hand_q0: Sequence[float], obj_q0: Sequence[float],
                     hand_q1: Sequence[float], obj_q1: Sequence[float]) -> float:
    """Degrees the object turned relative to the hand between two instants, from the
    world orientations (xyzw) of hand and object at each."""
    return turn_in_hand(hand_q0, obj_q0, hand_q1, obj_q1)[0]


def turn_in_hand(hand_q0: Sequence[float], obj_q0: Sequence[float],
                 hand_q1: Sequence[float], obj_q1: Sequence[float]) -> tuple[float, np.ndarray]:
    """:func:`turn_in_hand_deg` and the turn's axis ``(3,)``, a unit vector in the hand's
    frame (zeros for no turn): the rotation that takes the object's orientation in the
    hand at the first instant to the one at the second."""
    rel0 = _quat_xyzw_to_matrix(hand_q0).T @ _quat_xyzw_to_matrix(obj_q0)
    rel1 = _quat_xyzw_to_matrix(hand_q1).T @ _quat_xyzw_to_matrix(obj_q1)
    d = rel1 @ rel0.T  # in the hand's frame
    c = (np.trace(d) - 1.0) / 2.0
    axis = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-9:  # no turn, or (numerically) a half turn: the axis from d + I
        if c > 0:
            axis = np.zeros(3)
        else:
            m = d + np.eye(3)
            axis = m[:, int(np.argmax(np.linalg.norm(m, axis=0)))]
            axis = axis / np.linalg.norm(axis)
    else:
        axis = axis / n
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))), axis


def judge_grasp(
    *,
    touching_both: bool,
    object_rise: float,
    hand_rise: float,
    turn_deg: float,
    finger: np.ndarray,
    regions: np.ndarray,
    normal_force: np.ndarray | None = None,
    rule: SuccessRule = DEFAULT_RULE,
) -> GraspOutcome:
    """Judge one simulated grasp.

    touching_both : both fingers touch the object at the end
    object_rise, hand_rise : metres the object's centre of mass and the hand rose from
        closing to the end
    turn_deg : the object's turn in the hand over the same span (:func:`turn_in_hand_deg`)
    finger, regions, normal_force : (C,) the finger-object contacts at closing (finger 0
        or 1, region index, normal force), as for :func:`touched_regions_from_contacts`
    """
    touched = touched_regions_from_contacts(finger, regions, normal_force)
    held = bool(touching_both)
    risen = hand_rise > 0 and object_rise >= rule.level_fraction * hand_rise
    if rule.min_rise is not None:
        risen = risen and object_rise >= rule.min_rise
    level = bool(held and risen and turn_deg <= rule.max_turn_deg)
    return GraspOutcome(held, level, float(object_rise), float(hand_rise), float(turn_deg),
                        (int(touched[0]), int(touched[1])))
