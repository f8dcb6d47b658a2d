"""Harness-row crop judgements measured on held-out answers (an instrument, not product
code).

``Eval(RUN)``: the harness rows of a run folder (``trials.jsonl``, ``clouds/``,
``answers.jsonl`` of ``igsf-harness answers``), the service's returned score and each
answer's alignment. ``protocol()``: what the protocol would pick (the first executable
answer by a score): GSR / TA / held and aligned (success and aligned, all trials), in %.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from sklearn.metrics import roc_auc_score

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from model.crop_judge import load_crop_judge  # noqa: E402
from model.crop_training import harness_set, train_crop_judge  # noqa: E402, F401

torch.set_num_threads(2)
#: The crop judgement shipped before this experiment: the one the harness-row judgements
#: start from.
PREV_JUDGE = str(ROOT / "model/weights/igsf_crop_judge.safetensors")


def probs(net, d):
    """The plain judgement ``net``'s probability for the crops of set ``d``."""
    with torch.no_grad():
        return torch.sigmoid(net(torch.from_numpy(d["crops"]),
                                 torch.from_numpy(d["glob"]))).numpy()


def scores_and_aligned(run):
    """Per executable answer (in harness_set's order): the returned score, whether its
    fingers touched the task's targets, the task."""
    tr = {}
    for line in open(Path(run) / "trials.jsonl"):
        d = json.loads(line)
        tr[d["key"]] = d
    base, ali, task = [], [], []
    for line in open(Path(run) / "answers.jsonl"):
        r = json.loads(line)
        d = tr.get(r["key"])
        if d is None:
            continue
        idx = [i for i, a in enumerate(r["answers"])
               if a.get("reachable") and i < len(d["returned"])]
        base += [d["returned"][i]["score"] for i in idx]
        ali += [bool(r["answers"][i].get("aligned")) for i in idx]
        task += [r["task"]] * len(idx)
    return np.array(base), np.array(ali), np.array(task)


def within_auc(p, y, g):
    """Mean ROC AUC of ``p`` for ``y`` within each group ``g`` with both outcomes."""
    a = [roc_auc_score(y[g == k], p[g == k]) for k in np.unique(g)
         if 0 < y[g == k].sum() < (g == k).sum()]
    return round(float(np.mean(a)), 3), len(a)


def protocol(order_score, y, ali, g):
    """The first executable answer of each trial by ``order_score``: GSR/TA/both in %."""
    s = a = t = n = 0
    for k in np.unique(g):
        m = np.nonzero(g == k)[0]
        i = m[np.argmax(order_score[m])]
        s += y[i]
        t += ali[i]
        a += y[i] and ali[i]
        n += 1
    return "%.1f/%.1f/%.1f" % (100 * s / n, 100 * t / n, 100 * a / n)


class Eval:
    """The harness rows of ``run`` with their returned scores and alignment."""

    def __init__(self, run):
        self.d = harness_set([run], progress=False)
        self.score, self.ali, self.task = scores_and_aligned(run)
        assert len(self.score) == len(self.d["label"])
        self.y = self.d["label"].astype(bool)
        self.g = self.d["group"]

    def report(self, name, p, cship):
        """A judgement's within-trial AUC and the offline pick at several weights, its
        value ``p`` replacing the shipped judgement's ``cship`` in the score."""
        base = self.score - cship
        out = {"auc": within_auc(p, self.y, self.g)[0]}
        for w in (0.5, 1, 2, 4, 100):
            out[f"w{w}"] = protocol(base + w * p, self.y, self.ali, self.g)
        return f"{name}: " + " ".join(f"{k}={v}" for k, v in out.items())


def subset(d, m):
    return {k: v[m] for k, v in d.items()}


def cv(train_run, variants, folds=2):
    """Object-grouped cross-validation on training harness rows: each variant
    ``(name, fit(set) -> judgement)`` trains on fold 1 and is measured on fold 0."""
    e = Eval(train_run)
    ship = load_crop_judge(PREV_JUDGE)
    cship = probs(ship, e.d)
    objs = np.unique(e.d["object"])
    fold = np.random.default_rng(0).integers(0, folds, objs.max() + 1)
    print("cv rows", len(e.y), "level share", e.y.mean().round(3))
    ho = fold[e.d["object"]] == 0
    ev = Eval.__new__(Eval)
    ev.y, ev.g, ev.score, ev.ali = e.y[ho], e.g[ho], e.score[ho], e.ali[ho]
    print(ev.report("shipped", cship[ho], cship[ho]),
          "as shipped", protocol(ev.score, ev.y, ev.ali, ev.g))
    for name, fit in variants:
        net = fit(subset(e.d, ~ho))
        print(ev.report(name, probs(net, subset(e.d, ho)), cship[ho]), flush=True)


if __name__ == "__main__":
    ship = load_crop_judge(PREV_JUDGE)
    for r in sys.argv[1:]:
        e = Eval(r)
        cs = probs(ship, e.d)
        print(r, "rows", len(e.y), "trials", len(np.unique(e.g)),
              "as shipped", protocol(e.score, e.y, e.ali, e.g))
        print(e.report("shipped", cs, cs))
