"""The records passed from one planner stage to the next (NumPy only).

Frames: every pose and point here is in the *centred* cloud frame (the input frame,
rotated into the gravity frame when the request has one (:mod:`model.pipeline.frame`),
shifted by ``Prepared.centroid``) until the response stage moves the answer back.
Poses are ``(K, 4, 4)`` grasp-centre transforms (docs/design.md §2: ``+z`` approach,
``+x`` closing).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Callable, Optional

import numpy as np

if TYPE_CHECKING:
    from ..gripper import PandaHand
    from ..plan_types import PlanItem
    from ..refine import Constraints, RefineParams


@dataclass
class Prepared:
    """preprocess → network: one cloud as the network sees it."""

    points: np.ndarray    # (N, 3) float32: downsampled to the network's N, centred
    centroid: np.ndarray  # (3,) float32: what was subtracted (added back in the response)
    fps_ordered: bool     # the raw cloud had at least N points, so ``points`` is in FPS order
    ms: float = 0.0       # time spent preparing it


@dataclass
class NetworkOutput:
    """network → candidates: one cloud's predictions, one row per grasp-field query."""

    centres: np.ndarray                 # (Q, 3) grasp centres
    quats: np.ndarray                   # (Q, 4) wxyz, not yet canonical
    stability: np.ndarray               # (Q,) S(G) in [0, 1] (sigmoid of the logits)
    widths: Optional[np.ndarray]        # (Q,) predicted opening, or None (no width head)
    region_probs: Optional[np.ndarray]  # (N, R) P(region | point), or None (no affordance)
    #: The contact stream on this cloud, when asked for and the network has one:
    #: ``(poses (K, 4, 4), widths (K,)) -> logits (K, 2, R + 1)`` of where each finger
    #: of each grasp will touch.
    contact_logits: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None
    #: With the held judgement as well: ``(poses, widths) -> (contact logits (K, 2, R +
    #: 1), H (K,))``, ``H`` the probability that each grasp holds the object and lifts it
    #: level, from one pass of the stream.
    judge: Optional[Callable[[np.ndarray, np.ndarray], tuple]] = None


