"""Stage 3, candidates: the cloud's :class:`Scene` (its task map from the ontology, the
feasibility constraints) and the grasp field's candidates with what the ranking reads
of them: ``S(G)`` from the network, ``A(G)`` from the task map, and ``θ(G)`` when the
ranking weighs it (docs/design.md §5)."""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np

from ..geometry import MAX_OPENING, canonical_quat, quat_to_matrix
from ..refine import COLLISION_MARGIN
from .frame import SceneFrame
from .types import Candidates, NetworkOutput, Prepared, Scene


def task_map(ontology, probs: Optional[np.ndarray], task: str) -> Optional[np.ndarray]:
    """``A_T`` per point over the targets that count on this object ("first present
    region wins", judged from the predicted region mass); None without region
    probabilities."""
    if probs is None:
        return None
    present = ontology.present_regions(probs)
    return np.asarray(ontology.task_map(probs, task, present_regions=present),
                      dtype=np.float32)


def make_scene(prepared: Prepared, net: NetworkOutput, task: str, *, ontology, hand,
               up: Optional[np.ndarray] = None, with_normals: bool = False,
               rank_contacts: bool = False, rank_contact_stream: bool = False,
               held_weight: float = 0.0, frame: Optional[SceneFrame] = None,
               margin: float = COLLISION_MARGIN, mirror_hidden: bool = False,
               finger_clearance: float = 0.0, centre_refused: float = 0.0,
               contact_span: str = "pads", arm_clearance: Optional[float] = None,
               inside_margin: float = 0.0) -> Scene:
    """The scene of one cloud; ``with_normals`` estimates its surface normals (for a
    ranking that weighs the contact angle), ``rank_contacts`` gives every candidate its
    contact affordance and ``rank_contact_stream`` its ``P_c`` (the contact stream's
    probability that both fingers touch the task's targets, from ``net.contact_logits``;
    unmeasured without them), for a ranking that weighs them; ``held_weight > 0`` blends
    the stream's held judgement into every candidate's stability (from ``net.judge``;
    ignored without it). With a rotated ``frame``
    (:func:`model.pipeline.frame.scene_frame`) ``up`` is ignored: the frame's is ``+z``,
    and its obstacles, support height, approach cone and reach enter the constraints.
    ``margin`` is the hand's clearance in the constraints' collision test;
    ``mirror_hidden`` adds the view turned half a turn about the object's vertical axis
    to that test (:func:`model.refine.mirrored_back`: the side the camera missed);
    ``finger_clearance`` is the constraints' clearance for grasps the hand approaches
    fully open and ``arm_clearance`` the height the arm behind the hand keeps above the
    support and ``inside_margin`` how far inside the cloud's hull a grasp centre must lie
    (all :class:`model.refine.Constraints`); ``centre_refused`` (m, 0: off) lets
    the refinement move a refused grasp that far along its closing axis to centre the
    object's vertical axis between the fingers (:func:`model.refine.centre_on_axis`);
    ``contact_span`` is where the contact affordance seeks each finger's first touch
    (:data:`model.contacts.CONTACT_SPANS`)."""
    from ..contacts import estimate_normals
    from ..refine import Constraints, mirrored_back, upright_axis

    pts = prepared.points
    rotated = frame is not None and frame.rotation is not None
    # the gravity frame's z is up; an unrotated cloud's up is the request's (+z unless
    # said otherwise), and only a z-up one is mirrored
    upright = rotated or up is None or np.allclose(np.asarray(up) / np.linalg.norm(up),
                                                   (0.0, 0.0, 1.0))
    axis = upright_axis(pts) if upright and (mirror_hidden or centre_refused > 0) else None
    hidden = mirrored_back(pts, axis) if mirror_hidden and axis is not None else None
    tmap = task_map(ontology, net.region_probs, task)
    if rotated:  # centred like the points
        c = prepared.centroid.astype(np.float64)
        constraints = Constraints(
            pts, hand, obstacles=None if frame.obstacles is None else frame.obstacles - c,
            floor=None if frame.floor is None else frame.floor - c[2],
            approach=frame.approach, margin=margin, hidden=hidden,
            finger_clearance=finger_clearance, reach=_centred_reach(frame.reach, c),
            arm_clearance=arm_clearance, inside_margin=inside_margin)
    else:
        constraints = Constraints(pts, hand, up=up, margin=margin, hidden=hidden,
                                  finger_clearance=finger_clearance,
                                  arm_clearance=arm_clearance, inside_margin=inside_margin)
    p_c = judge = None  # unmeasured without the stream's output (e.g. a caller's own)
    targets = ()
    if rank_contact_stream and net.contact_logits is not None:
        targets = (ontology.targets(task) if net.region_probs is None
                   else ontology.preferred_regions(task, net.region_probs))  # as A_T counts
        p_c = _contact_probability(net.contact_logits, targets)
    if held_weight > 0 and net.judge is not None:
        judge = _judgement(net.judge, targets if p_c is not None else None)
    return Scene(points=pts, centroid=prepared.centroid, task=task, task_map=tmap,
                 contact_probability_of=p_c, judge_of=judge,
                 held_weight=float(held_weight) if judge is not None else 0.0,
                 region_probs=net.region_probs, refine_params=ontology.refine_params(task),
                 constraints=constraints, frame=frame,
                 axis=axis,
                 centre_refused=float(centre_refused),
                 normals=estimate_normals(pts) if with_normals else None,
                 rank_contacts=rank_contacts, contact_span=contact_span)


