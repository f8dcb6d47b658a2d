"""cv.py TRAIN_RUN: object-grouped cross-validation of fine-tuning recipes."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness_eval import PREV_JUDGE, cv, load_crop_judge, train_crop_judge  # noqa: E402

ship = load_crop_judge(PREV_JUDGE)
V = [("ft6_3e-4", lambda d: train_crop_judge(d, epochs=6, lr=3e-4, init=ship, progress=False)),
     ("ft12_3e-4", lambda d: train_crop_judge(d, epochs=12, lr=3e-4, init=ship, progress=False)),
     ("ft6_1e-3", lambda d: train_crop_judge(d, epochs=6, lr=1e-3, init=ship, progress=False))]
cv(sys.argv[1], V)
