"""Clutter trials and reachable approach cones: the pure geometry (numpy only).

A clutter trial (``--clutter``) puts 2 to K test objects on the table: the trial's
object (the target, at the single-object trial's own seeded pose) and neighbours drawn
from the run's other objects, placed without overlap. The camera renders the whole
scene; the cloud goes to the service in the camera's optical frame (OpenCV axes: ``+z``
forward, ``+y`` down) with ``target.mask_b64`` from the segmentation and ``up`` from
the camera pose (or, in a share of trials, without ``up``, to measure the service's
plane estimate). Returned poses come back in the camera frame and are mapped to the
world frame before the arm executes them.

Footprints are circles about the object frame's origin (the mesh rests on ``z = 0``
around it): two objects never overlap when their circles, plus ``gap``, do not. Circles
are conservative for long objects; what counts is that no two meshes touch at placement.

An approach cone (``--approach-cone``) asks for grasps whose approach (``+z`` of the
grasp frame, palm to object) lies within ``max_angle_deg`` of a direction from the
robot's side: horizontal from the robot base toward the object, tilted ``tilt_deg``
downward (default 90: straight down, which measured best).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from model.geometry import matrix_to_pose, pose_to_matrix

#: Tag of clutter runs in run names and trial keys: ``igsf+clutter``.
CLUTTER_TAG = "+clutter"
#: How a single-object trial may send its cloud (``TrialConfig.cloud_frame``): the
#: world frame, the camera's optical frame, or the whole scene in it.
CLOUD_FRAMES = ("world", "camera", "scene")
#: How far the hand opens before the approach (``TrialConfig.pregrasp``): to each grasp's
#: ``opening`` from the answer, or fully.
PREGRASP_MODES = ("service", "full")


@dataclass(frozen=True)
class ClutterConfig:
    """How a clutter scene is made and sent.

    objects : (low, high) objects on the table per trial, target included; the count is
        drawn uniformly per trial (capped by the run's objects)
    area_x, area_y : world-frame window (m) the neighbours' origins are drawn in
    gap : clearance (m) between footprint circles
    no_up_share : share of trials sent without ``up`` (the service estimates it)
    stride : keep every ``stride``-th pixel in u and v of the whole-scene render
    max_depth : drop pixels farther than this along the optical axis (m)
    disturbed : a neighbour that moved farther than this (m) counts as disturbed
    """

    objects: tuple[int, int] = (2, 5)
    area_x: tuple[float, float] = (0.35, 0.78)
    area_y: tuple[float, float] = (-0.3, 0.3)
    gap: float = 0.01
    no_up_share: float = 0.2
    stride: int = 2
    max_depth: float = 1.5
    disturbed: float = 0.02
    tries: int = 200

    def __post_init__(self) -> None:
        lo, hi = self.objects
        if not 2 <= lo <= hi:
            raise ValueError(f"ClutterConfig.objects must be (low, high) with 2 <= low <= high, "
                             f"got {self.objects}")
        for name in ("area_x", "area_y"):
            a, b = getattr(self, name)
            if not a < b:
                raise ValueError(f"ClutterConfig.{name} must be (low, high), got {(a, b)}")
        if not 0.0 <= self.no_up_share <= 1.0:
            raise ValueError(
                f"ClutterConfig.no_up_share must lie in [0, 1], got {self.no_up_share}"
            )
        if self.stride < 1:
            raise ValueError(f"ClutterConfig.stride must be >= 1, got {self.stride}")
        if not self.max_depth > 0 or self.gap < 0 or not self.disturbed > 0 or self.tries < 1:
            raise ValueError("ClutterConfig needs max_depth > 0, gap >= 0, disturbed > 0, "
                             "tries >= 1")


def parse_clutter(text: str) -> tuple[int, int]:
    """``"5"`` -> (2, 5); ``"3-4"`` -> (3, 4). ValueError for anything else."""
    try:
        lo, _, hi = text.partition("-")
        out = (2, int(lo)) if not hi else (int(lo), int(hi))
    except ValueError:
        raise ValueError(
            f"--clutter wants K or LOW-HIGH (objects per scene), got {text!r}"
        ) from None
    if not 2 <= out[0] <= out[1]:
        raise ValueError(f"--clutter wants 2 <= LOW <= HIGH objects per scene, got {text!r}")
    return out


def stream(seed: int, index: int) -> np.random.Generator:
    """A generator of its own for one use of a trial's seed, so that drawing for it does
    not shift the trial's main stream."""
    return np.random.default_rng([int(seed), int(index)])


def choose_neighbours(seed: int, target: str, pool: Sequence[str],
                      objects: tuple[int, int]) -> list[str]:
    """The neighbours of one clutter trial: ``n - 1`` distinct entries of ``pool`` other
    than ``target``, with ``n`` uniform in ``objects`` (capped by the pool). Entries are
    whatever names ``pool`` holds (object folders). Deterministic for a seed and pool."""
    others = [p for p in pool if p != target]
    if not others:
        raise ValueError("a clutter trial needs at least two objects in the run")
    rng = stream(seed, 1)
    n = int(rng.integers(objects[0], objects[1] + 1))
    k = min(n - 1, len(others))
    pick = rng.choice(len(others), size=k, replace=False)
    return [others[i] for i in pick]


def sends_up(seed: int, no_up_share: float) -> bool:
    """Whether a clutter trial sends ``up`` (else the service estimates it)."""
    return bool(stream(seed, 2).random() >= no_up_share)


def footprint_radius(vertices: np.ndarray) -> float:
    """Radius (m) of the circle about the object frame's origin that holds the mesh's
    ``vertices (V, 3)`` seen from above."""
    v = np.asarray(vertices, dtype=np.float64)
    return float(np.linalg.norm(v[:, :2], axis=1).max())


def place_neighbours(
    rng: np.random.Generator,
    target_xy: Sequence[float],
    target_radius: float,
    radii: Sequence[float],
    cfg: ClutterConfig,
) -> list[Optional[tuple[float, float, float]]]:
    """``(x, y, yaw)`` for each neighbour of footprint radius ``radii[i]``, drawn in the
    config's area so that no two footprints (the target's included) come within
    ``cfg.gap``; None for a neighbour that found no free spot in ``cfg.tries`` draws."""
    placed = [(np.asarray(target_xy, dtype=np.float64), float(target_radius))]
    out: list[Optional[tuple[float, float, float]]] = []
    for r in radii:
        spot = None
        for _ in range(cfg.tries):
            xy = np.array([rng.uniform(*cfg.area_x), rng.uniform(*cfg.area_y)])
            if all(np.linalg.norm(xy - c) >= r + rc + cfg.gap for c, rc in placed):
                spot = xy
                break
        if spot is None:
            out.append(None)
            continue
        yaw = float(rng.uniform(-np.pi, np.pi))
        placed.append((spot, float(r)))
        out.append((float(spot[0]), float(spot[1]), yaw))
    return out


# ------------------------------------------------------------------ frames
def points_to_camera(points: np.ndarray, camera_T: np.ndarray) -> np.ndarray:
    """World points ``(P, 3)`` into the camera's optical frame (``camera_T (4, 4)``
    camera-to-world, OpenCV axes). Returns ``(P, 3)`` float64."""
    t = np.asarray(camera_T, dtype=np.float64)
    return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - t[:3, 3]) @ t[:3, :3]


