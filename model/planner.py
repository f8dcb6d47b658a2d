"""The planner: a raw cloud of any size in any frame + a task in, ranked feasible grasps
out. No HTTP here; the service and the benchmarks wrap it.

Pipeline (DESIGN §5): finite points → FPS to the model's N points → centre on the
centroid → one forward pass for the whole batch → per cloud: task map from the
ontology, ``A(G)`` = mean task affordance of the points between the finger pads, rank by
``S(G) + λ·A(G) − γ·θ(G)`` (eq. 5 and an antipodal term: θ is the angle between the
closing axis and the observed surface at the contacts, ``model.contacts``) →
deterministic refinement → feasibility filter → distinct grasps → map back to the cloud
frame. The default ``antipodal_weight=0`` is the paper's ``S + λA``; θ of the returned
grasps is reported either way.

Modes (the paper's baselines): ``igsf`` (full), ``stability_only`` (rank by S, no
affordance, no refinement), ``affordance_only`` (grasps at the affordance centroids, no
stability stream, no refinement), ``random`` (uniform pose in the cloud's bounding box).
"""
from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from .contacts import contact_angles, estimate_normals
from .geometry import (
    MAX_OPENING, canonical_quat, centre_to_base, grasp_frame, matrix_to_pose, normalize,
    quat_to_matrix, random_rotations,
)
from .gripper import PandaHand
from .plan_types import PlanItem, PlanOutput, empty_output
from .refine import NO_REGION_REASON, Constraints, refine, task_region

__all__ = ["MODES", "PlanItem", "PlanOutput", "Planner"]

MODES = ("igsf", "stability_only", "affordance_only", "random")

#: λ, the weight of the task affordance A in the ``igsf`` ranking ``S + λA − γθ``.
DEFAULT_LAM = 1.0

#: γ, per degree of contact angle θ (``model.contacts``), in the ``igsf`` ranking
#: ``S + λA − γθ``. Off by default: γ = 0.01 (λ = 1.5) raised top-1 precision on the
#: validation and test objects (0.843 -> 0.864, 0.872 -> 0.892) and lowered the share of
#: top grasps that hold in the label physics (0.849 -> 0.832, 0.856 -> 0.808, p = 0.017
#: on the test objects, most on the heavy categories); in Panda trials its GSR rose
#: 80.2 -> 82.4 % (1,500 validation trials, p = 0.02) and 77.2 -> 82.5 % (750 test, p = 0.0003)
#: (benchmarks/results/planner_contact.md, sim_contact_*.md). Opt in per planner or with
#: ``IGSF_ANTIPODAL_WEIGHT``; every answer reports θ either way.
ANTIPODAL_WEIGHT = 0.0


def _cloud_seed(points: np.ndarray, task: str) -> int:
    h = hashlib.sha256(np.ascontiguousarray(points, dtype=np.float32).tobytes())
    h.update(task.encode())
    return int.from_bytes(h.digest()[:8], "little")


def _distinct(poses: np.ndarray, order: np.ndarray, k: int, min_dist: float = 0.01,
              min_angle_deg: float = 15.0) -> list[int]:
    """Greedy non-maximum suppression over ``order``: keep a grasp unless an already kept
    one is within ``min_dist`` and ``min_angle_deg`` (symmetric about the approach)."""
    from .geometry import rotation_angle_between

    kept: list[int] = []
    cos_lim = np.deg2rad(min_angle_deg)
    for i in order:
        if len(kept) == k:
            break
        if kept:
            kp = poses[kept]
            near = np.linalg.norm(kp[:, :3, 3] - poses[i, :3, 3], axis=1) < min_dist
            if near.any():
                ang = rotation_angle_between(kp[near, :3, :3], poses[i, :3, :3][None])
                if (ang < cos_lim).any():
                    continue
        kept.append(int(i))
    return kept


