"""task_aware_val.py TRAIN_RUN... (VAL=RUN, optional TEST=RUN, OUT=FILE): a task-aware
judgement (the shipped plain one widened, then fine-tuned on the training runs' harness
rows; A_T from the shipped planner), measured on the validation answers with each
trial's own task."""
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness_eval import (  # noqa: E402
    PREV_JUDGE, Eval, harness_set, load_crop_judge, probs, protocol, train_crop_judge,
    within_auc)
from model.crop_judge import save_crop_judge  # noqa: E402
from model.planner import Planner  # noqa: E402
from model.weights import SHIPPED  # noqa: E402

pl = Planner.from_weights(SHIPPED)
ship = load_crop_judge(PREV_JUDGE)
tr = harness_set(sys.argv[1:], progress=False, planner=pl)
print("train rows", len(tr["label"]), "level", tr["label"].mean().round(3),
      "aligned share", tr["aligned"].mean(0).round(3), flush=True)
net = train_crop_judge(tr, epochs=int(os.environ.get("EP", 6)),
                       lr=float(os.environ.get("LR", 3e-4)), init=ship, progress=False)
if os.environ.get("OUT"):
    save_crop_judge(net, os.environ["OUT"],
                    {"train_command": "task_aware_val.py " + " ".join(sys.argv[1:])})


def own_task(d):
    """Crops with the A_T of each row's own trial task."""
    ti = np.array([list(d["tasks"]).index(t) for t in d["trial_task"]])
    return np.concatenate([d["crops"][..., :3],
                           d["crops"][np.arange(len(ti)), :, 3 + ti][..., None]], -1)


for run in [os.environ["VAL"]] + ([os.environ["TEST"]] if os.environ.get("TEST") else []):
    e = Eval(run)
    ev = harness_set([run], progress=False, planner=pl)
    assert len(ev["label"]) == len(e.y)
    cs = probs(ship, e.d)
    with torch.no_grad():
        out = torch.sigmoid(net(torch.from_numpy(own_task(ev)),
                                torch.from_numpy(ev["glob"]))).numpy()
    print(run, "as shipped", protocol(e.score, e.y, e.ali, e.g))
    print(e.report("level head", out[:, 0], cs))
    print(e.report("task head", out[:, 1], cs))
    both = e.y & e.ali
    print("  within-trial AUC for held and aligned: task head", within_auc(out[:, 1], both, e.g),
          "level head", within_auc(out[:, 0], both, e.g),
          "shipped order", within_auc(e.score, both, e.g), flush=True)
