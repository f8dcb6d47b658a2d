"""Which label physics agrees with the harness: replay the grasps the harness's arm
executed through the label check (``model.data.physics.verify_grasps``) under several
``SimConfig`` settings and count, per setting, how often its label matches the trial's
outcome (``execution.success``, the shared success rule).

    .venv/bin/python experiments/2026-12-18_label_physics/label_physics.py \
        runs/protocol/igsf --trials 3 --out experiments/2026-12-18_label_physics/label_physics.json

The grasps are the chosen poses in the object frame (``chosen.pose_object``), the object
standing as in its folder, so label physics and harness judge the same grasp.
"""
from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from model.data.mesh import LabelledObject
from model.data.physics import SimConfig, verify_grasps
from model.geometry import quat_to_matrix

STILL = dict(shake_time=0.0, shake_translation=0.0, shake_rotation=0.0, table=False)
SHAKE = dict(shake_time=0.4, shake_translation=0.025, shake_rotation=0.5, table=False)
CONFIGS = {
    "20 N, shake (label version 3)": SimConfig(grip_force=20.0, hold_time=0.1, **SHAKE),
    "40 N, shake": SimConfig(grip_force=40.0, hold_time=0.1, **SHAKE),
    "20 N, still 0.5 s": SimConfig(grip_force=20.0, hold_time=0.5, **STILL),
    "40 N, still 0.5 s (label version 4)": SimConfig(grip_force=40.0, hold_time=0.5, **STILL),
    "40 N, lift 1 s, still 1 s": SimConfig(grip_force=40.0, lift_time=1.0, hold_time=1.0, **STILL),
    "40 N, still 5 s": SimConfig(grip_force=40.0, hold_time=5.0, **STILL),
    "40 N, lift 1 s, still 5 s": SimConfig(grip_force=40.0, lift_time=1.0, hold_time=5.0, **STILL),
    "40 N, still 0.5 s, closing as the harness (0.1 m/s, 0.8 s)": SimConfig(
        grip_force=40.0, hold_time=0.5, close_speed=0.1, close_time=0.8, **STILL),
    "40 N, still 0.5 s, 50 solver iterations (the harness's)": SimConfig(
        grip_force=40.0, hold_time=0.5, solver_iterations=50, **STILL),
    "40 N, still 0.5 s, both": SimConfig(grip_force=40.0, hold_time=0.5, close_speed=0.1,
                                         close_time=0.8, solver_iterations=50, **STILL),
    "40 N, still 0.5 s, on a table under gravity (label version 5)": SimConfig(),
    "the same, closing and lifting as the harness": SimConfig(close_speed=0.1, close_time=0.8,
                                                              lift_time=1.0),
    "40 N, lift 1 s, mild shake, 1 s": SimConfig(grip_force=40.0, lift_time=1.0, hold_time=1.0,
                                                 shake_time=0.4, shake_translation=0.01,
                                                 shake_rotation=0.15, table=False),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a harness result folder (arm, trials.jsonl)")
    ap.add_argument("--trials", type=int, default=3, help="trial indices 0..N-1 per pair")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    rows = [json.loads(line) for line in (a.run / "trials.jsonl").read_text().splitlines()
            if line.strip()]
    rows = [r for r in rows if r.get("status") == "ok" and r["flags"].get("executed")
            and r["trial"] < a.trials]
    by = collections.defaultdict(list)
    for r in rows:
        by[r["object_folder"]].append(r)
    res = collections.defaultdict(list)
    for folder, rs in sorted(by.items()):
        obj = LabelledObject.load(folder)
        poses = np.tile(np.eye(4), (len(rs), 1, 1))
        for i, r in enumerate(rs):
            p = r["chosen"]["pose_object"]
            poses[i, :3, :3] = quat_to_matrix(np.asarray(p[3:]))
            poses[i, :3, 3] = p[:3]
        for name, cfg in CONFIGS.items():
            v = verify_grasps(obj, Path(folder) / "collision.obj", poses, seed=0, config=cfg)
            res[name] += [(r["category"], bool(r["execution"]["success"]), bool(o))
                          for r, o in zip(rs, v.object_in_gripper, strict=True)]
        print(Path(folder).name, len(rs), flush=True)
    out = {}
    for name, v in res.items():
        cats = sorted({c for c, _, _ in v})
        out[name] = {
            "grasps": len(v),
            "agree": float(np.mean([t == o for _, t, o in v])),
            "harness_success": float(np.mean([t for _, t, _ in v])),
            "label_stable": float(np.mean([o for _, _, o in v])),
            "label_stable_per_category": {c: float(np.mean([o for cc, _, o in v if cc == c]))
                                          for c in cats},
            "agree_per_category": {c: float(np.mean([t == o for cc, t, o in v if cc == c]))
                                   for c in cats},
        }
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    for name, s in out.items():
        print(f"{name}: agree {100 * s['agree']:.1f} %, stable {100 * s['label_stable']:.1f} % "
              f"(harness {100 * s['harness_success']:.1f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
