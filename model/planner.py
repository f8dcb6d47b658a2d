"""The planner: a raw cloud of any size in any frame + a task in, ranked feasible grasps
out. No HTTP here; the service and the benchmarks wrap it.

:meth:`Planner.plan_batch` runs the stages of :mod:`model.pipeline` top to bottom
(docs/design.md §5): preprocess (finite points, FPS to the network's N points, centred)
→ network (one forward pass for the whole batch) → candidates (the task map from the
ontology; per grasp ``S(G)``, ``A(G)`` = mean task affordance between the finger pads,
and ``θ(G)`` when it is ranked) → ranking (``S + λA − γθ``, eq. 5 and the antipodal
term of ``model.contacts``) → refinement (deterministic, toward the task region) →
feasibility (collision, inside the hull, above the support; distinct grasps) → response
(back to the cloud's frame). The default ``antipodal_weight=0`` is the paper's
``S + λA``; θ of the returned grasps is reported either way.

``PlanItem.mode`` is a research setting: ``igsf`` (the default) is the full model; the
paper's baselines (``stability_only``, ``affordance_only``, ``random``) live in
:mod:`model.baselines` and replace the candidates and ranking stages.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from contract.limits import MAX_GRASPS, MIN_GRASPS
from contract.scene import SceneError, select_target, unit_vector

from .baselines import BASELINES
from .geometry import HAND_DEPTH
from .gripper import Gripper, PandaHand, build_gripper
from .pipeline import NetworkOutput, Prepared, Recipe
from .pipeline.candidates import judge_best, make_scene, network_candidates, within_opening
from .crop_judge import CROP_POOL, HEADS
from .pipeline.feasibility import (SLIP_FLOOR, penalise_slip, rerank_by_crop,
                                   seat_below_top, select_feasible, select_unfiltered)
from .pipeline.network import run_network
from .pipeline.frame import SceneFrame, scene_frame
from .pipeline.preprocess import degenerate_reason, prepare
from .pipeline.ranking import (
    ANTIPODAL_WEIGHT,
    CONTACT_HEAD_WEIGHT,
    HELD_WEIGHT,
    CONTACT_WEIGHT,
    DEFAULT_LAM,
    full_scorer,
    rank,
)
from .pipeline.refinement import refine_and_check
from .pipeline.response import to_output
from .plan_types import PlanItem, PlanOutput, empty_output
from .reach import ROBOTS
from .refine import COLLISION_MARGIN

__all__ = ["ANTIPODAL_WEIGHT", "DEFAULT_LAM", "MAX_GRASPS", "MODES", "PlanItem",
           "PlanOutput", "Planner"]

#: The full model: the network's candidates, ranked by ``S + λA + μA_c − γθ``, refined.
FULL = Recipe("igsf", "the full model: S + λA + μA_c − γθ, refined toward the task region",
              refine=True)
#: The full model ranked as the paper ranks (``S + λA``: no contact affordance, no contact
#: angle), for the paired ranking ablation.
PAPER_RANKING = Recipe("igsf_paper", "the full model ranked by the paper's S + λA, refined",
                       refine=True)
#: Every mode, the full model first.
RECIPES: dict[str, Recipe] = {FULL.name: FULL, PAPER_RANKING.name: PAPER_RANKING,
                              **BASELINES}
MODES = tuple(RECIPES)


def _flag(what: str, value) -> bool:
    """A planner setting that is true or false (a JSON boolean in a card), as a bool;
    ValueError naming ``what`` for anything else."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{what} must be true or false, got {value!r}")
    return bool(value)


def _is_number(value) -> bool:
    """Whether a planner setting is a real number (a JSON number in a card), not a bool."""
    return isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)


