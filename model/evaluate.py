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
    have a predicted positive (S ≥ 0.5) within 2 cm."""
    net.eval()
    idx = _spread(len(dataset), max_views)
    r = len(REGIONS)
    inter, union = np.zeros(r), np.zeros(r)
    scores, labels, covs = [], [], []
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
    return report


def _as_poses(centres: np.ndarray) -> np.ndarray:
    t = np.tile(np.eye(4), (len(centres), 1, 1))
    t[:, :3, 3] = centres
    return t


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
    - with ``verify``, ``top1_held`` (and per task, ``top1_held_per_task``): the share of
      top grasps that hold the object in the very PyBullet check that made the labels
      (a floating Panda hand closes, lifts and shakes; ``model.data.physics``). It judges
      the grasp itself rather than its distance to a sampled label, so it does not
      depend on how densely the labels cover the object's stable grasps.

    ``plans``, when a list, receives one dict per plan (object, category, seed, view, task,
    ``hit``, ``aligned``, ``aligned_visible``, ``held`` with ``verify``, else None,
    ``labelled`` (a labelled candidate lies near the top grasp; None without one) and
    ``pose``, the top grasp ``[x, y, z, qw, qx, qy, qz]`` in the object frame): the rows
    that :func:`paired_comparison` pairs across two evaluations.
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
                row = {"object": folder.name, "category": obj.category, "seed": obj.seed,
                       "view": vi,
                       "task": task, "hit": 0.0, "aligned": 0.0, "aligned_visible": 0.0,
                       "held": 0.0 if verify else None, "labelled": None, "pose": None}
                rows.append(row)
                if len(out) == 0:
                    continue
                poses = pose_to_matrix(out.poses)
                top = poses[0]
                row["pose"] = [round(float(x), 6) for x in out.poses[0]]
                row["hit"] = float(pose_match(top[None], stable, 0.02, 20.0).any())
                row["labelled"] = float(pose_match(top[None], labelled, 0.02, 20.0).any())
                if verify:
                    res = verify_grasps(obj, pieces, top[None], seed=0)
                    row["held"] = float(res.object_in_gripper[0])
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
        extra = {"top1_held": share("held"),
                 "top1_held_per_task": {t: share("held", "task", t) for t in tasks}}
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
    where a share has no plans."""
    def mean(values) -> float:
        values = list(values)
        return float(np.mean(values)) if values else float("nan")

    answered = [r for r in rows if r.get("labelled") is not None]
    return {
        "top1_precision": mean(r["hit"] for r in rows),
        "top1_precision_per_category": {
            c: mean(r["hit"] for r in rows if r["category"] == c)
            for c in dict.fromkeys(r["category"] for r in rows)},
        "top1_unlabelled_share": mean(not r["labelled"] for r in answered),
        "top1_precision_labelled": mean(r["hit"] for r in answered if r["labelled"]),
    }


def rejudge_plans(rows: list[dict], folders) -> list[dict]:
    """The plan rows of :func:`evaluate_planner` with ``hit`` and ``labelled`` judged
    again against the labels (``grasps.h5``) of other object folders: the same objects
    labelled more densely, say (``igsf-data labels --candidates``). Rows are matched to
    folders by object name; the other fields are kept. Raises ``ValueError`` when a
    row's object has no folder, or a folder holds another object (its seed differs)."""
    import json

    from .data.acronym import read_acronym_h5
    from .geometry import pose_to_matrix

    by_name = {f.name: f for f in map(Path, folders)}
    labels: dict[str, tuple[np.ndarray, np.ndarray]] = {}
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
            labels[name] = (gs.centres, gs.success)
        centres, success = labels[name]
        row = dict(r)
        if r.get("pose") is not None:
            top = pose_to_matrix(np.asarray(r["pose"], dtype=np.float64))[None]
            row["hit"] = float(pose_match(top, centres[success], 0.02, 20.0).any())
            row["labelled"] = float(pose_match(top, centres, 0.02, 20.0).any())
        out.append(row)
    return out


def paired_comparison(rows_a: list[dict], rows_b: list[dict],
                      keys=("hit", "held", "aligned", "aligned_visible")) -> dict:
    """Pair two evaluations' per-plan rows (same object, view and task) and compare each
    0/1 outcome: the means, the discordant pairs (``a_only``: a succeeds where b fails;
    ``b_only``) and the exact two-sided McNemar p-value (a binomial test on the
    discordant pairs; 1.0 when there are none). A key absent from either side (``held``
    without ``--verify``) is skipped.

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
    a = p.parse_args(argv)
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
    ds = GraspViewDataset(a.data, net.cfg.encoder.num_points, augment=False)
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
