"""Replay the grasps a harness run executed (trials 0 and 1 of each object and task),
each also shifted ``d`` along its approach (deeper = +d), through the label physics
(``model.data.physics.verify_grasps``, label version 5), and check the shifted hand
against the object's mesh.

    .venv/bin/python experiments/2026-12-18_seating/seat.py RUN -0.005,0,0.005,0.01,0.015

``RUN`` is a harness result folder (arm) whose ``object_folder`` rows point at
``data/test``; this copy reads the objects from ``/work/data/test_objs`` (edit
``OBJECTS`` for yours). Writes ``seat.json`` beside this file.
"""
from __future__ import annotations

import collections
import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from model.data.mesh import LabelledObject
from model.data.physics import verify_grasps
from model.geometry import quat_to_matrix
from model.gripper import PandaHand

OBJECTS = "/work/data/test_objs"


def main() -> int:
    run = Path(sys.argv[1])
    shifts = [float(s) for s in sys.argv[2].split(",")]
    rows = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines()]
    rows = [r for r in rows
            if r["status"] == "ok" and r["flags"].get("executed") and r["trial"] < 2]
    by = collections.defaultdict(list)
    for r in rows:
        by[r["object_folder"].replace("data/test", OBJECTS)].append(r)
    hand = PandaHand()
    res = collections.defaultdict(list)
    for folder, rs in sorted(by.items()):
        obj = LabelledObject.load(folder)
        mesh = trimesh.load(Path(folder) / "collision.obj", force="mesh")
        poses = np.tile(np.eye(4), (len(rs), 1, 1))
        for i, r in enumerate(rs):
            p = r["chosen"]["pose_object"]
            poses[i, :3, :3] = quat_to_matrix(np.asarray(p[3:]))
            poses[i, :3, 3] = p[:3]
        for d in shifts:
            shifted = poses.copy()
            shifted[:, :3, 3] += d * shifted[:, :3, 2]
            touches = hand.collides_with_mesh(shifted, mesh)
            v = verify_grasps(obj, Path(folder) / "collision.obj", shifted, seed=0)
            for r, ok, hit in zip(rs, v.object_in_gripper, touches, strict=True):
                res[d].append((r["category"], r["task"], bool(r["execution"]["success"]),
                               bool(ok), bool(hit)))
        print(Path(folder).name, flush=True)
    out = Path(__file__).with_name("seat.json")
    out.write_text(json.dumps({str(k): v for k, v in res.items()}))
    for d, v in res.items():
        a = np.array([(t, o, c) for _, _, t, o, c in v])
        print(f"shift {d * 1000:+.0f} mm: label ok {a[:, 1].mean():.3f}, hand touches the "
              f"mesh {a[:, 2].mean():.3f}, both ok {(a[:, 1] & ~a[:, 2]).mean():.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
