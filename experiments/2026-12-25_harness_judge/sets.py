"""sets.py NAME ANSWERS...: build the task-aware harness set of ``ANSWERS`` (the shipped
planner's A_T) once and keep it as ``$SETS/NAME.npz`` (default /tmp/harness_sets), so that
recipes can be compared without rebuilding the crops. ``load(NAMES)`` joins cached sets
(group and object numbers counting on from one set to the next), as ``harness_set`` would
for all their answers files at once."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
SETS = Path(os.environ.get("SETS", "/tmp/harness_sets"))


def _one(name):
    with np.load(SETS / f"{name}.npz") as z:
        return {k: z[k] for k in z.files}


def load(names):
    sets = [_one(n) for n in names]
    out = {k: np.concatenate([s[k] for s in sets]) for k in sets[0] if k != "tasks"}
    for key in ("group", "object"):
        base, parts = 0, []
        for s in sets:
            parts.append(s[key] + base)
            base += int(s[key].max()) + 1
        out[key] = np.concatenate(parts)
    out["tasks"] = sets[0]["tasks"]
    return out


def own_task(d):
    """Crops with the A_T of each row's own trial task (what the planner reads)."""
    ti = np.array([list(d["tasks"]).index(t) for t in d["trial_task"]])
    return np.concatenate([d["crops"][..., :3],
                           d["crops"][np.arange(len(ti)), :, 3 + ti][..., None]], -1)


if __name__ == "__main__":
    from model.crop_training import harness_set
    from model.planner import Planner
    from model.weights import SHIPPED

    torch.set_num_threads(1)
    SETS.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    d = harness_set(sys.argv[2:], progress=False, planner=Planner.from_weights(SHIPPED))
    np.savez(SETS / f"{sys.argv[1]}.npz", **d)
    print(sys.argv[1], len(d["label"]), "rows", round(time.time() - t0), "s")
