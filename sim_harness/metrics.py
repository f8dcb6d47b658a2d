"""The paper's metrics, exactly as docs/design.md §7 defines them, per trial and per
object-task pair.

- GSR: % of trials where the object ends >= 0.1 m above its start and still touches
  both fingers after the 5 s hold. Here ``success``: the shared success rule
  (``model.data.success``, the labels' too) says lifted level: both finger links in
  contact, the object rose >= 95 % of the hand's rise and >= ``lift_height -
  rise_tolerance`` (5 mm, the IK tolerance the arm reaches its targets with), and it
  turned in the hand by at most 20°.
- TA: % of trials whose finger-object contacts at closing fall in the task's target
  region (ground-truth face labels). Here ``task_aligned``: both fingers touch, and the
  region each finger touches (largest total normal force over its contact points,
  ``model.data.success.touched_regions_from_contacts``) is a target region of the task
  on this object. The headline TA.
- TA (paper's definition), ``task_aligned_paper``: the gripper mesh at the executed grasp
  pose, fingers at the width they closed to, intersects a ground-truth target face
  (``gripper_meets_regions``). Looser than ours (one finger or the palm on the region is
  enough); reported beside it so that Table 3 compares like for like.
- INSIDE: % of trials whose grasp centre lies inside the object's mesh boundary (its
  convex hull). Here ``inside``: the executed grasp (else the top returned one), in the
  object frame at the start pose, inside the hull to within ``INSIDE_TOLERANCE`` (2 mm,
  twice the camera's depth noise): a grasp on a rim or a lip has its centre on the hull's
  boundary, and in a first full run 99 % of the centres counted outside with no
  tolerance lay less than 2 mm out (median 0.4 mm).
- Kinematic validity: % of returned top grasps that are collision-free and reachable by
  IK within 5 mm / 3°. Here ``kinematic_valid``: the rank-0 grasp or its 180° twin.
- Pose MSE (m²), over successful trials: squared distance from the executed grasp
  centre to the nearest ground-truth stable grasp centre that is task-aligned. Here
  ``pose_sq_error`` from ``grasps.h5`` (stable = ``object_in_gripper``; task-aligned = a
  finger's touched region is a target region).
- Spatial precision @d: % of successful trials whose grasp centre is within d of the
  target region's centroid. Here ``target_distance``: to the area-weighted centroid of
  the target region (the nearest one when several count).

Target regions come from the ontology (``model/ontology.json``, read as data): per task an
ordered list; mode ``first_present`` keeps the first one the object carries (docs/design.md §4),
mode ``any`` keeps every one it carries. A pair whose object carries none of its task's
regions has no TA, pose MSE or precision (NaN, left out of the means).

Clutter trials (``--clutter``) add two per-trial measures, summarised over trials by
``clutter_summary``: "neighbour disturbed" (a neighbour's centre of mass got farther than
2 cm from where it rested, at any step of the trial) and the plane estimate's error (the
angle between the ``up`` the service used and the true one, in views sent without
``up``).

Aggregation: every metric is a per-pair value (percent over the pair's trials, or over its
successful trials for pose MSE and precision), then mean ± std over pairs.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from model.data.regions import REGIONS

#: docs/design.md §4's table, used when no ontology file is found.
DEFAULT_ONTOLOGY = {
    "pour": {"targets": ["spout", "rim"], "mode": "first_present"},
    "handover": {"targets": ["handle", "body"], "mode": "first_present"},
    "drink": {"targets": ["rim"], "mode": "first_present"},
    "lift": {"targets": ["body"], "mode": "first_present"},
    "grasp": {"targets": ["handle", "body", "rim", "spout"], "mode": "any"},
}
PRECISION_THRESHOLDS = (0.01, 0.03, 0.05, 0.10)
#: Per-pair metrics in percent, then the per-pair means over successful trials.
PERCENT_METRICS = ("gsr", "ta", "ta_paper", "inside", "kinematic_validity")


def default_ontology_path() -> Path:
    return Path(__file__).resolve().parent.parent / "model" / "ontology.json"


@dataclass
class TaskTable:
    """Task -> ordered target regions and how to pick among them."""

    tasks: dict[str, dict]
    source: str = "docs/design.md §4 (built-in)"

    @classmethod
    def load(cls, path: str | Path | None = None) -> "TaskTable":
        """Read an ontology JSON (``{"tasks": {name: {"targets": [...], "mode": ...}}}``,
        or ``{name: [regions...]}``); the default file, else docs/design.md §4's table."""
        p = Path(path) if path is not None else default_ontology_path()
        if not p.is_file():
            if path is not None:
                raise FileNotFoundError(f"ontology file {p} not found")
            return cls({k: dict(v) for k, v in DEFAULT_ONTOLOGY.items()})
        raw = json.loads(p.read_text())
        tasks = raw.get("tasks", raw)
        out = {}
        for name, spec in tasks.items():
            if isinstance(spec, list):
                spec = {"targets": spec, "mode": "first_present"}
            targets = list(spec.get("targets", []))
            bad = [r for r in targets if r not in REGIONS]
            if bad:
                raise ValueError(
                    f"ontology {p}: task {name!r} names unknown regions {bad}; "
                    f"known regions: {', '.join(REGIONS)}"
                )
            mode = spec.get("mode", "first_present")
            if mode not in ("first_present", "any"):
                raise ValueError(
                    f"ontology {p}: task {name!r} has mode {mode!r}; use 'first_present' or 'any'"
                )
            out[name] = {"targets": targets, "mode": mode}
        return cls(out, source=str(p))

    @property
    def names(self) -> list[str]:
        return list(self.tasks)

    def targets(self, task: str, present: Iterable[str]) -> list[str]:
        """The target regions of ``task`` on an object carrying regions ``present``."""
        if task not in self.tasks:
            raise ValueError(
                f"unknown task {task!r}; tasks of the ontology: {', '.join(self.tasks)}"
            )
        present = set(present)
        spec = self.tasks[task]
        hits = [r for r in spec["targets"] if r in present]
        if spec["mode"] == "first_present":
            return hits[:1]
        return hits


