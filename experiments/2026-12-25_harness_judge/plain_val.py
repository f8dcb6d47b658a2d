"""val1.py ANSWERS_RUN... : fine-tune the shipped crop judgement on the harness rows of the given training runs
(6 epochs, lr 3e-4), measure on the val answers (offline protocol), save to $OUT."""
import sys, os; sys.path.insert(0, __import__('os').path.dirname(__file__))
from harness_eval import *
from model.crop_judge import save_crop_judge
ship = load_crop_judge(PREV_JUDGE)
tr = harness_set(sys.argv[1:], progress=False)
print('train rows', len(tr['label']), 'level', tr['label'].mean().round(3), flush=True)
net = train_crop_judge(tr, epochs=int(os.environ.get('EP', 6)), lr=float(os.environ.get('LR', 3e-4)), init=ship, progress=False)
if os.environ.get('OUT'):
    save_crop_judge(net, os.environ['OUT'], {'train_command': 'val1.py ' + ' '.join(sys.argv[1:])})
for run in (os.environ['VAL'], os.environ.get('TEST', '')) if os.environ.get('TEST') else (os.environ['VAL'],):
    e = Eval(run); cs = probs(ship, e.d)
    print(run, 'as shipped', protocol(e.score, e.y, e.ali, e.g))
    print(e.report('shipped', cs, cs))
    print(e.report('harness-tuned', probs(net, e.d), cs), flush=True)
