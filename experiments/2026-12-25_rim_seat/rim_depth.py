"""rim_depth.py TRIALS.jsonl...: the rim-target trials of harness runs (drink, and pour on
objects without a spout), binned by how far the executed grasp centre lay below the
object's top (the true mesh's highest vertex, object frame, mm), with TA, GSR and held
and aligned per bin, as a Markdown table."""
import collections
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from model.data.objects import LabelledObject  # noqa: E402

BINS = [(-20, -4), (-4, -3), (-3, -2), (-2, -1), (-1, 0), (0, 1), (1, 2), (2, 3), (3, 4),
        (4, 6), (6, 10), (10, 99)]
tops: dict = {}
rows = collections.defaultdict(lambda: [0, 0, 0, 0])
for run in sys.argv[1:]:
    for line in open(run):
        d = json.loads(line)
        f = d["flags"]
        if f["targets"] != ["rim"] or not f["executed"] or f.get("grasp_centre_object") is None:
            continue
        folder = d["object_folder"]
        if folder not in tops:
            tops[folder] = float(np.asarray(LabelledObject.load(folder).mesh.vertices)[:, 2].max())
        depth = 1000 * (tops[folder] - f["grasp_centre_object"][2])
        for b in BINS:
            if b[0] <= depth < b[1]:
                r = rows[b]
                r[0] += 1
                r[1] += f["task_aligned"]
                r[2] += f["success"]
                r[3] += f["success"] and f["task_aligned"]
print("| centre below the top (mm) | trials | TA | GSR | held and aligned |")
print("|---|---|---|---|---|")
for b in BINS:
    n, t, s, h = rows[b]
    if n:
        print(f"| {b[0]} to {b[1]} | {n} | {100 * t / n:.0f} | {100 * s / n:.0f} | "
              f"{100 * h / n:.0f} |")