class Planner:
    """Wraps a trained ``IGSF`` network, the ontology and the hand model."""

    def __init__(self, net, *, ontology=None, device: str = "cpu", info: Optional[dict] = None,
                 lam: float = DEFAULT_LAM, candidates_per_request: int = 32,
                 hand: Optional[PandaHand] = None, num_queries: Optional[int] = None,
                 antipodal_weight: float = ANTIPODAL_WEIGHT):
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
        self.candidates_per_request = candidates_per_request
        self.hand = hand or PandaHand()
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
        kw.setdefault("num_queries", card.get("planner", {}).get("num_queries"))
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
        if self.has_affordance:
            return MODES
        return ("igsf", "stability_only", "random")

    def task_targets(self) -> dict[str, list[str]]:
        """Each task's target regions, in the ontology's order of preference."""
        return {t: list(self.ontology.targets(t)) for t in self.tasks}

    def describe(self) -> dict:
        return {**self.info, "config": self.config.variant, "num_points": self.num_points,
                "num_queries": self.num_queries,
                "device": str(self.device), "modes": list(self.modes), "tasks": self.tasks}

    # ------------------------------------------------------------------ planning
    def plan(self, points: np.ndarray, task: str, **kw) -> PlanOutput:
        """Plan for one cloud; raises ``ValueError`` for a bad cloud, task or mode."""
        out = self.plan_batch([PlanItem(points=np.asarray(points, np.float32), task=task,
                                        **kw)])[0]
        if isinstance(out, Exception):
            raise out
        return out

    def _validate(self, item: PlanItem) -> Optional[Exception]:
        if item.task not in self.ontology.tasks:
            return ValueError(f"unknown task {item.task!r}; known tasks: "
                              f"{', '.join(self.ontology.tasks)}")
        if item.mode not in self.modes:
            return ValueError(f"unknown mode {item.mode!r}; modes: {', '.join(self.modes)}")
        pts = np.asarray(item.points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            return ValueError(f"points must have shape (M, 3), got {pts.shape}")
        if not 1 <= item.num_grasps <= 100:
            return ValueError(f"num_grasps must lie in 1..100, got {item.num_grasps}")
        return None

    @torch.no_grad()
    def plan_batch(self, items: Sequence[PlanItem]) -> list:
        """Plan for several clouds with one forward pass. Returns, per item, a
        ``PlanOutput`` or the ``Exception`` explaining why that item was refused."""
        results: list = [None] * len(items)
        clouds, centroids, live, t_pre = [], [], [], {}
        ordered = True  # every cloud is in FPS order (none padded): the encoder skips FPS
        for i, item in enumerate(items):
            t0 = time.perf_counter()
            err = self._validate(item)
            if err is not None:
                results[i] = err
                continue
            pts = np.asarray(item.points, dtype=np.float32)
            if not np.isfinite(pts.sum(axis=1)).all():  # a NaN/Inf row (or an overflow)
                pts = pts[np.isfinite(pts).all(axis=1)]
            reason = self._degenerate(pts)
            if reason is not None:
                results[i] = empty_output(reason, timings={"preprocess": 0.0})
                continue
            sub = self._downsample(pts)
            ordered = ordered and len(pts) >= self.num_points
            c = sub.mean(0)
            clouds.append(sub - c)
            centroids.append(c)
            live.append(i)
            t_pre[i] = (time.perf_counter() - t0) * 1000.0
        if not live:
            return results
        t0 = time.perf_counter()
        batch = torch.from_numpy(np.stack(clouds)).to(self.device)
        out = self.net(batch, fps_ordered=ordered, num_queries=self.num_queries)
        t_inf = (time.perf_counter() - t0) * 1000.0 / len(live)
        centres = out.grasp_centres.float().cpu().numpy()
        quats = out.quats.float().cpu().numpy()
        stab = torch.sigmoid(out.stability_logits).float().cpu().numpy()
        widths = out.widths.float().cpu().numpy() if out.widths is not None else None
        probs = (torch.softmax(out.region_logits, dim=-1).float().cpu().numpy()
                 if out.region_logits is not None else None)
        for j, i in enumerate(live):
            item = items[i]
            t0 = time.perf_counter()
            res = self._finish(item, clouds[j], centroids[j], centres[j], quats[j], stab[j],
                               None if widths is None else widths[j],
                               None if probs is None else probs[j])
            res.timings = {"preprocess": t_pre[i], "inference": t_inf,
                           "refine": (time.perf_counter() - t0) * 1000.0}
            results[i] = res
        return results

    def _degenerate(self, pts: np.ndarray) -> Optional[str]:
        if len(pts) < 64:
            return f"only {len(pts)} finite points; at least 64 are needed"
        ext = pts.max(0) - pts.min(0)
        if ext.max() < 1e-3:
            return "the cloud has no extent (all points within 1 mm)"
        x = (pts - pts.mean(0)).astype(np.float64)
        ev = np.linalg.eigvalsh(x.T @ x)[::-1]  # squared singular values, largest first
        if ev[1] < 1e-6 * ev[0] or ev[2] < 1e-8 * ev[0]:
            return "the cloud is a line or a flat sheet; no graspable volume"
        return None

    def _downsample(self, pts: np.ndarray) -> np.ndarray:
        from .ops import downsample_indices

        n = self.num_points
        if len(pts) < n:  # pad by repetition: the network sees a fixed N
            reps = np.resize(np.arange(len(pts)), n)
            return pts[reps]
        idx = downsample_indices(torch.from_numpy(pts)[None], n)[0].numpy()
        return pts[idx]

    def _task_map(self, probs: Optional[np.ndarray], task: str) -> Optional[np.ndarray]:
        """A_T per point, over the targets that count on this object ("first present
        region wins", judged from the predicted region mass)."""
        if probs is None:
            return None
        present = self.ontology.present_regions(probs)
        return np.asarray(self.ontology.task_map(probs, task, present_regions=present),
                          dtype=np.float32)

    def _grasp_affordance(self, poses: np.ndarray, widths: np.ndarray, pts: np.ndarray,
                          task_map: Optional[np.ndarray]) -> np.ndarray:
        """A(G): mean task affordance of the cloud points between the finger pads."""
        if task_map is None or len(poses) == 0:
            return np.zeros(len(poses))
        mask = self.hand.points_between_fingers(poses, pts, width=np.maximum(widths, 0.01))
        cnt = mask.sum(1)
        held = mask.astype(np.float32) @ np.asarray(task_map, dtype=np.float32)  # one GEMV
        return np.where(cnt > 0, held / np.maximum(cnt, 1), 0.0)

    def _finish(self, item: PlanItem, pts, centroid, centres, quats, stab, widths, probs):
        task_map = self._task_map(probs, item.task)
        q = canonical_quat(quats.astype(np.float64))
        poses = np.tile(np.eye(4), (len(q), 1, 1))
        poses[:, :3, :3] = quat_to_matrix(q)
        poses[:, :3, 3] = centres
        w = widths if widths is not None else np.full(len(q), MAX_OPENING)
        up = item.up
        cons = Constraints(pts, self.hand, up=up)
        mode = item.mode
        reason = None
        refined = np.zeros(len(poses), bool)
        # θ ranks every candidate only when γ > 0; otherwise only the answer's are measured
        gamma = self.antipodal_weight if mode == "igsf" else 0.0
        normals = estimate_normals(pts) if gamma > 0 else None
        if mode == "random":
            poses, w, stab = self._random_grasps(pts, item)
            aff = self._grasp_affordance(poses, w, pts, task_map)
            flags = cons.check(poses)
            score = np.zeros(len(poses))
            order = np.arange(len(poses))
            keep = order[: item.num_grasps]
        else:
            if mode == "affordance_only":
                poses, w = self._affordance_grasps(pts, task_map, item)
                stab = np.zeros(len(poses))
                if len(poses) == 0:
                    reason = "no task-affordance region above the threshold"
            aff = self._grasp_affordance(poses, w, pts, task_map)
            theta = (contact_angles(self.hand, poses, pts, normals) if gamma > 0
                     else np.zeros(len(poses)))
            use_aff = mode in ("igsf", "affordance_only") and task_map is not None
            score = stab + (self.lam * aff if use_aff else 0.0) - gamma * theta
            if mode == "affordance_only":
                score = aff
            order = np.argsort(-score, kind="stable")
            do_refine = mode == "igsf" and item.refine and task_map is not None
            poses, w, stab, aff, theta, score, refined, flags, reason = self._refine_and_filter(
                item, order, poses, w, stab, aff, theta, score, pts, normals, task_map, cons,
                do_refine, reason)
            feasible = flags["collision_free"] & flags["above_support"] & flags["inside"]
            order = np.argsort(-score, kind="stable")
            order = order[feasible[order]]
            keep = _distinct(poses, order, item.num_grasps)
            if len(keep) < item.num_grasps and reason is None:
                reason = (f"{len(keep)} feasible distinct grasps of {len(poses)} candidates "
                          "(the rest collide with the cloud, lie outside it or approach from "
                          "below the support plane)")
        keep = np.asarray(keep, dtype=int)
        theta = (theta[keep] if gamma > 0 else contact_angles(self.hand, poses[keep], pts))
        final = poses[keep].copy()
        final[:, :3, 3] += centroid
        return PlanOutput(
            poses=matrix_to_pose(final).reshape(-1, 7),
            base_transforms=centre_to_base(final).reshape(-1, 4, 4),
            widths=np.asarray(w)[keep].astype(np.float64),
            stability=np.asarray(stab)[keep].astype(np.float64),
            affordance=np.asarray(aff)[keep].astype(np.float64),
            scores=np.asarray(score)[keep].astype(np.float64),
            contact_angles=np.asarray(theta, dtype=np.float64),
            refined=np.asarray(refined)[keep],
            collision_free=flags["collision_free"][keep],
            inside=flags["inside"][keep],
            points=(pts + centroid).astype(np.float32) if item.return_affordance else None,
            task_map=task_map if item.return_affordance else None,
            region_probs=probs if item.return_affordance else None,
            reason=reason,
        )

    def _refine_and_filter(self, item, order, poses, w, stab, aff, theta, score, pts, normals,
                           task_map, cons, do_refine, reason):
        """Refine and check the candidates best first, ``candidates_per_request`` at a time,
        until the chunks seen hold ``num_grasps`` feasible grasps that are distinct (they
        survive ``_distinct``, as the answer must), or every candidate has been seen: the
        usual request touches one or two chunks, and an object whose best-scored grasps
        all collide (a bottle too wide for the hand at its body) still gets the feasible
        ones further down the list."""
        parts, ok_poses, ok_scores = [], [], []  # every chunk; its feasible grasps
        params = self.ontology.refine_params(item.task) if do_refine else None
        if do_refine:  # one clustering for every chunk; no region means nothing to refine
            region = task_region(pts, task_map, params)
            if region is None:
                do_refine = False
                reason = reason or NO_REGION_REASON
        step = max(1, self.candidates_per_request)
        for s0 in range(0, len(order), step):
            top = order[s0:s0 + step]
            p_, w_, st_, a_, th_, sc_ = (poses[top], w[top], stab[top], aff[top], theta[top],
                                         score[top])
            if do_refine:
                def a_of(ps, idx, w_=w_):
                    return self._grasp_affordance(ps, w_[idx], pts, task_map)

                r = refine(p_, st_, pts, task_map, cons, params, affordance=a_of,
                           current_affordance=a_, region=region)
                p_, ref_ = r.poses, r.refined
                fl = {"collision_free": r.collision_free, "inside": r.inside,
                      "above_support": r.above_support}
                if ref_.any():  # only the moved grasps have a new A(G) (and θ, if ranked)
                    a_ = a_.copy()
                    a_[ref_] = self._grasp_affordance(p_[ref_], w_[ref_], pts, task_map)
                    if normals is not None:
                        th_ = th_.copy()
                        th_[ref_] = contact_angles(self.hand, p_[ref_], pts, normals)
                sc_ = st_ + self.lam * a_ - self.antipodal_weight * th_  # th_ is 0 at γ = 0
            else:
                fl = cons.check(p_, lazy=True)
                ref_ = np.zeros(len(p_), bool)
            parts.append((p_, w_, st_, a_, th_, sc_, ref_, fl))
            ok = fl["collision_free"] & fl["inside"] & fl["above_support"]
            ok_poses.append(p_[ok])
            ok_scores.append(sc_[ok])
            # enough once num_grasps of them survive the final suppression
            if sum(map(len, ok_poses)) >= item.num_grasps:
                cand, sc = np.concatenate(ok_poses), np.concatenate(ok_scores)
                order_ok = np.argsort(-sc, kind="stable")
                if len(_distinct(cand, order_ok, item.num_grasps)) >= item.num_grasps:
                    break
        if not parts:
            z = np.zeros(0, bool)
            return (poses[:0], w[:0], stab[:0], aff[:0], theta[:0], score[:0], z,
                    {"collision_free": z, "inside": z, "above_support": z}, reason)
        cat = [np.concatenate([pt[i] for pt in parts]) for i in range(7)]
        flags = {k: np.concatenate([pt[7][k] for pt in parts]) for k in parts[0][7]}
        return (*cat, flags, reason)

    def _random_grasps(self, pts: np.ndarray, item: PlanItem):
        """Uniform positions in the cloud's bounding box, uniform rotations; seeded by the
        cloud and task, so the same request gets the same answer."""
        rng = np.random.default_rng(_cloud_seed(pts, item.task))
        n = item.num_grasps
        lo, hi = pts.min(0), pts.max(0)
        poses = np.tile(np.eye(4), (n, 1, 1))
        poses[:, :3, :3] = random_rotations(n, rng)
        poses[:, :3, 3] = rng.uniform(lo, hi, size=(n, 3))
        return poses, np.full(n, MAX_OPENING), np.zeros(n)

    def _affordance_grasps(self, pts: np.ndarray, task_map: Optional[np.ndarray],
                           item: PlanItem):
        """One grasp per affordance cluster centroid: approach from outside the object
        onto the centroid, closing across the cluster's thinnest horizontal extent."""
        if task_map is None:
            return np.zeros((0, 4, 4)), np.zeros(0)
        params = self.ontology.refine_params(item.task)
        region = task_region(pts, task_map, params)
        if region is None:
            return np.zeros((0, 4, 4)), np.zeros(0)
        c = region.centroid
        approach = normalize(pts.mean(0) - c)
        if np.linalg.norm(pts.mean(0) - c) < 1e-6:
            approach = np.array([0.0, 0.0, -1.0])
        local = pts[region.members] - c
        _, _, vt = np.linalg.svd(local - local.mean(0), full_matrices=False)
        poses = []
        for axis in vt:  # try the cluster's principal axes as closing directions
            if abs(axis @ approach) > 0.9:
                continue
            t = np.eye(4)
            t[:3, :3] = grasp_frame(approach, axis)
            t[:3, 3] = c
            poses.append(t)
        poses = np.asarray(poses).reshape(-1, 4, 4)
        return poses, np.full(len(poses), MAX_OPENING)