@dataclass
class Scene:
    """What every stage after the network knows of one cloud.

    ``task_map (N,)`` is ``A_T`` per point (None without an affordance head);
    ``refine_params`` the task's region threshold, clustering and refinement settings
    (from the ontology); ``constraints`` tests the feasibility conditions against
    ``points``; ``normals`` are the cloud's surface normals when the ranking uses the
    contact angle θ (None otherwise: then only the answer's grasps get a θ, in the
    response stage).
    """

    points: np.ndarray
    centroid: np.ndarray
    task: str
    task_map: Optional[np.ndarray]
    region_probs: Optional[np.ndarray]
    refine_params: "RefineParams"
    constraints: "Constraints"
    normals: Optional[np.ndarray] = None
    #: Whether the ranking weighs the contact affordance ``A_c`` (then every candidate
    #: gets one, and a refined one gets it again).
    rank_contacts: bool = False
    #: Where ``A_c`` seeks each finger's first touch (:data:`model.contacts.CONTACT_SPANS`).
    contact_span: str = "pads"
    #: ``P_c``, the contact stream's probability that both fingers touch the task's
    #: target regions: ``(poses (K, 4, 4), widths (K,)) -> (K,)``, when it is ranked.
    contact_probability_of: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None
    #: ``(poses, widths) -> (P_c (K,) or None, H (K,))`` when the ranking weighs the held
    #: judgement ``H`` (the same pass of the contact stream gives ``P_c``, when ranked);
    #: ``held_weight`` ``ξ`` blends it into the stability, ``S' = (1 - ξ) S + ξ H``.
    judge_of: Optional[Callable[[np.ndarray, np.ndarray], tuple]] = None
    held_weight: float = 0.0
    #: The request's frame and scene (:mod:`model.pipeline.frame`); with a rotation,
    #: ``points`` are in its gravity frame and the response maps the answer back.
    frame: Optional[Any] = None  # a model.pipeline.frame.SceneFrame
    #: Where the object's vertical axis crosses the frame's ``xy`` plane ``(2,)``, when
    #: one was found (:func:`model.refine.upright_axis`; looked for only with
    #: ``mirror_hidden`` or ``centre_refused``); the refinement centres refused grasps on
    #: it, moving them up to ``centre_refused`` m (0: off).
    axis: Optional[np.ndarray] = None
    centre_refused: float = 0.0
    _clusters: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    _cloud_normals: Any = field(default=None, init=False, repr=False, compare=False)

    def clusters(self, params: "RefineParams") -> list:
        """:func:`model.refine.region_clusters` of the task map under ``params``, found
        once per scene (the refinement and the pooled proposals read the same regions)."""
        if params not in self._clusters:
            from ..refine import region_clusters

            self._clusters[params] = region_clusters(self.points, self.task_map, params)
        return self._clusters[params]

    def normals_at(self, idx: np.ndarray) -> np.ndarray:
        """``(len(idx), 3)`` surface normals (sign arbitrary) of the points of index array
        ``idx``: the scene's ``normals`` when it has them, else each estimated once per
        scene (:class:`model.contacts.CloudNormals`)."""
        if self.normals is not None:
            return np.asarray(self.normals, dtype=np.float64)[np.asarray(idx, dtype=int)]
        return self._lazy_normals().at(idx)

    def _lazy_normals(self):
        if self._cloud_normals is None:
            from ..contacts import CloudNormals

            self._cloud_normals = CloudNormals(self.points)
        return self._cloud_normals

    @property
    def hand(self) -> "PandaHand":
        return self.constraints.hand

    def judged(self, poses: np.ndarray, widths: np.ndarray, field_stability: np.ndarray):
        """``(P_c or None, S')`` of grasps whose field stability is ``field_stability``:
        the contact stream's target probability (when ranked) and the stability the
        ranking reads (``S`` itself without the held judgement)."""
        if self.judge_of is not None:
            p_c, h = self.judge_of(poses, widths)
            w = self.held_weight
            return p_c, (1.0 - w) * np.asarray(field_stability, np.float64) + w * h
        p_c = (self.contact_probability_of(poses, widths)
               if self.contact_probability_of is not None else None)
        return p_c, field_stability

    def affordance(self, poses: np.ndarray, widths: np.ndarray) -> np.ndarray:
        """``A(G)``: the mean task affordance of the cloud points between the finger pads
        of each grasp (opened to its width, at least 1 cm); 0 with no point there or no
        task map."""
        if self.task_map is None or len(poses) == 0:
            return np.zeros(len(poses))
        return self._mean_affordance(self.hand.points_between_fingers(
            poses, self.points, width=np.maximum(widths, 0.01)))

    def _mean_affordance(self, mask: np.ndarray) -> np.ndarray:
        cnt = mask.sum(1)
        held = mask.astype(np.float32) @ np.asarray(self.task_map, dtype=np.float32)
        return np.where(cnt > 0, held / np.maximum(cnt, 1), 0.0)

    def affordances(self, poses: np.ndarray, widths: np.ndarray
                    ) -> tuple[np.ndarray, Optional[np.ndarray]]:
        """``(A(G), A_c(G))``, ``A_c`` None unless the scene ranks contacts: :meth:`affordance`
        and the task affordance where each finger touches first, the worse finger
        (:func:`model.contacts.contact_affordance`, over the scene's ``contact_span``;
        with ``pads``, one pass over the points in each grasp's frame gives both); both 0
        without a task map."""
        if not self.rank_contacts:
            return self.affordance(poses, widths), None
        if self.task_map is None or len(poses) == 0:
            return np.zeros(len(poses)), np.zeros(len(poses))
        from ..contacts import contact_affordance

        if self.contact_span != "pads":
            return (self.affordance(poses, widths),
                    contact_affordance(self.hand, poses, self.points, self.task_map,
                                       span=self.contact_span))
        mask, full = self.hand.points_between_fingers_at(
            poses, self.points, [np.maximum(widths, 0.01), None])
        return (self._mean_affordance(mask),
                contact_affordance(self.hand, poses, self.points, self.task_map, inside=full))

    def contact_slope(self, poses: np.ndarray) -> np.ndarray:
        """``(M,)`` how much the surface each pad touches first faces ``up``
        (:func:`model.contacts.contact_slope`), with the scene's normals when it has
        them."""
        from ..contacts import contact_slope

        return contact_slope(self.hand, poses, self.points,
                             self.normals if self.normals is not None else self._lazy_normals(),
                             self.constraints.up)

    def contact_angles(self, poses: np.ndarray) -> np.ndarray:
        """``θ(G)`` in degrees (:func:`model.contacts.contact_angles`), with the scene's
        normals when it has them."""
        from ..contacts import contact_angles

        return contact_angles(self.hand, poses, self.points,
                              self.normals if self.normals is not None else self._lazy_normals())


