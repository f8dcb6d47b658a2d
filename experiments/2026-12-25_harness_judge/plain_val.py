"""plain_val.py TRAIN_RUN... (VAL=RUN, optional TEST=RUN, OUT=FILE): the shipped judgement
fine-tuned on the harness rows of the training runs (EP epochs, default 6; LR, default
3e-4), measured on the validation answers."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness_eval import (  # noqa: E402
    PREV_JUDGE, Eval, harness_set, load_crop_judge, probs, protocol, train_crop_judge)
from model.crop_judge import save_crop_judge  # noqa: E402

ship = load_crop_judge(PREV_JUDGE)
tr = harness_set(sys.argv[1:], progress=False)
print("train rows", len(tr["label"]), "level", tr["label"].mean().round(3), flush=True)
net = train_crop_judge(tr, epochs=int(os.environ.get("EP", 6)),
                       lr=float(os.environ.get("LR", 3e-4)), init=ship, progress=False)
if os.environ.get("OUT"):
    save_crop_judge(net, os.environ["OUT"],
                    {"train_command": "plain_val.py " + " ".join(sys.argv[1:])})
for run in [os.environ["VAL"]] + ([os.environ["TEST"]] if os.environ.get("TEST") else []):
    e = Eval(run)
    cs = probs(ship, e.d)
    print(run, "as shipped", protocol(e.score, e.y, e.ali, e.g))
    print(e.report("shipped", cs, cs))
    print(e.report("harness-tuned", probs(net, e.d), cs), flush=True)