#: Why a request has no grasps when every candidate is wider than its gripper opens.
TOO_WIDE_REASON = ("every candidate grasp is wider than the gripper's max_opening "
                   "({:.3f} m); the network proposes openings up to the Panda's 0.08 m")


def within_opening(cands: Candidates, max_opening: float) -> Candidates:
    """The candidates whose width the gripper can open to (``width <= max_opening``), in
    order: a grasp it cannot open for is never returned. The network was trained on the
    Panda's 0.08 m, so for a gripper that opens as far or farther this keeps every one
    (and returns ``cands`` itself)."""
    fits = np.asarray(cands.widths) <= max_opening + 1e-9
    if fits.all():
        return cands
    kept = cands.take(np.flatnonzero(fits))
    if len(kept) == 0 and kept.reason is None:
        kept.reason = TOO_WIDE_REASON.format(max_opening)
    return kept


def _contact_probability(logits_of, targets: tuple[str, ...]):
    from ..grasp_field import contact_target_probability

    def p_c(poses: np.ndarray, widths: np.ndarray) -> np.ndarray:
        return np.asarray(contact_target_probability(logits_of(poses, widths), targets),
                          dtype=np.float64)

    return p_c


def _judgement(judge, targets: Optional[tuple[str, ...]]):
    """``(poses, widths) -> (P_c or None, H)`` from one pass of the contact stream;
    ``P_c`` only for ``targets`` (None: not ranked)."""
    from ..grasp_field import contact_target_probability

    def of(poses: np.ndarray, widths: np.ndarray):
        logits, h = judge(poses, widths)
        p_c = (None if targets is None else
               np.asarray(contact_target_probability(logits, targets), dtype=np.float64))
        return p_c, np.asarray(h, dtype=np.float64)

    return of


def network_candidates(scene: Scene, net: NetworkOutput, *, judge: bool = True) -> Candidates:
    """One candidate per grasp-field query: its pose (canonical quaternion), predicted
    width (the full opening without a width head) and stability, ``A(G)``, and ``θ(G)``
    when the scene has normals. ``judge=False`` leaves the contact stream's ``P_c`` and
    held judgement unmeasured (``stability`` is the field's ``S``), for
    :func:`judge_best` to measure on the best candidates only."""
    q = canonical_quat(net.quats.astype(np.float64))
    poses = np.tile(np.eye(4), (len(q), 1, 1))
    poses[:, :3, :3] = quat_to_matrix(q)
    poses[:, :3, 3] = net.centres
    w = net.widths if net.widths is not None else np.full(len(q), MAX_OPENING)
    p_c, stability = (scene.judged(poses, w, net.stability) if judge
                      else (None, net.stability))
    affordance, contact_affordance = scene.affordances(poses, w)
    return Candidates(poses=poses, widths=w, stability=stability,
                      field_stability=net.stability if scene.judge_of is not None else None,
                      affordance=affordance,
                      contact_angles=(scene.contact_angles(poses)
                                      if scene.normals is not None else None),
                      contact_affordance=contact_affordance,
                      contact_probability=p_c)


def judge_best(cands: Candidates, scene: Scene, score, k: int) -> Candidates:
    """The contact stream's ``P_c`` and held judgement for the ``k`` candidates that
    ``score`` ranks best without them (``cands`` from ``network_candidates(...,
    judge=False)``), in place of all of them. The others count as judged "not held, not
    on the targets" (``H = 0``, ``P_c = 0``): they stay behind every judged candidate of
    the same ``S + λA + μA_c``, as a fallback the refinement reaches only when the
    judged ones are infeasible, and a refined one is judged where it moved."""
    if scene.judge_of is None and scene.contact_probability_of is None:
        return cands
    best = np.argsort(-score(cands), kind="stable")[:max(1, int(k))]
    p_c_best, s_best = scene.judged(cands.poses[best], cands.widths[best],
                                    cands.stability[best])
    field = np.asarray(cands.stability, np.float64)
    stability = (1.0 - scene.held_weight) * field  # H = 0 where unjudged
    stability[best] = s_best
    p_c = None
    if p_c_best is not None:
        p_c = np.zeros(len(cands))
        p_c[best] = p_c_best
    return replace(cands, stability=stability, contact_probability=p_c)


def _centred_reach(reach: Optional[tuple], centroid: np.ndarray) -> Optional[tuple]:
    """``frame.reach`` for poses centred on ``centroid`` (the constraints' frame)."""
    if reach is None:
        return None
    model, to_base = reach
    shift = np.eye(4)
    shift[:3, 3] = centroid
    return model, to_base @ shift
