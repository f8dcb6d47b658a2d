"""Regenerate the bundled example clouds: ``.venv/bin/python examples/make_examples.py``.

Single partial views (z up, metres, object resting on z = 0) of three of the 50 fixed
test objects, rendered with the training camera model and 1 mm depth noise.
"""
from pathlib import Path

import numpy as np

from client.io import write_ply
from model.data.objects import build, split_specs
from model.data.views import DEFAULT_INTRINSICS, look_at, render_view

HERE = Path(__file__).resolve().parent
PICKS = {"mug": "mug_1000000", "bottle": "bottle_1000000", "pitcher": "pitcher_1000000"}


def main() -> None:
    specs = {s.name: s for s in split_specs("test")}
    for short, name in PICKS.items():
        obj = build(specs[name])
        height = float(obj.mesh.bounds[1, 2])
        # Camera 0.55 m away, 35° above the table, looking at mid-height, handle side in view.
        eye = np.array([0.45 * np.cos(0.6), 0.45 * np.sin(0.6), 0.32 + height / 2])
        cam = look_at(eye, np.array([0.0, 0.0, height / 2]))
        view = render_view(obj, cam, DEFAULT_INTRINSICS, rng=np.random.default_rng(0))
        write_ply(HERE / f"{short}.ply", view.points)
        print(f"{short}.ply: {len(view.points)} points of {name}")


if __name__ == "__main__":
    main()
