"""ta1.py TRAINRUN... : task-aware harness judgement (widened shipped judge, fine-tuned), offline protocol on val."""
import sys, os; sys.path.insert(0, __import__('os').path.dirname(__file__))
from harness_eval import *
from model.crop_judge import save_crop_judge
from model.planner import Planner
from model.weights import SHIPPED
pl = Planner.from_weights(SHIPPED)
ship = load_crop_judge(PREV_JUDGE)
tr = harness_set(sys.argv[1:], progress=False, planner=pl)
print('train rows', len(tr['label']), 'level', tr['label'].mean().round(3), 'aligned share', tr['aligned'].mean(0).round(3), flush=True)
EP = int(os.environ.get('EP', 6)); LR = float(os.environ.get('LR', 3e-4))
net = train_crop_judge(tr, epochs=EP, lr=LR, init=ship, progress=False)
if os.environ.get('OUT'):
    save_crop_judge(net, os.environ['OUT'], {'train_command': 'ta1.py ' + ' '.join(sys.argv[1:])})
def own_task(d):
    ti = np.array([list(d['tasks']).index(t) for t in d['trial_task']])
    return np.concatenate([d['crops'][..., :3], d['crops'][np.arange(len(ti)), :, 3 + ti][..., None]], -1)
for run in [os.environ['VAL']] + ([os.environ.get('TEST', '')] if os.environ.get('TEST') else []):
    e = Eval(run)
    ev = harness_set([run], progress=False, planner=pl)
    assert len(ev['label']) == len(e.y)
    cs = probs(ship, e.d)
    with torch.no_grad():
        out = torch.sigmoid(net(torch.from_numpy(own_task(ev)), torch.from_numpy(ev['glob']))).numpy()
    print(run, 'as shipped', protocol(e.score, e.y, e.ali, e.g))
    print(e.report('level head', out[:, 0], cs))
    print(e.report('task head', out[:, 1], cs))
    both = (e.y & e.ali)
    print('  within-trial AUC for held&aligned: task head', within_auc(out[:, 1], both, e.g), 'level head', within_auc(out[:, 0], both, e.g), 'shipped order', within_auc(e.score, both, e.g), flush=True)
