"""Preview images of labelled objects: a grid of 3D views with faces coloured by region,
optionally with grasps drawn as Panda gripper outlines. For people, not for the network."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..geometry import HAND_DEPTH, MAX_OPENING, PAD_LENGTH
from .mesh import LabelledObject
from .regions import REGION_COLOURS, REGIONS

#: Drawn length of a Panda finger (m); its tip is half a pad beyond the grasp centre.
FINGER_LENGTH = 0.05
#: Most faces drawn per object (after back-face culling); more are subsampled.
MAX_FACES = 15000
ELEVATION, AZIMUTH = 22.0, -60.0


def gripper_lines(t_centre: np.ndarray, width: float = MAX_OPENING) -> np.ndarray:
    """Line segments (4, 2, 3) of a Panda hand outline for one grasp-centre transform
    ``(4, 4)`` (object frame): the stem from the hand base to the finger bases, the bar
    between the finger bases and the two fingers, ``±width/2`` along the closing axis x."""
    tip = PAD_LENGTH / 2
    root = tip - FINGER_LENGTH
    h = width / 2
    local = np.array(
        [
            [[0, 0, -HAND_DEPTH], [0, 0, root]],
            [[-h, 0, root], [h, 0, root]],
            [[-h, 0, root], [-h, 0, tip]],
            [[h, 0, root], [h, 0, tip]],
        ]
    )
    t = np.asarray(t_centre, dtype=float)
    return local @ t[:3, :3].T + t[:3, 3]


def _view_direction(elev: float, azim: float) -> np.ndarray:
    """Unit vector from the scene towards matplotlib's camera."""
    e, a = np.deg2rad(elev), np.deg2rad(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def render_preview(
    objects: list[LabelledObject],
    path,
    grasps: list[np.ndarray] | None = None,
    columns: int = 5,
    width: float = MAX_OPENING,
) -> Path:
    """Write a PNG grid of ``objects`` to ``path``; returns the path.

    grasps : optional, one ``(K, 4, 4)`` array of grasp-centre transforms (object frame)
        per object (``None`` or empty for none), drawn as gripper outlines of ``width``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    if not objects:
        raise ValueError("render_preview needs at least one object")
    if grasps is not None and len(grasps) != len(objects):
        raise ValueError(
            f"grasps has {len(grasps)} entries for {len(objects)} objects (one per object)"
        )
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    columns = min(columns, len(objects))
    rows = int(np.ceil(len(objects) / columns))
    colours = np.array([REGION_COLOURS[r] for r in REGIONS], dtype=float) / 255.0
    view = _view_direction(ELEVATION, AZIMUTH)
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    rng = np.random.default_rng(0)

    fig = plt.figure(figsize=(3.2 * columns, 3.4 * rows + 0.6), dpi=100)
    for i, obj in enumerate(objects):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        mesh = obj.mesh
        normals = mesh.face_normals
        keep = np.nonzero(normals @ view > -0.05)[0]  # back faces are hidden anyway
        if len(keep) > MAX_FACES:
            keep = np.sort(rng.choice(keep, MAX_FACES, replace=False))
        shade = 0.55 + 0.45 * np.clip(normals[keep] @ light, 0, 1)
        rgb = colours[obj.face_regions[keep]] * shade[:, None]
        # Edges in the face colour close the hairline gaps antialiasing leaves between faces.
        ax.add_collection3d(
            Poly3DCollection(mesh.triangles[keep], facecolors=rgb, edgecolors=rgb, linewidths=0.3)
        )
        lo, hi = mesh.bounds
        if grasps is not None and grasps[i] is not None and len(grasps[i]):
            segs = np.concatenate([gripper_lines(g, width) for g in np.asarray(grasps[i])])
            ax.add_collection3d(Line3DCollection(segs, colors="k", linewidths=1.2))
            pts = segs.reshape(-1, 3)
            lo, hi = np.minimum(lo, pts.min(0)), np.maximum(hi, pts.max(0))
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(ELEVATION, AZIMUTH)
        ax.set_axis_off()
        size = " x ".join(f"{e * 100:.0f}" for e in mesh.extents)
        ax.set_title(f"{obj.name}\n{size} cm, {obj.mass:.2f} kg", fontsize=9)
    handles = [Patch(color=colours[k], label=r) for k, r in enumerate(REGIONS)]
    fig.legend(handles=handles, loc="lower center", ncol=len(REGIONS), frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