# ------------------------------------------------------------------ per trial
def task_aligned(touched: Sequence[str | None], targets: Sequence[str]) -> bool:
    """TA for one trial: both fingers touch and each finger's region is a target."""
    if not targets or len(touched) != 2:
        return False
    return all(r is not None and r in targets for r in touched)


#: How far (m) each finger is pushed past the width it closed to when the hand mesh is
#: tested against the target faces: closed fingers rest *on* the surface, and a contact
#: that the simulator resolved to zero depth must still count as touching.
PAPER_TA_SQUEEZE = 0.002


def gripper_meets_regions(hand, pose: np.ndarray, width: float, obj, targets: Sequence[str],
                          squeeze: float = PAPER_TA_SQUEEZE) -> bool:
    """TA as the paper defines it: the gripper mesh at the grasp pose intersects the
    ground-truth target faces. ``pose (4, 4)`` grasp centre in the object frame, ``width``
    the opening the fingers closed to (m), ``obj`` the ``LabelledObject`` whose face labels
    are the ground truth, ``hand`` a ``model.gripper.PandaHand``. Unlike ``task_aligned``
    it counts any part of the hand on any target face, even with the other finger, or the
    palm, elsewhere."""
    if not targets:
        return False
    w = max(float(width) - 2.0 * squeeze, 0.0)
    for region in targets:
        if region not in obj.regions:
            continue
        if bool(hand.collides_with_mesh(np.asarray(pose, dtype=np.float64), obj.region_mesh(region),
                                        width=w, surface_samples=256)[0]):
            return True
    return False


#: How far outside the hull (m) a grasp centre still counts as inside (see INSIDE above).
INSIDE_TOLERANCE = 0.002


def inside_hull(point: np.ndarray, hull: np.ndarray, tol: float = INSIDE_TOLERANCE) -> bool:
    """Whether ``point (3,)`` lies in the convex hull given as half-spaces
    ``hull (F, 4)`` (unit normals, scipy's ``equations``) to within ``tol`` metres:
    ``n · p + d <= tol`` for every facet."""
    p = np.asarray(point, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(p)):
        return False
    return bool(np.all(hull[:, :3] @ p + hull[:, 3] <= tol))


