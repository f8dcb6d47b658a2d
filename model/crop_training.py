"""Training the crop judgement ``C(G)`` (:mod:`model.crop_judge`): its training set from
the planner rows of ``igsf-data planned`` and the labelled grasps their views saw, and
the fit.

    python -m model.crop_training train --data data/train \
        --out model/weights/igsf_crop_judge.safetensors [--task-aware [WEIGHTS]]
    python -m model.crop_training train --harness RUN... --task-aware \
        --init model/weights/igsf_crop_judge.safetensors --out FILE [--pairwise W]
    python -m model.crop_training ensemble A B... --out FILE

The second learns from the harness's own outcomes (``igsf-harness answers``); the
shipped card's judgement was made so (its card has the exact command).

A task-aware set needs a planner (its network predicts each view's ``A_T``), so this
module, not :mod:`model.crop_judge` (which the planner itself uses), builds one.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from torch import nn

from .crop_judge import CROP_POINTS, CropEnsemble, CropJudge, crop_inputs, save_crop_judge

__all__ = ["ensemble", "harness_set", "main", "merge_sets", "train_crop_judge",
           "training_set", "view_task_maps", "widened"]


def view_task_maps(planner, points: np.ndarray, tasks: Sequence[str]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """What ``planner`` makes of a z-up cloud ``points (P, 3)``: its downsampled points
    ``(N, 3)``, back in the cloud's frame, and the task affordance ``A_T`` of each of
    them for every one of ``tasks``, ``(len(tasks), N)`` (the planner's own frame,
    preprocessing, network and ontology)."""
    from .pipeline.candidates import task_map
    from .pipeline.frame import scene_frame
    from .pipeline.network import run_network
    from .pipeline.preprocess import prepare
    from .plan_types import PlanItem

    frame = scene_frame(PlanItem(points=np.asarray(points, np.float32), task=tasks[0]),
                        face_origin=planner.face_origin)
    prep = prepare(frame.points, planner.num_points)
    with torch.no_grad():
        net = run_network(planner.net, [prep], device=planner.device,
                          num_queries=planner.num_queries)[0]
    pts = prep.points.astype(np.float64) + prep.centroid
    if frame.rotation is not None:  # gravity frame -> the cloud's (R^T g, row-wise)
        pts = pts @ frame.rotation
    if net.region_probs is None:
        return pts, np.ones((len(tasks), len(pts)), np.float32)
    return pts, np.stack([task_map(planner.ontology, net.region_probs, t) for t in tasks])


class _AlignedOf:
    """Touched regions ``(M, 2)`` -> ``(M, T)``: both fingers on one of task ``t``'s
    target regions (``targets[t]``, region indices; none: never)."""

    def __init__(self, targets: Sequence[Sequence[int]]):
        self.targets = [np.asarray(t, np.int64) for t in targets]

    def __call__(self, touched: np.ndarray) -> np.ndarray:
        touched = np.asarray(touched, np.int64).reshape(-1, 2)
        return np.stack([np.isin(touched, t).all(1) if len(t) else
                         np.zeros(len(touched), bool) for t in self.targets], 1)


def _placed_crops(points, place, values, rot, centre, width, num):
    """:func:`crop_inputs` of grasps given in the object's frame (``rot``, ``centre``) on
    ``points`` that lie in the frame ``place`` puts the object in."""
    poses = np.tile(np.eye(4), (len(rot), 1, 1))
    poses[:, :3, :3], poses[:, :3, 3] = rot, centre
    return crop_inputs(points, place[None] @ poses, width, values=values, num=num)


def training_set(folders: Sequence[str | Path], *, num_points: int = 1024,
                 candidates: int = 16, seed: int = 0, progress: bool = True,
                 planner=None, points: int = CROP_POINTS, robust: bool = True
                 ) -> dict[str, np.ndarray]:
    """Crops of every planner row (``planned.npz``) of ``folders`` and of up to
    ``candidates`` stable and as many failed labelled grasps each planned view saw (a
    finger contact within 1 cm of its points), on the view downsampled to
    ``num_points`` as the planner downsamples a cloud, ``points`` per crop. Returns
    ``crops``, ``glob``, ``label`` (1 = held and lifted level), ``object`` (index into
    ``folders``), ``planned`` (the row is a planner row) and ``target``, what training
    fits: the label, or, for a planner row with robust replays (``igsf-data planned
    --robust K``) and ``robust`` (then ``replayed``), the share of the row and its
    replays held level.

    With a ``planner`` the set is task-aware: each view is placed on the harness's table
    (:func:`~model.data.planned.harness_placement`) and ``planner`` downsamples it and
    predicts ``A_T`` for each of its ontology's tasks; crops are ``(M, K, 3 + T)`` (the
    points, then their ``A_T`` for every task), ``aligned (M, T)`` says whether both
    fingers touched target regions of that task (the ontology's targets on the object's
    regions, as the harness counts; ``target_aligned`` its share over the replays),
    ``tasks`` names them, and for each task up to
    ``candidates // 4`` more seen grasps that are held level on its targets join."""
    from tqdm import tqdm

    from .data.dataset import labelled_grasps, seen_by_view
    from .data.mesh import LabelledObject
    from .data.planned import harness_placement, load_planned
    from .data.regions import REGIONS
    from .data.views import VIEWS_FILE
    from .pipeline.preprocess import downsample

    rng = np.random.default_rng(seed)
    tasks = tuple(planner.ontology.tasks) if planner is not None else ()
    keys = ("crops", "glob", "label", "target", "replayed", "object", "planned") + (
        ("aligned", "target_aligned") if tasks else ())
    out: dict[str, list] = {k: [] for k in keys}

    def add(k, crops, glob, label, planned, aligned=None, target=None, target_aligned=None):
        label = np.asarray(label, bool)
        out["crops"].append(crops)
        out["glob"].append(glob)
        out["label"].append(label)
        out["target"].append(label.astype(np.float32) if target is None
                             else np.asarray(target, np.float32))
        out["replayed"].append(np.full(len(label), target is not None))
        out["object"].append(np.full(len(label), k))
        out["planned"].append(np.full(len(label), planned))
        if tasks:
            aligned = np.asarray(aligned, bool).reshape(len(label), len(tasks))
            out["aligned"].append(aligned)
            out["target_aligned"].append(aligned.astype(np.float32) if target_aligned is None
                                         else np.asarray(target_aligned, np.float32))

    for k, folder in enumerate(tqdm(list(folders), desc="crops", unit="obj",
                                    disable=not progress)):
        folder = Path(folder)
        rows = load_planned(folder)
        if rows is None or len(rows["label"]) == 0:
            continue
        labelled = (labelled_grasps(folder) if (folder / "grasps.h5").is_file()
                    and candidates > 0 else None)
        with np.load(folder / VIEWS_FILE) as z:
            cloud, offsets, cams = z["points"], z["offsets"], z["camera_T"]
        aligned_of = None
        if tasks:
            obj_seed = int(json.loads((folder / "object.json").read_text())["seed"])
            place_rng = np.random.default_rng([obj_seed, 11])
            present = LabelledObject.load(folder).regions
            aligned_of = _AlignedOf([[REGIONS.index(r) for r in
                                     planner.ontology.select_targets(t, present)]
                                    for t in tasks])
        for v in np.unique(rows["view"]):
            view = np.asarray(cloud[offsets[v]:offsets[v + 1]], np.float32)
            place, values = np.eye(4), None
            if tasks:
                place = harness_placement(cams[v], place_rng)
                p, maps = view_task_maps(planner, view.astype(np.float64) @ place[:3, :3].T
                                         + place[:3, 3], tasks)
                values = maps.T
            else:
                p = downsample(view, num_points).astype(np.float64)
            m = rows["view"] == v
            aligned = (None if aligned_of is None else
                       aligned_of(rows["touched"][m]) & rows["label"][m, None])
            target = target_aligned = None
            if robust and "robust_label" in rows:  # the row and its shaken replays
                rl = rows["robust_label"][m]
                target = (rows["label"][m] + rl.sum(1)) / (1 + rl.shape[1])
                if aligned is not None:
                    ra = np.stack([aligned_of(t) for t in
                                   rows["robust_touched"][m].transpose(1, 0, 2)], 1)
                    ra &= rl[..., None]  # (n, k, T)
                    target_aligned = (aligned + ra.sum(1)) / (1 + rl.shape[1])
            add(k, *_placed_crops(p, place, values, rows["rot"][m], rows["centre"][m],
                                  rows["width"][m], points),
                rows["label"][m], True, aligned, target, target_aligned)
            if labelled is None:
                continue
            # which grasps the view saw, in the object's frame
            p_obj = (p - place[:3, 3]) @ place[:3, :3]
            seen = np.nonzero(seen_by_view(labelled["all_contact"], p_obj))[0]
            lab = labelled["all_label"]
            parts = [rng.permutation(seen[lab[seen]])[:candidates],
                     rng.permutation(seen[~lab[seen]])[:candidates]]
            if aligned_of is not None:
                on = aligned_of(labelled["all_touched"][seen]) & lab[seen, None]
                parts += [rng.permutation(seen[on[:, j]])[:candidates // 4]
                          for j in range(len(tasks))]
            pick = np.concatenate(parts).astype(np.int64)
            if aligned_of is not None:  # a grasp both held level and aligned comes once
                pick = pick[np.sort(np.unique(pick, return_index=True)[1])]
            if len(pick) == 0:
                continue
            add(k, *_placed_crops(p, place, values, labelled["all_rot"][pick],
                                  labelled["all_centre"][pick], labelled["all_width"][pick],
                                  points),
                lab[pick], False,
                None if aligned_of is None else
                aligned_of(labelled["all_touched"][pick]) & lab[pick, None])
    if not out["label"]:
        raise ValueError("no planner rows (planned.npz) under the given folders: run "
                         "igsf-data planned first")
    data = {k: np.concatenate(v) for k, v in out.items()}
    if tasks:
        data["tasks"] = np.asarray(tasks)
    return data


def harness_set(answer_files: Sequence[str | Path], *, num_points: int = 1024,
                points: int = CROP_POINTS, progress: bool = True, planner=None
                ) -> dict[str, np.ndarray]:
    """Crops of every executed answer in ``answer_files`` (``igsf-harness answers``; a
    run folder stands for its ``answers.jsonl``), labelled with the harness's own
    outcome: ``label`` 1 when the arm's grasp held the object and lifted it level. Each
    trial's saved cloud (``clouds/`` of the run, beside the answers file) is downsampled
    to ``num_points`` as the planner downsamples a cloud; the grasps are the trial's
    returned poses and widths, in the same world frame. Keys as :func:`training_set`'s
    (``planned`` and ``harness`` true), with ``object`` an index into the sorted object
    names of all the files, ``group`` numbering the trials (a within-trial ranking is
    measured over a group) and ``trial_task`` naming each row's trial task.

    With a ``planner`` the set is task-aware, as :func:`training_set`'s: ``planner``
    downsamples each cloud and predicts ``A_T`` for each of its ontology's tasks (crops
    ``(M, K, 3 + T)``), and ``aligned (M, T)`` says whether the answer held level with
    both fingers on the targets of that task (the ontology's on the trial's object
    regions), from the regions the fingers touched, which do not depend on the task
    asked."""
    from tqdm import tqdm

    from .geometry import pose_to_matrix
    from .pipeline.preprocess import downsample

    from .data.regions import NO_REGION, REGION_INDEX

    lines = []
    runs: dict[Path, dict] = {}  # a run's trials, read once for all its answers files
    for f in answer_files:
        f = Path(f)
        if f.is_dir():
            f = f / "answers.jsonl"
        if not f.is_file():
            raise FileNotFoundError(f"no answers file {f} (run igsf-harness answers first)")
        run = f.parent
        if run not in runs:
            tpath = run / "trials.jsonl"
            if not tpath.is_file():
                raise FileNotFoundError(f"{f}: no trials.jsonl beside it (the answers of a "
                                        f"run live in the run's folder)")
            runs[run] = {}
            for line in tpath.read_text().splitlines():
                if line.strip():
                    d = json.loads(line)
                    if d.get("status") == "ok":
                        runs[run][d["key"]] = d
        trials = runs[run]
        for line in f.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:  # a line cut short by a stopped run
                continue
            d = trials.get(r["key"])
            if d is None or not d.get("cloud_file"):
                continue
            lines.append((run, r, d))
    names = {n: i for i, n in enumerate(sorted({r["object"] for _, r, _ in lines}))}
    tasks = tuple(planner.ontology.tasks) if planner is not None else ()
    keys = ("crops", "glob", "label", "group", "object", "trial_task") + (
        ("aligned",) if tasks else ())
    out: dict[str, list] = {k: [] for k in keys}
    for gi, (run, r, d) in enumerate(tqdm(lines, desc="harness rows", unit="trial",
                                          disable=not progress)):
        idx = [i for i, a in enumerate(r["answers"])
               if a.get("reachable") and i < len(d["returned"])]
        if not idx:
            continue
        cloud = np.load(run / d["cloud_file"]).astype(np.float32)
        values = None
        if tasks:
            pts, maps = view_task_maps(planner, cloud.astype(np.float64), tasks)
            values = maps.T
        else:
            pts = downsample(cloud, num_points).astype(np.float64)
        poses = np.stack([pose_to_matrix(np.asarray(d["returned"][i]["pose"], np.float64))
                          for i in idx])
        widths = np.array([d["returned"][i].get("width", 0.08) for i in idx], np.float64)
        c, g = crop_inputs(pts, poses, widths, values=values, num=points)
        label = np.array([bool(r["answers"][i].get("success")) for i in idx])
        out["crops"].append(c)
        out["glob"].append(g)
        out["label"].append(label)
        out["group"].append(np.full(len(idx), gi))
        out["object"].append(np.full(len(idx), names[r["object"]]))
        out["trial_task"].append(np.full(len(idx), r["task"]))
        if tasks:
            present = d.get("object_regions") or []
            aligned_of = _AlignedOf([[REGION_INDEX[x] for x in
                                     planner.ontology.select_targets(t, present)]
                                    for t in tasks])
            touched = [(list(r["answers"][i].get("touched") or []) + [None, None])[:2]
                       for i in idx]  # a finger without a contact has no region
            out["aligned"].append(aligned_of(
                [[NO_REGION if h is None else REGION_INDEX[h] for h in hit]
                 for hit in touched]) & label[:, None])
    if not out["label"]:
        raise ValueError("the answers files hold no executed answer with a saved cloud")
    data = {k: np.concatenate(v) for k, v in out.items()}
    if tasks:
        data["tasks"] = np.asarray(tasks)
        data["target_aligned"] = data["aligned"].astype(np.float32)
    n = len(data["label"])
    data["target"] = data["label"].astype(np.float32)
    data["replayed"] = np.zeros(n, bool)
    data["planned"] = np.ones(n, bool)
    data["harness"] = np.ones(n, bool)
    return data


def widened(judge: CropJudge) -> CropJudge:
    """A task-aware judgement that answers as ``judge`` (one that is not) does, to start
    fine-tuning from: its first layer gains a zero weight for ``A_T``, and both of its
    heads (:data:`~model.crop_judge.HEADS`) start as ``judge``'s one output."""
    if judge.task_aware:
        return judge
    net = CropJudge(width=judge.width, task_aware=True, points=judge.points)
    state = {k: v.clone() for k, v in judge.state_dict().items()}
    first, last = "point_mlp.0.weight", f"head.{len(judge.head) - 1}"
    state[first] = torch.cat([state[first], torch.zeros_like(state[first][:, :1])], 1)
    state[last + ".weight"] = state[last + ".weight"].repeat(2, 1)
    state[last + ".bias"] = state[last + ".bias"].repeat(2)
    net.load_state_dict(state)
    return net.eval()


def merge_sets(*sets: dict[str, np.ndarray], weights: Optional[Sequence[float]] = None
               ) -> dict[str, np.ndarray]:
    """One training set of several (:func:`training_set`, :func:`harness_set`; none
    task-aware), each row weighted by its set's entry of ``weights`` (default 1) in the
    loss; ``harness`` marks the harness rows, and ``object`` counts on from one set to
    the next."""
    if any("aligned" in s for s in sets):
        raise ValueError("merge_sets joins sets for a judgement that is not task-aware")
    weights = [1.0] * len(sets) if weights is None else [float(w) for w in weights]
    if len(weights) != len(sets) or min(weights, default=1.0) <= 0:
        raise ValueError("merge_sets wants one weight > 0 per set")
    keys = ("crops", "glob", "label", "target", "replayed", "object", "planned")
    if len({s["crops"].shape[1:] for s in sets}) > 1:
        raise ValueError("the sets' crops differ in shape (points per crop)")
    out = {k: np.concatenate([s[k] for s in sets]) for k in keys if k != "object"}
    base, objects = 0, []
    for s in sets:
        objects.append(s["object"] + base)
        base += int(s["object"].max()) + 1 if len(s["object"]) else 0
    out["object"] = np.concatenate(objects)
    out["harness"] = np.concatenate([s.get("harness", np.zeros(len(s["label"]), bool))
                                     for s in sets])
    out["weight"] = np.concatenate([np.full(len(s["label"]), w, np.float32)
                                    for s, w in zip(sets, weights, strict=True)])
    return out


def train_crop_judge(data: dict[str, np.ndarray], *, epochs: int = 8, batch_size: int = 256,
                     lr: float = 1e-3, seed: int = 0, threads: int = 0, width: int = 256,
                     progress: bool = True, log=None, init: Optional[CropJudge] = None,
                     pairwise: float = 0.0) -> CropJudge:
    """Binary cross-entropy of :class:`CropJudge` on ``data`` (:func:`training_set`),
    Adam, 1 mm of jitter on the crops' points, fitting ``target`` (soft where a row has
    robust replays) where the set has it, else ``label``, each row weighted by
    ``weight`` where the set has it (:func:`merge_sets`). A task-aware set (it has
    ``aligned``) trains a task-aware judgement: each row, each epoch, is seen for one of
    its tasks drawn at random (that task's ``A_T`` on the points; both heads' labels).
    ``init``: start from a copy of this judgement (fine-tuning; :func:`widened` to a
    task-aware one for a task-aware set), not from random weights.

    ``pairwise`` > 0 adds, with that weight, a ranking loss within each ``group`` (the
    answers of one harness trial, :func:`harness_set`): for every pair of a group's rows
    whose labels differ, the logistic loss of the better row's logit over the worse
    one's, per head. What the planner needs of the judgement is the order of a plan's
    answers. Batches then hold whole groups (about ``batch_size`` rows), and a task-aware
    set draws one task per group, so that a group's rows are compared under the same
    ``A_T``. Deterministic for a seed (CPU)."""
    import copy

    from tqdm import tqdm

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    aware = "aligned" in data
    if init is not None:
        if isinstance(init, CropEnsemble):
            raise ValueError("init is an ensemble: fine-tune one of its judgements")
        if init.task_aware and not aware:
            raise ValueError("init is task-aware and the set is not")
        net = copy.deepcopy(widened(init) if aware else init).train()
        net.points = int(data["crops"].shape[1])
    else:
        net = CropJudge(width=width, task_aware=aware, points=data["crops"].shape[1])
    opt = torch.optim.Adam(net.parameters(), lr)
    w_all = (torch.from_numpy(np.asarray(data["weight"], np.float32))
             if "weight" in data else None)
    x = torch.from_numpy(data["crops"])
    g = torch.from_numpy(data["glob"])
    y = torch.from_numpy(np.asarray(data.get("target", data["label"]), np.float32))
    on = (torch.from_numpy(np.asarray(data.get("target_aligned", data["aligned"]), np.float32))
          if aware else None)
    if pairwise < 0:
        raise ValueError("pairwise must be >= 0")
    if pairwise and "group" not in data:
        raise ValueError("a pairwise loss needs the set's groups (harness rows)")
    grp = torch.from_numpy(np.asarray(data["group"], np.int64)) if pairwise else None
    gen = torch.Generator().manual_seed(seed)
    for ep in range(epochs):
        batches = (_group_batches(grp, batch_size, gen) if pairwise else
                   torch.randperm(len(y), generator=gen).split(batch_size))
        total = 0.0
        for b in tqdm(batches, desc=f"epoch {ep + 1}/{epochs}", disable=not progress):
            xb = x[b]
            if aware:  # one task per row (per group): its A_T beside the points, both labels
                t = torch.randint(on.shape[1], (len(b),), generator=gen)
                if pairwise:
                    gb = torch.unique(grp[b], return_inverse=True)[1]
                    t = torch.randint(on.shape[1], (int(gb.max()) + 1,), generator=gen)[gb]
                amap = xb[torch.arange(len(b)), :, 3 + t].unsqueeze(-1)
                xb = torch.cat([xb[..., :3], amap], -1)
                yb = torch.stack([y[b], on[b, t]], -1)
            else:
                yb = y[b]
            jitter = torch.zeros_like(xb)
            jitter[..., :3] = 0.001 * torch.randn(xb[..., :3].shape, generator=gen)
            logit = net(xb + jitter, g[b])
            loss = nn.functional.binary_cross_entropy_with_logits(logit, yb, reduction="none")
            if w_all is not None:
                wb = w_all[b] if loss.dim() == 1 else w_all[b, None]
                loss = (loss * wb).sum() / (wb.sum() * (loss.numel() // len(b)))
            else:
                loss = loss.mean()
            if pairwise:
                loss = loss + pairwise * _pair_loss(logit, yb, grp[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        if log is not None:
            log({"epoch": ep + 1, "loss": total / max(len(y), 1)})
    return net.eval()


def _group_batches(groups: torch.Tensor, batch_size: int, gen: torch.Generator
                   ) -> list[torch.Tensor]:
    """Row indices in batches of whole groups, the groups in a random order, each batch
    closed once it holds ``batch_size`` rows or more."""
    order = torch.argsort(groups, stable=True)
    ids, counts = torch.unique_consecutive(groups[order], return_counts=True)
    members = order.split(counts.tolist())
    out, cur, n = [], [], 0
    for k in torch.randperm(len(ids), generator=gen).tolist():
        cur.append(members[k])
        n += len(members[k])
        if n >= batch_size:
            out.append(torch.cat(cur))
            cur, n = [], 0
    if cur:
        out.append(torch.cat(cur))
    return out


def _pair_loss(logit: torch.Tensor, target: torch.Tensor, group: torch.Tensor
               ) -> torch.Tensor:
    """Mean logistic loss ``log(1 + exp(-(s_i - s_j)))`` over the pairs ``(i, j)`` of one
    group with ``target_i > target_j``, per head (a column of ``logit``); 0 where a batch
    has no such pair."""
    if logit.dim() == 1:
        logit, target = logit[:, None], target[:, None]
    same = group[:, None] == group[None, :]
    terms = []
    for h in range(logit.shape[1]):
        better = same & (target[:, h, None] > target[None, :, h])
        if better.any():
            diff = logit[:, h, None] - logit[None, :, h]
            terms.append(nn.functional.softplus(-diff[better]).mean())
    return torch.stack(terms).mean() if terms else logit.sum() * 0.0


def ensemble(files: Sequence[str | Path], out: str | Path) -> dict:
    """Write the :class:`~model.crop_judge.CropEnsemble` of the judgements in ``files`` to
    ``out``; its card lists each member's file, sha256 and training command."""
    from .crop_judge import load_crop_judge
    from .weights import read_card

    net = CropEnsemble([load_crop_judge(f) for f in files])  # each checked against its card
    cards = [read_card(f) for f in files]
    return save_crop_judge(net, out, {
        "train_command": "python -m model.crop_training ensemble --out "
                         + " ".join([str(out), *map(str, files)]),
        "member_files": [{"file": Path(f).name, "sha256": c.get("sha256"),
                          "train_command": c.get("train_command")}
                         for f, c in zip(files, cards, strict=True)]})


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.crop_training",
                                description="train the crop judgement C(G)")
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train on the planner rows of labelled object folders "
                       "and on harness rows")
    t.add_argument("--data", nargs="+", default=[],
                   help="object folders, or folders of them (their planned.npz rows)")
    t.add_argument("--harness", nargs="+", default=[], metavar="ANSWERS",
                   help="answers files of igsf-harness answers (or run folders holding "
                        "answers.jsonl): every executed answer, labelled by the harness")
    t.add_argument("--harness-weight", type=float, default=1.0,
                   help="the loss weight of a harness row against a planner row")
    t.add_argument("--init", type=Path, default=None, metavar="WEIGHTS",
                   help="fine-tune this crop judgement instead of starting from random "
                        "weights")
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--pairwise", type=float, default=0.0, metavar="W",
                   help="add a ranking loss of this weight over the pairs of answers of "
                        "one harness trial (--harness alone)")
    t.add_argument("--out", type=Path, required=True, help="weights file (.safetensors)")
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--candidates", type=int, default=16,
                   help="stable and failed labelled grasps per planned view")
    t.add_argument("--task-aware", default=None, metavar="WEIGHTS", nargs="?",
                   const="shipped",
                   help="train the task-aware judgement: the planner of WEIGHTS (default: "
                        "the shipped weights) predicts each view's task affordance")
    t.add_argument("--width", type=int, default=256,
                   help="features per point before the max pool")
    t.add_argument("--points", type=int, default=CROP_POINTS, help="points per crop")
    t.add_argument("--no-robust", action="store_true",
                   help="fit the planner rows' own labels even where they have robust "
                        "replays")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=0,
                   help="torch threads for building the rows and training (0: torch's default)")
    e = sub.add_parser("ensemble", help="one judgement that answers the mean of several")
    e.add_argument("judges", nargs="+", type=Path, help="judgement files (.safetensors)")
    e.add_argument("--out", type=Path, required=True, help="weights file (.safetensors)")
    a = p.parse_args(argv)
    if a.cmd == "ensemble":
        try:
            card = ensemble(a.judges, a.out)
        except (ValueError, FileNotFoundError) as err:
            print(f"crop_training: {err}", file=sys.stderr)
            return 2
        print(f"wrote {a.out} ({card['members']} judgements)")
        return 0
    from .data.dataset import object_folders

    if min(a.epochs, a.width, a.points) < 1:
        print("crop_training: --epochs, --width and --points must be >= 1", file=sys.stderr)
        return 2
    if not (a.lr > 0 and a.harness_weight > 0):
        print("crop_training: --lr and --harness-weight must be > 0", file=sys.stderr)
        return 2
    if a.pairwise < 0 or (a.pairwise and (a.data or not a.harness)):
        print("crop_training: --pairwise wants a weight >= 0 and --harness rows alone",
              file=sys.stderr)
        return 2
    if not a.data and not a.harness:
        print("crop_training: give --data (object folders) or --harness (answers files), "
              "or both", file=sys.stderr)
        return 2
    if a.threads:  # the planner that predicts A_T for the rows runs under the same limit
        torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    init = None
    try:
        if a.init is not None:
            from .crop_judge import load_crop_judge

            init = load_crop_judge(a.init)
            a.width, a.points = init.width, init.points
        planner = None
        if a.task_aware is not None:
            from .planner import Planner
            from .weights import SHIPPED

            planner = Planner.from_weights(SHIPPED if a.task_aware == "shipped"
                                           else a.task_aware)
        if a.data and a.harness and planner is not None:
            raise ValueError("a task-aware judgement learns from --data or from --harness "
                             "rows, not both at once")
        sets = []
        if a.data:
            sets.append(training_set(object_folders(a.data), candidates=a.candidates,
                                     seed=a.seed, planner=planner, points=a.points,
                                     robust=not a.no_robust))
        if a.harness:
            sets.append(harness_set(a.harness, points=a.points, planner=planner))
        data = (sets[0] if len(sets) == 1 else
                merge_sets(*sets, weights=[1.0] * (len(sets) - 1) + [a.harness_weight]))
        losses: list = []
        net = train_crop_judge(data, epochs=a.epochs, seed=a.seed, threads=a.threads,
                               width=a.width, lr=a.lr, log=losses.append, init=init,
                               pairwise=a.pairwise)
    except (ValueError, FileNotFoundError) as e:
        print(f"crop_training: {e}", file=sys.stderr)
        return 2
    secs = time.perf_counter() - t0
    card = save_crop_judge(net, a.out, {
        "train_command": "python -m model.crop_training " + " ".join(argv or sys.argv[1:]),
        "rows": int(len(data["label"])), "planner_rows": int(data["planned"].sum()),
        "harness_rows": int(data.get("harness", np.zeros(0, bool)).sum()),
        **({"init": str(a.init)} if a.init is not None else {}),
        "objects": int(len(np.unique(data["object"]))),
        "held_share": round(float(data["label"].mean()), 4),
        "replayed_rows": int(data["replayed"].sum()),
        **({"tasks": [str(t) for t in data["tasks"]],
            "aligned_share": [round(float(v), 4) for v in data["aligned"].mean(0)]}
           if "aligned" in data else {}),
        **({"pairwise": a.pairwise} if a.pairwise else {}),
        "epochs": a.epochs, "losses": [round(r["loss"], 5) for r in losses],
        "seconds": round(secs, 1)})
    print(f"wrote {a.out} ({card['rows']} rows, {secs:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
