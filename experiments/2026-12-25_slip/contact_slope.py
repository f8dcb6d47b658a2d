"""How the contact slope of an executed answer relates to its outcome in the harness.

    .venv/bin/python experiments/2026-12-25_slip/contact_slope.py RUN [--out rows.json]

RUN is a protocol run with ``igsf-harness answers`` rows (RUN/answers.jsonl). For every
reachable answer, the contact slope (``model.contacts.contact_slope``: the up component
of the outward normal where each pad touches first, the mean over the sides seen) on the
trial's saved cloud (world frame, +z up), then: success by slope bin per category and
body task, the within-trial ROC AUC of ``-slope`` for a level lift, and the offline pick
(each trial's best answer by its returned score minus ``k * max(0, slope - 0.1)``,
applied to every task or to lift and handover only) against the returned order.
"""
from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np
from sklearn.metrics import roc_auc_score

from model.contacts import CloudNormals, contact_slope
from model.geometry import quat_to_matrix
from model.gripper import PandaHand

UP = np.array([0.0, 0.0, 1.0])
BINS = [(-1.0, -0.1), (-0.1, 0.05), (0.05, 0.2), (0.2, 1.0)]


def rows_of(run: Path) -> list[dict]:
    hand = PandaHand()
    trials = {}
    for line in open(run / "trials.jsonl"):
        t = json.loads(line)
        trials[t["key"]] = t
    out = []
    for line in open(run / "answers.jsonl"):
        a = json.loads(line)
        t = trials.get(a["key"])
        if t is None or not t.get("returned"):
            continue
        pts = np.load(run / t["cloud_file"]).astype(np.float64)
        idx = [k for k, res in enumerate(a["answers"]) if res.get("reachable")]
        if not idx:
            continue
        poses = np.tile(np.eye(4), (len(idx), 1, 1))
        for j, k in enumerate(idx):
            pose = t["returned"][k]["pose"]
            poses[j, :3, :3] = quat_to_matrix(np.asarray(pose[3:]))
            poses[j, :3, 3] = pose[:3]
        slope = contact_slope(hand, poses, pts, CloudNormals(pts), UP)
        for j, k in enumerate(idx):
            res = a["answers"][k]
            out.append({"key": a["key"], "category": a["category"], "task": a["task"],
                        "rank": k, "score": t["returned"][k]["score"],
                        "slope": float(slope[j]), "success": bool(res["success"])})
    return out


def within_auc(rows: list[dict]) -> tuple[float, int]:
    by = collections.defaultdict(list)
    for r in rows:
        by[r["key"]].append(r)
    aucs = [roc_auc_score([r["success"] for r in v], [-r["slope"] for r in v])
            for v in by.values() if 0 < sum(r["success"] for r in v) < len(v)]
    return (float(np.mean(aucs)) if aucs else float("nan")), len(aucs)


def pick(rows: list[dict], k: float, tasks=None) -> dict:
    by = collections.defaultdict(list)
    for r in rows:
        by[r["key"]].append(r)
    won = collections.defaultdict(list)
    for v in by.values():
        best = max(v, key=lambda r: r["score"] - (k * max(0.0, r["slope"] - 0.1)
                                                  if tasks is None or r["task"] in tasks else 0.0))
        for group in ("all", best["task"], best["category"]):
            won[group].append(best["success"])
    return {g: 100.0 * float(np.mean(s)) for g, s in won.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    rows = rows_of(a.run)
    if a.out:
        a.out.write_text(json.dumps(rows))
    auc, n = within_auc(rows)
    print(f"{len(rows)} reachable answers; within-trial AUC of -slope for a level lift: "
          f"{auc:.3f} ({n} trials with both outcomes)")
    for task in ("lift", "handover", "pour", "drink", "grasp"):
        auc, n = within_auc([r for r in rows if r["task"] == task])
        print(f"  {task:9s} AUC {auc:.3f} ({n})")
    print("\nsuccess by slope bin (body tasks):")
    for cat in sorted({r["category"] for r in rows}):
        for task in ("lift", "handover"):
            rs = [r for r in rows if r["category"] == cat and r["task"] == task]
            cells = []
            for lo, hi in BINS:
                b = [r["success"] for r in rs if lo <= r["slope"] < hi]
                cells.append(f"[{lo:+.2f}, {hi:+.2f}) {len(b):4d} {100 * np.mean(b) if b else float('nan'):5.1f} %")
            print(f"  {cat:9s} {task:8s} " + " | ".join(cells))
    print("\noffline pick, GSR (%): returned order, then the slope term")
    show = ("all", "lift", "handover", "pour", "drink", "grasp", "vase", "bottle")
    base = pick(rows, 0.0)
    print("  returned order       " + "  ".join(f"{g} {base.get(g, float('nan')):.1f}" for g in show))
    for tasks, name in ((None, "every task"), (("lift", "handover"), "lift, handover")):
        for k in (4, 16, 100):
            r = pick(rows, k, tasks)
            print(f"  k {k:3g} {name:14s} " + "  ".join(f"{g} {r.get(g, float('nan')):.1f}" for g in show))


if __name__ == "__main__":
    main()