@dataclass
class Candidates:
    """candidates → ranking → refinement: grasps and what the ranking reads of them.

    ``contact_angles`` is None when the ranking does not use θ; ``scores`` is None until
    the ranking stage sets it. ``tier`` is a baseline's own order of preference among
    its candidates (lower first; None: one tier). ``reason`` says why there are few or
    none, when known.
    """

    poses: np.ndarray                           # (K, 4, 4)
    widths: np.ndarray                          # (K,)
    stability: np.ndarray                       # (K,) S(G)
    affordance: np.ndarray                      # (K,) A(G)
    contact_angles: Optional[np.ndarray] = None  # (K,) θ(G), degrees
    scores: Optional[np.ndarray] = None          # (K,) the ranking score
    tier: Optional[np.ndarray] = None            # (K,) int
    reason: Optional[str] = None
    contact_affordance: Optional[np.ndarray] = None  # (K,) A_c(G), when it is ranked
    contact_probability: Optional[np.ndarray] = None  # (K,) P_c(G), when it is ranked
    #: (K,) the grasp field's own S(G) where ``stability`` blends in the held judgement
    field_stability: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return len(self.poses)

    def take(self, idx) -> "Candidates":
        """The candidates at ``idx`` (an index array or a slice), in that order."""
        def pick(a):
            return None if a is None else a[idx]

        return replace(self, poses=self.poses[idx], widths=self.widths[idx],
                       stability=self.stability[idx], affordance=self.affordance[idx],
                       contact_angles=pick(self.contact_angles), scores=pick(self.scores),
                       tier=pick(self.tier),
                       contact_affordance=pick(self.contact_affordance),
                       contact_probability=pick(self.contact_probability),
                       field_stability=pick(self.field_stability))

    @staticmethod
    def empty() -> "Candidates":
        return Candidates(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), np.zeros(0))


@dataclass
class Checked:
    """refinement → feasibility: the candidates that were examined, best first by their
    score before refinement, with the constraint flags of their (possibly refined) poses.
    ``collision_free`` is tested only where the cheaper two flags hold (see
    :meth:`model.refine.Constraints.check`), so ``feasible`` is exact either way."""

    candidates: Candidates
    refined: np.ndarray         # (K,) bool: the refinement moved it
    collision_free: np.ndarray  # (K,) bool
    inside: np.ndarray          # (K,) bool: centre inside the cloud's convex hull
    above_support: np.ndarray   # (K,) bool
    reason: Optional[str] = None

    def __len__(self) -> int:
        return len(self.candidates)

    @property
    def feasible(self) -> np.ndarray:
        return self.collision_free & self.inside & self.above_support

    @staticmethod
    def concat(parts: list["Checked"], reason: Optional[str]) -> "Checked":
        """One record of ``parts`` (at least one), in order."""
        cs = [p.candidates for p in parts]

        def cat(name):
            arrs = [getattr(c, name) for c in cs]
            return None if arrs[0] is None else np.concatenate(arrs)

        cands = Candidates(np.concatenate([c.poses for c in cs]), cat("widths"),
                           cat("stability"), cat("affordance"), cat("contact_angles"),
                           cat("scores"), cat("tier"), cs[0].reason,
                           cat("contact_affordance"), cat("contact_probability"),
                           cat("field_stability"))
        return Checked(cands, *(np.concatenate([getattr(p, f) for p in parts])
                                for f in ("refined", "collision_free", "inside",
                                          "above_support")), reason=reason)


@dataclass
class Selection:
    """feasibility → response: the answer's rows of ``checked``, best first."""

    checked: Checked
    keep: np.ndarray  # (k,) int indices into ``checked``
    reason: Optional[str] = None


@dataclass(frozen=True)
class Recipe:
    """How one planner mode fills the stages (the full model, or a research baseline of
    :mod:`model.baselines`).

    ``propose(scene, item)`` makes the candidates (None: the network's grasp field);
    ``score(candidates)`` ranks them (None: the planner's ``S + λA − γθ``);
    ``refine`` whether the task-conditioned refinement runs; ``feasible_only`` whether
    the answer keeps only feasible, distinct grasps (False: the ranked candidates as
    drawn, with their flags); ``needs_affordance`` whether the mode needs the network's
    affordance head.
    """

    name: str
    summary: str
    propose: Optional[Callable[[Scene, "PlanItem"], Candidates]] = None
    score: Optional[Callable[[Candidates], np.ndarray]] = None
    refine: bool = False
    feasible_only: bool = True
    needs_affordance: bool = False