def direction_to_camera(direction: np.ndarray, camera_T: np.ndarray) -> np.ndarray:
    """A world direction ``(3,)`` in the camera's optical frame."""
    return np.asarray(camera_T, dtype=np.float64)[:3, :3].T @ np.asarray(direction, np.float64)


def poses_to_world(poses: np.ndarray, camera_T: np.ndarray) -> np.ndarray:
    """Grasp poses ``(K, 7)`` ``[x, y, z, qw, qx, qy, qz]`` in the camera's optical frame
    to the world frame; ``(K, 7)`` float64."""
    t = np.asarray(camera_T, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    return np.array([matrix_to_pose(t @ pose_to_matrix(p)) for p in poses]).reshape(-1, 7)


def poses_to_camera(poses: np.ndarray, camera_T: np.ndarray) -> np.ndarray:
    """The inverse of :func:`poses_to_world`."""
    return poses_to_world(poses, np.linalg.inv(np.asarray(camera_T, dtype=np.float64)))


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (degrees) between two directions ``(3,)``."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


# ------------------------------------------------------------------ approach cones
@dataclass(frozen=True)
class ApproachCone:
    """Grasps the arm can reach: the cone's axis is horizontal from the robot base toward
    the object, tilted ``tilt_deg`` downward; ``max_angle_deg`` is its half-angle. The
    default, straight down (90), did best of the axes measured (docs/results.md): the arm
    misses near-horizontal approaches from either side, not those from the far side."""

    max_angle_deg: float
    tilt_deg: float = 90.0

    def __post_init__(self) -> None:
        if not 0.0 < self.max_angle_deg <= 180.0:
            raise ValueError(f"ApproachCone.max_angle_deg must lie in (0, 180], "
                             f"got {self.max_angle_deg}")
        if not 0.0 <= self.tilt_deg <= 90.0:
            raise ValueError(f"ApproachCone.tilt_deg must lie in [0, 90], got {self.tilt_deg}")

    def direction(self, robot_base: Sequence[float], obj: Sequence[float]) -> np.ndarray:
        """The cone's axis ``(3,)``, world frame, unit, for an object at ``obj (3,)``."""
        h = np.asarray(obj, np.float64)[:2] - np.asarray(robot_base, np.float64)[:2]
        n = np.linalg.norm(h)
        h = h / n if n > 1e-9 else np.array([1.0, 0.0])
        t = math.radians(self.tilt_deg)
        return np.array([math.cos(t) * h[0], math.cos(t) * h[1], -math.sin(t)])
