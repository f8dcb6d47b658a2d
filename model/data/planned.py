"""Planner rows: the planner's own best grasps on training views, verified in the label
physics, so that the held judgement and the contact stream learn to tell apart the
grasps they actually have to choose between.

The labelled candidates (``grasps.h5``) are antipodal samples spread over the whole
object; the planner's top grasps on a view are a narrow, hard slice of that space (all
on the task's region, most of them plausible). A judgement trained on the first sorts
the second poorly. :func:`plan_object` runs a planner on some of an object's views as
the benchmark would see them (the cloud placed on the harness's table in front of the
robot, a task per view), keeps its ``grasps`` best answers and verifies each in the label
physics (``physics.verify_grasps``, the shared success rule). The rows are written to
``planned.npz`` in the object folder (object frame), stamped with the planner that made
them (:func:`planner_identity`: its weights, card and the files the card names) and the
settings, so a rerun with the same planner and settings skips the object.
``GraspViewDataset(held_planned=P)`` mixes up to ``P`` of a view's rows into its held
items.

Deterministic for an object folder, weights and settings (the placements derive from
the object's seed; the planner and the physics are deterministic).
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .regions import NO_REGION

__all__ = ["PLANNED_FILE", "PlannedConfig", "has_robust", "load_planned", "plan_object",
           "planned_is_fresh", "planner_identity", "robust_replays"]

PLANNED_FILE = "planned.npz"
FORMAT_VERSION = 2  # 2: the stamp identifies the planner (weights, card, named files)

#: Where the harness stands objects (``sim_harness.scene.SceneConfig``: the robot's base
#: at the origin, the table top at z = 0.4 m) and how its camera looks at them (the
#: azimuth from the object -> robot direction), so the planner meets a view in the same
#: frame as in a trial.
HARNESS_X = (0.45, 0.62)
HARNESS_Y = (-0.15, 0.15)
HARNESS_TABLE_Z = 0.4
HARNESS_AZIMUTH_DEG = 120.0

#: Robust replays (:func:`robust_replays`): each row's pose shaken in its own frame by a
#: normal offset of this standard deviation per axis (m) and a turn about a random axis
#: of this standard deviation per component (degrees): a view's depth noise and a
#: planner's few-millimetre errors, the scale at which the label physics' outcome flips.
ROBUST_POS_SIGMA = 0.002
ROBUST_ROT_SIGMA_DEG = 2.0


@dataclass(frozen=True)
class PlannedConfig:
    """views : views per object (spread evenly over the folder's views); grasps : the
    planner's best answers kept per view; tasks : the tasks cycled over the views."""

    views: int = 4
    grasps: int = 16
    tasks: tuple[str, ...] = ("pour", "handover", "drink", "lift", "grasp")

    def __post_init__(self) -> None:
        if self.views < 1:
            raise ValueError(f"PlannedConfig.views must be >= 1, got {self.views}")
        if not 1 <= self.grasps <= 64:
            raise ValueError(f"PlannedConfig.grasps must lie in 1..64, got {self.grasps}")
        if not self.tasks:
            raise ValueError("PlannedConfig.tasks must name at least one task")


def harness_placement(camera_T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Object-to-world ``(4, 4)``: the object on the harness's table, turned about ``z``
    so that the view's camera looks at it from within the harness's azimuth range."""
    o = np.array([rng.uniform(*HARNESS_X), rng.uniform(*HARNESS_Y), HARNESS_TABLE_Z])
    towards_robot = np.arctan2(-o[1], -o[0])
    want = towards_robot + np.deg2rad(rng.uniform(-HARNESS_AZIMUTH_DEG, HARNESS_AZIMUTH_DEG))
    eye = np.asarray(camera_T, np.float64)[:3, 3]
    have = np.arctan2(eye[1], eye[0])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", want - have).as_matrix()
    T[:3, 3] = o
    return T


def _view_choice(n_views: int, k: int) -> np.ndarray:
    k = min(k, n_views)
    return np.unique(np.round(np.linspace(0, n_views, k, endpoint=False)).astype(int))


def plan_object(folder: str | Path, planner, *, config: PlannedConfig | None = None,
                sim=None) -> dict[str, np.ndarray]:
    """The planner rows of one object folder (it holds ``views.npz`` and its convex
    pieces can be built): per row ``view`` int, ``task`` int (index in
    ``config.tasks``), ``rank`` int, ``centre (3,)``, ``rot (3, 3)`` (object frame),
    ``width`` (the planner's), ``label`` bool (held and lifted level), ``touched (2,)``
    regions, ``rise_ratio``, ``turn_deg``. ``sim`` is the label physics'
    ``SimConfig`` (default: the labels')."""
    from ..geometry import pose_to_matrix
    from .mesh import LabelledObject
    from .physics import convex_pieces, verify_grasps
    from .views import VIEWS_FILE

    cfg = config or PlannedConfig()
    folder = Path(folder)
    seed = int(json.loads((folder / "object.json").read_text())["seed"])
    with np.load(folder / VIEWS_FILE) as z:
        pts, offsets, cams = z["points"], z["offsets"], z["camera_T"]
    rows: dict[str, list] = {k: [] for k in ("view", "task", "rank", "T", "width")}
    rng = np.random.default_rng([seed, 7])
    for j, v in enumerate(_view_choice(len(offsets) - 1, cfg.views)):
        p = np.asarray(pts[offsets[v]:offsets[v + 1]], np.float64)
        place = harness_placement(cams[v], rng)
        if len(p) < 64:
            continue
        task_i = (seed + j) % len(cfg.tasks)
        world = p @ place[:3, :3].T + place[:3, 3]
        try:
            out = planner.plan(world.astype(np.float32), cfg.tasks[task_i],
                               num_grasps=cfg.grasps, return_affordance=False)
        except ValueError:
            continue
        if len(out.poses) == 0:
            continue
        T = np.linalg.inv(place)[None] @ pose_to_matrix(np.asarray(out.poses, np.float64))
        k = len(T)
        rows["view"].append(np.full(k, v))
        rows["task"].append(np.full(k, task_i))
        rows["rank"].append(np.arange(k))
        rows["T"].append(T)
        rows["width"].append(np.asarray(out.widths, np.float64))
    if not rows["T"]:
        return _empty()
    T = np.concatenate(rows["T"])
    obj = LabelledObject.load(folder)
    res = verify_grasps(obj, convex_pieces(obj, folder), T, seed=seed, config=sim)
    ratio = res.rise / np.maximum(res.hand_rise, 1e-9)
    return {"view": np.concatenate(rows["view"]).astype(np.int64),
            "task": np.concatenate(rows["task"]).astype(np.int64),
            "rank": np.concatenate(rows["rank"]).astype(np.int64),
            "centre": T[:, :3, 3], "rot": T[:, :3, :3],
            "width": np.concatenate(rows["width"]),
            "label": np.asarray(res.object_in_gripper, bool),
            "touched": np.asarray(res.touched_regions, np.int64),
            "rise_ratio": ratio, "turn_deg": np.asarray(res.turn_deg, np.float64)}


def robust_replays(folder: str | Path, rows: dict[str, np.ndarray], k: int, *,
                   sim=None) -> dict[str, np.ndarray]:
    """``k`` replays of every row of ``rows`` (:func:`plan_object`'s, object frame) in the
    label physics, each pose shaken (``ROBUST_POS_SIGMA``, ``ROBUST_ROT_SIGMA_DEG``, in
    the grasp's frame; seeded by the object): ``robust_label (N, k)`` held and lifted
    level, ``robust_touched (N, k, 2)`` the fingers' regions. Deterministic."""
    from .mesh import LabelledObject
    from .physics import convex_pieces, verify_grasps

    folder = Path(folder)
    n = len(rows["label"])
    if n == 0 or k < 1:
        return {"robust_label": np.zeros((n, max(k, 0)), bool),
                "robust_touched": np.full((n, max(k, 0), 2), NO_REGION, np.int64)}
    seed = int(json.loads((folder / "object.json").read_text())["seed"])
    rng = np.random.default_rng([seed, 13])
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rows["rot"], rows["centre"]
    shaken = np.tile(np.eye(4), (n * k, 1, 1))
    shaken[:, :3, :3] = Rotation.from_rotvec(
        rng.normal(size=(n * k, 3)) * np.radians(ROBUST_ROT_SIGMA_DEG)).as_matrix()
    shaken[:, :3, 3] = rng.normal(size=(n * k, 3)) * ROBUST_POS_SIGMA
    poses = np.repeat(T, k, axis=0) @ shaken
    obj = LabelledObject.load(folder)
    res = verify_grasps(obj, convex_pieces(obj, folder), poses, seed=seed, config=sim)
    return {"robust_label": np.asarray(res.object_in_gripper, bool).reshape(n, k),
            "robust_touched": np.asarray(res.touched_regions, np.int64).reshape(n, k, 2)}


def has_robust(folder_or_rows: str | Path | dict | None, k: int) -> bool:
    """``planned.npz`` (a folder's, or its rows as :func:`load_planned` gave them) holds
    ``k`` robust replays per row."""
    rows = (folder_or_rows if folder_or_rows is None or isinstance(folder_or_rows, dict)
            else load_planned(folder_or_rows))
    return rows is not None and "robust_label" in rows and rows["robust_label"].shape[1:] == (k,)


def _empty() -> dict[str, np.ndarray]:
    return {"view": np.zeros(0, np.int64), "task": np.zeros(0, np.int64),
            "rank": np.zeros(0, np.int64), "centre": np.zeros((0, 3)),
            "rot": np.zeros((0, 3, 3)), "width": np.zeros(0), "label": np.zeros(0, bool),
            "touched": np.full((0, 2), NO_REGION, np.int64), "rise_ratio": np.zeros(0),
            "turn_deg": np.zeros(0)}


def planner_identity(weights: str | Path) -> str:
    """What makes a weights file's planner plan as it does, as one sha256: the weights,
    their card's ``planner`` section and every file it names beside them (the crop
    judgement, the reach models). A change of the card or of a named file makes an
    object's rows stale."""
    import hashlib

    from ..weights import read_card, sha256_of

    weights = Path(weights)
    section = read_card(weights).get("planner") or {}
    named = [section.get("crop_judge")] + list((section.get("reach_models") or {}).values())
    files = {}
    for f in named:
        if isinstance(f, str):
            path = Path(f) if Path(f).is_absolute() else weights.parent / f
            files[f] = sha256_of(path) if path.is_file() else None
    text = json.dumps({"weights": sha256_of(weights), "planner": section, "files": files},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _stamp(identity: str, config: PlannedConfig) -> str:
    return json.dumps({"format_version": FORMAT_VERSION, "sha256": identity,
                       "config": asdict(config)}, sort_keys=True)


def save_planned(folder: str | Path, rows: dict[str, np.ndarray], identity: str,
                 config: PlannedConfig, seconds: float = 0.0) -> Path:
    """Write ``planned.npz`` atomically (a temporary file renamed into place)."""
    folder = Path(folder)
    out = folder / PLANNED_FILE
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".planned-", suffix=".npz")
    os.close(fd)
    try:
        np.savez_compressed(tmp, stamp=np.array(_stamp(identity, config)),
                            seconds=np.array(seconds), **rows)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def planned_is_fresh(folder: str | Path, identity: str, config: PlannedConfig) -> bool:
    """``planned.npz`` exists and was made by the planner of this ``identity``
    (:func:`planner_identity`) with these settings."""
    path = Path(folder) / PLANNED_FILE
    if not path.is_file():
        return False
    try:
        with np.load(path) as z:
            return str(z["stamp"]) == _stamp(identity, config)
    except (OSError, ValueError, KeyError):
        return False


def load_planned(folder: str | Path) -> dict[str, np.ndarray] | None:
    """The rows of ``planned.npz`` (as :func:`plan_object` returns them), or None."""
    path = Path(folder) / PLANNED_FILE
    if not path.is_file():
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files if k not in ("stamp", "seconds")}
