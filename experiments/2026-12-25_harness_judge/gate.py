"""gate.py JUDGE RUN...: the plain judgement JUDGE behind A(G) gates, and behind the first
k of the service's order, on each run's answers."""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness_eval import PREV_JUDGE, Eval, load_crop_judge, probs, protocol  # noqa: E402

ship = load_crop_judge(PREV_JUDGE)
net = load_crop_judge(sys.argv[1])
for run in sys.argv[2:]:
    e = Eval(run)
    cs, ch = probs(ship, e.d), probs(net, e.d)
    tr = {}
    for line in open(run + "/trials.jsonl"):
        d = json.loads(line)
        tr[d["key"]] = d
    aff = []
    for line in open(run + "/answers.jsonl"):
        r = json.loads(line)
        d = tr[r["key"]]
        aff += [d["returned"][i]["affordance"] for i, a in enumerate(r["answers"])
                if a.get("reachable") and i < len(d["returned"])]
    aff = np.array(aff)
    base = e.score - cs
    print(run, "as shipped", protocol(e.score, e.y, e.ali, e.g))
    for tau in (0.3, 0.5, 0.7, 0.9):
        for w in (2, 4, 100):
            print(f"  tau {tau} w {w}", protocol(base + w * ch - 1000 * (aff < tau),
                                                 e.y, e.ali, e.g), end="")
        print()
    for k in (2, 3, 4, 5):  # the first k of the service's order, then by C
        s = np.zeros_like(base)
        for gk in np.unique(e.g):
            m = np.nonzero(e.g == gk)[0]
            order = m[np.argsort(-e.score[m], kind="stable")]
            s[order[:k]] = 10 + ch[order[:k]]
        print(f"  top{k} then C", protocol(s, e.y, e.ali, e.g))