def pose_sq_error(
    centre: np.ndarray,
    gt_centres: np.ndarray | None,
    gt_regions: np.ndarray | None,
    targets: Sequence[str],
) -> float | None:
    """Squared distance (m²) from ``centre (3,)`` to the nearest task-aligned stable
    ground-truth grasp centre (``gt_centres (M, 3)``, ``gt_regions (M, 2)`` region
    indices of the fingers); None when there is none to compare with."""
    if gt_centres is None or len(gt_centres) == 0 or not targets:
        return None
    idx = [REGIONS.index(r) for r in targets]
    aligned = np.isin(np.asarray(gt_regions), idx).any(axis=1)
    if not aligned.any():
        return None
    d2 = np.sum((np.asarray(gt_centres)[aligned] - np.asarray(centre, float)) ** 2, axis=1)
    return float(d2.min())


def target_distance(
    centre: np.ndarray, centroids: dict[str, np.ndarray], targets: Sequence[str]
) -> float | None:
    """Distance (m) from ``centre (3,)`` to the nearest target region's centroid."""
    ds = [
        float(np.linalg.norm(np.asarray(centre, float) - centroids[r]))
        for r in targets
        if r in centroids
    ]
    return min(ds) if ds else None


# ------------------------------------------------------------------ aggregation
def _nan(v) -> float:
    return float("nan") if v is None else float(v)


def pair_key(row: dict) -> tuple[str, str]:
    return (row["object"], row["task"])