def _optional_in(what: str, value, low: float, high: float,
                 low_open: bool = False) -> Optional[float]:
    """A planner setting that is null or a number in ``[low, high]`` (``(low, high]``
    with ``low_open``; a JSON number in a card), as None or a float; ValueError naming
    ``what`` for anything else."""
    if value is None:
        return None
    ok = _is_number(value) and (low < value if low_open else low <= value) and value <= high
    if not ok:
        raise ValueError(f"{what} must lie in {'(' if low_open else '['}{low:g}, {high:g}] "
                         f"or be null, got {value!r}")
    return float(value)


def _task_weights(what: str, value, tasks) -> dict[str, float]:
    """A planner setting that is null or an object of task names to finite numbers
    >= 0 (a JSON object in a card), as a dict; ValueError naming ``what`` for anything
    else."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be an object of task names to weights or null, got "
                         f"{value!r}")
    _known_tasks(what, value, tasks)
    out = {}
    for task, w in value.items():
        if not (_is_number(w) and np.isfinite(w) and w >= 0):
            raise ValueError(f"{what}: the weight of {task!r} must be a finite number >= 0, "
                             f"got {w!r}")
        out[task] = float(w)
    return out


def _tasks(what: str, value, tasks) -> Optional[frozenset]:
    """A planner setting that is null or a list of task names (a JSON array in a card),
    as None or a frozenset; ValueError naming ``what`` for anything else."""
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not all(isinstance(t, str) for t in value):
        raise ValueError(f"{what} must be a list of task names or null, got {value!r}")
    _known_tasks(what, value, tasks)
    return frozenset(value)


def _known_tasks(what: str, names, tasks) -> None:
    """ValueError naming ``what`` and the first of ``names`` that is not one of ``tasks``."""
    unknown = [t for t in names if t not in tasks]
    if unknown:
        raise ValueError(f"{what}: unknown task {unknown[0]!r}; known tasks: "
                         f"{', '.join(tasks)}")


def _regions(what: str, value) -> Optional[frozenset]:
    """A planner setting that is null or a list of region names (a JSON array in a card),
    as None or a frozenset; ValueError naming ``what`` for anything else."""
    from .data.regions import REGIONS

    if value is None:
        return None
    if (not isinstance(value, (list, tuple)) or not value
            or not all(isinstance(r, str) and r in REGIONS for r in value)):
        raise ValueError(f"{what} must be a non-empty list of regions ({', '.join(REGIONS)}) "
                         f"or null, got {value!r}")
    return frozenset(value)


def _weight(what: str, value) -> float:
    """A planner setting that is a finite number >= 0 (a JSON number in a card), as a
    float; ValueError naming ``what`` for anything else."""
    if not (_is_number(value) and np.isfinite(value) and value >= 0):
        raise ValueError(f"{what} must be a finite number >= 0, got {value!r}")
    return float(value)


def _pool(what: str, value) -> int:
    """A planner setting that counts feasible answers, an integer in ``1..4 *
    MAX_GRASPS`` (a JSON number in a card), as an int; ValueError naming ``what`` for
    anything else."""
    if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool)
            and 1 <= value <= MAX_GRASPS * 4):
        raise ValueError(f"{what} must be an integer in 1..{MAX_GRASPS * 4}, got {value!r}")
    return int(value)


def _clearance(what: str, value) -> float:
    """A planner setting in metres within [0, 0.02] (a JSON number in a card), as a
    float; ValueError naming ``what`` for anything else."""
    if not (_is_number(value) and np.isfinite(value) and 0 <= value <= 0.02):
        raise ValueError(f"{what} must lie in [0, 0.02], got {value!r}")
    return float(value)


def _reach_models(models: Optional[dict]) -> dict:
    """``reach_models`` (robot -> weights file or ``ReachModel``) loaded, each robot one
    of ``model.reach.ROBOTS``; ValueError naming the setting otherwise. Robots it leaves
    out use their shipped model."""
    from .reach import ROBOTS, ReachModel, load_reach_model

    if models is None:
        return {}
    if not isinstance(models, dict):
        raise ValueError(f"reach_models (robot -> reach model weights) must be a mapping, "
                         f"got {models!r}")
    out = {}
    for robot, m in models.items():
        if robot not in ROBOTS:
            raise ValueError(f"reach_models: unknown robot {robot!r}; known: "
                             f"{', '.join(ROBOTS)}")
        out[robot] = m if isinstance(m, ReachModel) else load_reach_model(m)
    return out


class Planner:
    """Wraps a trained ``IGSF`` network, the ontology and the grippers it plans for.

    ``hand`` is the default gripper (the Panda hand); ``grippers`` (name ->
    ``contract.gripper.GripperDescription``, default the built-in ones) are those a
    request may name in ``PlanItem.gripper``. Each is built on first use and kept."""

    def __init__(self, net, *, ontology=None, device: str = "cpu", info: Optional[dict] = None,
                 lam: float = DEFAULT_LAM, candidates_per_request: int = 32,
                 hand: Optional[Gripper] = None, num_queries: Optional[int] = None,
                 antipodal_weight: float = ANTIPODAL_WEIGHT,
                 contact_weight: float = CONTACT_WEIGHT,
                 contact_head_weight: float = CONTACT_HEAD_WEIGHT,
                 held_weight: float = HELD_WEIGHT,
                 joint_ranking: bool = False,
                 judge_top_k: Optional[int] = None,
                 collision_margin: float = COLLISION_MARGIN,
                 finger_clearance: float = 0.0,
                 inside_margin: float = 0.0,
                 rim_seat: float = 0.0,
                 slip_weight: float = 0.0,
                 slip_floor: float = SLIP_FLOOR,
                 slip_targets: Optional[list] = ("body",),
                 slip_pool: Optional[int] = None,
                 mirror_hidden: bool = False,
                 centre_refused: float = 0.0,
                 contact_span: str = "pads",
                 pool_affordance: bool = False,
                 pool_broad: bool = False,
                 pool_broad_tilt: Optional[float] = None,
                 pool_tasks: Optional[list] = None,
                 arm_clearance: Optional[float] = None,
                 face_origin: bool = False,
                 crop_judge=None,
                 crop_weight: float = 0.0,
                 crop_task_weights: Optional[dict] = None,
                 task_scale: Optional[dict] = None,
                 crop_head: str = "task",
                 crop_pool: int = CROP_POOL,
                 reach_models: Optional[dict] = None,
                 grippers: Optional[dict] = None):
        from .ontology import Ontology

        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        self.config = net.cfg
        self.ontology = ontology if ontology is not None and not isinstance(ontology, (str, Path)) \
            else Ontology.load(ontology)
        self.info = info or {"name": getattr(net.cfg, "variant", "igsf"), "version": "0",
                             "sha256": "random-init"}
        if not (np.isfinite(lam) and lam >= 0):
            raise ValueError(f"lam (the affordance weight in S + lam*A) must be a finite "
                             f"number >= 0, got {lam}")
        self.lam = float(lam)
        if not (np.isfinite(antipodal_weight) and antipodal_weight >= 0):
            raise ValueError(f"antipodal_weight (per degree of contact angle in S + lam*A - "
                             f"gamma*theta) must be a finite number >= 0, got "
                             f"{antipodal_weight}")
        self.antipodal_weight = float(antipodal_weight)
        if not (np.isfinite(contact_weight) and contact_weight >= 0):
            raise ValueError(f"contact_weight (the weight of the contact affordance A_c in "
                             f"S + lam*A + mu*A_c) must be a finite number >= 0, got "
                             f"{contact_weight}")
        self.contact_weight = float(contact_weight)
        if not (np.isfinite(contact_head_weight) and contact_head_weight >= 0):
            raise ValueError(f"contact_head_weight (the weight of the contact stream's P_c "
                             f"in the ranking) must be a finite number >= 0, got "
                             f"{contact_head_weight}")
        if contact_head_weight > 0 and net.grasp_field.contact is None:
            raise ValueError(f"contact_head_weight {contact_head_weight} needs a network "
                             f"with the contact stream (a -contact config); "
                             f"{getattr(net.cfg, 'variant', 'this network')!r} has none")
        self.contact_head_weight = float(contact_head_weight)
        if not (np.isfinite(held_weight) and 0 <= held_weight <= 1):
            raise ValueError(f"held_weight (the share of the contact stream's held judgement "
                             f"H in the stability, (1 - w) S + w H) must lie in [0, 1], got "
                             f"{held_weight}")
        stream = net.grasp_field.contact
        if held_weight > 0 and (stream is None or stream.held is None):
            raise ValueError(f"held_weight {held_weight} needs a network with the held "
                             f"judgement (a -held config); "
                             f"{getattr(net.cfg, 'variant', 'this network')!r} has none")
        self.held_weight = float(held_weight)
        self.joint_ranking = _flag("joint_ranking (rank by S times the task terms)",
                                   joint_ranking)
        if judge_top_k is not None and (isinstance(judge_top_k, bool)
                                        or not isinstance(judge_top_k, (int, np.integer))
                                        or judge_top_k < 1):
            raise ValueError(f"judge_top_k (how many of the best candidates the contact "
                             f"stream judges; null: all) must be an integer >= 1 or null, "
                             f"got {judge_top_k!r}")
        self.judge_top_k = None if judge_top_k is None else int(judge_top_k)
        self.collision_margin = _clearance(
            "collision_margin (the hand's clearance from the cloud, m)", collision_margin)
        self.finger_clearance = _clearance(
            "finger_clearance (the fingers' clearance from the cloud for a grasp approached "
            "fully open, m)", finger_clearance)
        self.inside_margin = _clearance(
            "inside_margin (how far inside the cloud's convex hull a grasp centre must lie, "
            "m)", inside_margin)
        self.rim_seat = _clearance(
            "rim_seat (how far below the top of the surface it closes on the full model "
            "seats an answer whose centre lies near that top, m)", rim_seat)
        self.slip_weight = _weight("slip_weight (the weight of the answers' contact slope "
                                   "above slip_floor in their re-ranking)", slip_weight)
        if not (_is_number(slip_floor) and -1 <= slip_floor <= 1):
            raise ValueError(f"slip_floor (the contact slope, the up component of the "
                             f"touched surface's normal, below which slip_weight costs "
                             f"nothing) must lie in [-1, 1], got {slip_floor!r}")
        self.slip_floor = float(slip_floor)
        self.slip_targets = _regions(
            "slip_targets (slip_weight re-ranks a plan whose task targets only these "
            "regions on the object; null: every plan)", slip_targets)
        self.slip_pool = None if slip_pool is None else _pool(
            "slip_pool (how many feasible answers a plan that slip_weight re-ranks gathers; "
            "null: as many as crop_pool)", slip_pool)
        self.mirror_hidden = _flag("mirror_hidden (the collision test also counts the view "
                                   "turned half a turn about the object's axis)",
                                   mirror_hidden)
        self.centre_refused = _clearance(
            "centre_refused (how far a grasp refused as infeasible may move along its "
            "closing axis to centre an upright round object between its fingers, m)",
            centre_refused)
        from .contacts import CONTACT_SPANS

        if contact_span not in CONTACT_SPANS:
            raise ValueError(f"contact_span (where A_c seeks each finger's first touch) must "
                             f"be one of {', '.join(CONTACT_SPANS)}, got {contact_span!r}")
        self.contact_span = contact_span
        self.pool_affordance = _flag("pool_affordance (the full model's candidates also "
                                     "include grasps on the observed task region)",
                                     pool_affordance)
        self.pool_broad = _flag("pool_broad (pool_affordance also pools the baseline's unsure "
                                "grasps on a broad part)", pool_broad)
        self.pool_broad_tilt = _optional_in(
            "pool_broad_tilt (with pool_broad, the largest tilt from vertical of the wall a "
            "broad-part grasp closes on, degrees; null: any)", pool_broad_tilt, 0, 90,
            low_open=True)
        self.pool_tasks = _tasks("pool_tasks (the tasks whose candidates pool_affordance "
                                 "pools; null: every task)", pool_tasks, self.ontology.tasks)
        self.arm_clearance = _optional_in(
            "arm_clearance (how far above the support the arm behind the hand stays, m; "
            "null: off)", arm_clearance, 0, 0.5)
        self.face_origin = _flag("face_origin (the network sees each cloud along +x from its "
                                 "frame's origin)", face_origin)
        self.crop_weight = _weight("crop_weight (the weight of the crop judgement C in the "
                                   "answers' re-ranking, score + w*C)", crop_weight)
        self.crop_task_weights = _task_weights(
            "crop_task_weights (per task, the crop judgement's weight in place of "
            "crop_weight)", crop_task_weights, self.ontology.tasks)
        self.task_scale = _task_weights(
            "task_scale (per task, a factor on the task terms' weights lam, contact_weight "
            "and contact_head_weight)", task_scale, self.ontology.tasks)
        if max([self.crop_weight, *self.crop_task_weights.values()]) > 0 and crop_judge is None:
            raise ValueError(f"crop_weight {crop_weight} (or crop_task_weights) needs "
                             f"crop_judge (a weights file of model.crop_judge, or a "
                             f"CropJudge)")
        if isinstance(crop_judge, (str, Path)):
            from .crop_judge import load_crop_judge

            crop_judge = load_crop_judge(crop_judge)
        self.crop_judge = crop_judge
        if crop_head not in HEADS:
            raise ValueError(f"crop_head (which output of a task-aware crop judgement "
                             f"re-ranks) must be one of {', '.join(HEADS)}, got "
                             f"{crop_head!r}")
        self.crop_head = crop_head
        self.crop_pool = _pool("crop_pool (how many feasible answers the crop judgement "
                               "re-orders, at least num_grasps)", crop_pool)
        self.reach_models = _reach_models(reach_models)
        self.candidates_per_request = candidates_per_request
        self.hand = hand or PandaHand()
        if grippers is None:
            from contract.gripper import builtin_grippers

            grippers = builtin_grippers()
        self.grippers: dict = dict(grippers)
        self._built: dict = {}
        self.num_points = int(net.cfg.encoder.num_points)
        self.has_affordance = bool(net.cfg.use_affordance)
        # Grasp-field queries per cloud (an FPS prefix of its points): the config's
        # training value unless the weights' card (``planner.num_queries``) or the caller
        # says otherwise. The field is implicit, so any count up to N works.
        self.num_queries = int(num_queries or net.cfg.grasp_field.num_queries)
        if not 1 <= self.num_queries <= self.num_points:
            raise ValueError(f"num_queries must lie in 1..{self.num_points} (the points the "
                             f"network sees), got {self.num_queries}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_weights(cls, path: str | Path, *, device: str = "cpu", ontology=None,
                     **kw) -> "Planner":
        from .weights import load_checked

        net, card = load_checked(path, map_location="cpu")
        info = {"name": card.get("name", Path(path).stem), "version": card.get("version", "1"),
                "sha256": card["sha256"]}
        # The card's planner settings (its "planner" section), unless the caller sets them.
        for key, value in (card.get("planner") or {}).items():
            kw.setdefault(key, value)
        # A card names the crop judgement's file and its reach models' by paths relative to
        # the weights' folder.
        def beside(f):
            return Path(path).parent / f if isinstance(f, str) and not Path(f).is_absolute() else f

        kw["crop_judge"] = beside(kw.get("crop_judge"))
        if isinstance(kw.get("reach_models"), dict):
            kw["reach_models"] = {robot: beside(f) for robot, f in kw["reach_models"].items()}
        return cls(net, ontology=ontology, device=device, info=info, **kw)

    @classmethod
    def random_init(cls, config_name: str = "compact", *, device: str = "cpu", ontology=None,
                    seed: int = 0, **kw) -> "Planner":
        from .config import get_config
        from .igsf import IGSF

        torch.manual_seed(seed)
        net = IGSF(get_config(config_name))
        info = {"name": f"{config_name}-random-init", "version": "0", "sha256": "random-init"}
        return cls(net, ontology=ontology, device=device, info=info, **kw)

    def warmup(self) -> None:
        """One plan on a synthetic cloud: loads lazy imports (scikit-learn, qhull) and
        lets PyTorch pick its kernels before the first real request."""
        rng = np.random.default_rng(0)
        pts = rng.normal(size=(2 * self.num_points, 3)).astype(np.float32) * 0.03
        self.plan(pts, self.tasks[0], num_grasps=1)

    # ------------------------------------------------------------------ metadata
    @property
    def tasks(self) -> list[str]:
        return list(self.ontology.tasks)

    @property
    def modes(self) -> tuple[str, ...]:
        """The modes this network can run (``affordance_only`` needs an affordance head)."""
        return tuple(name for name, r in RECIPES.items()
                     if self.has_affordance or not r.needs_affordance)

    def task_targets(self) -> dict[str, list[str]]:
        """Each task's target regions, in the ontology's order of preference."""
        return {t: list(self.ontology.targets(t)) for t in self.tasks}

    def describe(self) -> dict:
        return {**self.info, "config": self.config.variant, "num_points": self.num_points,
                "num_queries": self.num_queries,
                "device": str(self.device), "modes": list(self.modes), "tasks": self.tasks}

    def gripper_for(self, gripper) -> Gripper:
        """The gripper geometry of ``PlanItem.gripper``: None or ``"panda"`` (the Panda
        description unchanged) is the default hand; another name one of
        :attr:`grippers`; a description object its own. Raises ``ValueError`` naming the
        field for an unknown name."""
        from contract.gripper import DEFAULT_GRIPPER, GripperDescription

        if gripper is None:
            return self.hand
        if isinstance(gripper, str):
            desc = self.grippers.get(gripper)
            if desc is None:
                raise ValueError(f"gripper: unknown gripper {gripper!r}; hosted grippers: "
                                 f"{', '.join(sorted(self.grippers))}")
            if gripper == DEFAULT_GRIPPER and isinstance(self.hand, PandaHand) \
                    and desc.mesh == "franka_panda":
                return self.hand
        elif isinstance(gripper, GripperDescription):
            desc = gripper
        else:
            raise ValueError(f"gripper: expected a gripper name or description, got "
                             f"{type(gripper).__name__}")
        key = desc.model_dump_json()
        built = self._built.get(key)
        if built is None:
            if len(self._built) > 32:  # request-borne descriptions: keep a few
                self._built.clear()
            built = self._built[key] = build_gripper(desc)
        return built

    def _slips(self, task: str, net: NetworkOutput) -> bool:
        """Whether ``slip_weight`` re-ranks this plan: its task's targets on the object
        (as ``A_T`` counts them) all lie in ``slip_targets``."""
        if self.slip_targets is None:
            return True
        targets = (self.ontology.targets(task) if net.region_probs is None
                   else self.ontology.preferred_regions(task, net.region_probs))
        return set(targets) <= self.slip_targets

    # ------------------------------------------------------------------ planning
    def plan(self, points: np.ndarray, task: str, **kw) -> PlanOutput:
        """Plan for one cloud; raises ``ValueError`` for a bad cloud, task or mode."""
        out = self.plan_batch([PlanItem(points=np.asarray(points, np.float32), task=task,
                                        **kw)])[0]
        if isinstance(out, Exception):
            raise out
        return out

    def _refusal(self, item: PlanItem) -> Optional[ValueError]:
        """Why ``item`` cannot be planned, in words, or None. The service refuses such
        requests at its edge; this keeps direct callers (the CLIs, notebooks) readable."""
        if item.task not in self.ontology.tasks:
            return ValueError(f"unknown task {item.task!r}; known tasks: "
                              f"{', '.join(self.ontology.tasks)}")
        if item.mode not in self.modes:
            return ValueError(f"unknown mode {item.mode!r}; modes: {', '.join(self.modes)}")
        pts = np.asarray(item.points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            return ValueError(f"points must have shape (M, 3), got {pts.shape}")
        if not MIN_GRASPS <= item.num_grasps <= MAX_GRASPS:
            return ValueError(f"num_grasps must lie in {MIN_GRASPS}..{MAX_GRASPS}, got "
                              f"{item.num_grasps}")
        try:
            hand = self.gripper_for(item.gripper)
        except ValueError as exc:
            return exc
        if item.reach is not None and abs(float(getattr(hand, "depth", HAND_DEPTH))
                                          - HAND_DEPTH) > 1e-3:
            return ValueError(f"reach: the {item.reach[0]} model knows the Panda hand's grasp "
                              f"centre ({HAND_DEPTH} m from the flange); gripper "
                              f"{getattr(hand, 'name', item.gripper)!r} puts it "
                              f"{float(hand.depth):.4f} m away; send `approach` instead")
        try:
            if item.up is not None:
                unit_vector(item.up, "up")
            if item.target is not None:
                select_target(pts, indices=np.asarray(item.target).reshape(-1))
            if item.approach is not None:
                direction, angle = item.approach
                unit_vector(direction, "approach.direction")
                if not 0.0 < float(angle) <= 180.0:
                    raise SceneError(f"approach.max_angle_deg: must lie in (0, 180], got "
                                     f"{angle}")
            if item.reach is not None:
                robot, base = item.reach
                if robot not in ROBOTS:
                    raise SceneError(f"reach.robot: unknown robot {robot!r}; known: "
                                     f"{', '.join(ROBOTS)}")
                base = np.asarray(base, dtype=np.float64)
                if base.shape != (4, 4) or not np.isfinite(base).all() or not np.allclose(
                        base[:3, :3] @ base[:3, :3].T, np.eye(3), atol=1e-6):
                    raise SceneError("reach.base: must be a finite rigid (4, 4) transform")
        except SceneError as exc:
            return exc
        return None

    @torch.no_grad()
    def plan_batch(self, items: Sequence[PlanItem]) -> list:
        """Plan for several clouds with one forward pass. Returns, per item, a
        ``PlanOutput`` or the ``Exception`` explaining why that item was refused."""
        results: list = [None] * len(items)
        # 1. preprocess
        prepared, frames, live = [], [], []
        for i, item in enumerate(items):
            t0 = time.perf_counter()
            err = self._refusal(item)
            if err is not None:
                results[i] = err
                continue
            frame = scene_frame(item, face_origin=self.face_origin,
                                reach_models=self.reach_models)
            pts = frame.points
            reason = degenerate_reason(pts)
            if reason is not None:
                results[i] = empty_output(reason, timings={"preprocess": 0.0})
                results[i].up, results[i].up_source = frame.up, frame.up_source
                continue
            prepared.append(prepare(pts, self.num_points, t0))
            frames.append(frame)
            live.append(i)
        if not live:
            return results
        # 2. network
        t0 = time.perf_counter()
        nets = run_network(self.net, prepared, device=self.device,
                           num_queries=self.num_queries,
                           with_contacts=self.contact_head_weight > 0 or self.held_weight > 0)
        t_inf = (time.perf_counter() - t0) * 1000.0 / len(live)
        # 3.-7. per cloud
        for prep, net, frame, i in zip(prepared, nets, frames, live, strict=True):
            t0 = time.perf_counter()
            res = self.plan_stages(items[i], prep, net, frame)
            res.timings = {"preprocess": prep.ms, "inference": t_inf,
                           "refine": (time.perf_counter() - t0) * 1000.0}
            results[i] = res
        return results

    def plan_stages(self, item: PlanItem, prep: Prepared, net: NetworkOutput,
                    frame: Optional[SceneFrame] = None) -> PlanOutput:
        """Stages 3-7 for one cloud, as the item's mode (:data:`RECIPES`) fills them, from
        its prepared points and network output (a test may pass its own, e.g. a
        ground-truth affordance map as ``net.region_probs``), in ``frame`` (the item's
        :func:`~model.pipeline.frame.scene_frame`; None: the cloud as sent). ``item``
        must be valid."""
        recipe = RECIPES[item.mode]
        full = recipe is FULL
        # θ, A_c and P_c are measured for every candidate only when the full model ranks
        # by them; the ranking counts a term only where it was measured, so the paper's
        # ranking (and every baseline) scores without them.
        hand = self.gripper_for(item.gripper)
        scene = make_scene(prep, net, item.task, ontology=self.ontology, hand=hand,
                           up=item.up, with_normals=full and self.antipodal_weight > 0,
                           rank_contacts=full and self.contact_weight > 0,
                           rank_contact_stream=full and self.contact_head_weight > 0,
                           held_weight=self.held_weight if full else 0.0, frame=frame,
                           margin=self.collision_margin, mirror_hidden=self.mirror_hidden,
                           finger_clearance=self.finger_clearance,
                           inside_margin=self.inside_margin,
                           centre_refused=self.centre_refused,
                           contact_span=self.contact_span,
                           arm_clearance=self.arm_clearance)
        # 3. candidates
        # With judge_top_k the contact stream judges only the best candidates by the
        # other terms (judge_best), not all of them.
        lazy = recipe.propose is None and self.judge_top_k is not None
        cands = (recipe.propose(scene, item) if recipe.propose is not None
                 else network_candidates(scene, net, judge=not lazy))
        if full and self.pool_affordance and (self.pool_tasks is None
                                              or item.task in self.pool_tasks):
            from .baselines import pool_affordance_candidates

            cands = pool_affordance_candidates(cands, scene, broad=self.pool_broad,
                                               broad_tilt=self.pool_broad_tilt)
        # a grasp wider than the gripper opens is never returned
        cands = within_opening(cands, hand.max_opening)
        # 4. ranking
        # task_scale weighs the task terms against the stability for one task
        k = self.task_scale.get(item.task, 1.0)
        score = recipe.score or full_scorer(k * self.lam, self.antipodal_weight,
                                            k * self.contact_weight,
                                            k * self.contact_head_weight, self.joint_ranking)
        if lazy:
            cands = judge_best(cands, scene, score, self.judge_top_k)
        ranked = rank(cands, score)
        if not recipe.feasible_only:  # a baseline reported as drawn: flags, no filter
            return to_output(select_unfiltered(ranked, scene, item.num_grasps), scene, item)
        # 5. refinement (and the constraint flags of what it examined)
        do_refine = recipe.refine and item.refine and scene.task_map is not None
        # the crop judgement re-orders a pool of feasible answers: enough are checked
        crop_weight = self.crop_task_weights.get(item.task, self.crop_weight)
        rerank = full and crop_weight > 0
        wanted = max(item.num_grasps, self.crop_pool) if rerank else item.num_grasps
        slips = full and self.slip_weight > 0 and self._slips(item.task, net)
        if slips and self.slip_pool is not None:  # room to find answers off a shoulder
            wanted = max(wanted, self.slip_pool)
        checked = refine_and_check(ranked, scene,
                                   params=scene.refine_params if do_refine else None,
                                   score=score, num_grasps=wanted,
                                   chunk=self.candidates_per_request)
        # 6. feasibility (and the crop judgement's re-ranking of the answers)
        selection = select_feasible(checked, wanted)
        if full and self.rim_seat > 0:  # answers at a rim's top edge close on its wall
            selection = seat_below_top(selection, scene, self.rim_seat)
        if slips:  # the crop judgement, when it follows, cuts to num_grasps
            selection = penalise_slip(selection, scene, self.slip_weight, self.slip_floor,
                                      wanted if rerank else item.num_grasps)
        if rerank:
            selection = rerank_by_crop(selection, scene, self.crop_judge, crop_weight,
                                       item.num_grasps, head=self.crop_head)
        # 7. response
        return to_output(selection, scene, item)
