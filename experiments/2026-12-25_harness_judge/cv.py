import os, sys; sys.path.insert(0, __import__('os').path.dirname(__file__))
from harness_eval import *
ship = load_crop_judge(PREV_JUDGE)
V = [('ft6_3e-4', lambda d: train_crop_judge(d, epochs=6, lr=3e-4, init=ship, progress=False)),
     ('ft12_3e-4', lambda d: train_crop_judge(d, epochs=12, lr=3e-4, init=ship, progress=False)),
     ('ft6_1e-3', lambda d: train_crop_judge(d, epochs=6, lr=1e-3, init=ship, progress=False))]
cv(sys.argv[1], V)