def pair_table(rows: Sequence[dict]) -> dict[tuple[str, str], dict]:
    """Per (object, task) pair of one method: every metric of docs/design.md §7.

    Each value: ``gsr``, ``ta``, ``inside``, ``kinematic_validity`` in percent over the
    pair's trials (``ta`` NaN where the object has no target region); ``pose_mse`` (m²)
    the mean squared error over successful trials that have a ground truth; ``precision``
    {d: percent of successful trials within d}; ``trials``, ``successes``.
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r.get("status", "ok") != "ok":
            continue
        groups.setdefault(pair_key(r), []).append(r)
    out = {}
    for key, rs in sorted(groups.items()):
        f = [r["flags"] for r in rs]
        succ = np.array([x["success"] for x in f], bool)
        has_target = bool(rs[0]["flags"].get("targets"))
        entry = {
            "object": key[0],
            "task": key[1],
            "category": rs[0].get("category", ""),
            "trials": len(rs),
            "successes": int(succ.sum()),
            "gsr": 100.0 * succ.mean(),
            "ta": 100.0 * np.mean([x["task_aligned"] for x in f]) if has_target else math.nan,
            # Rows of older runs have no paper-definition TA: NaN, left out of the means.
            "ta_paper": (100.0 * np.mean([bool(x["task_aligned_paper"]) for x in f])
                         if has_target and all("task_aligned_paper" in x for x in f)
                         else math.nan),
            "inside": 100.0 * np.mean([x["inside"] for x in f]),
            "kinematic_validity": 100.0 * np.mean([x["kinematic_valid"] for x in f]),
        }
        sq = np.array([_nan(x.get("pose_sq_error")) for x, s in zip(f, succ, strict=True) if s])
        finite = len(sq) and np.isfinite(sq).any()
        entry["pose_mse"] = float(np.nanmean(sq)) if finite else math.nan
        dist = np.array([_nan(x.get("target_distance")) for x, s in zip(f, succ, strict=True) if s])
        prec = {}
        for d in PRECISION_THRESHOLDS:
            if len(dist) and has_target:
                prec[d] = 100.0 * float(np.mean(np.nan_to_num(dist, nan=np.inf) <= d))
            else:
                prec[d] = math.nan
        entry["precision"] = prec
        out[key] = entry
    return out


def metric_values(table: dict[tuple[str, str], dict], metric: str) -> dict[tuple[str, str], float]:
    """One metric per pair: ``"gsr"``, ``"ta"``, ..., ``"pose_mse"`` or ``"precision@0.05"``."""
    if metric.startswith("precision@"):
        d = float(metric.split("@", 1)[1])
        return {
            k: v["precision"][min(v["precision"], key=lambda x: abs(x - d))]
            for k, v in table.items()
        }
    return {k: float(v[metric]) for k, v in table.items()}


def mean_std(values: Iterable[float]) -> tuple[float, float, int]:
    """Mean, sample std (ddof 1; 0 for one value) and count of the finite values."""
    a = np.array([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if len(a) == 0:
        return math.nan, math.nan, 0
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0, len(a)


def summarize(rows: Sequence[dict], tasks: Sequence[str] | None = None) -> dict:
    """Mean ± std over object-task pairs of every metric, for one method's rows, plus the
    same per task. Keys: ``trials``, ``pairs``, ``gsr``, ``gsr_std``, ... (percent),
    ``pose_mse`` (m²), ``precision`` {"0.01": ...}, ``per_task``."""
    table = pair_table(rows)
    ok_rows = [r for r in rows if r.get("status", "ok") == "ok"]
    out = _summary_of(table)
    out["trials"] = len(ok_rows)
    out["errors"] = len(rows) - len(ok_rows)
    names = tasks or sorted({k[1] for k in table})
    out["per_task"] = {
        t: _summary_of({k: v for k, v in table.items() if k[1] == t})
        for t in names
        if any(k[1] == t for k in table)
    }
    return out


def _summary_of(table: dict) -> dict:
    out: dict = {"pairs": len(table), "trials": int(sum(v["trials"] for v in table.values()))}
    for m in PERCENT_METRICS + ("pose_mse",):
        mu, sd, n = mean_std(v[m] for v in table.values())
        out[m], out[m + "_std"], out[m + "_pairs"] = mu, sd, n
    out["precision"] = {}
    out["precision_std"] = {}
    for d in PRECISION_THRESHOLDS:
        mu, sd, _ = mean_std(v["precision"][d] for v in table.values())
        out["precision"][f"{d:.2f}"] = mu
        out["precision_std"][f"{d:.2f}"] = sd
    return out


#: The plane estimate counts as right within this angle (docs/design.md §7).
UP_TOLERANCE_DEG = 2.0


def clutter_summary(rows: Sequence[dict]) -> dict:
    """What clutter trials add, over a run's ``ok`` rows that have a ``scene``: ``trials``,
    ``objects_mean`` (objects per scene), ``disturbed`` (% of trials with a neighbour
    moved > 2 cm), ``moved_median_m`` / ``moved_max_m`` (each trial's farthest-moved
    neighbour), ``up_views`` (views sent without ``up`` whose estimate came back),
    ``up_within`` (% of them within ``UP_TOLERANCE_DEG``), ``up_error_median_deg`` /
    ``up_error_max_deg``. NaN where there is nothing to count."""
    rs = [r for r in rows if r.get("status", "ok") == "ok" and r.get("scene")]
    moved = np.array([r["flags"].get("neighbour_moved_m") or 0.0 for r in rs], dtype=np.float64)
    est = np.array([r["scene"]["up_error_deg"] for r in rs
                    if r["scene"].get("up_source") == "estimated"
                    and r["scene"].get("up_error_deg") is not None], dtype=np.float64)
    nan = math.nan
    return {
        "trials": len(rs),
        "objects_mean": float(np.mean([r["scene"]["objects"] for r in rs])) if rs else nan,
        "disturbed": 100.0 * float(np.mean([bool(r["flags"].get("neighbour_disturbed"))
                                            for r in rs])) if rs else nan,
        "moved_median_m": float(np.median(moved)) if len(moved) else nan,
        "moved_max_m": float(moved.max()) if len(moved) else nan,
        "up_views": int(len(est)),
        "up_within": 100.0 * float(np.mean(est <= UP_TOLERANCE_DEG)) if len(est) else nan,
        "up_error_median_deg": float(np.median(est)) if len(est) else nan,
        "up_error_max_deg": float(est.max()) if len(est) else nan,
    }
