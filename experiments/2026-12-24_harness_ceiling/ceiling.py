"""Labelled grasps whose contacts are on the task's targets, executed by the harness's arm.

For each object-task pair: up to N of the object's labelled candidates (grasps.h5) whose
two label contacts both touch the task's target regions, drawn at random (seed 0), each
executed once by the Panda arm of the protocol (sim_harness.trial.TrialRunner, default
TrialConfig) with the object placed as in the pair's trial 0. One JSON line per
candidate: reachable (the arm's check, the grasp or its twin), then the shared success
rule's outcome and each finger's touched region at closing.

    python experiments/2026-12-24_harness_ceiling/ceiling.py OUT.jsonl N bowl/pour ... \\
        [--data data/test] [--workers 2]
    python experiments/2026-12-24_harness_ceiling/ceiling.py --table OUT.jsonl [TRIALS.jsonl]

The second form prints the table of the README; with a protocol run's trials.jsonl it
adds the planner's share of trials held and aligned.
"""
from __future__ import annotations

import argparse
import collections
import glob
import json
import os
from multiprocessing import Pool

import numpy as np

HAND_DEPTH = 0.1034
_RUNNER = None


def _init() -> None:
    global _RUNNER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from sim_harness.trial import TrialConfig, TrialRunner

    _RUNNER = TrialRunner(TrialConfig())


def _pair(job) -> list[dict]:
    import h5py

    from model.data.regions import REGIONS
    from model.geometry import matrix_to_quat
    from sim_harness.runner import trial_seed

    folder, task, n = job
    r = _RUNNER
    hobj = r.object(folder)
    name = os.path.basename(folder)
    targets = r.tasks.targets(task, hobj.regions)
    with h5py.File(os.path.join(folder, "grasps.h5"), "r") as f:
        g = f["grasps/igsf"]
        base = f["grasps/transforms"][:]
        touched = g["touched_regions"][:]
        label_ok = ((g["held"][:] == 1) & (g["rise"][:] >= 0.95 * g["hand_rise"][:])
                    & (g["turn_deg"][:] <= 20.0))
    aligned = np.array([all(0 <= k < len(REGIONS) and REGIONS[k] in targets for k in row)
                        for row in touched])
    picks = np.random.default_rng(0).permutation(np.flatnonzero(aligned))[:n]
    seed = trial_seed(name, task, 0, 0)
    out = []
    for i in picks:
        r.setup(hobj, np.random.default_rng(seed))
        start = r.scene.object_pose()
        centre = base[i].copy()
        centre[:3, 3] += HAND_DEPTH * centre[:3, 2]
        world = start @ centre
        pose = np.r_[world[:3, 3], matrix_to_quat(world[:3, :3])]
        chosen, _ = r.choose(pose[None], None)
        rec = {"object": name, "task": task, "candidate": int(i), "label_ok": bool(label_ok[i]),
               "targets": list(targets), "reachable": chosen is not None}
        if chosen is not None:
            ex = r.execute(chosen[1], hobj)
            hit = ex["closing"]["touched"]
            rec.update(success=bool(ex["success"]), held=bool(ex["held"]), rise=ex["rise"],
                       touched=hit,
                       aligned=len(hit) == 2 and all(t is not None and t in targets for t in hit))
        out.append(rec)
    return out


def run(out: str, n: int, pairs: list[str], data: str, workers: int) -> None:
    jobs = []
    for spec in pairs:
        category, task = spec.split("/")
        for folder in sorted(glob.glob(os.path.join(data, f"{category}_*"))):
            jobs.append((folder, task, n))
    with Pool(workers, initializer=_init) as pool, open(out, "w") as fh:
        for recs in pool.imap_unordered(_pair, jobs):
            for rec in recs:
                fh.write(json.dumps(rec) + "\n")
            fh.flush()


def table(path: str, trials: str | None) -> None:
    rows = [json.loads(line) for line in open(path)]
    by = collections.defaultdict(list)
    for r in rows:
        by[(r["object"].rsplit("_", 1)[0], r["task"])].append(r)
    planner = [json.loads(line) for line in open(trials)] if trials else []

    def held_aligned(rs):
        return sum(1 for r in rs if r.get("success") and r.get("aligned"))

    print("| pair | objects | reachable of drawn | held and aligned: any label grasp "
          "| a label-verified one | objects with one | planner (protocol) |")
    print("|---|---|---|---|---|---|---|")
    for (cat, task), rs in sorted(by.items()):
        objs = sorted({r["object"] for r in rs})
        ok = [r for r in rs if r["reachable"]]
        lab = [r for r in ok if r["label_ok"]]
        per = collections.Counter(r["object"] for r in ok if r.get("success") and r.get("aligned"))
        p = [t for t in planner if t["category"] == cat and t["task"] == task]
        pj = sum(bool(t["flags"]["success"] and t["flags"]["task_aligned"]) for t in p)
        pc = f"{pj} / {len(p)} ({100 * pj / len(p):.0f} %)" if p else "—"
        share_ok = 100 * held_aligned(ok) / max(1, len(ok))
        share_lab = 100 * held_aligned(lab) / max(1, len(lab))
        print(f"| {cat} {task} | {len(objs)} | {len(ok)} / {len(rs)} "
              f"| {held_aligned(ok)} ({share_ok:.0f} %) "
              f"| {held_aligned(lab)} / {len(lab)} ({share_lab:.0f} %) "
              f"| {sum(1 for o in objs if per[o])} / {len(objs)} | {pc} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("args", nargs="+")
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--data", default="data/test")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    if a.table:
        table(a.args[0], a.args[1] if len(a.args) > 1 else None)
    else:
        run(a.args[0], int(a.args[1]), a.args[2:], a.data, a.workers)


if __name__ == "__main__":
    main()
