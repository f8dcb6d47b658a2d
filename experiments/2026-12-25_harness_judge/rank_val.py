"""rank_val.py JUDGE...: task-aware judgements (files of ``crop_training train --harness``)
read on the validation and test answers (VAL, TEST: run folders; their sets cached by
sets.py as ``val`` and ``test``): within-trial AUCs, and the offline pick with each
judgement, and with the mean of them all, in place of the shipped judgement at several
weights. Each pick: GSR / TA / held and aligned in %, validation, test and their mean."""
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness_eval import (  # noqa: E402
    PREV_JUDGE, Eval, load_crop_judge, probs, protocol, within_auc)
from sets import SETS, _one, own_task  # noqa: E402

torch.set_num_threads(2)
ship = load_crop_judge(PREV_JUDGE)
nets = {os.path.basename(f): load_crop_judge(f) for f in sys.argv[1:]}
picks: dict = {}
for k in ("val", "test"):
    e = Eval(os.environ[k.upper()])
    ev = _one(k)
    assert len(ev["label"]) == len(e.y)
    base = e.score - probs(ship, e.d)
    x, g = torch.from_numpy(own_task(ev)), torch.from_numpy(ev["glob"])
    outs = {}
    with torch.no_grad():
        for n, net in nets.items():
            outs[n] = torch.sigmoid(net(x, g)).numpy()
    if len(outs) > 1:
        outs["mean"] = np.mean(list(outs.values()), 0)
    both = e.y & e.ali
    print(k, "shipped judgement: AUC level", within_auc(probs(ship, e.d), e.y, e.g)[0])
    picks.setdefault("shipped", {})[k] = protocol(e.score, e.y, e.ali, e.g)
    for n, o in outs.items():
        print(k, n, "AUC level", within_auc(o[:, 0], e.y, e.g)[0],
              "AUC task head, held and aligned", within_auc(o[:, 1], both, e.g)[0])
        for w in (1, 2, 4):
            picks.setdefault(f"{n} w{w}", {})[k] = protocol(base + w * o[:, 1], e.y, e.ali,
                                                            e.g)
for n, r in picks.items():
    v, t = (np.array([float(x) for x in r[k].split("/")]) for k in ("val", "test"))
    print(f"{n:40s} val {r['val']:16s} test {r['test']:16s} mean "
          + "/".join(f"{x:.1f}" for x in (v + t) / 2))
print("sets from", SETS)
