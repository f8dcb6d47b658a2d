"""Harness-row crop judgements measured on held-out answers (an instrument, not product code).

Eval(RUN): the harness rows of a run folder (trials.jsonl, clouds/, answers.jsonl of igsf-harness answers),
the service's returned scores and each answer's alignment. protocol(): what the protocol would pick
(the first answer by a score, among the executable ones): GSR / TA / held and aligned, in %."""
import json, os, sys, copy, numpy as np, torch
from sklearn.metrics import roc_auc_score
ROOT = __import__('pathlib').Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from model.crop_judge import load_crop_judge
from model.crop_training import harness_set, train_crop_judge, merge_sets
torch.set_num_threads(2)
#: the crop judgement shipped before this experiment (the plain one the harness-row judgements start from)
PREV_JUDGE = str(ROOT / 'model/weights/igsf_crop_judge.safetensors')

def probs(net, d):
    with torch.no_grad():
        return torch.sigmoid(net(torch.from_numpy(d['crops']), torch.from_numpy(d['glob']))).numpy()

def scores_and_aligned(run):
    tr = {json.loads(l)['key']: json.loads(l) for l in open(run + '/trials.jsonl')}
    base, ali, task = [], [], []
    for l in open(run + '/answers.jsonl'):
        r = json.loads(l); d = tr.get(r['key'])
        if d is None: continue
        idx = [i for i, a in enumerate(r['answers']) if a.get('reachable') and i < len(d['returned'])]
        if not idx: continue
        base += [d['returned'][i]['score'] for i in idx]
        ali += [bool(r['answers'][i].get('aligned')) for i in idx]
        task += [r['task']] * len(idx)
    return np.array(base), np.array(ali), np.array(task)

def within_auc(p, y, g):
    a = [roc_auc_score(y[g == k], p[g == k]) for k in np.unique(g) if 0 < y[g == k].sum() < (g == k).sum()]
    return round(float(np.mean(a)), 3), len(a)

def protocol(order_score, y, ali, g):
    """first executable answer by order_score: GSR, held&aligned"""
    s = a = t = n = 0
    for k in np.unique(g):
        m = np.nonzero(g == k)[0]; i = m[np.argmax(order_score[m])]
        s += y[i]; t += ali[i]; a += y[i] and ali[i]; n += 1
    return '%.1f/%.1f/%.1f' % (100 * s / n, 100 * t / n, 100 * a / n)

class Eval:
    def __init__(self, run):
        self.d = harness_set([run], progress=False)
        self.score, self.ali, self.task = scores_and_aligned(run)
        assert len(self.score) == len(self.d['label'])
        self.y = self.d['label'].astype(bool); self.g = self.d['group']
    def report(self, name, p, cship):
        base = self.score - cship
        out = {'auc': within_auc(p, self.y, self.g)[0]}
        for w in (0.5, 1, 2, 4, 100):
            out[f'w{w}'] = protocol(base + w * p, self.y, self.ali, self.g)
        return f'{name}: ' + ' '.join(f'{k}={v}' for k, v in out.items())

if __name__ == '__main__':
    ship = load_crop_judge(PREV_JUDGE)
    evals = {r: Eval(r) for r in sys.argv[1:]}
    for r, e in evals.items():
        e.cship = probs(ship, e.d)
        print(r, 'rows', len(e.y), 'trials', len(np.unique(e.g)), 'as shipped', protocol(e.score, e.y, e.ali, e.g))
        print(e.report('shipped', e.cship, e.cship))

def subset(d, m):
    return {k: v[m] for k, v in d.items()}

def cv(train_run, variants, folds=2):
    """object-grouped cross-validation on training harness rows"""
    e = Eval(train_run)
    ship = load_crop_judge(PREV_JUDGE)
    e.cship = probs(ship, e.d)
    objs = np.unique(e.d['object']); rng = np.random.default_rng(0); fold = rng.integers(0, folds, objs.max() + 1)
    print('cv rows', len(e.y), 'level share', e.y.mean().round(3))
    f = fold[e.d['object']]
    ho = f == 0
    sub = lambda a: a[ho]
    ev = Eval.__new__(Eval); ev.y = e.y[ho]; ev.g = e.g[ho]; ev.score = e.score[ho]; ev.ali = e.ali[ho]
    print(ev.report('shipped', e.cship[ho], e.cship[ho]), 'as shipped', protocol(ev.score, ev.y, ev.ali, ev.g))
    for name, fn in variants:
        net = fn(subset(e.d, ~ho))
        p = probs(net, subset(e.d, ho))
        print(ev.report(name, p, e.cship[ho]), flush=True)
