import sys, os, json; sys.path.insert(0, __import__('os').path.dirname(__file__))
from harness_eval import *
from model.crop_judge import load_crop_judge
ship = load_crop_judge(PREV_JUDGE)
net = load_crop_judge(sys.argv[1])
for run in sys.argv[2:]:
    e = Eval(run); cs = probs(ship, e.d); ch = probs(net, e.d)
    tr = {json.loads(l)['key']: json.loads(l) for l in open(run + '/trials.jsonl')}
    aff = []
    for l in open(run + '/answers.jsonl'):
        r = json.loads(l); d = tr[r['key']]
        aff += [d['returned'][i]['affordance'] for i, a in enumerate(r['answers']) if a.get('reachable') and i < len(d['returned'])]
    aff = np.array(aff); base = e.score - cs
    print(run, 'as shipped', protocol(e.score, e.y, e.ali, e.g))
    for tau in (0.3, 0.5, 0.7, 0.9):
        for w in (2, 4, 100):
            s = base + w * ch - 1000 * (aff < tau)
            print(f'  tau {tau} w {w}', protocol(s, e.y, e.ali, e.g), end='')
        print()
    # top-k of the service's order, then by C
    for k in (2, 3, 4, 5):
        s = np.zeros_like(base)
        for gk in np.unique(e.g):
            m = np.nonzero(e.g == gk)[0]; order = m[np.argsort(-e.score[m], kind='stable')]
            s[order[:k]] = 10 + ch[order[:k]]
        print(f'  top{k} then C', protocol(s, e.y, e.ali, e.g))
