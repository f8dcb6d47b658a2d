"""Validation of a network (per-point and per-query metrics) and of the planner
(top-1 grasps per task) on held-out views. Used by ``igsf-train`` and
``igsf-eval``; results are plain dicts ready for JSON.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .data.regions import REGIONS
from .metrics import average_precision, coverage, pose_match


def _spread(n_items: int, k: int) -> np.ndarray:
    if k <= 0 or k >= n_items:
        return np.arange(n_items)
    return np.unique(np.linspace(0, n_items - 1, k).round().astype(int))


@torch.no_grad()
def evaluate_network(net, dataset, *, max_views: int = 200, device="cpu",
                     batch_size: int = 8) -> dict:
    """Region IoU (per region and mean), stability AP at the FPS queries (positives:
    a stable contact within the dataset's radius; every other query is a negative), and
    grasp coverage: the share of ground-truth stable grasp centres seen in the view that
    have a predicted positive (S ≥ 0.5) within 2 cm.

    With the contact stream, at the positive FPS queries whose labels record touched
    regions, the stream fed each query's labelled grasp (as in training):
    ``contact_finger_accuracy`` (a finger's most probable class is the region it
    touched, "none" included), ``contact_pair_accuracy`` (both fingers right) and
    ``contact_grasps`` (how many grasps were judged).

    With the held judgement and a dataset that carries labelled grasps per view
    (``GraspViewDataset(..., held_grasps=E)``): ``held_ap`` and ``held_auc``, the
    judgement ``H`` of those grasps at their poses against their labels (held and lifted
    level), ``held_positive_share`` and ``held_grasps``."""
    from .losses import contact_teacher_poses, held_poses

    net.eval()
    idx = _spread(len(dataset), max_views)
    r = len(REGIONS)
    inter, union = np.zeros(r), np.zeros(r)
    scores, labels, covs = [], [], []
    finger_ok, pair_ok = [], []
    held_h, held_y = [], []
    judges = (net.grasp_field.contact is not None and net.grasp_field.contact.held is not None)
    for s in range(0, len(idx), batch_size):
        items = [dataset[int(i)] for i in idx[s:s + batch_size]]
        batch = {k: torch.stack([it[k] for it in items]).to(device) for k in items[0]}
        out = net(batch["points"])
        if out.region_logits is not None:
            pred = out.region_logits.argmax(-1).cpu().numpy()
            tgt = batch["regions"].cpu().numpy()
            for c in range(r):
                p, t = pred == c, tgt == c
                inter[c] += np.logical_and(p, t).sum()
                union[c] += np.logical_or(p, t).sum()
        qi = out.query_idx
        if out.contact_logits is not None and "grasp_touched_valid" in batch:
            teacher = contact_teacher_poses(batch, batch["points"], qi)
            logits = net.score_contacts(batch["points"], teacher, output=out)
            m = teacher.mask
            if bool(m.any()):
                want = torch.gather(batch["grasp_touched"], 1,
                                    qi.unsqueeze(-1).expand(-1, -1, 2))[m]
                want = torch.where(want < 0, torch.full_like(want, r), want)
                right = (logits[m].argmax(-1) == want).cpu().numpy()
                finger_ok.append(right.ravel())
                pair_ok.append(right.all(-1))
        if judges and "held_valid" in batch:
            _, h = net.judge_grasps(batch["points"], held_poses(batch), output=out)
            v = batch["held_valid"] > 0.5
            held_h.append(torch.sigmoid(h[v]).cpu().numpy())
            held_y.append(batch["held_label"][v].cpu().numpy() > 0.5)
        pos_q = torch.gather(batch["grasp_pos"], 1, qi).cpu().numpy() > 0.5
        stab = out.stability.cpu().numpy()
        scores.append(stab.ravel())
        labels.append(pos_q.ravel())
        centres = out.grasp_centres.cpu().numpy()
        pts = batch["points"].cpu().numpy()
        off = batch["grasp_offset"].cpu().numpy()
        gp = batch["grasp_pos"].cpu().numpy() > 0.5
        for b in range(len(items)):
            gt_c = np.unique(np.round(pts[b][gp[b]] + off[b][gp[b]], 4), axis=0)
            if len(gt_c) == 0:
                continue
            pred_c = centres[b][stab[b] >= 0.5]
            covs.append(coverage(_as_poses(pred_c), _as_poses(gt_c), 0.02))
    report: dict = {"views": int(len(idx))}
    if union.sum() > 0:
        ious = np.where(union > 0, inter / np.maximum(union, 1), np.nan)
        report["region_miou"] = float(np.nanmean(ious))
        report.update({f"iou_{name}": (None if np.isnan(v) else float(v))
                       for name, v in zip(REGIONS, ious, strict=True)})
    report["stability_ap"] = average_precision(np.concatenate(scores), np.concatenate(labels))
    report["stability_positive_share"] = float(np.concatenate(labels).mean())
    report["grasp_coverage"] = float(np.mean(covs)) if covs else float("nan")
    if getattr(net.cfg, "use_contact_head", False):
        fingers = np.concatenate(finger_ok) if finger_ok else np.zeros(0, bool)
        pairs = np.concatenate(pair_ok) if pair_ok else np.zeros(0, bool)
        report["contact_finger_accuracy"] = float(fingers.mean()) if len(fingers) else float("nan")
        report["contact_pair_accuracy"] = float(pairs.mean()) if len(pairs) else float("nan")
        report["contact_grasps"] = int(len(pairs))
    if held_h:
        h, y = np.concatenate(held_h), np.concatenate(held_y)
        report["held_ap"] = average_precision(h, y)
        report["held_auc"] = _auc(h, y)
        report["held_positive_share"] = float(y.mean()) if len(y) else float("nan")
        report["held_grasps"] = int(len(y))
    return report


def _auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (the chance that a positive outscores a negative, ties
    half); NaN without both classes."""
    from scipy.stats import rankdata

    y = np.asarray(labels, bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    r = rankdata(np.asarray(scores, np.float64))
    return float((r[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def _as_poses(centres: np.ndarray) -> np.ndarray:
    t = np.tile(np.eye(4), (len(centres), 1, 1))
    t[:, :3, 3] = centres
    return t


#: Labelled grasps per view that the held judgement is scored on.
HELD_EVAL_GRASPS = 64

#: The neighbourhood in which a labelled grasp judges a planned one (top-1 precision
#: and the label-judged shares): translation (m) and rotation (degrees, either twin).
MATCH_DIST = 0.02
MATCH_ANGLE_DEG = 20.0


def follows_shared_rule(gs) -> bool:
    """Whether a :class:`~model.data.acronym.GraspSet`'s ``object_in_gripper`` is the
    shared success rule's "held and lifted level" (files labelled under it record
    ``held`` and ``turn_deg`` beside it; older files' ``object_in_gripper`` meant held
    after the lift and shake, however far the object swung)."""
    return "held" in gs.extras and "turn_deg" in gs.extras


def nearest_labelled(top: np.ndarray, centres: np.ndarray) -> int | None:
    """Index of the labelled grasp (``centres (M, 4, 4)``, stable or not) nearest the
    grasp ``top (4, 4)`` among those within ``MATCH_DIST`` and ``MATCH_ANGLE_DEG`` (the
    neighbourhood of the top-1 precision), nearest by ``d / MATCH_DIST + θ /
    MATCH_ANGLE_DEG``; ``None`` when none lies that near."""
    from .geometry import rotation_angle_between

    ok = np.nonzero(pose_match(top[None], centres, MATCH_DIST, MATCH_ANGLE_DEG)[0])[0]
    if len(ok) == 0:
        return None
    d = np.linalg.norm(centres[ok, :3, 3] - top[:3, 3], axis=1)
    ang = np.rad2deg(rotation_angle_between(np.broadcast_to(top[:3, :3], (len(ok), 3, 3)),
                                            centres[ok, :3, :3]))
    return int(ok[np.argmin(d / MATCH_DIST + ang / MATCH_ANGLE_DEG)])


def judge_top_grasp(top: np.ndarray | None, centres: np.ndarray, success: np.ndarray,
                    touched: np.ndarray | None, targets, *,
                    shared_rule: bool = True) -> dict:
    """What the labels of one object say of a plan's top grasp.

    Parameters
    ----------
    top : (4, 4) the top grasp (grasp-centre pose, object frame), ``None`` for no plan
    centres : (M, 4, 4) the labelled grasps; success : (M,) their ``object_in_gripper``
    touched : (M, 2) their per-finger touched regions (``-1`` none), ``None`` when the
        labels do not record them
    targets : the task's target regions on this object (names or indices)
    shared_rule : ``success`` is the shared rule's "held and lifted level"
        (:func:`follows_shared_rule`)

    Returns
    -------
    ``hit``: a stable labelled grasp lies within the neighbourhood (top-1 precision);
    ``labelled``: any labelled grasp does (``None`` without a plan); ``lifted_level``:
    the nearest labelled grasp (:func:`nearest_labelled`) lifted the object level
    (``None`` when ``success`` is not the shared rule); ``aligned_contact``: it did, and
    both of its fingers touched target regions, the harness's task alignment
    (``sim_harness/metrics.py::task_aligned``) read from the labels (``None`` without
    ``touched``). A plan with no grasp, or whose top grasp no label lies near, scores 0
    on each.
    """
    idx = {REGIONS.index(t) if isinstance(t, str) else int(t) for t in targets}
    lifted = 0.0 if shared_rule else None
    contact = 0.0 if touched is not None else None
    if top is None:
        return {"hit": 0.0, "labelled": None, "lifted_level": lifted,
                "aligned_contact": contact}
    ok = np.asarray(success, dtype=bool)
    out = {"hit": float(pose_match(top[None], centres[ok], MATCH_DIST, MATCH_ANGLE_DEG).any()),
           "labelled": float(pose_match(top[None], centres, MATCH_DIST, MATCH_ANGLE_DEG).any())}
    j = nearest_labelled(top, centres)
    if j is not None:
        if shared_rule:
            lifted = float(ok[j])
        if touched is not None:
            contact = float(ok[j] and bool(idx) and all(int(r) in idx for r in touched[j]))
    out["lifted_level"], out["aligned_contact"] = lifted, contact
    return out


def evaluate_planner(planner, folders, *, views_per_object: int = 2, tasks=None,
                     progress: bool = True, verify: bool = False,
                     plans: list | None = None) -> dict:
    """Top-1 metrics of the planner on held-out object folders (views in the object
    frame, z up, as the harness sends them):

    - ``top1_precision``: the top grasp lies within 2 cm and 20° (symmetric) of a
      ground-truth stable grasp of the object;
    - ``top1_task_alignment[task]``: the majority ground-truth region of the view points
      between the finger pads is one the ontology counts for the task on this object;
    - ``top1_task_alignment_visible[task]``: the same, with the targets chosen from the
      regions visible in the view (at least 2 % of its points) rather than on the whole
      object, so a handle hidden behind the mug does not count against the planner;
    - ``top1_task_alignment_ceiling[task]``: the share of objects with at least one
      ground-truth stable grasp whose two fingers both touch target regions: what a
      perfect planner could reach (a bottle has no rim to drink from; a bowl's body is
      wider than the open hand);
    - ``top1_precision_per_category``: the same precision per object category (where a
      planner misses: the categories with few labelled stable grasps);
    - ``top1_precision_ceiling``: the share of plans on objects with at least one
      labelled stable grasp, what a perfect planner could reach (a heavy pitcher may
      have none that the 20 N hand holds, and every plan on it is a miss);
    - ``top1_unlabelled_share``: the share of plans whose top grasp has no labelled
      candidate at all, stable or not, within 2 cm and 20°: the labels never tried that
      pose, so it counts as a miss whatever it would do. ``top1_precision_labelled`` is
      the precision over the other plans, where the labels can judge the grasp. A large
      unlabelled share means the labels are too sparse for the precision to measure the
      planner (``igsf-data --candidates``);
    - ``feasible_share``: returned grasps flagged collision-free and inside (the planner's
      own checks), and ``mesh_collision_free_share``: the same grasps checked against the
      object's true mesh with the real hand geometry;
    - ``top1_lifted_level``: the share of top grasps whose nearest labelled grasp
      (within 2 cm and 20°, :func:`nearest_labelled`) lifted the object level, the
      shared success rule (``model/data/success.py``); only over objects labelled under
      that rule;
    - ``top1_contact_task_alignment[task]`` (and ``_mean``): the share of top grasps whose
      nearest labelled grasp lifted the object level *and* touched a target region of
      the task with each finger (the labels' ``touched_regions``): the harness's task
      alignment, read from the labels; only over objects whose labels record touched
      regions. ``top1_task_alignment_ceiling`` is its ceiling;
    - with ``verify``, the top grasp itself in the very PyBullet check that made the
      labels (a floating Panda hand closes, lifts and shakes; ``model.data.physics``),
      which does not depend on how densely the labels cover the object:
      ``top1_held`` (and ``top1_held_per_task``): both fingers still on the object after
      the lift and shake (what the labels' ``object_in_gripper`` meant before the shared
      rule); ``top1_lifted_level_verified``: held and lifted level by the shared rule;
      ``top1_contact_task_alignment_verified[task]``: lifted level with each finger on a
      target region.

    ``plans``, when a list, receives one dict per plan (object, category, seed, view, task,
    ``hit``, ``aligned``, ``aligned_visible``, ``lifted_level`` and ``aligned_contact``
    (None where the labels cannot say), ``held``, ``lifted_level_verified`` and
    ``aligned_contact_verified`` with ``verify``, else None, ``labelled`` (a labelled
    candidate lies near the top grasp; None without one) and ``pose``, the top grasp
    ``[x, y, z, qw, qx, qy, qz]`` in the object frame): the rows that
    :func:`paired_comparison` pairs across two evaluations.
    """
    from tqdm import tqdm

    from .data.acronym import read_acronym_h5
    from .data.mesh import LabelledObject
    from .data.physics import convex_pieces, verify_grasps
    from .data.views import load_views
    from .geometry import pose_to_matrix

    tasks = list(tasks or planner.tasks)
    onto = planner.ontology
    feas, mesh_ok = [], []
    rows: list[dict] = plans if plans is not None else []  # one per plan: the top-1 shares
    reachable: list[float] = []  # per plan: its object has a labelled stable grasp
    ceiling: dict[str, list[float]] = {t: [] for t in tasks}
    for folder in tqdm(list(folders), desc="planner eval", disable=not progress):
        obj = LabelledObject.load(folder)
        gs = read_acronym_h5(folder / "grasps.h5")
        labelled = gs.centres
        stable = labelled[gs.success]
        shared_rule = follows_shared_rule(gs)
        present = obj.regions
        if gs.touched_regions is not None:
            touched = gs.touched_regions[gs.success]
            for task in tasks:
                idx = [REGIONS.index(r) for r in onto.select_targets(task, present)]
                ceiling[task].append(float(len(idx) > 0 and np.isin(touched, idx).all(1).any()))
        pieces = convex_pieces(obj, folder) if verify else None
        views = load_views(folder)
        for vi, v in enumerate(views[:views_per_object]):
            if len(v.points) < 64:
                continue
            share = np.bincount(v.regions.astype(int), minlength=len(REGIONS)) / len(v.regions)
            visible = tuple(r for r, s in zip(REGIONS, share, strict=True) if s >= 0.02)
            for task in tasks:
                reachable.append(float(len(stable) > 0))
                out = planner.plan(v.points, task, num_grasps=5)
                targets = onto.select_targets(task, present)
                row = {"object": folder.name, "category": obj.category, "seed": obj.seed,
                       "view": vi,
                       "task": task, "hit": 0.0, "aligned": 0.0, "aligned_visible": 0.0,
                       "held": 0.0 if verify else None, "labelled": None, "pose": None,
                       **{k: v for k, v in judge_top_grasp(
                           None, labelled, gs.success, gs.touched_regions, targets,
                           shared_rule=shared_rule).items() if k not in ("hit", "labelled")},
                       "lifted_level_verified": 0.0 if verify else None,
                       "aligned_contact_verified": 0.0 if verify else None}
                rows.append(row)
                if len(out) == 0:
                    continue
                poses = pose_to_matrix(out.poses)
                top = poses[0]
                row["pose"] = [round(float(x), 6) for x in out.poses[0]]
                row.update(judge_top_grasp(top, labelled, gs.success, gs.touched_regions,
                                           targets, shared_rule=shared_rule))
                if verify:
                    res = verify_grasps(obj, pieces, top[None], seed=0)
                    lifted = bool(res.object_in_gripper[0])
                    row["held"] = float(res.held[0] if res.held is not None else lifted)
                    row["lifted_level_verified"] = float(lifted)
                    row["aligned_contact_verified"] = float(lifted and all(
                        int(r) >= 0 and REGIONS[int(r)] in targets
                        for r in res.touched_regions[0]))
                between = planner.hand.points_between_fingers(top, v.points,
                                                              width=max(out.widths[0], 0.01))
                ok = ok_vis = 0.0
                if between.any():
                    reg = np.bincount(v.regions[between].astype(int), minlength=len(REGIONS))
                    majority = REGIONS[int(reg.argmax())]
                    ok = float(majority in onto.select_targets(task, present))
                    ok_vis = float(majority in onto.select_targets(task, visible))
                row["aligned"], row["aligned_visible"] = ok, ok_vis
                feas.extend((out.collision_free & out.inside).tolist())
                mesh_ok.extend((~planner.hand.collides_with_mesh(poses, obj.mesh)).tolist())

    def share(key: str, field: str | None = None, value=None) -> float:
        """Mean of ``key`` over the plans (those whose ``field`` is ``value``)."""
        v = [r[key] for r in rows if field is None or r[field] == value]
        return float(np.mean(v)) if v else float("nan")

    per_task = {t: share("aligned", "task", t) for t in tasks}
    per_task_vis = {t: share("aligned_visible", "task", t) for t in tasks}
    extra: dict = {}
    if verify:
        verified = {t: share("aligned_contact_verified", "task", t) for t in tasks}
        extra = {"top1_held": share("held"),
                 "top1_held_per_task": {t: share("held", "task", t) for t in tasks},
                 "top1_lifted_level_verified": share("lifted_level_verified"),
                 "top1_contact_task_alignment_verified": verified,
                 "top1_contact_task_alignment_verified_mean":
                     float(np.nanmean(list(verified.values())))}
    return {
        **top1_label_metrics(rows),
        "top1_precision_ceiling": float(np.mean(reachable)) if reachable else float("nan"),
        "top1_task_alignment": per_task,
        "top1_task_alignment_mean": float(np.nanmean(list(per_task.values()))),
        "top1_task_alignment_visible": per_task_vis,
        "top1_task_alignment_visible_mean": float(np.nanmean(list(per_task_vis.values()))),
        "top1_task_alignment_ceiling": {t: (float(np.mean(v)) if v else float("nan"))
                                        for t, v in ceiling.items()},
        "feasible_share": float(np.mean(feas)) if feas else float("nan"),
        "mesh_collision_free_share": float(np.mean(mesh_ok)) if mesh_ok else float("nan"),
        "plans": len(rows),
        **extra,
    }


def top1_label_metrics(rows: list[dict]) -> dict:
    """What the labels say of the plan rows' top grasps (:func:`evaluate_planner`):
    ``top1_precision`` overall and per category (in the rows' order),
    ``top1_unlabelled_share`` (no labelled candidate near the top grasp, over the plans
    that returned one) and ``top1_precision_labelled`` (precision over the others). NaN
    where a share has no plans.

    Where rows carry them (not None), also ``top1_lifted_level`` (the mean of
    ``lifted_level``) and ``top1_contact_task_alignment`` per task (in the rows' order)
    with its ``_mean`` over tasks (:func:`judge_top_grasp`); rows without them (older
    labels) add no keys, so their summaries stay as they were."""
    def mean(values) -> float:
        values = list(values)
        return float(np.mean(values)) if values else float("nan")

    answered = [r for r in rows if r.get("labelled") is not None]
    out = {
        "top1_precision": mean(r["hit"] for r in rows),
        "top1_precision_per_category": {
            c: mean(r["hit"] for r in rows if r["category"] == c)
            for c in dict.fromkeys(r["category"] for r in rows)},
        "top1_unlabelled_share": mean(not r["labelled"] for r in answered),
        "top1_precision_labelled": mean(r["hit"] for r in answered if r["labelled"]),
    }
    lifted = [r["lifted_level"] for r in rows if r.get("lifted_level") is not None]
    if lifted:
        out["top1_lifted_level"] = mean(lifted)
    contact = [r for r in rows if r.get("aligned_contact") is not None]
    if contact:
        per_task = {t: mean(r["aligned_contact"] for r in contact if r["task"] == t)
                    for t in dict.fromkeys(r["task"] for r in contact)}
        out["top1_contact_task_alignment"] = per_task
        out["top1_contact_task_alignment_mean"] = float(np.nanmean(list(per_task.values())))
    return out


def rejudge_plans(rows: list[dict], folders, ontology=None) -> list[dict]:
    """The plan rows of :func:`evaluate_planner` with ``hit``, ``labelled``,
    ``lifted_level`` and ``aligned_contact`` judged again (:func:`judge_top_grasp`)
    against the labels (``grasps.h5``) of other object folders: the same objects
    labelled more densely, say (``igsf-data labels --candidates``), or under the shared
    success rule. The task targets come from ``ontology`` (default: the default
    ontology file, as the planner's and the harness's). Rows are matched to folders by
    object name; the other fields are kept. Raises ``ValueError`` when a row's object has
    no folder, or a folder holds another object (its seed differs)."""
    import json

    from .data.acronym import read_acronym_h5
    from .data.mesh import LabelledObject
    from .geometry import pose_to_matrix
    from .ontology import Ontology

    onto = ontology or Ontology.load()
    by_name = {f.name: f for f in map(Path, folders)}
    labels: dict[str, tuple] = {}
    out = []
    for r in rows:
        name = r["object"]
        if name not in labels:
            if name not in by_name:
                raise ValueError(f"no object folder for {name} among the {len(by_name)} given")
            folder = by_name[name]
            seed = json.loads((folder / "object.json").read_text()).get("seed")
            if r.get("seed") is not None and seed != r["seed"]:
                raise ValueError(f"{folder} holds another {name} (seed {seed}, not {r['seed']})")
            gs = read_acronym_h5(folder / "grasps.h5")
            labels[name] = (gs.centres, gs.success, gs.touched_regions,
                            follows_shared_rule(gs), LabelledObject.load(folder).regions)
        centres, success, touched, shared_rule, present = labels[name]
        row = dict(r)
        top = (pose_to_matrix(np.asarray(r["pose"], dtype=np.float64))
               if r.get("pose") is not None else None)
        judged = judge_top_grasp(top, centres, success, touched,
                                 onto.select_targets(r["task"], present),
                                 shared_rule=shared_rule)
        if top is None:  # no plan: hit and labelled stay as they were
            judged = {k: v for k, v in judged.items() if k not in ("hit", "labelled")}
        row.update(judged)
        out.append(row)
    return out


def paired_comparison(rows_a: list[dict], rows_b: list[dict],
                      keys=("hit", "held", "aligned", "aligned_visible", "lifted_level",
                            "aligned_contact", "lifted_level_verified",
                            "aligned_contact_verified")) -> dict:
    """Pair two evaluations' per-plan rows (same object, view and task) and compare each
    0/1 outcome: the means, the discordant pairs (``a_only``: a succeeds where b fails;
    ``b_only``) and the exact two-sided McNemar p-value (a binomial test on the
    discordant pairs; 1.0 when there are none). A key absent from either side, or None
    in a row (``held`` without ``--verify``, ``aligned_contact`` on labels without
    touched regions) is skipped.

    Raises ``ValueError`` when the two evaluations did not plan the same views."""
    from scipy.stats import binomtest

    def index(rows):
        return {(r["object"], r["view"], r["task"]): r for r in rows}

    ia, ib = index(rows_a), index(rows_b)
    if ia.keys() != ib.keys():
        only = sorted(set(ia) ^ set(ib))
        raise ValueError(f"the two evaluations planned different views ({len(only)} plans "
                         f"in one only, e.g. {only[0]}); run both with the same --data and "
                         "--views-per-object")
    plans = sorted(ia)
    out: dict = {"plans": len(plans)}
    for k in keys:
        a = [ia[p].get(k) for p in plans]
        b = [ib[p].get(k) for p in plans]
        if not plans or any(x is None for x in a + b):
            continue
        a_arr, b_arr = np.asarray(a) > 0.5, np.asarray(b) > 0.5
        a_only, b_only = int((a_arr & ~b_arr).sum()), int((b_arr & ~a_arr).sum())
        p = binomtest(a_only, a_only + b_only, 0.5).pvalue if a_only + b_only else 1.0
        out[k] = {"a": float(a_arr.mean()), "b": float(b_arr.mean()), "a_only": a_only,
                  "b_only": b_only, "p_value": float(p)}
    return out


def _read_plans(path) -> list[dict]:
    import json

    with open(path, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]


def main(argv=None) -> int:
    """``igsf-eval``: network and planner metrics of a weights file on held-out views."""
    import argparse
    import json

    from .data.dataset import GraspViewDataset, labelled_folders, object_folders
    from .planner import Planner
    from .weights import WeightsError, load_checked, read_card, write_card

    p = argparse.ArgumentParser(prog="igsf-eval", description=main.__doc__)
    p.add_argument("--weights", type=Path, default=None, help="the weights to evaluate")
    p.add_argument("--data", type=Path, default=Path("data/test"), help="held-out object folders")
    p.add_argument("--views", type=int, default=400, help="views for the network metrics")
    p.add_argument("--views-per-object", type=int, default=2, help="views per object (planner)")
    p.add_argument("--out", type=Path, default=None, help="JSON report (default: print)")
    p.add_argument("--update-card", action="store_true",
                   help="write the metrics into the weights' model card")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--verify", action="store_true",
                   help="also check each top grasp in the PyBullet label test (top1_held)")
    p.add_argument("--lam", type=float, default=None,
                   help="planner: weight of the task affordance in the ranking S + lam*A "
                        "- gamma*theta (default: the planner's, model.planner.DEFAULT_LAM)")
    p.add_argument("--antipodal-weight", type=float, default=None,
                   help="planner: weight per degree of contact angle in S + lam*A - "
                        "gamma*theta (default: the planner's, model.planner.ANTIPODAL_WEIGHT; 0 "
                        "ranks by S + lam*A)")
    p.add_argument("--num-queries", type=int, default=None,
                   help="planner: grasp-field queries per cloud (default: the card's "
                        "planner.num_queries, else the training count)")
    p.add_argument("--plans-out", type=Path, default=None,
                   help="write one JSON row per plan (hit, aligned, held) for --compare")
    p.add_argument("--compare", type=Path, nargs=2, metavar=("A", "B"), default=None,
                   help="instead of evaluating: pair two --plans-out files (same views) and "
                        "print each outcome's discordant plans and McNemar p-value")
    p.add_argument("--rejudge", type=Path, default=None, metavar="PLANS",
                   help="instead of evaluating: judge the rows of a --plans-out file again "
                        "against the labels under --data (the same objects relabelled) and "
                        "print their label metrics (top1_precision, top1_lifted_level, "
                        "top1_contact_task_alignment); --plans-out writes the rejudged rows")
    a = p.parse_args(argv)
    if a.rejudge:
        try:
            rows = rejudge_plans(_read_plans(a.rejudge), object_folders(a.data))
        except (OSError, ValueError, KeyError) as exc:
            print(f"igsf-eval: cannot rejudge: {exc}")
            return 2
        if a.plans_out:
            a.plans_out.parent.mkdir(parents=True, exist_ok=True)
            a.plans_out.write_text("".join(json.dumps(r) + "\n" for r in rows))
        text = json.dumps({"plans": len(rows), "labels": str(a.data),
                           **top1_label_metrics(rows)}, indent=2)
        if a.out:
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_text(text + "\n")
        print(text)
        return 0
    if a.compare:
        try:
            cmp = paired_comparison(_read_plans(a.compare[0]), _read_plans(a.compare[1]))
        except (OSError, ValueError, KeyError) as exc:
            print(f"igsf-eval: cannot compare: {exc}")
            return 2
        print(f"{cmp['plans']} paired plans; A = {a.compare[0]}, B = {a.compare[1]}")
        print("| outcome | A | B | A only | B only | McNemar p |\n|---|---|---|---|---|---|")
        for k, v in cmp.items():
            if isinstance(v, dict):
                print(f"| {k} | {v['a']:.3f} | {v['b']:.3f} | {v['a_only']} | {v['b_only']} "
                      f"| {v['p_value']:.3g} |")
        return 0
    if a.weights is None:
        p.error("--weights is required (or --compare A B)")
    torch.set_num_threads(a.threads)
    if a.num_queries is not None and a.num_queries < 1:
        print(f"igsf-eval: --num-queries must be >= 1, got {a.num_queries}")
        return 2
    overrides = {k: v for k, v in (("lam", a.lam), ("num_queries", a.num_queries),
                                   ("antipodal_weight", a.antipodal_weight))
                 if v is not None}
    try:
        labelled_folders(a.data)
        net, _ = load_checked(a.weights)
        planner = Planner.from_weights(a.weights, **overrides)
    except (WeightsError, ValueError) as exc:
        print(f"igsf-eval: {exc}")
        return 2
    ds = GraspViewDataset(a.data, net.cfg.encoder.num_points, augment=False,
                          held_grasps=HELD_EVAL_GRASPS if net.cfg.use_held_head else 0)
    report = evaluate_network(net, ds, max_views=a.views)
    rows: list[dict] = []
    report["planner"] = {"lam": planner.lam, "antipodal_weight": planner.antipodal_weight,
                         "num_queries": planner.num_queries}
    report.update(evaluate_planner(planner, object_folders(a.data),
                                   views_per_object=a.views_per_object, verify=a.verify,
                                   plans=rows))
    if a.plans_out:
        a.plans_out.parent.mkdir(parents=True, exist_ok=True)
        a.plans_out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    text = json.dumps(report, indent=2)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")
    print(text)
    if a.update_card:
        card = read_card(a.weights)
        flat = {k: v for k, v in report.items() if isinstance(v, (int, float))}
        flat.update({f"top1_task_alignment_{t}": v
                     for t, v in report["top1_task_alignment"].items()})
        flat.update({f"top1_held_{t}": v for t, v in report.get("top1_held_per_task", {}).items()})
        for key in ("top1_contact_task_alignment", "top1_contact_task_alignment_verified"):
            flat.update({f"{key}_{t}": v for t, v in report.get(key, {}).items()})
        flat.update({f"top1_precision_{c}": v
                     for c, v in report["top1_precision_per_category"].items()})
        flat.update({f"top1_task_alignment_visible_{t}": v
                     for t, v in report["top1_task_alignment_visible"].items()})
        ceil = report["top1_task_alignment_ceiling"]
        flat.update({f"top1_task_alignment_ceiling_{t}": v for t, v in ceil.items()})
        flat["top1_task_alignment_ceiling_mean"] = float(np.nanmean(list(ceil.values())))
        card["metrics"] = {**card.get("metrics", {}), **flat}
        write_card(a.weights, card)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
